"""The belief dynamics of a MOMDP, shared by the solver, the executor, the graph and the
audit. A belief b is over the hidden part y at a known x. From (x, b, a) each
successor (x', o) has probability

    P(x', o | x, b, a) = sum_y sum_y' T(x, y, a, x', y') O(a, x', y', o) b(y)

and the updated belief b'(y') is the inner sum divided by that probability: forward,
sum, normalise, written here once.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .model import Model, observed

DENSE_LIMIT = 64  # hidden sizes up to this use dense per-branch matrices; above, (y, y', w) triples
DENSE_BLOCK_CELLS = 1 << 19  # a Block of at most this many (branch, y, y') cells, and
DENSE_BLOCK_FILL = 16  # at least 1/16 of them positive, is kept dense too (4 MB at most)
TINY = 1e-300  # a successor less likely than this is dropped: dividing by it would lose the belief
LARGE_BLOCK = 1 << 25  # above this many (branch, y) cells a Block works at b's support, never over every branch


@dataclass
class Branch:
    """One successor (x2, o) of (x, a): M[y, y2] = T(x, y, a, x2, y2) O(a, x2, y2, o),
    dense for small hidden parts, else as (y, y2, w) triples."""

    x2: int
    o: int
    m: np.ndarray | None = None
    ys: np.ndarray | None = None
    y2s: np.ndarray | None = None
    w: np.ndarray | None = None
    n_y: int = 0

    def forward(self, b):
        """sum_y b(y) M[y, y2]: the unnormalised next belief."""
        if self.m is not None:
            return b @ self.m
        return np.bincount(self.y2s, weights=self.w * b[self.ys], minlength=self.n_y)

    def back(self, alpha):
        """sum_y2 M[y, y2] alpha(y2): a vector at x2 carried back to x."""
        if self.m is not None:
            return self.m @ alpha
        return np.bincount(self.ys, weights=self.w * alpha[self.y2s], minlength=self.n_y)

    def dense(self) -> np.ndarray:
        """M as a dense (nY, nY) matrix."""
        if self.m is not None:
            return self.m
        m = np.zeros((self.n_y, self.n_y))
        np.add.at(m, (self.ys, self.y2s), self.w)
        return m


@dataclass
class Successor:
    """A successor of (x, b, a): its branch (x2, o), probability and updated belief."""

    branch: Branch
    p: float
    b: np.ndarray

    @property
    def x2(self) -> int:
        return self.branch.x2

    @property
    def o(self) -> int:
        return self.branch.o


class Dynamics:
    """Per-(a, x) successor branches, built on first use from the model's COO arrays."""

    def __init__(self, model: Model):
        self.m = model
        self.starts = [np.searchsorted(t.x, np.arange(model.n_x + 1)) for t in model.transitions]
        self.cache: dict[tuple[int, int], list[Branch]] = {}
        self.blocks: dict[int, Block] = {}

    def branches(self, a: int, x: int) -> list[Branch]:
        """Every (x2, o) that can follow (x, a) for some y, in (x2, o) order."""
        key = (a, x)
        got = self.cache.get(key)
        if got is not None:
            return got
        n_y = self.m.n_y
        out = []
        for x2, o, ys, y2s, w in self.parts(a, x):
            if n_y <= DENSE_LIMIT:
                mat = np.zeros((n_y, n_y))
                np.add.at(mat, (ys, y2s), w)
                out.append(Branch(x2, o, m=mat))
            else:
                out.append(Branch(x2, o, ys=ys, y2s=y2s, w=w, n_y=n_y))
        self.cache[key] = out
        return out

    def parts(self, a: int, x: int):
        """(x2, o, y, y2, w) per successor branch of (x, a), in (x2, o) order, w > 0 being
        T(x, y, a, x2, y2) O(a, x2, y2, o): the branches as triples."""
        m, t = self.m, self.m.transitions[a]
        lo, hi = self.starts[a][x], self.starts[a][x + 1]
        ys, x2s, y2s, ps = t.y[lo:hi], t.x2[lo:hi], t.y2[lo:hi], t.p[lo:hi]
        if m.obs is None:
            i, o, w = np.arange(hi - lo), np.zeros(hi - lo, dtype=np.int64), ps
        else:  # each entry with the observations it can give (the non-zeros, not every o)
            i, o, q = observed(m.obs, a, x2s, y2s)
            w = ps[i] * q
        nz = w > 0
        key = x2s[i[nz]] * m.n_o + o[nz]
        order = np.argsort(key, kind="stable")  # (x2, o) order, entry order within a branch
        key, i, w = key[order], i[nz][order], w[nz][order]
        cuts = [0, *(np.flatnonzero(key[1:] != key[:-1]) + 1).tolist(), len(key)]
        for c0, c1 in zip(cuts[:-1], cuts[1:]):
            if c1 > c0:
                x2, o_ = divmod(int(key[c0]), m.n_o)
                yield x2, o_, ys[i[c0:c1]], y2s[i[c0:c1]], w[c0:c1]

    def block(self, x: int) -> "Block":
        """Every branch of (x, a) for all a as one Block (the solver's batched form),
        built on first use and kept; the per-action branches are not kept for it."""
        got = self.blocks.get(x)
        if got is None:
            got = self.blocks[x] = Block(self, x)
        return got

    def successors(self, x: int, b: np.ndarray, a: int) -> list[Successor]:
        """The successors of (x, b, a) of positive probability, each with its updated belief."""
        out = []
        for br in self.branches(a, x):
            bu = br.forward(b)
            p = float(bu.sum())
            if p > TINY:
                out.append(Successor(br, p, bu / p))
        return out

    def update(self, x: int, b: np.ndarray, a: int, x2: int, o: int = 0) -> tuple[float, np.ndarray | None]:
        """P(x2, o | x, b, a) and the updated belief (None when the probability is zero)."""
        for br in self.branches(a, x):
            if br.x2 == x2 and br.o == o:
                bu = br.forward(b)
                p = float(bu.sum())
                return (p, bu / p) if p > TINY else (p, None)
        return 0.0, None


