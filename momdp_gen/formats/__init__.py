"""momdp_gen.formats."""
