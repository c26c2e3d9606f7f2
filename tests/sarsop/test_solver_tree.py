"""The lazy tree: children kept as slots of cached bounds, their beliefs recomputed from
the parent. The caches must equal the bounds' definitions, children must not be stored
as nodes until a trial goes there, and the sawtooth's filtered path must give what its
direct formula gives."""
import numpy as np
import pytest

from momdp_gen import sarsop
from momdp_gen.formats.cassandra import read as pomdp_read
from momdp_gen.sarsop import bounds, tree

from tests.helpers import APPL_MODELS


def _sawtooth(ps, b):
    """The sawtooth upper bound at b, straight from its definition."""
    best = float(ps.corner @ b)
    for p, v in zip(ps.points, ps.values):
        supp = p > 0
        ratio = float(np.min(b[supp] / p[supp]))
        best = min(best, float(ps.corner @ b) + (v - float(ps.corner @ p)) * ratio)
    return best


@pytest.mark.long
@pytest.mark.parametrize("name", [pytest.param("Hallway.pomdp", marks=pytest.mark.shared),
                                  pytest.param("RockSample_7_8.pomdpx", marks=pytest.mark.shared), "paper"])
def test_cached_child_bounds_are_the_bounds_at_the_recomputed_beliefs(name, monkeypatch):
    """Flat (Hallway), factored with many x (RockSample), the paper's full model. Point
    pruning is off: a pruned point may leave a cache tighter than the kept points give."""
    from momdp_gen.load import load_model
    from momdp_gen.sarsop import prune
    m = load_model("paper", ["history=2"], "full") if name == "paper" else load_model(str(APPL_MODELS / name))
    monkeypatch.setattr(prune, "prune_points", lambda *args: None)
    s = sarsop.Sarsop(m, 1e-6, timeout=1.0)
    s.solve()
    tr, t = s.tree, s.tree.slots
    expanded = [n for n in tr.nodes.values() if n.kids is not None]
    assert expanded
    # Beliefs equal to 12 decimals share a slot, and the sawtooth's ratio (min of b / point)
    # can tell apart beliefs that differ in entries below 1e-12: check the slots that one
    # child alone has, whose belief is the one the cache was computed for.
    uses = np.bincount(np.concatenate([n.kids.slot for n in expanded]), minlength=t.n)
    checked = 0
    for n in expanded[::max(1, len(expanded) // 25)]:
        beliefs = bounds.children(tr, s.lower, s.upper, n)  # brings them up to date
        np.testing.assert_allclose(beliefs.sum(axis=1), 1.0, atol=1e-12)
        for i, slot in enumerate(n.kids.slot.tolist()):
            x2 = int(tr.dyn.block(n.x).x2[n.kids.k[i]])
            b = beliefs[i]
            assert t.x[slot] == x2
            assert t.l_val[slot] == pytest.approx(float((s.lower.at[x2].vectors @ b).max()), abs=1e-9)
            assert t.l_val[slot] == pytest.approx(float(s.lower.at[x2].vectors[t.l_idx[slot]] @ b), abs=1e-9)
            if uses[slot] == 1:
                assert t.u_val[slot] == pytest.approx(_sawtooth(s.upper.at[x2], b), abs=1e-9)
                checked += 1
    assert checked > 50


@pytest.mark.shared
def test_children_are_stored_only_where_trials_went():
    """Hallway's nodes (beliefs stored) are those trials reached; the slots (every distinct
    child met, with only its cached bounds) are many times more."""
    m = pomdp_read.read(APPL_MODELS / "Hallway.pomdp")
    s = sarsop.Sarsop(m, 1e-3, timeout=1.0)
    r = s.solve()
    tr = s.tree
    assert len(tr.nodes) <= r.backups + len(tr.roots)  # every stored node was on a path
    assert tr.slots.n > 5 * len(tr.nodes)
    reached = {id(c) for n in tr.nodes.values() if n.kids and n.kids.nodes for c in n.kids.nodes.values()}
    roots = {id(n) for _, n in tr.roots}
    assert {id(n) for n in tr.nodes.values()} <= reached | roots


def test_sawtooth_filtered_equals_direct(monkeypatch):
    """Points whose support is not inside a belief's, and points whose bound cannot win,
    are skipped on large batches: the values are those of the plain formula."""
    rng = np.random.default_rng(3)
    n_y = 12
    ps = bounds.PointSet(rng.uniform(5, 10, n_y), n_y)
    for _ in range(300):
        b = rng.random(n_y) * (rng.random(n_y) < 0.6)
        b[rng.integers(n_y)] += 0.1
        b /= b.sum()
        ps.add(b, np.flatnonzero(b > 0), float(ps.corner @ b) - rng.uniform(0, 3))
    beliefs = rng.random((40, n_y)) * (rng.random((40, n_y)) < 0.8)
    beliefs[:, 0] += 0.05
    beliefs[:5] = ps.points[:5]  # some beliefs equal to points: their ratio is 1
    beliefs /= beliefs.sum(axis=1, keepdims=True)
    want = [_sawtooth(ps, b) for b in beliefs]
    for direct, pairs in ((0, 0), (1 << 30, 0), (1 << 30, 1 << 30)):  # filtered; direct on pairs; direct
        monkeypatch.setattr(bounds, "SAWTOOTH_DIRECT", direct)
        monkeypatch.setattr(bounds, "SAWTOOTH_PAIRS", pairs)
        t = tree.Slots()
        slot = np.array([t.new(0) for _ in beliefs])
        t.u_val[slot], t.u_ver[slot] = beliefs @ ps.corner, ps.version
        bounds.Upper.sawtooth(t, ps, slot, beliefs, 0)
        np.testing.assert_allclose(t.u_val[slot], want, atol=1e-12)


@pytest.mark.shared
def test_the_cached_vector_of_a_branch_with_no_belief_is_the_best_of_the_pool():
    """Where a branch has no belief at b, a backup follows the vector best for what
    arrives through it from every y; that vector is cached in a slot of its own, and
    through the solve's additions and prunes it stays the best of the current pool."""
    m = pomdp_read.read(APPL_MODELS / "Hallway.pomdp")
    s = sarsop.Sarsop(m, 1e-6, timeout=1.0)
    s.solve()
    tr, t = s.tree, s.tree.slots
    assert len(tr.reach) > 20
    for (x, k), slot in list(tr.reach.items())[:200]:
        block = tr.dyn.block(x)
        row = block.reach_rows(np.array([k]))[0]
        x2 = int(block.x2[k])
        s.lower.update(t, x2, np.array([slot]), row[None])  # what a backup does before it reads it
        pool = s.lower.at[x2].vectors
        assert float(pool[t.l_idx[slot]] @ row) == pytest.approx(float((pool @ row).max()), abs=1e-9)


def test_a_falling_corner_voids_only_the_caches_of_beliefs_with_it_in_their_support():
    """A corner value that falls leaves the sawtooth unchanged where a belief is 0 at that
    corner, so only the caches of beliefs with it in their support are recomputed; after
    falls of several corners every cache is still the sawtooth of its belief."""
    rng = np.random.default_rng(5)
    n_y = 40  # past 32: two corners share a bit, a false match only recomputes
    ps = bounds.PointSet(rng.uniform(5, 10, n_y), n_y)
    up = bounds.Upper([ps])
    for _ in range(60):
        b = rng.random(n_y) * (rng.random(n_y) < 0.3)
        b[rng.integers(n_y)] += 0.1
        b /= b.sum()
        up.add(0, b, float(ps.corner @ b) - rng.uniform(0, 2))
    beliefs = rng.random((30, n_y)) * (rng.random((30, n_y)) < 0.3)
    beliefs[np.arange(30), rng.integers(n_y, size=30)] += 0.1
    beliefs /= beliefs.sum(axis=1, keepdims=True)
    t = tree.Slots()
    slot = np.array([t.new(0) for _ in beliefs])
    up.update(t, 0, slot, beliefs)
    for y in (3, 3 + 32, 17):
        corner = np.zeros(n_y)
        corner[y] = 1.0
        up.add(0, corner, float(ps.corner[y]) - 1.0)
        hit = beliefs[:, y] > 0
        stale = ps.stale(t, slot)
        assert stale[hit].all()
        assert not stale[(beliefs[:, [3, 3 + 32, 17]] == 0).all(axis=1)].any()
        up.update(t, 0, slot[:3], beliefs[:3])  # a few one by one (the small path)
        up.update(t, 0, slot, beliefs)
        np.testing.assert_allclose(t.u_val[slot], [_sawtooth(ps, b) for b in beliefs], atol=1e-12)
        assert not ps.stale(t, slot).any()
