"""The two bounds on the value, per observable state x.

Below: a set of alpha vectors over y (the value of some policy from each, so their max
at b is a lower bound), started from blind policies (one action forever). Above: the
sawtooth over belief points, `corner . b` improved by each point's gap scaled by
min over its support of b / point, started from the fast informed bound at the corners.
Every belief's slot (`tree.Slots`) caches both bounds and brings them up to date with
only the vectors and points added since; a prune keeps every cached argmax (renumbered),
and a corner value that falls voids the cached sawtooths of the beliefs with that corner
in their support only (PointSet.stale).
"""
from __future__ import annotations

import numpy as np

from ..model import Model
from . import initial
from .params import Params
from .tree import Node, Slots, Tree, grown

SAWTOOTH_CHUNK = 1 << 16  # pairs x nY (or points x beliefs) at once in the sawtooth: bounded memory
SAWTOOTH_DIRECT = 1 << 16  # below this many points x beliefs x nY, the sawtooth directly (no filter)
SAWTOOTH_PAIRS = 1 << 12  # from this many points x beliefs x nY, the direct sawtooth on the pairs that count only
SMALL_RUN = 4  # runs of at most this many beliefs are brought up to date one by one
BIT_VALUES = np.int64(1) << np.arange(32, dtype=np.int64)  # a slot's support bits (PointSet)
TOPS = 2  # a point's largest entries, whose ratios bound its sawtooth ratio from above


def row_min(a: np.ndarray) -> np.ndarray:
    """a.min(axis=-1), the same numbers: many short rows (points x hidden states, on small
    models) are reduced as columns of the transpose, which numpy does in a tenth of the time."""
    if a.shape[-1] <= 16 and a.size >= 64 * a.shape[-1]:
        flat = a.reshape(-1, a.shape[-1])
        return np.minimum.reduce(np.ascontiguousarray(flat.T), axis=0).reshape(a.shape[:-1])
    return np.minimum.reduce(a, axis=-1)


class Rows:
    """An array grown along its first axis in place (capacity x1.5 when full), so that
    adding a vector or a point costs O(1) amortised, not a copy of the whole set."""

    __slots__ = ("buf", "n")

    def __init__(self, a: np.ndarray):
        self.buf, self.n = np.array(a), len(a)

    @property
    def view(self) -> np.ndarray:
        return self.buf[:self.n]

    def append(self, row) -> None:
        if self.n == len(self.buf):
            self.buf = grown(self.buf, self.n)
        self.buf[self.n] = row
        self.n += 1


class Grown:
    """Fields kept in Rows, each readable as a plain array attribute (a view, renewed
    when the rows change: reads are far more frequent than appends)."""

    FIELDS: tuple[str, ...] = ()

    def replace(self, **arrays) -> None:
        """Every field anew."""
        self._rows = {}
        for name, a in arrays.items():
            self._rows[name] = r = Rows(a)
            setattr(self, name, r.view)

    def append(self, **rows) -> None:
        for name, row in rows.items():
            r = self._rows[name]
            r.append(row)
            setattr(self, name, r.buf[:r.n])

    def keep(self, mask: np.ndarray) -> None:
        self.replace(**{name: getattr(self, name)[mask] for name in self.FIELDS})


class VectorSet(Grown):
    """The lower bound at one x: alpha vectors (k, nY) and the action of each."""

    FIELDS = ("vectors", "actions")

    def __init__(self, vectors: np.ndarray, actions: np.ndarray):
        self.replace(vectors=vectors, actions=actions)
        self.next_prune = 0  # prune again when there are more vectors than this
        # vectors added so far: a backup whose children's x have had none since the last
        # one gives the same vector (a prune keeps every cached argmax), so it is skipped
        self.added = 0


