"""The solver's initial bounds over flat states s = x * nY + y, fast on large models.

- Below: the value of each blind policy (one action forever). An action whose every
  state has one successor is evaluated exactly by doubling (log2 of the horizon
  steps, not the horizon); on small models the others by a linear solve, else by
  iteration (at most 5000 sweeps: at discount 0.999 that left aloha-10max's bound
  3 below the exact 518.24, and every later lower bound with it).
- Above: the fully observable MDP by modified policy iteration, then the fast
  informed bound (FIB) started from it.

Every result is a valid bound whenever it stops, which is what lets set-up obey a
timeout or Ctrl-C: an approximate value V is made valid with the Bellman residual.
If T V <= V + d everywhere (d >= 0), then V + d / (1 - g) is above the optimum (it is
a super-solution); if T_a V >= V - d, then V - d / (1 - g) is below the value of a.
`stop()` is polled between sweeps; when it says so, the bounds so far are returned.
"""
from __future__ import annotations

import math

import numpy as np

from ..model import Model, SparseObs, observed

DENSE_SOLVE = 600  # up to this many states, a stochastic blind policy is evaluated by one linear solve
FIB_SOLVE = 1000  # up to this many (action, state) pairs, the fast informed bound by policy iteration
FIB_ROUNDS = 50  # rounds of that policy iteration at most (it settles in a few)
EVAL_SWEEPS = 20  # policy-evaluation sweeps per round of policy iteration (stochastic actions)
MAX_ROUNDS = 200  # rounds of policy iteration at most (it usually settles in under 20)


class FlatDynamics:
    """All actions' transitions as one COO over (a, s) rows, sorted by row."""

    def __init__(self, m: Model):
        n = m.n_states
        self.n, self.n_a, self.g = n, m.n_a, m.discount
        self.src, self.dst, self.p, self.det = [], [], [], []
        for t in m.transitions:
            src = t.x * m.n_y + t.y
            self.src.append(src)
            self.dst.append(t.x2 * m.n_y + t.y2)
            self.p.append(t.p)
            # one successor per state: the rows are sorted, so src is then 0..n-1
            self.det.append(len(src) == n and bool(np.array_equal(src, np.arange(n))))
        self.row = np.concatenate([a * n + s for a, s in enumerate(self.src)])
        self.col = np.concatenate(self.dst)
        self.pp = np.concatenate(self.p)
        self.r = m.reward.reshape(m.n_a, -1)

    def q(self, v: np.ndarray) -> np.ndarray:
        """(nA, n): R + g P_a v for every action, in one pass."""
        if all(self.det):  # one successor per row: the rows are the entries
            return self.r + self.g * (self.pp * v[self.col]).reshape(self.n_a, self.n)
        return self.r + self.g * np.bincount(self.row, weights=self.pp * v[self.col],
                                             minlength=self.n_a * self.n).reshape(self.n_a, self.n)

    def apply(self, a: int, v: np.ndarray) -> np.ndarray:
        return self.r[a] + self.g * np.bincount(self.src[a], weights=self.p[a] * v[self.dst[a]], minlength=self.n)


def _evaluate_deterministic(c: np.ndarray, m: np.ndarray, f: np.ndarray, span: float, tol: float) -> np.ndarray:
    """v = c + m * v[f] (m = g p, one successor f per state) by doubling: each step
    composes the map with itself, so 2^k steps of the horizon cost k steps here."""
    c, m, f = c.copy(), m.copy(), f.copy()
    while float(m.max(initial=0.0)) * span > tol:
        c += m * c[f]
        m = m * m[f]
        f = f[f]
    return c


def blind_lower(fd: FlatDynamics, tol: float, stop=lambda: False) -> np.ndarray:
    """(nA, n): a lower bound on the value of each blind policy."""
    g, n = fd.g, fd.n
    r = fd.r
    span = max(float(r.max() - r.min()), 1e-12) / (1 - g)
    out = np.repeat((r.min(axis=1) / (1 - g))[:, None], n, axis=1)  # valid from the start
    iters = _horizon(g, tol, span)
    for a in range(fd.n_a):
        if stop():
            break
        if fd.det[a]:
            v = _evaluate_deterministic(r[a], g * fd.p[a], fd.dst[a], span, tol)
        elif n <= DENSE_SOLVE:
            lhs = np.eye(n)
            np.add.at(lhs, (fd.src[a], fd.dst[a]), -g * fd.p[a])
            v = np.linalg.solve(lhs, r[a])
        else:
            v = out[a].copy()
            for _ in range(iters):
                new = fd.apply(a, v)
                done = np.max(np.abs(new - v)) < tol
                v = new
                if done or stop():
                    break
        tv = fd.apply(a, v)
        d = float(np.min(tv - v))  # T_a v >= v + d: the value of a is at least T_a v + g d / (1 - g)
        out[a] = np.maximum(out[a], tv + g * min(d, 0.0) / (1 - g))
    return out


