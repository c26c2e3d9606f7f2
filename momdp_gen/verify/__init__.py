"""`momdp-gen verify`: a policy checked with the probabilistic model checker Storm
(through stormpy, the optional extra `verify`). The policy's finite-state controller
composed with the model is a Markov chain, per human type or over the prior
(`chain`); Storm checks PCTL properties on it (`storm`, `check`); a failed bound comes
with the most probable path to the violation (`paths`, `report`). `bound` asks Storm's
belief exploration what any policy could reach. `run` is what the command calls."""
