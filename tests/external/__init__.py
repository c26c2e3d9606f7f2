"""Tests of momdp_gen.external (the repository's external/): the APPL pomdpsol adapter."""
