"""momdp-gen: the table-carrying MOMDP of "Planning with Verbal Communication for
Human-Robot Collaboration", generated, solved, audited and executed."""
__version__ = "0.1.0"
