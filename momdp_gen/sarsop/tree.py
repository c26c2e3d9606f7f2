"""The belief tree: a node is a belief b over y at a known x, its children are the
successors of (x, b, a) for every a (the `belief` module), and equal beliefs at the same
x are one node, so the tree is a graph and a trial may go round a cycle.

Children are stored lazily. Every belief met, child or node, has a slot: an index into
the tree's `Slots`, the table of cached bounds, found by a 16-byte digest of (x, b), so
a belief met from two parents is evaluated once. An expanded node keeps, per child, the
slot, probability and branch (`Kids`); the children's beliefs are computed again from
the node's own belief whenever they are needed (one bincount for all of them). A child
becomes a Node, with its belief stored, only when a trial descends into it; most never
are, so the tree weighs about a belief per expanded node, not one per child.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

from ..belief import TINY, Block, Dynamics, roots
from ..model import Model

RECENT_CELLS = 1 << 21  # children's beliefs kept for a trial's path at most (16 MB)
GROW = 1.5  # growable arrays (the slot table, vectors, points) grow by this factor when full


def grown(buf: np.ndarray, n: int, fill=None) -> np.ndarray:
    """buf's first n rows in an array GROW times longer (the rest `fill`, or unset)."""
    size = (int(n * GROW) + 4,) + buf.shape[1:]
    out = np.empty(size, dtype=buf.dtype) if fill is None else np.full(size, fill, dtype=buf.dtype)
    out[:n] = buf[:n]
    return out


class Slots:
    """Cached bounds per belief, as columns: the lower value `l_val` is the best of the
    first `l_seen` vectors at its x, `l_idx` being that vector; the upper value `u_val`
    the sawtooth over the first `u_seen` points, as of corner event `u_ver`, `u_mask` the
    bits of its belief's support (bounds.PointSet)."""

    FIELDS = (("x", np.int32), ("l_val", np.float64), ("l_idx", np.int32), ("l_seen", np.int32),
              ("u_val", np.float64), ("u_seen", np.int32), ("u_ver", np.int32),
              ("u_mask", np.uint32))
    FRESH = {"l_val": -np.inf, "u_val": np.inf, "u_ver": -1, "u_mask": 0xFFFFFFFF}  # (every bit: stale)

    def __init__(self, capacity: int = 1024):
        self.n = 0
        for name, dt in self.FIELDS:
            setattr(self, name, np.full(capacity, self.FRESH.get(name, 0), dtype=dt))

    def new(self, x: int) -> int:
        if self.n == len(self.x):
            for name, _ in self.FIELDS:
                setattr(self, name, grown(getattr(self, name), self.n, self.FRESH.get(name, 0)))
        self.x[self.n] = x
        self.n += 1
        return self.n - 1


class Kids:
    """The children of an expanded node, sorted by x: branch k of the node's Block (its
    action is block.act[k]), probability p and slot of each, and `runs`, one row
    (x, lo, hi) per run of equal x, and each child's action. Small arrays, not objects: a
    node keeps its children in about 32 bytes each (the indices as intp: numpy's gathers
    and scatters with int32 indices take 4-8x longer, a cast each time)."""

    __slots__ = ("k", "p", "slot", "act", "of_action", "runs", "nodes", "unseen")

    def __init__(self, k: np.ndarray, p: np.ndarray, slot: np.ndarray, block: Block):
        self.k, self.p, self.slot = k.astype(np.intp), p, slot.astype(np.intp)
        self.act = block.act[self.k]  # each child's action
        self.of_action: dict[int, tuple] = {}  # a -> its children and their probabilities (action())
        runs, lo = [], 0  # (a few children: in Python, a tenth of the numpy calls' time)
        xs = block.x2[k].tolist()
        for i in range(1, len(xs) + 1):
            if i == len(xs) or xs[i] != xs[lo]:
                runs.append((xs[lo], lo, i))
                lo = i
        self.runs = np.array(runs, dtype=np.int64).reshape(-1, 3)
        self.nodes: dict[int, Node] | None = None  # child index -> its Node, once a trial went there
        self.unseen = None  # the branches impossible at the node, once backed up (backup.unseen_branches, shared)

    def action(self, a: int) -> tuple[np.ndarray, np.ndarray]:
        """The children of action a (their indices) and their probabilities, found once."""
        got = self.of_action.get(a)
        if got is None:
            idx = (self.act == a).nonzero()[0]
            got = self.of_action[a] = (idx, self.p[idx])
        return got