def mdp_upper(fd: FlatDynamics, v0: np.ndarray, tol: float, stop=lambda: False) -> np.ndarray:
    """(n,): an upper bound on the optimal value of the fully observable MDP, by
    modified policy iteration from v0 (any guess: the best blind policy's value is a
    good one); each round's bound is made valid by its residual."""
    g, n = fd.g, fd.n
    r = fd.r
    best = np.full(n, float(r.max()) / (1 - g))  # valid from the start
    span = max(float(r.max() - r.min()), 1e-12) / (1 - g)
    v = v0
    policy = None
    for _ in range(MAX_ROUNDS):
        q = fd.q(v)
        tv = q.max(axis=0)
        d = float(np.max(tv - v))
        # T v <= v + d: v + d / (1 - g) is a super-solution, hence so is its image T v + g d / (1 - g)
        best = np.minimum(best, tv + g * max(d, 0.0) / (1 - g))
        new_policy = q.argmax(axis=0)
        if (policy is not None and np.array_equal(new_policy, policy) and abs(d) < tol) or stop():
            break
        policy = new_policy
        v = _evaluate(fd, policy, tv, span, tol)
    return best


def _evaluate(fd: FlatDynamics, policy: np.ndarray, v: np.ndarray, span: float, tol: float) -> np.ndarray:
    """The value of a policy (per state), approximately: exactly by doubling when its
    actions are all deterministic, else a few sweeps from v."""
    g, n = fd.g, fd.n
    idx = np.arange(n)
    if all(fd.det[a] for a in np.unique(policy)):
        f = np.empty(n, dtype=np.int64)
        p = np.empty(n)
        for a in np.unique(policy):
            sel = policy == a
            f[sel], p[sel] = fd.dst[a][sel], fd.p[a][sel]
        return _evaluate_deterministic(fd.r[policy, idx], g * p, f, span, tol)
    # the entries of the chosen action in each row
    take = np.concatenate([policy[s] == a for a, s in enumerate(fd.src)])
    src, dst, p = fd.row[take] % n, fd.col[take], fd.pp[take]
    r = fd.r[policy, idx]
    for _ in range(EVAL_SWEEPS):
        v = r + g * np.bincount(src, weights=p * v[dst], minlength=n)
    return v


def _horizon(g: float, tol: float, span: float) -> int:
    iters = int(math.ceil(math.log(tol / span) / math.log(g))) if g > 0 else 1
    return max(1, min(iters, 5000))


def _fib_groups(m: Model, a: int, t, n_a: int) -> tuple[list, list]:
    """Action a's successor groups (o, x, y, x') for the fast informed bound: [(a, w, dst,
    src)] for the groups of one entry, [(a, w, dst, idx, src, k)] for the others. A table at
    its non-zeros (SparseObs) gives each entry with the observations it can have, all at
    once: a flat model's 13,824 observations one by one took 49 s; a dense one is read one
    observation at a time (fewer numbers at once)."""
    one, many = [], []
    if isinstance(m.obs, SparseObs):
        e, o, po = observed(m.obs, a, t.x2, t.y2)
        w = t.p[e] * po
        nz = w > 0  # (by o, and within one in the entries' (x, y, x2, y2) order: the groups are runs)
        _groups(m, a, t, n_a, e[nz], w[nz], o[nz], one, many)
    else:
        for o in range(m.n_o):
            w = t.p if m.obs is None else t.p * m.obs[a, t.x2, t.y2, o]
            e = np.flatnonzero(w > 0)
            _groups(m, a, t, n_a, e, w[e], None, one, many)
    return one, many


def _groups(m: Model, a: int, t, n_a: int, e, w, o, one: list, many: list) -> None:
    """The groups of entries e (weights w, observations o, or one observation if None) that
    share (o, x, y, x'): runs, the entries being in that order."""
    src_all = t.x * m.n_y + t.y
    key = src_all[e] * m.n_x + t.x2[e]
    new_key = np.ones(len(key), dtype=bool)
    new_key[1:] = key[1:] != key[:-1]
    if o is not None:
        new_key[1:] |= o[1:] != o[:-1]
    last = np.ones(len(key), dtype=bool)
    last[:-1] = new_key[1:]
    alone = new_key & last
    dst_all = t.x2[e] * m.n_y + t.y2[e]
    if alone.any():
        one.append((a, w[alone], dst_all[alone], src_all[e[alone]]))
    rest = ~alone
    if rest.any():
        starts = new_key[rest]
        inv = np.cumsum(starts) - 1
        k = int(starts.sum())
        idx = (inv[None, :] + k * np.arange(n_a)[:, None]).ravel()
        many.append((a, w[rest], dst_all[rest], idx, src_all[e[rest]][starts], k))


