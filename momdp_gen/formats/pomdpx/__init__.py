"""momdp_gen.formats.pomdpx."""
