"""momdp_gen.runtime."""
