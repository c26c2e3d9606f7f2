"""Tests of momdp_gen.tasks."""
