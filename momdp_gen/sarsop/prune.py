"""Pruning: the vectors that are best at no belief of the tree, and the upper-bound
points that the other points already imply. Each set at x is pruned when it has grown
enough since its last prune (Params.*_regrow_*), and every vector set at the end."""
from __future__ import annotations

import numpy as np

from .bounds import Lower, Upper
from .params import Params
from .tree import Tree

PRUNE_CHUNK = 2048  # beliefs per product when pruning vectors: bounds the transient memory


def prune(tree: Tree, lower: Lower, upper: Upper, params: Params, final: bool = False) -> None:
    for x, ps in enumerate(upper.at):
        if len(ps.points) > ps.next_prune:
            prune_points(tree, upper, x, params)
    for x, ns in tree.nodes_at.items():
        vs = lower.at[x]
        pool = vs.vectors
        if len(pool) <= max(1, vs.next_prune if not final else 0):
            continue
        used = np.zeros(len(pool), dtype=bool)
        for i in range(0, len(ns), PRUNE_CHUNK):  # in chunks: beliefs x vectors at once was the peak memory
            beliefs = np.array([n.b for n in ns[i:i + PRUNE_CHUNK]])
            used[np.argmax(beliefs @ pool.T, axis=1)] = True
        keep = np.flatnonzero(used)
        if len(keep) < len(pool):
            vs.vectors, vs.actions = pool[keep], vs.actions[keep]
            vs.version += 1
        # a prune costs every node at x its cached bound: wait for the pool to grow again
        vs.next_prune = max(len(keep) + params.vectors_regrow_add, int(len(keep) * params.vectors_regrow_factor))


def prune_points(tree: Tree, upper: Upper, x: int, params: Params) -> None:
    """Drop, one by one, each point whose value the remaining points' sawtooth already
    gives at its belief (as ZMDP and APPL do). Fewer points only raise the sawtooth, so
    it stays an upper bound; nodes keep their cached values, which are no looser."""
    ps = upper.at[x]
    pts, inv, gap, c = ps.points, ps.inv, ps.gaps, ps.corner
    keep = np.ones(len(pts), dtype=bool)
    for i in range(len(pts)):
        keep[i] = False
        b = pts[i]
        others = np.fmin.reduce(inv[keep] * b, axis=1) * gap[keep]
        below = float(c @ b) + min(0.0, float(others.min()) if len(others) else 0.0)
        keep[i] = ps.values[i] < below - 1e-10
    if not keep.all():
        # a node that had seen the first s points has now seen the kept ones among them
        seen_map = np.concatenate([[0], np.cumsum(keep)])
        for n in tree.nodes_at.get(x, ()):
            if n.u_ver == ps.version:
                n.u_seen = int(seen_map[n.u_seen])
        ps.points, ps.inv = pts[keep], inv[keep]
        ps.values, ps.gaps = ps.values[keep], gap[keep]
    ps.next_prune = max(len(ps.points) + params.points_regrow_add,
                        int(len(ps.points) * params.points_regrow_factor))
