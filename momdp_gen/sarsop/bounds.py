"""The two bounds on the value, per observable state x.

Below: a set of alpha vectors over y (the value of some policy from each, so their max
at b is a lower bound), started from blind policies (one action forever). Above: the
sawtooth over belief points, `corner . b` improved by each point's gap scaled by
min over its support of b / point, started from the fast informed bound at the corners.
A node caches both bounds and brings them up to date with only the vectors and points
added since; a version per x voids the caches when a prune (vectors) or a corner change
(points) makes that impossible.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model import Model
from . import initial
from .params import Params
from .tree import Node


@dataclass
class VectorSet:
    """The lower bound at one x: alpha vectors (k, nY) and the action of each."""

    vectors: np.ndarray
    actions: np.ndarray
    version: int = 0  # bumped when vectors are pruned: the nodes' cached argmax is void
    next_prune: int = 0  # prune again when there are more vectors than this


@dataclass
class PointSet:
    """The upper bound at one x: the corner values and the belief points with their values.
    `inv` is 1 / point (inf off its support), `gaps` value - corner . point."""

    corner: np.ndarray
    points: np.ndarray
    inv: np.ndarray
    values: np.ndarray
    gaps: np.ndarray
    version: int = 0  # bumped when a corner value changes: every cached sawtooth is void
    next_prune: int = 0


class Lower:
    """max over the vectors at x of alpha . b."""

    def __init__(self, sets: list[VectorSet]):
        self.at = sets

    def value(self, n: Node) -> float:
        """The bound at n, brought up to date; `n.l_idx` is the argmax vector."""
        vs = self.at[n.x]
        pool = vs.vectors
        if n.l_ver != vs.version:
            n.l_val, n.l_idx, n.l_seen, n.l_ver = -np.inf, 0, 0, vs.version
        if n.l_seen < len(pool):
            vals = pool[n.l_seen:] @ n.b
            k = int(vals.argmax())
            if vals[k] > n.l_val:
                n.l_val, n.l_idx = float(vals[k]), n.l_seen + k
            n.l_seen = len(pool)
        return n.l_val

    def best_vector(self, n: Node) -> np.ndarray:
        self.value(n)
        return self.at[n.x].vectors[n.l_idx]

    def add(self, x: int, vector: np.ndarray, action: int) -> None:
        vs = self.at[x]
        vs.vectors = np.vstack([vs.vectors, vector])
        vs.actions = np.append(vs.actions, action)

    def count(self) -> int:
        return int(sum(len(vs.vectors) for vs in self.at))


class Upper:
    """The sawtooth over the corner values and the points at x."""

    def __init__(self, sets: list[PointSet]):
        self.at = sets

    def value(self, n: Node) -> float:
        """The bound at n, brought up to date with the points added since it last looked."""
        ps, b = self.at[n.x], n.b
        if n.u_ver != ps.version:
            n.u_val, n.u_seen, n.u_ver = float(ps.corner @ b), 0, ps.version
        k = len(ps.points)
        if n.u_seen < k:
            # min over the point's support of b / point; fmin skips the 0 * inf (off support)
            ratio = np.fmin.reduce(ps.inv[n.u_seen:] * b, axis=1)
            best = float((ps.gaps[n.u_seen:] * ratio).min())
            if best < 0:
                n.u_val = min(n.u_val, float(ps.corner @ b) + best)
            n.u_seen = k
        return n.u_val

    def add(self, x: int, b: np.ndarray, value: float) -> None:
        """A new upper-bound value at b: a corner value when b is a corner, else a point."""
        ps = self.at[x]
        supp = np.flatnonzero(b > 0)
        if len(supp) == 1:
            ps.corner[supp[0]] = min(ps.corner[supp[0]], value)
            ps.version += 1
            ps.gaps = ps.values - ps.points @ ps.corner
        else:
            inv = np.full(len(b), np.inf)
            inv[supp] = 1.0 / b[supp]
            ps.points = np.vstack([ps.points, b])
            ps.inv = np.vstack([ps.inv, inv])
            ps.values = np.append(ps.values, value)
            ps.gaps = np.append(ps.gaps, value - float(b @ ps.corner))

    def count(self) -> int:
        return int(sum(len(ps.points) for ps in self.at))


def initial_bounds(model: Model, params: Params, halted=lambda: None, note=lambda what: None) -> tuple[Lower, Upper]:
    """Blind-policy vectors below, the fast informed bound above (`initial`: exact or
    residual-corrected, so fast on large models). Each is valid whenever `halted()`
    cuts it short (a signal, the timeout): set-up then ends within an iteration, with
    valid, looser bounds. `note(what)` is told as each part is done."""
    m = model
    n_x, n_y = m.n_x, m.n_y
    tol = max(1e-10, params.precision * (1 - m.discount) * params.init_tol_fraction)
    stop = lambda: bool(halted())  # noqa: E731
    fd = initial.FlatDynamics(m)
    low = initial.blind_lower(fd, tol, stop)
    note("lower bound (blind policies)")
    v = initial.mdp_upper(fd, low.max(axis=0), tol, stop)
    note("upper bound (fully observable MDP)")
    up = initial.fib_upper(m, fd, v, tol, stop, params.fib_budget)
    note("upper bound (fast informed bound)")
    low = low.reshape(m.n_a, n_x, n_y)
    vector_sets = []
    prune = True
    for x in range(n_x):
        if prune and x % 1000 == 999 and stop():
            prune = False  # stopping: the remaining vectors are kept unpruned (still a bound)
        keep = undominated(low[:, x]) if prune else np.ones(m.n_a, dtype=bool)
        vector_sets.append(VectorSet(low[keep, x], np.flatnonzero(keep)))
    corner = up.reshape(n_x, n_y).copy()
    empty = np.zeros((0, n_y))
    point_sets = [PointSet(corner[x], empty, empty, np.zeros(0), np.zeros(0)) for x in range(n_x)]
    return Lower(vector_sets), Upper(point_sets)


def undominated(vecs: np.ndarray) -> np.ndarray:
    """Mask of vectors not pointwise dominated by another (first of equals kept)."""
    n = len(vecs)
    keep = np.ones(n, dtype=bool)
    for i in range(n):
        for j in range(n):
            if i != j and keep[j] and np.all(vecs[j] >= vecs[i]) and (np.any(vecs[j] > vecs[i]) or j < i):
                keep[i] = False
                break
    return keep
