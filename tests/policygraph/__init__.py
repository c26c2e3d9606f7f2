"""Tests of momdp_gen.policygraph."""
