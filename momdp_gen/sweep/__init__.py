"""momdp_gen.sweep.plan."""
