"""The belief tree: a node is a belief b over y at a known x, its children per action
are the successors of (x, b, a) (the `belief` module), and equal beliefs at the same
x are one node, so the tree is a graph and a trial may go round a cycle."""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import numpy as np

from ..belief import Dynamics, roots
from ..model import Model


@dataclass(eq=False, slots=True)
class Node:
    """A belief b over Y at x, with its cached bounds (see `bounds`)."""

    x: int
    b: np.ndarray
    children: list | None = field(default=None, repr=False)  # per action: list of (branch, prob, Node)
    l_val: float = -np.inf
    l_idx: int = 0
    l_seen: int = 0
    l_ver: int = -1
    u_val: float = np.inf
    u_seen: int = 0
    u_ver: int = -1


class Tree:
    """The nodes met so far, by (x, belief) and by x, and the roots: the initial belief
    as a chance node over x (without reward or discount)."""

    def __init__(self, model: Model, dyn: Dynamics | None = None):
        self.m = model
        self.dyn = dyn or Dynamics(model)
        self.nodes: dict[tuple, Node] = {}
        self.nodes_at: dict[int, list[Node]] = {}
        self.roots = [(p, self.node(x, b)) for p, x, b in roots(model)]

    def node(self, x: int, b: np.ndarray) -> Node:
        """The node of (x, b), new or met before (beliefs equal to 12 decimals are one,
        keyed by a 16-byte digest of their bytes rather than the bytes: a key per node
        would weigh as much as its belief)."""
        key = (x, hashlib.blake2b(np.round(b, 12).tobytes(), digest_size=16).digest())
        n = self.nodes.get(key)
        if n is None:
            n = Node(x, b)
            self.nodes[key] = n
            self.nodes_at.setdefault(x, []).append(n)
        return n

    def expand(self, n: Node) -> None:
        if n.children is None:
            n.children = [[(s.branch, s.p, self.node(s.x2, s.b)) for s in self.dyn.successors(n.x, n.b, a)]
                          for a in range(self.m.n_a)]
