"""Pruning: the vectors that are best at no belief of the tree (nor at a child, by its
cached argmax), and the upper-bound points that the other points already imply. Each
set at x is pruned when it has grown enough since its last prune (Params.*_regrow_*),
and every vector set at the end."""
from __future__ import annotations

import numpy as np

from .bounds import Lower, Upper
from .params import Params
from .tree import Tree

PRUNE_CHUNK = 2048  # beliefs (or points) per product when pruning: bounds the transient memory


class SlotsByX:
    """The tree's slots grouped by x, sorted once per prune (only if one is needed)."""

    def __init__(self, tree: Tree):
        t = tree.slots
        self.order = np.argsort(t.x[:t.n], kind="stable")
        self.xs = t.x[:t.n][self.order]

    def at(self, x: int) -> np.ndarray:
        lo, hi = np.searchsorted(self.xs, [x, x + 1])
        return self.order[lo:hi]


def prune(tree: Tree, lower: Lower, upper: Upper, params: Params, final: bool = False) -> None:
    by_x = None
    for x, ps in enumerate(upper.at):
        if len(ps.values) > ps.next_prune:
            by_x = by_x or SlotsByX(tree)
            prune_points(tree, upper, x, params, by_x)
    t = tree.slots
    for x, ns in tree.nodes_at.items():
        vs = lower.at[x]
        pool = vs.vectors
        if len(pool) <= max(1, vs.next_prune if not final else 0):
            continue
        by_x = by_x or SlotsByX(tree)
        used = np.zeros(len(pool), dtype=bool)
        for i in range(0, len(ns), PRUNE_CHUNK):  # in chunks: beliefs x vectors at once was the peak memory
            beliefs = np.array([n.b for n in ns[i:i + PRUNE_CHUNK]])
            used[np.argmax(beliefs @ pool.T, axis=1)] = True
        s = by_x.at(x)  # children are not stored: the vector each last found best counts
        used[t.l_idx[s[(t.l_ver[s] == vs.version) & (t.l_seen[s] > 0)]]] = True
        keep = np.flatnonzero(used)
        if len(keep) < len(pool):
            vs.replace(vectors=pool[keep], actions=vs.actions[keep])
            vs.version += 1
        # a prune costs every belief at x its cached bound: wait for the pool to grow again
        vs.next_prune = max(len(keep) + params.vectors_regrow_add, int(len(keep) * params.vectors_regrow_factor))


def prune_points(tree: Tree, upper: Upper, x: int, params: Params, by_x: SlotsByX | None = None) -> None:
    """Drop, one by one, each point whose value the remaining points' sawtooth already
    gives at its belief (as ZMDP and APPL do). Fewer points only raise the sawtooth, so
    it stays an upper bound; beliefs keep their cached values, which are no looser."""
    ps = upper.at[x]
    pts, inv, c = ps.points, ps.inv, ps.corner
    keep = np.ones(len(pts), dtype=bool)
    zero = (inv == 0).astype(np.float64)
    step = max(1, PRUNE_CHUNK * PRUNE_CHUNK // max(1, len(pts)))  # points x step products at once
    for lo in range(0, len(pts), step):
        # inside[j, i - lo]: point j's support lies in point i's (only those count at it)
        inside = inv @ zero[lo:lo + step].T == 0
        for i in range(lo, min(lo + step, len(pts))):
            keep[i] = False
            b = pts[i]
            j = np.flatnonzero(keep & inside[:, i - lo])
            others = ps.improvement(j, b)
            below = float(c @ b) + min(0.0, float(others.min()) if len(j) else 0.0)
            keep[i] = ps.values[i] < below - 1e-10
    if not keep.all():
        # a belief that had seen the first s points has now seen the kept ones among them
        seen_map = np.concatenate([[0], np.cumsum(keep)])
        t = tree.slots
        s = (by_x or SlotsByX(tree)).at(x)
        s = s[t.u_ver[s] == ps.version]
        t.u_seen[s] = seen_map[t.u_seen[s]]
        ps.keep(keep)
    ps.next_prune = max(len(ps.values) + params.points_regrow_add,
                        int(len(ps.values) * params.points_regrow_factor))
