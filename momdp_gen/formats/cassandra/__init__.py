"""Cassandra's `.pomdp`, as pomdp-solve, ZMDP, POMDPs.jl and R read it: `read` (the
tokenizer, the preamble and the T/O/R statements as pomdp-solve takes them) and
`write` (a MOMDP flattened: states `x__y`, observations the next x)."""
