"""Tests of momdp_gen.runtime: outputs (atomic, never replacing what they name), memory
and input limits, signals."""
