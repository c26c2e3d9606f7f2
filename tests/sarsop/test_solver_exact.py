"""The solver's bounds against exact value iteration, on small random models whose hidden
part has two values: there a belief is one number p = b(y1), every alpha vector is a line
over p, and the upper envelope of lines is found exactly, so value iteration is exact
(to gamma^H). Flat POMDPs and MOMDPs (several x, observations too); the sparse path
(more than 64 hidden values) by value; several initial x."""
import numpy as np
import pytest

from momdp_gen import sarsop
from momdp_gen.belief import DENSE_LIMIT, Dynamics
from momdp_gen.model import Model, Transition, Var
from momdp_gen.online.executor import Executor
from momdp_gen.policygraph import graph

G = 0.6  # gamma^50 = 8e-12: value iteration's 50 steps are exact to far below the tolerances


def random_model(seed, n_x=1, n_a=3, n_o=2, extra=1, initial_x=None, ring=False):
    """A random model with x in n_x values (1: a flat POMDP), y = (h, z), h with two values
    that matter, z with `extra` values that change nothing (uniform, kept by every action).
    `ring`: x moves only to itself or the next x (mod n_x), not anywhere."""
    rng = np.random.default_rng(seed)
    n_h = 2
    n_y = n_h * extra
    # Tiger-like, so that information is worth gathering: action 0 listens (h kept, the
    # observation says h with a random accuracy), the others guess (a random reward for
    # each h, then h is drawn anew); x moves at random under every action.
    T = np.zeros((n_a, n_x, n_h, n_x, n_h))
    O = np.zeros((n_a, n_x, n_h, n_o))
    move = rng.dirichlet(np.ones(n_x), size=(n_a, n_x))
    if ring:
        near = np.eye(n_x) + np.roll(np.eye(n_x), 1, axis=1)
        move = move * near / (move * near).sum(axis=2, keepdims=True)
    restart = rng.dirichlet(np.ones(n_h) * 2, size=(n_a, n_x))
    for a in range(n_a):
        for x in range(n_x):
            for h in range(n_h):
                if a == 0:
                    T[a, x, h, :, h] = move[a, x]
                else:
                    T[a, x, h] = np.outer(move[a, x], restart[a, x])
    for a in range(n_a):
        for x in range(n_x):
            if a == 0 and n_o > 1:
                q = rng.uniform(0.6, 0.9)
                O[a, x, 0, :2], O[a, x, 1, :2] = (q, 1 - q), (1 - q, q)
            else:
                O[a, x] = 1.0 / n_o
    R = rng.uniform(-2, 1.5, size=(n_a, n_x, n_h))
    R[0] = -rng.uniform(0.05, 0.3)
    # the joint model over y = (h, z): z is kept
    trans = []
    for a in range(n_a):
        x, h, x2, h2, z = np.meshgrid(np.arange(n_x), np.arange(n_h), np.arange(n_x), np.arange(n_h),
                                      np.arange(extra), indexing="ij")
        p = T[a, x, h, x2, h2]
        trans.append(Transition.from_arrays(x.ravel(), (h * extra + z).ravel(), x2.ravel(), (h2 * extra + z).ravel(),
                                            p.ravel(), n_y, n_x))
    obs = np.repeat(O, extra, axis=2)  # (nA, nX, nY, nO)
    reward = np.repeat(R, extra, axis=2)
    px = np.zeros(n_x)
    px[initial_x if initial_x is not None else [0]] = 1.0
    px /= px.sum()
    ph = rng.dirichlet(np.ones(n_h))
    initial = np.outer(px, np.repeat(ph, extra) / extra)
    x_vars = (Var("x", tuple(f"x{i}" for i in range(n_x))),) if n_x > 1 else ()
    y_vars = (Var("h", ("h0", "h1")),) + ((Var("z", tuple(f"z{i}" for i in range(extra))),) if extra > 1 else ())
    m = Model(x_vars=x_vars, y_vars=y_vars, action_vars=(Var("a", tuple(f"a{i}" for i in range(n_a))),),
              obs_vars=(Var("o", tuple(f"o{i}" for i in range(n_o))),), discount=G, initial=initial,
              transitions=trans, reward=reward, obs=obs, name=f"random{seed}")
    m.check()
    return m, (T, O, R, px, ph)


def envelope(vecs, width=1e-6):
    """The lines (v0, v1) highest at some p in [0, 1] (the upper envelope), found by walking
    from p = 0: from the highest line, on to the steeper line that overtakes it first.
    Lines highest only on an interval narrower than `width` are left out: each moves the
    value by less than width times a slope difference (< 1e-5 here, < TOL summed over the
    discounted steps), and without them the lines stay few."""
    v0, d = vecs[:, 0], vecs[:, 1] - vecs[:, 0]
    at0 = np.flatnonzero(v0 >= v0.max() - 1e-15)
    cur = int(at0[np.argmax(d[at0])])
    p, keep = 0.0, []
    while True:
        steeper = np.flatnonzero(d > d[cur] + 1e-15)
        if len(steeper) == 0:
            nxt, q = None, 1.0
        else:
            cross = (v0[cur] - v0[steeper]) / (d[steeper] - d[cur])
            cross = np.maximum(cross, p)
            q = float(cross.min())
            ties = steeper[cross <= q + 1e-15]
            nxt = int(ties[np.argmax(d[ties])])  # the steepest of those crossing first
        if min(q, 1.0) - p > width or not keep and nxt is None:
            keep.append(cur)
        if nxt is None or q >= 1.0:
            break
        cur, p = nxt, q
    if not keep:
        keep.append(cur)
    return vecs[keep]


