"""Tests of momdp_gen.online."""