class PointSet(Grown):
    """The upper bound at one x: the corner values and the belief points with their values.
    A point p is kept as `inv`, 1 / p on its support (at most 1e300: a smaller ratio only
    loosens the bound) and 0 off it, and `off`, 0 on it and inf off it, so that the ratio
    min over the support of b / p is min(b * inv + off) with no inf * 0 (a NaN costs the
    processor several times a number); `points` gives p back. `gaps` is value - corner . p,
    `top` each point's largest entries."""

    FIELDS = ("inv", "off", "values", "gaps", "top")

    def __init__(self, corner: np.ndarray, n_y: int):
        self.corner = corner
        empty = np.zeros((0, n_y))
        self.replace(inv=empty, off=empty, values=np.zeros(0), gaps=np.zeros(0),
                     top=np.zeros((0, min(TOPS, n_y)), dtype=np.int32))
        # A corner value that falls changes the sawtooth only at beliefs with that corner in
        # their support (elsewhere the corner's term is 0 and every point with it in its
        # support counts 0). So a fall is an event (`version` counts them) of the corner's
        # bit, and a slot keeps the bits of its belief's support (y mod 32, so a false match
        # only recomputes): `last[bit]` is the last event of each bit, and a slot cached as
        # of event e is void only if one of its bits has had an event since. (A version per
        # x, voiding every slot, recomputed every child at 4x3.95 after every fifth backup.)
        self.version = 0
        self.last = np.full(32, -1, dtype=np.int64)
        self._fallen = None  # stale()'s table, made again after each event
        self.bits = (np.uint32(1) << (np.arange(n_y) % 32).astype(np.uint32)).astype(np.uint32)
        self.next_prune = 0

    def corner_fell(self, y: int) -> None:
        self.last[y % 32] = self.version
        self.version += 1
        self._fallen = None

    def stale(self, t: Slots, slot) -> np.ndarray:
        """Which of the slots' cached sawtooths are void (never computed, or a corner in
        their support has fallen since)."""
        return self.stale_of(t.u_ver[slot], t.u_mask[slot])

    def stale_of(self, ver: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """stale() of slots cached as of events `ver`, with support bits `mask` (a fresh
        slot's, -1 and every bit, are always)."""
        return (self.fallen_since(ver) & mask) != 0

    def fallen_since(self, ver):
        """The bits (an OR) that have had an event since event `ver` (an array, or one)."""
        if self._fallen is None:
            # the bits by their last event, latest first, and the OR (a sum of distinct
            # powers) of the first so many: the bits fallen since an event, by a search
            order = np.argsort(-self.last, kind="stable")
            self._fallen = (-self.last[order], np.concatenate([[0], np.cumsum(BIT_VALUES[order])]))
        keys, fallen = self._fallen
        return fallen[keys.searchsorted(-ver, side="right")]

    def support_bits(self, beliefs: np.ndarray) -> np.ndarray:
        if len(self.bits) <= 32:  # distinct bits: their sum is their OR, a product (half the time)
            return (beliefs > 0) @ self.bits
        return np.bitwise_or.reduce(np.where(beliefs > 0, self.bits, np.uint32(0)), axis=-1)

    @property
    def points(self) -> np.ndarray:
        """The points, from `inv` (not stored twice: they are a third of the upper bound's memory)."""
        return np.divide(1.0, self.inv, out=np.zeros_like(self.inv), where=self.inv > 0)

    def improvement(self, rows, b: np.ndarray) -> np.ndarray:
        """gap * ratio of the points `rows` at b (one belief, or one per row): what each
        takes off corner . b; below 0 only where the point's support lies in b's."""
        if isinstance(rows, slice):
            ratio, off = self.inv[rows] * b, self.off[rows]
        else:  # (take: a fancy index of rows costs 3x)
            ratio, off = self.inv.take(rows, axis=0), self.off.take(rows, axis=0)
            ratio *= b
        ratio += off
        return self.gaps[rows] * row_min(ratio)

    def add(self, b: np.ndarray, supp: np.ndarray, value: float) -> None:
        inv, off = np.zeros(len(b)), np.full(len(b), np.inf)
        inv[supp], off[supp] = 1.0 / np.maximum(b[supp], 1e-300), 0.0
        self.append(inv=inv, off=off, values=value, gaps=value - float(b @ self.corner),
                    top=(-b).argsort(kind="stable")[:self.top.shape[1]])


class Lower:
    """max over the vectors at x of alpha . b. `due` holds the x whose vectors have grown
    past their next prune (VectorSet.next_prune), so a prune looks at those alone."""

    def __init__(self, sets: list[VectorSet]):
        self.at = sets
        self.due: set[int] = set()

    def update(self, t: Slots, x: int, slot: np.ndarray, beliefs: np.ndarray) -> None:
        """Bring the slots' cached values (and argmax vectors) up to date with the vectors
        added at x since each last looked; `beliefs` are theirs, one row each. (A prune
        renumbers the cached argmax, never voids it: a fresh slot's -inf, 0, 0 is the only
        start.)"""
        pool = self.at[x].vectors
        if len(slot) <= SMALL_RUN:  # a node, or a few children at an x: one by one is cheaper
            for r, s in enumerate(slot.tolist()):
                self.one(t, pool, s, beliefs[r])
            return
        seen = t.l_seen[slot]
        s0 = int(seen[seen.argmin()])
        if s0 < len(pool):
            # from the earliest: a vector seen before gives the value already cached
            vals = beliefs @ pool[s0:].T
            k = vals.argmax(axis=1)
            best = vals.take(k + np.arange(0, vals.size, vals.shape[1]))  # (a 2-D fancy index costs 3x)
            better = best > t.l_val[slot]
            s = slot[better]
            if len(s):
                t.l_val[s], t.l_idx[s] = best[better], k[better] + s0
            t.l_seen[slot] = len(pool)

    @staticmethod
    def one(t: Slots, pool: np.ndarray, s: int, b: np.ndarray) -> None:
        """update() for one slot s, of belief b, at the x of the vectors `pool`."""
        s0, n_v = int(t.l_seen[s]), len(pool)
        if s0 < n_v:
            vals = pool[s0:] @ b
            k = int(vals.argmax())
            if vals[k] > t.l_val[s]:
                t.l_val[s], t.l_idx[s] = vals[k], k + s0
            t.l_seen[s] = n_v

    def value(self, n: Node) -> float:
        """The bound at n, brought up to date."""
        t = n.tab
        self.one(t, self.at[n.x].vectors, n.slot, n.b)
        return float(t.l_val[n.slot])

    def add(self, x: int, vector: np.ndarray, action: int) -> None:
        vs = self.at[x]
        vs.append(vectors=vector, actions=action)
        vs.added += 1
        if len(vs.vectors) > vs.next_prune:
            self.due.add(x)

    def count(self) -> int:
        return int(sum(len(vs.vectors) for vs in self.at))


class Upper:
    """The sawtooth over the corner values and the points at x; `due` as in Lower."""

    def __init__(self, sets: list[PointSet]):
        self.at = sets
        self.due: set[int] = set()

    def update(self, t: Slots, x: int, slot: np.ndarray, beliefs: np.ndarray) -> None:
        """Bring the slots' cached values up to date with the points added at x since each
        last looked (all of them after a corner changed); `beliefs` are theirs."""
        ps = self.at[x]
        if len(slot) <= SMALL_RUN:  # one by one
            for r, s in enumerate(slot.tolist()):
                self.one(t, ps, s, beliefs[r])
            return
        ver = t.u_ver[slot]
        if np.count_nonzero(ver != ps.version):
            stale = ps.stale_of(ver, t.u_mask[slot])  # (False where ver is the version)
            if np.count_nonzero(stale):
                s, bs = slot[stale], beliefs[stale]
                t.u_val[s], t.u_seen[s], t.u_mask[s] = bs @ ps.corner, 0, ps.support_bits(bs)
            t.u_ver[slot] = ps.version
        k = len(ps.values)
        seen = t.u_seen[slot]
        s0, s1 = int(seen[seen.argmin()]), int(seen[seen.argmax()])
        if s0 >= k:
            return
        if s0 == s1 or (k - s0) * beliefs.size <= SAWTOOTH_DIRECT:
            # all from the earliest: a point a belief had seen gives it no lower value than
            # its cached one, and one product is cheaper than a group each
            self.sawtooth(t, ps, slot, beliefs, s0)
            t.u_seen[slot] = k
            return
        # by the number of points seen (new children have seen none): each group from its own
        order = np.argsort(seen, kind="stable")
        cuts = [0, *(np.flatnonzero(np.diff(seen[order])) + 1).tolist(), len(order)]
        for lo, hi in zip(cuts[:-1], cuts[1:]):
            s0 = int(seen[order[lo]])
            if s0 < k:
                g = order[lo:hi]
                self.sawtooth(t, ps, slot[g], beliefs[g], s0)
        t.u_seen[slot] = k

    @staticmethod
    def sawtooth(t: Slots, ps: PointSet, slot: np.ndarray, beliefs: np.ndarray, s0: int) -> None:
        """Lower the slots' values by the sawtooth of the points from s0 on: per belief, the
        min over points of gap * ratio, ratio = min over the point's support of b / point."""
        # A point counts at b only if its support lies in b's: its mass off b's support (a
        # sum of non-negative terms, so exactly 0 only then) is 0. The ratio is at most
        # b(s) / point(s) at any s, so gap * that bounds what a point can give, taken at the
        # point's two largest entries and at the belief's least (Hallway's points cover 52
        # of its 60 states: the least entry of b halved the pairs left): the exact ratio
        # (the costly part, nY products) is computed first for each belief's most promising
        # point, then only for the points whose bound beats the best found.
        cells = (len(ps.values) - s0) * beliefs.size
        if cells <= SAWTOOTH_DIRECT:
            # the exact ratio for the (point, belief) pairs where the point counts only (on
            # 4x3.95 a fifth of them): cheaper than for all pairs, even small ones
            if cells >= SAWTOOTH_PAIRS:
                pi, bj = (ps.inv[s0:] @ (beliefs == 0).T.astype(np.float64) == 0).nonzero()
                best = np.zeros(len(beliefs))
                if len(pi):
                    np.minimum.at(best, bj, ps.improvement(pi + s0, beliefs.take(bj, axis=0)))
            else:
                ratio = ps.inv[s0:, None, :] * beliefs[None]
                ratio += ps.off[s0:, None, :]
                best = np.minimum(np.minimum.reduce(ps.gaps[s0:, None] * row_min(ratio), axis=0), 0.0)
            t.u_val[slot] = np.minimum(t.u_val[slot], beliefs @ ps.corner + best)
            return
        zero = (beliefs == 0).T.astype(np.float64)
        cols = np.arange(len(beliefs))
        best = np.zeros(len(beliefs))
        low = np.where(beliefs > 0, beliefs, np.inf).argmin(axis=1)  # each belief's least non-zero entry
        b_low = beliefs[cols, low]
        step = max(1, SAWTOOTH_CHUNK // len(beliefs))  # points at a time: bounded memory
        for lo in range(s0, len(ps.values), step):
            pts = slice(lo, lo + step)
            inside = ps.inv[pts] @ zero == 0  # inv > 0 exactly on the support
            if not inside.any():
                continue
            top, inv, off = ps.top[pts], ps.inv[pts], ps.off[pts]
            rows = np.arange(len(top))
            # (a top entry off the support, when the point has fewer, is inf through `off`)
            ratio = np.min([beliefs[:, top[:, c]].T * inv[rows, top[:, c], None] + off[rows, top[:, c], None]
                            for c in range(top.shape[1])], axis=0)
            # and the ratio at the belief's least entry (inf where the point is 0 there)
            np.minimum(ratio, inv[:, low] * b_low + off[:, low], out=ratio)
            bound = np.where(inside, ps.gaps[pts, None] * ratio, 0.0)
            first = bound.argmin(axis=0)
            best = np.minimum(best, Upper.exact(ps, first + lo, beliefs, cols))
            bound[first, cols] = 0.0
            pi, bj = np.nonzero(bound < best)
            if len(pi):
                vals = np.zeros(bound.shape)
                vals[pi, bj] = Upper.exact(ps, pi + lo, beliefs, bj)
                best = np.minimum(best, vals.min(axis=0))
        t.u_val[slot] = np.minimum(t.u_val[slot], beliefs @ ps.corner + best)

    @staticmethod
    def exact(ps: PointSet, i: np.ndarray, beliefs: np.ndarray, j: np.ndarray) -> np.ndarray:
        """gap * ratio for the pairs (point i, belief j), in chunks (bounded memory)."""
        out = np.empty(len(i))
        step = max(1, SAWTOOTH_CHUNK // beliefs.shape[1])
        for c in range(0, len(i), step):
            ii, jj = i[c:c + step], j[c:c + step]
            out[c:c + step] = ps.improvement(ii, beliefs[jj])
        return out

    def one(self, t: Slots, ps: PointSet, s: int, b: np.ndarray) -> None:
        """update() for one slot s, of belief b, at the x of `ps`."""
        ver, c = int(t.u_ver[s]), None
        if ver != ps.version:
            if ver < 0 or int(t.u_mask[s]) & int(ps.fallen_since(ver)):  # stale(), for one
                c = float(b @ ps.corner)
                t.u_val[s], t.u_seen[s], t.u_mask[s] = c, 0, ps.support_bits(b)
            t.u_ver[s] = ps.version
        k, s0 = len(ps.values), int(t.u_seen[s])
        if s0 < k:
            if (k - s0) * len(b) <= SAWTOOTH_DIRECT:  # the formula, for one belief
                imp = ps.improvement(slice(s0, None), b)
                best = float(imp[imp.argmin()])
                if best < 0:
                    t.u_val[s] = min(t.u_val[s], (float(b @ ps.corner) if c is None else c) + best)
            else:
                self.sawtooth(t, ps, np.array([s]), b[None], s0)
            t.u_seen[s] = k

    def value(self, n: Node) -> float:
        """The bound at n, brought up to date with the points added since it last looked."""
        self.one(n.tab, self.at[n.x], n.slot, n.b)
        return float(n.tab.u_val[n.slot])

    def add(self, x: int, b: np.ndarray, value: float) -> None:
        """A new upper-bound value at b: a corner value when b is a corner, else a point."""
        ps = self.at[x]
        supp = (b > 0).nonzero()[0]
        if len(supp) == 1:
            y = int(supp[0])
            if value < ps.corner[y]:
                ps.corner[y] = value
                ps.corner_fell(y)
                ps.gaps[:] = ps.values - ps.points @ ps.corner
        else:
            ps.add(b, supp, value)
            if len(ps.values) > ps.next_prune:
                self.due.add(x)

    def count(self) -> int:
        return int(sum(len(ps.values) for ps in self.at))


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
    del fd, v  # let go before the sets at every x are made (at history 7, 0.9 GB)
    note("upper bound (fast informed bound)")
    low = low.reshape(m.n_a, n_x, n_y)
    keep = undominated_at_every_x(low)
    vector_sets = [VectorSet(low[keep[:, x], x], np.flatnonzero(keep[:, x])) for x in range(n_x)]
    corner = up.reshape(n_x, n_y).copy()
    point_sets = [PointSet(corner[x], n_y) for x in range(n_x)]
    return Lower(vector_sets), Upper(point_sets)


def undominated_at_every_x(vecs: np.ndarray) -> np.ndarray:
    """(nA, nX) mask, at each x, of the vectors (nA, nX, nY) not pointwise dominated by
    another kept one (first of equals kept): vector i goes when some j still kept is >= it
    everywhere and > somewhere (or equal, with j < i). The vectors are looked at in
    turn, as one would at a single x, but every x at once (a loop over x took 3 s of
    history 6's set-up)."""
    n = len(vecs)
    keep = np.ones(vecs.shape[:2], dtype=bool)
    for i in range(n):
        for j in range(n):
            if i != j:
                geq = (vecs[j] >= vecs[i]).all(axis=-1)
                keep[i] &= ~(keep[j] & geq & ((vecs[j] > vecs[i]).any(axis=-1) | (j < i)))
    return keep


def children(tree: Tree, lower: Lower, upper: Upper | None, n: Node) -> np.ndarray:
    """Expand n if it is not yet, bring its children's cached bounds up to date (their
    slots, n.kids.slot; the lower only if `upper` is None) and return their beliefs (one row each)."""
    beliefs = tree.expand(n)
    kids, t = n.kids, tree.slots
    for x, lo, hi in kids.runs.tolist():
        rows, slot = beliefs[lo:hi], kids.slot[lo:hi]
        lower.update(t, x, slot, rows)
        if upper is not None:
            upper.update(t, x, slot, rows)
    return beliefs
