"""A solved policy is worth its lower bound: the greedy policy over the vectors, run as
the Executor runs it, has an exact value at or above the bound claimed at the initial
belief. Before issue 25's pruning fix, TagAvoid's 10 s policy claimed -5.955 and ran at
-7.93: pruning had dropped vectors the greedy policy needed. TagAvoid is not in ../shared,
and these models did not show that fault (they pass on the old code too): a guard for the
rule, on solves stopped early, after many prunes, far from the optimum."""
import pytest

from momdp_gen.load import load_model
from momdp_gen.online.evaluate import ends, exact_values
from momdp_gen.solve import SolveSettings, solve_model

from tests.helpers import APPL_MODELS, POLICIES


@pytest.mark.parametrize("model, timeout", [
    pytest.param(APPL_MODELS / "RockSample_7_8.pomdpx", 2.0, marks=pytest.mark.shared, id="RockSample_7_8"),
    pytest.param(APPL_MODELS / "Tiger.pomdpx", 0.2, marks=pytest.mark.shared, id="Tiger"),
    pytest.param(POLICIES / "full.pomdpx", 1.0, id="full")])
def test_the_policy_is_worth_its_claimed_lower_bound(model, timeout):
    m = load_model(model)
    out = solve_model(m, SolveSettings(solver="native", timeout=timeout, seed=0))
    value, _, how = exact_values(m, out.policy, False, 100, ends(m)[0])
    assert value is not None, "the policy's beliefs are too many to close"
    assert value >= out.lower - 1e-6 * max(1.0, abs(out.lower)), (value, out.lower, how)