def fib_upper(m: Model, fd: FlatDynamics, v_mdp: np.ndarray, tol: float, stop=lambda: False,
              budget: float = 2e8) -> np.ndarray:
    """(n,): the fast informed bound, started from a valid MDP upper bound: every
    iterate is a valid upper bound, so it may stop early on large models (work capped
    by `budget` multiply-adds). Where (x, y, a, o) leads to one successor only, the
    FIB term is the MDP's (w * max_a' Q), so it costs one gather instead of nA."""
    g, n_a = fd.g, fd.n_a
    r = fd.r
    q = fd.q(v_mdp)
    single, multi = [], []  # per a: successor weights, grouped by (o, x, y, x'), multi those of 2 or more
    for a, t in enumerate(m.transitions):
        one, many = _fib_groups(m, a, t, n_a)
        single += one
        multi += many
        if stop():
            return q.max(axis=0)
    if n_a * r.shape[1] <= FIB_SOLVE:
        return _fib_by_policy_iteration(fd, q, single, multi, stop).max(axis=0)
    work = sum(len(gr[1]) for gr in multi) * n_a + sum(len(gr[1]) for gr in single)
    span = max(float(r.max() - r.min()), 1e-12) / (1 - g)
    max_iter = int(min(_horizon(g, tol, span), max(5, budget // max(work, 1))))
    n = r.shape[1]
    for _ in range(max_iter):
        if stop():
            break
        new = r.copy()
        qmax = q.max(axis=0)
        for a, w, dst, src in single:
            new[a] += g * np.bincount(src, weights=w * qmax[dst], minlength=n)
        for a, w, dst, idx, src, k in multi:
            per_next = np.bincount(idx, weights=(w[None, :] * q[:, dst]).ravel(), minlength=k * n_a)
            best = per_next.reshape(n_a, k).max(axis=0)
            new[a] += g * np.bincount(src, weights=best, minlength=n)
        new = np.minimum(new, q)
        done = np.max(np.abs(new - q)) < tol
        q = new
        if done:
            break
    return q.max(axis=0)


def _fib_by_policy_iteration(fd: FlatDynamics, q0: np.ndarray, single, multi, stop) -> np.ndarray:
    """(nA, n): the fast informed bound as the fixed point it is, on small models. FIB is
    the value of an MDP over (a, s) whose choice, per successor group (a, o, s, x'), is
    the next action a': so policy iteration finds it in a few linear solves, where
    iterating from the MDP bound took 5,000 sweeps at discount 0.999 (aloha-10max: 2.7 s
    of a 5 s budget) and still stopped short. The result is made valid by its residual
    (as mdp_upper's) and is never above q0, the valid bound it starts from."""
    g, n_a, n = fd.g, fd.n_a, fd.n
    rows, grp, dst, w = [], [], [], []
    n_g = 0
    for a, wa, d, src in single:  # one successor entry per group
        rows.append(a * n + src), grp.append(n_g + np.arange(len(wa))), dst.append(d), w.append(wa)
        n_g += len(wa)
    for a, wa, d, idx, src, k in multi:
        rows.append(a * n + src), grp.append(n_g + idx[:len(wa)]), dst.append(d), w.append(wa)
        n_g += k
    rows, grp, dst, w = (np.concatenate(v) if v else np.zeros(0) for v in (rows, grp, dst, w))
    grp, dst = grp.astype(np.int64), dst.astype(np.int64)
    rows = rows.astype(np.int64)
    r = fd.r.ravel()
    lifted = (grp[None, :] + n_g * np.arange(n_a)[:, None]).ravel()

    def group_values(q: np.ndarray) -> np.ndarray:  # (nA, groups): sum of w q[a', s'] per group and a'
        return np.bincount(lifted, weights=(w[None, :] * q[:, dst]).ravel(), minlength=n_a * n_g).reshape(n_a, n_g)

    def image(q: np.ndarray) -> np.ndarray:  # the FIB operator
        return r.reshape(n_a, n) + g * np.bincount(rows, weights=group_values(q).max(axis=0), minlength=n_a * n).reshape(n_a, n)

    q, choice = q0, None
    cols = np.arange(n_g)
    for _ in range(FIB_ROUNDS):
        gv = group_values(q)
        new_choice = gv.argmax(axis=0)
        if choice is not None:
            # a choice changes only where another is better by more than rounding: ties
            # flipping back and forth kept Hallway's rounds going to FIB_ROUNDS
            keep = gv[choice, cols] >= gv[new_choice, cols] - 1e-12 * (1.0 + np.abs(gv[new_choice, cols]))
            new_choice[keep] = choice[keep]
            if np.array_equal(new_choice, choice):
                break
        if stop():
            break
        choice = new_choice
        lhs = np.eye(n_a * n)
        np.add.at(lhs, (rows[grp], choice[grp] * n + dst), -g * w)
        q = np.linalg.solve(lhs, r).reshape(n_a, n)
    hq = image(q)
    d = float(np.max(hq - q))  # H q <= q + d: q + d / (1 - g) is above the fixed point, so is its image
    return np.minimum(q0, hq + g * max(d, 0.0) / (1 - g))
