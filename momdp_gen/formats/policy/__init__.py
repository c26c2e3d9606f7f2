"""momdp_gen.formats.policy."""
