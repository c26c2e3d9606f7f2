"""Tests of momdp_gen.sweep."""
