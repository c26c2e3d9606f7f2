"""momdp_gen.online."""
