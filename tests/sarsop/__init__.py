"""Tests of momdp_gen.sarsop."""
