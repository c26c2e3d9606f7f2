"""Tests of momdp_gen.cli (the repository's cli/): the commands' smaller promises."""
