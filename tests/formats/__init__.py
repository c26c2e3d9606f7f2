"""Tests of momdp_gen.formats."""
