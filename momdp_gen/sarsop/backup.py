"""Point-based backups of both bounds at a belief, and the backups of a trial's path."""
from __future__ import annotations

import numpy as np

from ..belief import Branch
from .bounds import Lower, Upper
from .tree import Node, Tree


def backup(tree: Tree, lower: Lower, upper: Upper, n: Node) -> float:
    """Back up both bounds at n: the best new alpha vector (one per action, from the
    children's best vectors) joins the lower bound if it raises the value at b; the best
    upper Q joins the upper bound if it lowers it. Returns how much either bound moved."""
    tree.expand(n)
    m, x, b, g = tree.m, n.x, n.b, tree.m.discount
    best_val, best_vec, best_a = -np.inf, None, 0
    qu = np.empty(m.n_a)
    for a, kids in enumerate(n.children):
        vec = m.reward[a, x, :].copy()
        u = float(vec @ b)
        for br, p, c in kids:
            vec += g * br.back(lower.best_vector(c))
            u += g * p * upper.value(c)
        branches = tree.dyn.branches(a, x)
        if len(kids) < len(branches):
            # Successors impossible at b still count at the hidden values outside its
            # support: without them the vector would not bound the value there.
            seen = {id(br) for br, _, _ in kids}
            for br in branches:
                if id(br) not in seen:
                    vec += g * br.back(unseen_vector(lower, br, m.n_y))
        qu[a] = u
        val = float(vec @ b)
        if val > best_val + 1e-12:
            best_val, best_vec, best_a = val, vec, a
    gain = 0.0
    old_l = lower.value(n)
    if best_val > old_l + 1e-10:
        gain = best_val - old_l
        lower.add(x, best_vec, best_a)
    new_u = float(qu.max())
    old_u = upper.value(n)
    if new_u < old_u - 1e-10:
        gain = max(gain, old_u - new_u)
        upper.add(x, b, new_u)
    return gain


def unseen_vector(lower: Lower, br: Branch, n_y: int) -> np.ndarray:
    """A vector to follow a successor that has no belief in the tree: any vector of the
    pool keeps the backup valid; this one is best for what arrives from all y."""
    pool = lower.at[br.x2].vectors
    if br.reach is None:
        br.reach = br.forward(np.ones(n_y))
    return pool[int((pool @ br.reach).argmax())]


def backup_path(tree: Tree, lower: Lower, upper: Upper, path: list[Node], settle: float,
                max_rounds: int) -> int:
    """Back up a trial's path, each belief once, deepest first. A trial may go round a
    cycle of beliefs (the threshold grows with depth until a branch off the cycle wins):
    the beliefs met more than once are then backed up together until no bound moves by
    `settle`, which is what going round the cycle again would have done. Returns the
    number of backups."""
    seen, order, repeated = set(), [], {}
    for node in reversed(path):
        if id(node) in seen:
            repeated[id(node)] = node
            continue
        seen.add(id(node))
        order.append(node)
    for node in order:
        backup(tree, lower, upper, node)
    count = len(order)
    for _ in range(max_rounds if repeated else 0):
        count += len(repeated)
        if max(backup(tree, lower, upper, node) for node in repeated.values()) < settle:
            break
    return count
