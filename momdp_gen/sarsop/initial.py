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
from typing import NamedTuple

import numpy as np

from ..model import Model, SparseObs, observed, wide

DENSE_SOLVE = 600  # up to this many states, a stochastic blind policy is evaluated by one linear solve
FIB_SOLVE = 1000  # up to this many (action, state) pairs, the fast informed bound by policy iteration
FIB_ROUNDS = 50  # rounds of that policy iteration at most (it settles in a few)
FIB_LIFTED = 1 << 10  # an (a, o) of at most this many (entries x actions) is summed for all next actions at once,
FIB_LIFTED_RUN = 1 << 16  # ... with the next ones of the same a, this many cells together at most,
FIB_ROWS = 1 << 20  # ... and as many as keep their sums per (part, state) to this many (8 MB),
FIB_RUN_STATES = 1 << 15  # on models of at most this many states
EVAL_SWEEPS = 20  # policy-evaluation sweeps per round of policy iteration (stochastic actions)
MAX_ROUNDS = 200  # rounds of policy iteration at most (it usually settles in under 20)


class FlatDynamics:
    """Each action's transition over flat states s = x nY + y: per action the rows `src`
    (sorted) and columns `dst`, and the model's own `p` (not copied). Per action, not one
    COO over (a, s): a concatenation would double the model's transition memory, and a
    bincount per action sums each row in the same order, so the values are the same to
    the bit. The indices are int64 although the model's are int32: numpy's gathers and
    bincount convert narrower indices at every call (a sweep took 30% longer). Gathers go
    to one buffer kept between sweeps (`gather`): a fresh array a sweep cost page faults,
    a third of a sweep's time at history 7."""

    def __init__(self, m: Model):
        n = m.n_states
        self.n, self.n_a, self.g = n, m.n_a, m.discount
        self.src, self.dst, self.p, self.det = [], [], [], []
        for t in m.transitions:
            src = wide(t.x) * m.n_y + t.y
            self.src.append(src)
            self.dst.append(wide(t.x2) * m.n_y + t.y2)
            self.p.append(t.p)
            # one successor per state: the rows are sorted, so src is then 0..n-1
            self.det.append(len(src) == n and bool(np.array_equal(src, np.arange(n))))
        self.r = m.reward.reshape(m.n_a, -1)
        self._buf = np.empty(0)

    def gather(self, v: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """v[idx] in the kept buffer: valid until the next call (idx is in range: no check)."""
        if len(self._buf) < len(idx):
            self._buf = np.empty(len(idx))
        return np.take(v, idx, out=self._buf[:len(idx)], mode="clip")

    def sweep(self, src: np.ndarray, dst: np.ndarray, p: np.ndarray, v: np.ndarray, r: np.ndarray) -> np.ndarray:
        """r + g sum over the entries of row s of p v[dst] (rows src sorted), the products in place."""
        w = self.gather(v, dst)
        w *= p
        w = np.bincount(src, weights=w, minlength=self.n)
        w *= self.g
        w += r
        return w

    def q(self, v: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """(nA, n): R + g P_a v for every action (into `out` when given)."""
        out = np.empty((self.n_a, self.n)) if out is None else out
        for a in range(self.n_a):
            out[a] = self.apply(a, v)
        return out

    def apply(self, a: int, v: np.ndarray) -> np.ndarray:
        """R_a + g P_a v."""
        if not self.det[a]:
            return self.sweep(self.src[a], self.dst[a], self.p[a], v, self.r[a])
        w = v[self.dst[a]]  # one successor per row: the rows are the entries
        w *= self.p[a]
        w *= self.g
        w += self.r[a]
        return w


def max_change(new: np.ndarray, old: np.ndarray) -> float:
    """max |new - old|, with one temporary."""
    d = np.subtract(new, old)
    return float(np.abs(d, out=d).max(initial=0.0))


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
                done = max_change(new, v) < tol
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
    policy = q = None
    for _ in range(MAX_ROUNDS):
        q = fd.q(v, q)  # the last round's array, not a second one beside it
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
    used = np.flatnonzero(np.bincount(policy, minlength=fd.n_a))  # not np.unique: it loads numpy.ma (20 ms)
    if all(fd.det[a] for a in used):
        f = np.empty(n, dtype=np.int64)
        p = np.empty(n)
        for a in used:
            sel = policy == a
            f[sel], p[sel] = fd.dst[a][sel], fd.p[a][sel]
        return _evaluate_deterministic(fd.r[policy, idx], g * p, f, span, tol)
    # the entries of the chosen action in each row
    take = [policy[s] == a for a, s in enumerate(fd.src)]
    src, dst, p = (np.concatenate([arr[k] for arr, k in zip(arrs, take)]) for arrs in (fd.src, fd.dst, fd.p))
    del take
    r = fd.r[policy, idx]
    for _ in range(EVAL_SWEEPS):
        v = fd.sweep(src, dst, p, v, r)
    return v


def _horizon(g: float, tol: float, span: float) -> int:
    iters = int(math.ceil(math.log(tol / span) / math.log(g))) if g > 0 else 1
    return max(1, min(iters, 5000))


def _sparse_groups(m: Model, a: int, t, src_all, dst_all, single: list, multi: list) -> None:
    """fib_upper's groups of action a for a table at its non-zeros (SparseObs): each entry
    with the observations it can have, all at once (a flat model's 13,824 observations one
    by one took 49 s), grouped by (o, x, y, x') as the dense loop groups them."""
    e, o, q = observed(m.obs, a, t.x2, t.y2)  # by o, and in entry order within one
    w = t.p[e] * q
    keep = np.flatnonzero(w > 0)
    e, o, w = e[keep], o[keep], w[keep]
    src, x2, dst = src_all[e], t.x2[e], dst_all[e]
    new_key = np.ones(len(e), dtype=bool)  # a new (o, x, y, x') begins here
    new_key[1:] = (src[1:] != src[:-1]) | (x2[1:] != x2[:-1]) | (o[1:] != o[:-1])
    _add_groups(a, w, dst, src, None, new_key, single, multi)


def _add_groups(a: int, w, dst, src, sel, new_key, single: list, multi: list) -> None:
    """Entries in group order (sel: their indices in w, dst and src; None: all of them),
    groups beginning where new_key is true: those of one entry join `single` as (a, w,
    dst, src), the others `multi` as (a, w, dst, group of each entry, src of each group,
    groups). Copies only what a part needs (the set-up's peak at history 7)."""
    def pick(v, mask):
        return v[mask] if sel is None else v[sel[mask]]
    last = np.ones(len(new_key), dtype=bool)
    last[:-1] = new_key[1:]
    alone = new_key & last
    if alone.all():
        single.append((a, w, dst, src) if sel is None else (a, w[sel], dst[sel], src[sel]))
        return
    if alone.any():
        single.append((a, pick(w, alone), pick(dst, alone), pick(src, alone)))
    many = ~alone
    starts = new_key[many]
    ws, ds = (w, dst) if sel is None and many.all() else (pick(w, many), pick(dst, many))
    multi.append((a, ws, ds, np.cumsum(starts) - 1, pick(src, many)[starts], int(starts.sum())))


def fib_upper(m: Model, fd: FlatDynamics, v_mdp: np.ndarray, tol: float, stop=lambda: False,
              budget: float = 2e8) -> np.ndarray:
    """(n,): the fast informed bound, started from a valid MDP upper bound: every
    iterate is a valid upper bound, so it may stop early on large models (work capped
    by `budget` multiply-adds). Where (x, y, a, o) leads to one successor only, the
    FIB term is the MDP's (w * max_a' Q), so it costs one gather instead of nA."""
    g, n_a = fd.g, fd.n_a
    r = fd.r
    q = fd.q(v_mdp)
    # per (a, o): successor weights; `single` where (x, y, a, o) has one successor (x', y'),
    # `multi` the others, grouped by (x, y, x'): group[k] numbers each entry's group
    single, multi = [], []
    for a, t in enumerate(m.transitions):
        src_all, dst_all = fd.src[a], fd.dst[a]  # sorted by (x, y, x2, y2)
        if isinstance(m.obs, SparseObs):
            _sparse_groups(m, a, t, src_all, dst_all, single, multi)
            continue
        for o in range(m.n_o):
            w = t.p if m.obs is None else t.p * m.obs[a, t.x2, t.y2, o]
            nz = np.flatnonzero(w > 0)
            src, x2 = src_all[nz], t.x2[nz]
            new_key = np.ones(len(nz), dtype=bool)  # a new (x, y, x') begins here
            new_key[1:] = (src[1:] != src[:-1]) | (x2[1:] != x2[:-1])
            del x2, src
            # every entry kept: the arrays themselves, not copies
            _add_groups(a, w, dst_all, src_all, None if len(nz) == len(w) else nz, new_key, single, multi)
            del nz, new_key
        if stop():
            return q.max(axis=0)
    if n_a * r.shape[1] <= FIB_SOLVE:
        return _fib_by_policy_iteration(fd, q, single, multi, stop).max(axis=0)
    work = sum(len(gr[1]) for gr in multi) * n_a + sum(len(gr[1]) for gr in single)
    span = max(float(r.max() - r.min()), 1e-12) / (1 - g)
    max_iter = int(min(_horizon(g, tol, span), max(5, budget // max(work, 1))))
    n = r.shape[1]
    new = np.empty_like(q)
    singles, multis = _fib_runs(single, multi, n, n_a)
    for _ in range(max_iter):
        if stop():
            break
        new[:] = r
        qmax = q.max(axis=0)
        for part in singles:
            if isinstance(part, _Run):
                part.add(new, qmax[part.dst] * part.w, g, n)
                continue
            a, w, dst, src = part
            wq = fd.gather(qmax, dst)
            wq *= w
            new[a] += g * np.bincount(src, weights=wq, minlength=n)
        del qmax
        for part in multis:
            if isinstance(part, _Run):
                wq = q[:, part.dst]
                wq *= part.w
                part.add(new, np.bincount(part.up, weights=wq.ravel(), minlength=n_a * part.k)
                         .reshape(part.k, n_a).max(axis=1), g, n)
                continue
            a, w, dst, group, src, k = part
            # the best next action per group: one bincount per action, not one over (action,
            # entry) pairs (nA times the entries' memory); the same sums, in the same order
            best = None
            for a2 in range(n_a):
                wq = fd.gather(q[a2], dst)
                wq *= w
                per = np.bincount(group, weights=wq, minlength=k)
                best = per if best is None else np.maximum(best, per, out=best)
            new[a] += g * np.bincount(src, weights=best, minlength=n)
        np.minimum(new, q, out=new)
        done = max(max_change(new[a], q[a]) for a in range(n_a)) < tol
        q, new = new, q
        if done:
            break
    return q.max(axis=0)


class _Run(NamedTuple):
    """Small parts of fib_upper's groups, all of one a, summed at once (_fib_runs): their
    entries' `dst` and `w` end to end, `at` each entry's (part, state) bin, and for parts
    with several successors `up`, each (next action, entry)'s (group, next action) bin
    over the run's `k` groups."""
    a: int
    dst: np.ndarray
    w: np.ndarray
    at: np.ndarray
    n_parts: int
    up: np.ndarray | None = None
    k: int = 0

    def add(self, new: np.ndarray, weights: np.ndarray, g: float, n: int) -> None:
        """g * each part's sums by state into new[a], part by part (each sum in its
        entries' order, as the part alone gives it)."""
        for row in g * np.bincount(self.at, weights=weights, minlength=self.n_parts * n).reshape(self.n_parts, n):
            new[self.a] += row


def _fib_runs(single, multi, n: int, n_a: int) -> tuple[list, list]:
    """fib_upper's groups with the small ones of one a, in a row, as _Runs summed at once:
    one bincount over (part, group, next action), a max, one over (part, state), then each
    part added in turn (the same sums, each in its entries' order). On TagAvoid, 150 (a, o)
    of a few entries each, the numpy calls per next action and (a, o) were most of set-up.
    A large part (nA times its entries' memory) stays alone, as do all parts of a large
    model (a run's copies of their entries would add to set-up's peak)."""
    max_parts = FIB_ROWS // n if n <= FIB_RUN_STATES else 1  # a run's sums per (part, state)

    def cut(parts, size):
        """The parts in runs of one a and at most FIB_LIFTED_RUN cells; a large one alone."""
        runs, cells, open_ = [], 0, False  # open_: the last run takes more
        for part in parts:
            c = size(part)
            if open_ and c <= FIB_LIFTED and runs[-1][0][0] == part[0] and cells + c <= FIB_LIFTED_RUN \
                    and len(runs[-1]) < max_parts:
                runs[-1].append(part)
                cells += c
            else:
                runs.append([part])
                cells, open_ = c, c <= FIB_LIFTED
        return runs

    def joined(run, i):
        return np.concatenate([p[i] for p in run])

    singles = []
    for run in cut(single, lambda part: len(part[1])):
        if len(run) == 1:
            singles.append(run[0])
        else:
            at = np.concatenate([i * n + src for i, (*_, src) in enumerate(run)])
            singles.append(_Run(run[0][0], joined(run, 2), joined(run, 1), at, len(run)))
    multis = []
    for run in cut(multi, lambda part: len(part[1]) * n_a):
        if len(run) == 1:
            multis.append(run[0])
            continue
        offs = np.cumsum([0] + [k for *_, k in run])
        up = np.concatenate([((offs[i] + group) * n_a)[None, :] + np.arange(n_a)[:, None]
                             for i, (_, w, dst, group, src, k) in enumerate(run)], axis=1).ravel()
        at = np.concatenate([i * n + src for i, (*_, src, k) in enumerate(run)])
        multis.append(_Run(run[0][0], joined(run, 2), joined(run, 1), at, len(run), up, int(offs[-1])))
    return singles, multis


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
    for a, wa, d, group, src, k in multi:
        rows.append(a * n + src), grp.append(n_g + group), dst.append(d), w.append(wa)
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