class Block:
    """The successors of x under every action at once, for computing many at a time: branch
    k is (act[k], x2[k], o[k]) in (a, x2, o) order, and its triples are kept concatenated,
    (y, y2) as flat indices into an (n_br, nY) array (cols) and an (nA, nY) array (rows),
    so that all successor beliefs of b are one bincount (`forward`), and so are all the
    backed-up vectors of a backup (`back`)."""

    def __init__(self, dyn: Dynamics, x: int):
        m = dyn.m
        self.n_y, self.n_a = n_y, n_a = m.n_y, m.n_a
        act, x2s, os_, ys, rows, cols, ws = [], [], [], [], [], [], []
        for a in range(n_a):
            for x2, o, y, y2, w in dyn.parts(a, x):
                k = len(act)
                act.append(a), x2s.append(x2), os_.append(o)
                ys.append(y), rows.append(a * n_y + y), cols.append(k * n_y + y2), ws.append(w)
        self.n_br = len(act)
        self.act = np.array(act, dtype=np.int64)
        self.x2 = np.array(x2s, dtype=np.int64)
        self.o = np.array(os_, dtype=np.int64)
        cat = (lambda parts, dt: np.concatenate(parts).astype(dt) if parts else np.zeros(0, dt))  # noqa: E731
        self.ys, self.rows, self.cols = cat(ys, np.int64), cat(rows, np.int64), cat(cols, np.int64)
        self.w = cat(ws, np.float64)
        self._reach = None  # (n_br, nY): forward(1) of each branch alone, made on first use
        # a flat model with many observations (auvNavigation as a .pomdp: 13,536 states x
        # 13,824 observations, 83,000 branches) has no (n_br, nY) array, 9 GB: successors are
        # found from b's support (`forward_support`), vectors carried back entry by entry (`back_at`)
        self.large = self.n_br * n_y > LARGE_BLOCK
        if self.large:
            self.k_of, self.y2_of = np.divmod(self.cols, n_y)
            self.by_y = np.argsort(self.ys, kind="stable")
            self.y_start = np.searchsorted(self.ys[self.by_y], np.arange(n_y + 1))
            x2e = self.x2[self.k_of]
            order = np.argsort(x2e, kind="stable")
            cuts = [0, *(np.flatnonzero(np.diff(x2e[order])) + 1).tolist(), len(order)]
            self.by_x2 = [(int(x2e[order[lo]]), order[lo:hi]) for lo, hi in zip(cuts[:-1], cuts[1:]) if hi > lo]
            self.k_start = np.searchsorted(self.k_of, np.arange(self.n_br + 1))  # entries are by branch
        cells = self.n_br * n_y * n_y
        self.dense = None
        if cells <= DENSE_BLOCK_CELLS and len(self.w) * DENSE_BLOCK_FILL >= cells:
            # small and not too sparse: every branch as a dense matrix, so that forward
            # and back are one product each instead of a gather and a bincount over triples
            k, y2 = self.cols // n_y, self.cols % n_y
            self.dense = np.zeros((self.n_br, n_y, n_y))
            np.add.at(self.dense, (k, self.ys, y2), self.w)
            self.fwd = self.dense.transpose(1, 0, 2).reshape(n_y, self.n_br * n_y).copy()
            self.by_action = np.zeros((n_a, self.n_br))
            self.by_action[self.act, np.arange(self.n_br)] = 1.0

    def forward(self, b: np.ndarray) -> np.ndarray:
        """(n_br, nY): row k is sum_y b(y) M_k[y, y2], the unnormalised next belief."""
        if self.dense is not None:
            return (b @ self.fwd).reshape(self.n_br, self.n_y)
        return np.bincount(self.cols, weights=self.w * b[self.ys],
                           minlength=self.n_br * self.n_y).reshape(self.n_br, self.n_y)

    def forward_support(self, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(ks, f): the branches that b's support reaches, ascending, and forward(b)'s rows
        for them (every other row is 0), from the entries of b's support alone."""
        supp = np.flatnonzero(b)
        lo, cnt = self.y_start[supp], self.y_start[supp + 1] - self.y_start[supp]
        ent = self.by_y[np.arange(cnt.sum()) + np.repeat(lo - (np.cumsum(cnt) - cnt), cnt)]
        ks, inv = np.unique(self.k_of[ent], return_inverse=True)
        f = np.bincount(inv.ravel() * self.n_y + self.y2_of[ent], weights=self.w[ent] * b[self.ys[ent]],
                        minlength=len(ks) * self.n_y)
        return ks, f.reshape(len(ks), self.n_y)

    def back_at(self, pools, vidx: np.ndarray) -> np.ndarray:
        """back() of the vectors pools[x2][vidx[k]] (branch k reaching x2), gathered entry by entry."""
        vals = np.empty(len(self.w))
        for x2, ent in self.by_x2:
            vals[ent] = pools[x2][vidx[self.k_of[ent]], self.y2_of[ent]]
        return np.bincount(self.rows, weights=self.w * vals, minlength=self.n_a * self.n_y).reshape(self.n_a, self.n_y)

    def back_rows(self, ks: np.ndarray, alphas: np.ndarray) -> np.ndarray:
        """back() of alphas[j] through branch ks[j] alone (every other branch carrying 0),
        from those branches' entries only."""
        lo, cnt = self.k_start[ks], self.k_start[ks + 1] - self.k_start[ks]
        j = np.repeat(np.arange(len(ks)), cnt)
        ent = np.arange(len(j)) + np.repeat(lo - (np.cumsum(cnt) - cnt), cnt)
        return np.bincount(self.rows[ent], weights=self.w[ent] * alphas[j, self.y2_of[ent]],
                           minlength=self.n_a * self.n_y).reshape(self.n_a, self.n_y)

    def back(self, alphas: np.ndarray) -> np.ndarray:
        """(nA, nY): row a is sum over a's branches k of M_k @ alphas[k], the vectors at the
        successors carried back to x."""
        if self.dense is not None:
            return self.by_action @ np.matmul(self.dense, alphas[:, :, None])[:, :, 0]
        return np.bincount(self.rows, weights=self.w * alphas.ravel()[self.cols],
                           minlength=self.n_a * self.n_y).reshape(self.n_a, self.n_y)

    def reach_rows(self, ks: np.ndarray) -> np.ndarray:
        """What arrives through each branch of ks from every y: forward(1) of that branch
        alone, one row each (all branches' rows made at the first call, in one bincount)."""
        if self._reach is None:
            self._reach = np.bincount(self.cols, weights=self.w,
                                      minlength=self.n_br * self.n_y).reshape(self.n_br, self.n_y)
        return self._reach.take(ks, axis=0)

def roots(model: Model) -> list[tuple[float, int, np.ndarray]]:
    """The initial belief as (P(x), x, b over y at x) for every x of positive probability:
    the start of the solver's tree, the graph and the executor."""
    px = model.initial.sum(axis=1)
    return [(float(px[x]), int(x), model.initial[x] / px[x]) for x in np.flatnonzero(px > 0)]
