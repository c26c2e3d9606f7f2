"""A flat model with many observations (issues 25, 28): auvNavigation as a .pomdp has
13,536 states and 13,824 observations. Its set-up went through the observations one by
one (49 s), and its Block would have held every branch's successor belief, 83,000 x 13,536
numbers (9 GB). Now both follow the non-zeros of T x O, and a large Block works at the
belief's support. Shown on a small flat model of our own, with the large path forced."""
import numpy as np
import pytest

from momdp_gen import belief
from momdp_gen.formats.cassandra import read as pomdp_read, write as pomdp_write
from momdp_gen.formats.pomdpx import read as pomdpx_read
from momdp_gen.model import SparseObs
from momdp_gen.sarsop import initial, solve

from tests.helpers import MODELS


@pytest.fixture(scope="module")
def flat(tmp_path_factory):
    """tests/models/sub.pomdpx exported flat: 16 states, 20 observations (the sonar and the observed part)."""
    f = tmp_path_factory.mktemp("flat") / "sub.pomdp"
    pomdp_write.write(pomdpx_read.read(MODELS / "sub.pomdpx"), f)
    return pomdp_read.read(f)


def _parts_per_o(m, a, x):
    """What Dynamics.parts gave before, one observation at a time (the reference)."""
    t = m.transitions[a]
    sel = t.x == x
    ys, x2s, y2s, ps = t.y[sel], t.x2[sel], t.y2[sel], t.p[sel]
    for x2 in sorted(set(x2s.tolist())):
        s = x2s == x2
        for o in range(m.n_o):
            w = ps[s] * np.asarray(m.obs[a, x2, y2s[s], o])
            nz = w > 0
            if nz.any():
                yield x2, o, ys[s][nz], y2s[s][nz], w[nz]


@pytest.mark.parametrize("sparse", [False, True], ids=["dense", "SparseObs"])
def test_branches_follow_the_non_zeros(flat, sparse):
    m = flat
    if sparse:
        key = np.flatnonzero(m.obs)
        m.obs = SparseObs(m.obs.shape, key, m.obs.ravel()[key])
    assert m.n_o == 20 and m.n_states == 16
    d = belief.Dynamics(m)
    for a in range(m.n_a):
        got, want = list(d.parts(a, 0)), list(_parts_per_o(m, a, 0))
        assert len(got) == len(want) > 1
        for g, w in zip(got, want):
            assert g[:2] == w[:2] and all(np.array_equal(u, v) for u, v in zip(g[2:], w[2:]))


def test_a_large_block_gives_the_same_successors_and_backups(flat, monkeypatch):
    monkeypatch.setattr(belief, "LARGE_BLOCK", 0)
    block = belief.Dynamics(flat).block(0)
    assert block.large
    rng = np.random.default_rng(0)
    for _ in range(5):
        b = rng.random(flat.n_y) * (rng.random(flat.n_y) < 0.4)
        b /= b.sum()
        ks, f = block.forward_support(b)
        full = block.forward(b)
        assert np.array_equal(ks, np.flatnonzero(full.sum(axis=1) > 0))
        assert np.array_equal(f, full[ks])  # the same sums, in the same order
        pool = rng.normal(size=(7, flat.n_y))
        vidx = rng.integers(0, 7, size=block.n_br)
        assert np.array_equal(block.back_at([pool], vidx), block.back(pool[vidx]))
        ks = np.sort(rng.choice(block.n_br, size=5, replace=False))
        alone = np.zeros((block.n_br, flat.n_y))
        alone[ks] = pool[:5]
        assert np.allclose(block.back_rows(ks, pool[:5]), block.back(alone), rtol=0, atol=1e-12)


def test_the_large_path_solves_to_the_value(flat, monkeypatch):
    """Bounds that bracket the usual path's, and a policy worth its lower bound."""
    want = solve(flat, timeout=0.5)
    monkeypatch.setattr(belief, "LARGE_BLOCK", 0)
    got = solve(flat, timeout=0.5)
    assert got.backups > 100 and got.upper - got.lower < 0.2 * (want.upper - flat.reward.min() / (1 - flat.discount))
    assert got.lower <= want.upper + 1e-9 and want.lower <= got.upper + 1e-9
    # every vector is the value of some plan, so nowhere above the fully observable optimum
    # (a branch without a belief follows any vector of the pool: the vectors stay valid off b's support)
    fd = initial.FlatDynamics(flat)
    v = initial.mdp_upper(fd, initial.blind_lower(fd, 1e-9).max(axis=0), 1e-9)
    assert np.all(got.policy.vectors <= v[None, :] + 1e-6)
    assert np.all(got.policy.vectors.max(axis=0) > v - 60)  # and near it: not the blind policies' bounds