def exact_values(T, O, R, iters=50):
    """Exact value iteration on the two-valued part: per x a set of lines, from zero;
    a backup per (x, a) is the cross-sum over (x', o) of the back-projected lines, pruned
    to the envelope after each sum (incremental pruning)."""
    n_a, n_x, n_h = R.shape
    n_o = O.shape[-1]
    V = [np.zeros((1, n_h)) for _ in range(n_x)]
    for _ in range(iters):
        new = []
        for x in range(n_x):
            cands = []
            for a in range(n_a):
                acc = R[a, x][None, :]
                for x2 in range(n_x):
                    for o in range(n_o):
                        # M[h, h2] = T(x, h, a, x2, h2) O(a, x2, h2, o)
                        M = T[a, x, :, x2, :] * O[a, x2, :, o][None, :]
                        proj = G * (V[x2] @ M.T)  # one back-projected line per line at x2
                        acc = envelope((acc[:, None, :] + proj[None, :, :]).reshape(-1, n_h))
                cands.append(acc)
            new.append(envelope(np.vstack(cands)))
        V = new
    return V


def exact_at(V, px, ph):
    return sum(px[x] * float(np.max(V[x] @ ph)) for x in range(len(V)) if px[x] > 0)


TOL = 5e-5  # how far the computed value may be below the exact one (see `envelope`)

CASES = [dict(seed=s, n_x=1) for s in (1, 2, 3)] + [dict(seed=s, n_x=2) for s in (4, 5)] + \
        [dict(seed=6, n_x=3, n_o=1)]


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"seed{c['seed']}-x{c['n_x']}-o{c.get('n_o', 2)}")
def test_bounds_bracket_the_exact_value(case):
    m, (T, O, R, px, ph) = random_model(**case)
    exact = exact_at(exact_values(T, O, R), px, ph)
    records = []
    res = sarsop.solve(m, 1e-4, progress=records.append)
    assert res.reason == "target precision reached"
    for r in records:  # valid bounds all along, not only at the end
        assert r.lower <= exact + TOL and r.upper >= exact - 1e-9
    assert res.lower <= exact + TOL and exact <= res.upper + 1e-9 and res.upper - res.lower <= 1e-4
    # and the policy's own value is its lower bound
    x0 = int(np.argmax(px))
    assert abs(res.policy.value(x0, m.initial[x0] / px[x0]) - res.lower) < 1e-9


def test_the_sparse_path_gives_the_small_model_s_value():
    """33 copies of each hidden value (66 > 64: the sparse branches) change nothing: the
    value is the two-valued model's, exactly as value iteration finds it."""
    big, (T, O, R, px, ph) = random_model(seed=7, n_x=2, extra=33)
    assert big.n_y == 66 > DENSE_LIMIT
    assert all(br.m is None and br.w is not None for br in Dynamics(big).branches(0, 0))
    small, _ = random_model(seed=7, n_x=2, extra=1)
    exact = exact_at(exact_values(T, O, R), px, ph)
    r_big, r_small = sarsop.solve(big, 1e-4), sarsop.solve(small, 1e-4)
    assert r_big.lower <= exact + TOL and exact <= r_big.upper + 1e-9 and r_big.upper - r_big.lower <= 1e-4
    assert abs(r_big.lower - r_small.lower) < 2e-4


def test_several_initial_x():
    """The initial belief over two x: the value is P(x)-weighted, the graph has a root per x,
    and the executor starts at the most likely x (or the one it is given)."""
    m, (T, O, R, px, ph) = random_model(seed=8, n_x=3, n_o=1, initial_x=[0, 0, 2])
    assert list(np.flatnonzero(m.initial.sum(axis=1))) == [0, 2]
    exact = exact_at(exact_values(T, O, R), px, ph)
    res = sarsop.solve(m, 1e-4)
    assert res.lower <= exact + TOL and exact <= res.upper + 1e-9 and res.upper - res.lower <= 1e-4
    g = graph.build(m, res.policy, max_depth=3)
    assert [g.nodes[n]["x"] for n in g.graph["roots"]] == [0, 2]
    ex = Executor(m, res.policy)
    assert ex.x == 0 and np.allclose(ex.b, m.initial[0] / m.initial[0].sum())
    ex.reset(2)
    assert ex.x == 2 and np.allclose(ex.b, m.initial[2] / m.initial[2].sum())
