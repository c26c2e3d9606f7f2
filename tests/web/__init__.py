"""Tests of momdp_gen.web."""
