"""momdp_gen.formats.cassandra."""
