"""The trial's search: the binned prediction V^ (what it predicts, and from which
resolution), the roots taking trials in turn, and the other roots' lower bounds backed
up after each trial."""
import dataclasses

import numpy as np

from momdp_gen import sarsop
from momdp_gen.sarsop import sample as sample_mod, solver as solver_mod
from momdp_gen.sarsop.backup import backup_path
from momdp_gen.sarsop.bins import Bins

from .test_solver_exact import exact_at, exact_values, random_model

CORNERS = [np.array([0.0, 10.0])]  # the upper-bound axis at x = 0 spans [0, 10]


def test_a_belief_alone_in_its_bins_is_predicted_at_its_upper_bound():
    bins = Bins(CORNERS)
    b = np.array([0.5, 0.5])
    bins.visit(7, 0, b, 1.0, 6.0)
    assert bins.predict(7, 1.0, 6.0) == 6.0  # only itself


def test_a_belief_not_yet_visited_is_predicted_at_its_lower_bound():
    """It is in no bin: however high its neighbours' lower bounds, the prediction gives a
    trial no reason to go on into it."""
    bins = Bins(CORNERS)
    b = np.array([0.5, 0.5])
    assert bins.predict(7, 1.0, 6.0) == 1.0  # nothing binned yet
    bins.visit(1, 0, b, 5.0, 6.0)
    bins.visit(2, 0, b, 5.5, 6.0)
    assert bins.predict(7, 1.0, 6.0) == 1.0  # the same bins, but not a member


def test_the_prediction_is_the_mean_lower_bound_of_the_bin_within_the_bounds():
    bins = Bins(CORNERS)
    b = np.array([0.5, 0.5])
    bins.visit(1, 0, b, 2.0, 6.0)
    bins.visit(2, 0, b, 4.0, 6.0)
    bins.visit(3, 0, b, 0.0, 6.0)  # a third belief in the same bins (same upper bound and entropy)
    assert bins.predict(3, 0.0, 6.0) == 2.0
    assert bins.predict(3, 2.5, 6.0) == 2.5  # not below its own lower bound
    assert bins.predict(3, 0.0, 1.5) == 1.5  # nor above its upper bound
    bins.visit(2, 0, b, 7.0, 8.0)  # a member's lower bound rose: the mean follows
    assert bins.predict(3, 0.0, 6.0) == 3.0


def test_the_finer_bins_are_used_where_they_predicted_better():
    """Two beliefs with upper bounds 6.1 and 7.9 share a coarse bin (width 2) but not a
    fine one (width 1): their lower bounds differ, so the coarse bin's mean was a poor
    guess for them, and a third belief beside the second is predicted by the fine bin."""
    bins = Bins(CORNERS)
    b = np.array([0.5, 0.5])
    bins.visit(1, 0, b, 0.0, 6.1)
    bins.visit(2, 0, b, 5.0, 7.9)
    bins.visit(1, 0, b, 0.0, 6.1)  # its error is now measured against the two-member bin
    bins.visit(3, 0, b, 5.0, 7.8)  # beside the second
    assert bins.predict(3, -10.0, 7.8) == 5.0  # the fine bin: the second and itself
    # and where the fine bin predicted worse (the first belief alone, guessed at its upper
    # bound), the coarse one predicts
    bins.visit(4, 0, b, 0.0, 6.2)
    assert bins.predict(4, -10.0, 6.2) == 2.5


def test_roots_take_trials_in_turn_and_all_lower_bounds_rise(monkeypatch):
    """Several initial x: a trial starts at each root in turn, and after each trial the
    lower bound at every other open root is backed up; the bounds still bracket the
    exact value."""
    m, (T, O, R, px, ph) = random_model(seed=9, n_x=3, n_o=2, initial_x=[0, 1, 2])
    starts = []
    real = sample_mod.sample

    def spy(tree, *args, **kwargs):
        path = real(tree, *args, **kwargs)
        starts.append(next(i for i, (_, n) in enumerate(tree.roots) if n is path[0]))
        return path

    monkeypatch.setattr(solver_mod, "sample", spy)
    s = sarsop.Sarsop(m, 1e-4)
    s.start()
    first = [s.lower.value(n) for _, n in s.tree.roots]
    for _ in range(6):
        s.trial()
    assert starts[:3] == [0, 1, 2] and starts[3:6] == [0, 1, 2]
    # each root's lower bound rose, though a trial went down from it only twice
    assert all(s.lower.value(n) > f for f, (_, n) in zip(first, s.tree.roots))
    assert s.backups > sum(1 for _ in starts)  # the roots' backups are counted
    res = sarsop.solve(m, 1e-4)
    exact = exact_at(exact_values(T, O, R), px, ph)
    assert res.lower <= exact + 1e-6 and exact <= res.upper + 1e-9 and res.upper - res.lower <= 1e-4


class _NeverSeen(dict):
    def get(self, key, default=None):
        return default


def test_skipping_a_root_whose_reach_has_no_new_vector_changes_nothing():
    """A root's lower-bound backup after a trial is skipped when no x its branches reach
    has had a vector added since its last one: the same trials with every such backup made
    end with the same bounds and the same vectors, in fewer backups."""
    m, _ = random_model(seed=4, n_x=6, n_o=2, initial_x=[0, 1, 2, 3, 4, 5], ring=True)
    runs = []
    for skip in (True, False):
        s = sarsop.Sarsop(m, 1e-9)
        s.start()
        if not skip:
            s.tree.root_sig = _NeverSeen()
        for _ in range(40):
            s.trial()
        runs.append((s.bounds(), s.policy(), s.backups))
    (b1, p1, n1), (b2, p2, n2) = runs
    assert b1 == b2
    np.testing.assert_array_equal(p1.vectors, p2.vectors)
    assert n1 < n2


def _tree_of(m):
    s = sarsop.Sarsop(m, 1e-4)
    s.start()
    return s


def test_trials_round_a_belief_that_is_its_own_successor_narrow_the_gap():
    """aloha-10max's stall in small: at discount 0.999 the best action keeps coming back to
    one belief, whose value is a fixed point that takes hundreds of backups there. A trial
    backs up each node as it arrives (APPL's order), so going round that loop is value
    iteration on it, and the gap closes. Before, the loop's bounds did not move during a
    trial and a cap on visits sent the trials to new beliefs: after 3,000 backups the gap
    was still 0.67 of where it started (now 0.2)."""
    m, _ = random_model(seed=3, n_x=1, n_o=2, extra=2)
    m = dataclasses.replace(m, discount=0.999)
    s = _tree_of(m)
    lb, ub = s.bounds()
    start = ub - lb
    while s.backups < 3000:
        s.trial()
    lb, ub = s.bounds()
    assert ub - lb < 0.3 * start
    # the trials did go round: far fewer distinct beliefs than backups
    assert len(s.tree.nodes) < s.backups / 20


def test_a_halted_trial_ends_its_descent_and_backups_where_it_is():
    m, _ = random_model(seed=3, n_x=1, n_o=2)
    s = _tree_of(m)
    calls = []

    def halted_after(k):
        def halted():
            calls.append(1)
            return len(calls) > k
        return halted

    path = sample_mod.sample(s.tree, s.lower, s.upper, s.bins, 0.5, 500, s.rng, halted=halted_after(2))
    assert len(path) <= 3  # two steps down at most, then the node it reached
    calls.clear()
    done = backup_path(s.tree, s.lower, s.upper, path * 4, halted_after(2))
    assert done == 3  # the first backup always, then until halted
