"""Pruning: the vectors that are best at no belief of the tree (nor at a child, by its
cached argmax), and the upper-bound points that the other points already imply. Each
set at x is pruned when it has grown enough since its last prune (Params.*_regrow_*),
which the solver checks after every backup (as APPL does: on aloha-10max a trial makes
1,400 backups at a few beliefs, each adding a vector), and every vector set at the end."""
from __future__ import annotations

import numpy as np

from .bounds import Lower, Upper
from .params import Params
from .tree import Tree

PRUNE_CHUNK = 2048  # beliefs (or points) per product when pruning: bounds the transient memory
PRUNE_BLOCK = 32  # points whose candidate dominators are evaluated at once (a loop per point cost 2x)
PRUNE_CELLS = 1 << 19  # ... at most this many (pairs x nY) at once: 4 MB an array


class SlotsByX:
    """The tree's slots grouped by x: sorted when first needed and again when the slots
    have grown by half since, the newer ones found by a scan of the tail (a prune now
    comes every few backups, so sorting every slot each time would cost more than it)."""

    def __init__(self, tree: Tree):
        self.t = tree.slots
        self.n = 0
        self.order = self.xs = np.zeros(0, dtype=np.int64)

    def at(self, x: int) -> np.ndarray:
        t = self.t
        if t.n > self.n * 1.5 + 64:
            self.n = t.n
            self.order = np.argsort(t.x[:t.n], kind="stable")
            self.xs = t.x[:t.n][self.order]
        lo, hi = np.searchsorted(self.xs, [x, x + 1])
        return np.concatenate([self.order[lo:hi], self.n + np.flatnonzero(t.x[self.n:t.n] == x)])


def prune(tree: Tree, lower: Lower, upper: Upper, params: Params, final: bool = False,
          by_x: SlotsByX | None = None) -> None:
    """Prune the sets that have grown past their next prune (`due`), or at the end
    (`final`) every vector set. `by_x`, if kept by the caller, saves a sort."""
    by_x = by_x or SlotsByX(tree)
    for x in sorted(upper.due):
        if len(upper.at[x].values) > upper.at[x].next_prune:
            prune_points(tree, upper, x, params, by_x)
    upper.due.clear()
    t = tree.slots
    for x in sorted(tree.nodes_at) if final else sorted(lower.due):
        ns = tree.nodes_at.get(x, [])
        vs = lower.at[x]
        pool = vs.vectors
        if len(pool) <= max(1, vs.next_prune if not final else 0):
            continue
        used = np.zeros(len(pool), dtype=bool)
        for i in range(0, len(ns), PRUNE_CHUNK):  # in chunks: beliefs x vectors at once was the peak memory
            beliefs = np.array([n.b for n in ns[i:i + PRUNE_CHUNK]])
            used[np.argmax(beliefs @ pool.T, axis=1)] = True
        s = by_x.at(x)  # children are not stored: the vector each last found best counts
        seen = t.l_seen[s] > 0
        used[t.l_idx[s[seen]]] = True
        keep = np.flatnonzero(used)
        if len(keep) < len(pool):
            # Every cached argmax is kept, so each cached value is still the best of the
            # kept vectors it had seen: renumbered, not voided. (Voiding them, as a
            # version bump does, made each prune drop the vectors of the children not
            # looked at since the last: with a prune every few backups, aloha-10max's
            # lower bound stopped 1 below.)
            remap = np.zeros(len(pool), dtype=t.l_idx.dtype)
            remap[keep] = np.arange(len(keep))
            seen_map = np.concatenate([[0], np.cumsum(used)]).astype(t.l_seen.dtype)
            t.l_idx[s] = np.where(seen, remap[t.l_idx[s]], 0)
            t.l_seen[s] = seen_map[t.l_seen[s]]
            vs.replace(vectors=pool[keep], actions=vs.actions[keep])
        vs.next_prune = max(len(keep) + params.vectors_regrow_add, int(len(keep) * params.vectors_regrow_factor))
    lower.due.clear()


def prune_points(tree: Tree, upper: Upper, x: int, params: Params, by_x: SlotsByX | None = None) -> None:
    """Drop, one by one, each point whose value the remaining points' sawtooth already
    gives at its belief (as ZMDP and APPL do). Fewer points only raise the sawtooth, so
    it stays an upper bound; beliefs keep their cached values, which are no looser."""
    ps = upper.at[x]
    pts, inv, c = ps.points, ps.inv, ps.corner
    n = len(pts)
    keep = np.ones(n, dtype=bool)
    zero = (inv == 0).astype(np.float64)
    step = max(1, PRUNE_CHUNK * PRUNE_CHUNK // max(1, n))  # points x step products at once
    block = max(1, min(PRUNE_BLOCK, PRUNE_CELLS // max(1, n * len(c))))
    for lo in range(0, n, step):
        # inside[i - lo, j]: point j's support lies in point i's (only those count at it)
        inside = zero[lo:lo + step] @ inv.T == 0
        for i0 in range(lo, min(lo + step, n), block):
            # what each j still kept takes off at each i of the block, at once; the loop
            # over i picks those still kept when it gets there
            i1 = min(i0 + block, lo + step, n)
            pi, pj = (inside[i0 - lo:i1 - lo] & keep).nonzero()
            vals = ps.improvement(pj, pts.take(pi + i0, axis=0))
            ends = np.searchsorted(pi, np.arange(i1 - i0 + 1)).tolist()
            for i in range(i0, i1):
                keep[i] = False
                a, z = ends[i - i0], ends[i - i0 + 1]
                others = vals[a:z][keep[pj[a:z]]]
                below = float(c @ pts[i]) + min(0.0, float(others[others.argmin()]) if len(others) else 0.0)
                keep[i] = ps.values[i] < below - 1e-10
    if not keep.all():
        # a belief that had seen the first s points has now seen the kept ones among them
        seen_map = np.concatenate([[0], np.cumsum(keep)])
        t = tree.slots
        s = (by_x or SlotsByX(tree)).at(x)
        s = s[~ps.stale(t, s)]
        t.u_seen[s] = seen_map[t.u_seen[s]]
        ps.keep(keep)
    ps.next_prune = max(len(ps.values) + params.points_regrow_add,
                        int(len(ps.values) * params.points_regrow_factor))