@dataclass(eq=False, slots=True)
class Node:
    """A belief b over Y at x with its slot and, once expanded, its Kids."""

    x: int
    b: np.ndarray
    tab: Slots  # the tree's table, where slot's bounds are
    slot: int
    kids: Kids | None = None
    r: np.ndarray | None = None  # the expected reward of each action at b, once asked (Tree.rewards)


class Tree:
    """The slots and nodes met so far, the nodes by x, and the roots: the initial belief
    as a chance node over x (without reward or discount)."""

    def __init__(self, model: Model, dyn: Dynamics | None = None):
        self.m = model
        self.dyn = dyn or Dynamics(model)
        self.slots = Slots()
        self.keys: dict[bytes, int] = {}
        self.nodes: dict[int, Node] = {}  # by slot
        self.nodes_at: dict[int, list[Node]] = {}
        self.roots = [(p, self.node(x, b)) for p, x, b in roots(model)]
        self.last_q = None  # (node, its upper Q values and children's bounds) from the last full backup
        self.reach: dict[tuple[int, int], int] = {}  # (x, branch) -> the slot of what arrives through it
        # the children's beliefs of the nodes the trial under way has expanded, so that
        # backing up its path does not compute them again (forget_recent at each trial)
        self.recent: dict[int, np.ndarray] = {}
        self.recent_cells = 0
        self.unseen: dict[tuple, tuple] = {}  # (x, digest of a node's children) -> backup.unseen_branches
        self.root_slots = {n.slot for _, n in self.roots}  # their children's beliefs are kept for good
        # the roots as arrays, (P(x), slot, x, node) (sample.root_values)
        self.root_table = (np.array([p for p, _ in self.roots], dtype=np.float64),
                           np.array([n.slot for _, n in self.roots], dtype=np.intp),
                           [n.x for _, n in self.roots], [n for _, n in self.roots])
        self.root_reach: dict[int, list[int]] = {}  # root slot -> the x its branches reach (backup_roots)
        self.root_sig: dict[int, tuple] = {}  # root slot -> the vectors added at those x at its last backup
        self.large_base: dict[int, tuple] = {}  # a large Block's backup at its default vectors (backup.large_back)

    def slot(self, x: int, b: np.ndarray) -> int:
        """The slot of (x, b), new or met before (beliefs equal to 12 decimals are one,
        keyed by a 16-byte digest of x and their bytes rather than the bytes: a key per
        belief would weigh as much as the belief)."""
        return self.slot_of_bytes(x, np.round(b, 12).tobytes())

    def slot_of_bytes(self, x: int, raw: bytes) -> int:
        """slot() of a belief given as the bytes of its rounded values (slots_of: a row of many)."""
        key = hashlib.blake2b(raw, digest_size=16, salt=x.to_bytes(8, "little")).digest()
        s = self.keys.get(key)
        if s is None:
            s = self.keys[key] = self.slots.new(x)
        return s

    def reach_slots(self, x: int, ks: np.ndarray) -> np.ndarray:
        """A slot per branch k of x's Block for the row of what arrives through it from
        every y (Block.reach_rows), at its x': its cached lower bound is the vector a backup
        follows where the branch has no belief (backup.unseen_vectors)."""
        block, got = self.dyn.block(x), []
        for k in ks.tolist():
            s = self.reach.get((x, k))
            if s is None:
                s = self.reach[(x, k)] = self.slots.new(int(block.x2[k]))
            got.append(s)
        return np.array(got, dtype=np.int64)

    def node(self, x: int, b: np.ndarray, slot: int | None = None) -> Node:
        """The node of (x, b), new or met before."""
        s = self.slot(x, b) if slot is None else slot
        n = self.nodes.get(s)
        if n is None:
            n = self.nodes[s] = Node(x, np.array(b, dtype=np.float64), self.slots, s)
            self.nodes_at.setdefault(x, []).append(n)
        return n

    def expand(self, n: Node) -> np.ndarray:
        """The beliefs of n's children (one row each, in the order of n.kids), expanding n
        the first time: its children are the successors of positive probability."""
        got = self.recent.get(n.slot)
        if got is not None:
            return got
        block = self.dyn.block(n.x)
        if block.large:  # only the branches b's support reaches
            ks, f = block.forward_support(n.b)
            p = f.sum(axis=1)
            if n.kids is None:
                keep = np.flatnonzero(p > TINY)
                order = np.argsort(block.x2[ks[keep]], kind="stable")
                k, f, p = ks[keep][order], f[keep][order], p[keep][order]
                beliefs = f / p[:, None]
                n.kids = Kids(k, p, self.slots_of(block.x2[k], beliefs), block)
                return beliefs
            pos = np.searchsorted(ks, n.kids.k)
            return f[pos] / p[pos, None]
        f = block.forward(n.b)
        p = f.sum(axis=1)
        if n.kids is None:
            k = np.flatnonzero(p > TINY)
            k = k[np.argsort(block.x2[k], kind="stable")]
            beliefs = f.take(k, axis=0) / p[k, None]
            n.kids = Kids(k, p[k], self.slots_of(block.x2[k], beliefs), block)
        else:
            k = n.kids.k
            beliefs = f.take(k, axis=0) / p[k, None]  # (take: a fancy index of rows costs 3x)
        if self.recent_cells + beliefs.size <= RECENT_CELLS:
            self.recent[n.slot] = beliefs
            self.recent_cells += beliefs.size
        return beliefs

    def rewards(self, n: Node) -> np.ndarray:
        """The expected immediate reward of each action at n, computed once (each backup
        and each step of a trial through n asked for it)."""
        if n.r is None:
            n.r = self.m.reward[:, n.x, :] @ n.b
        return n.r

    def forget_recent(self) -> None:
        """A trial begins: the children's beliefs kept for the last one's path are dropped
        (the roots' are kept: their lower bounds are backed up after every trial)."""
        self.recent = {s: b for s, b in self.recent.items() if s in self.root_slots}
        self.recent_cells = sum(b.size for b in self.recent.values())

    def slots_of(self, xs: np.ndarray, beliefs: np.ndarray) -> np.ndarray:
        """A slot per (x, belief) row."""
        rounded = np.ascontiguousarray(np.round(beliefs, 12))  # at once, not row by row
        raw, w = rounded.tobytes(), rounded.shape[1] * rounded.itemsize  # (row i: slot()'s bytes)
        return np.array([self.slot_of_bytes(x2, raw[i * w:i * w + w]) for i, x2 in enumerate(xs.tolist())],
                        dtype=np.int64)

    def uniform_slot(self, x: int) -> int:
        """A slot for the uniform belief at x: its cached best vector is what a backup at a
        large Block follows where a branch has no belief (backup.py)."""
        s = self.reach.get((x, -1))
        if s is None:
            s = self.reach[(x, -1)] = self.slots.new(x)
        return s

    def child(self, n: Node, i: int, beliefs: np.ndarray) -> Node:
        """Child i of n as a node of its own (a trial goes there)."""
        kids = n.kids
        if kids.nodes is None:
            kids.nodes = {}
        c = kids.nodes.get(i)
        if c is None:
            c = kids.nodes[i] = self.node(int(self.dyn.block(n.x).x2[kids.k[i]]), beliefs[i], int(kids.slot[i]))
        return c
