"""momdp_gen.tasks."""
