"""momdp_gen.policygraph."""
