"""Point-based backups of both bounds at a belief, and the backups of a trial's path."""
from __future__ import annotations

import hashlib

import numpy as np

from ..belief import Block
from .bounds import Lower, Upper, children
from .tree import Node, Tree


def backup(tree: Tree, lower: Lower, upper: Upper, n: Node, lower_only: bool = False) -> float:
    """Back up both bounds at n: the best new alpha vector (one per action, from the
    children's best vectors) joins the lower bound if it raises the value at b; the best
    upper Q joins the upper bound if it lowers it. Returns how much either bound moved.
    All children at once: their vectors are carried back through every branch by one
    bincount (Block.back)."""
    beliefs = children(tree, lower, None if lower_only else upper, n)
    m, x, g = tree.m, n.x, tree.m.discount
    kids, block, t = n.kids, tree.dyn.block(n.x), tree.slots
    if block.large:
        vecs = m.reward[:, x, :] + g * large_back(tree, lower, block, kids)
        return _improve(tree, lower, upper, n, vecs, beliefs, lower_only)
    alphas = np.empty((block.n_br, m.n_y))
    at = t.l_idx[kids.slot]  # each child's best vector
    for x2, lo, hi in kids.runs.tolist():
        alphas[kids.k[lo:hi]] = lower.at[x2].vectors.take(at[lo:hi], axis=0)
    if len(kids.k) < block.n_br:
        # Successors impossible at b still count at the hidden values outside its
        # support: without them the vector would not bound the value there.
        if kids.unseen is None:
            kids.unseen = unseen_branches(tree, x, kids.k)
        unseen, slots, runs = kids.unseen
        unseen_vectors(tree, lower, x, unseen, slots, runs, alphas)
    vecs = m.reward[:, x, :] + g * block.back(alphas)
    return _improve(tree, lower, upper, n, vecs, beliefs, lower_only)


def _improve(tree: Tree, lower: Lower, upper: Upper, n: Node, vecs: np.ndarray, beliefs: np.ndarray,
             lower_only: bool) -> float:
    """The backup's new vector and upper value at n, each kept if it improves the bound there."""
    m, x, b, g = tree.m, n.x, n.b, tree.m.discount
    kids, t = n.kids, tree.slots
    vals = vecs @ b
    best_a = int((vals >= vals[vals.argmax()] - 1e-12).argmax())  # ties: the first action
    gain = 0.0
    old_l = lower.value(n)
    if vals[best_a] > old_l + 1e-10:
        gain = float(vals[best_a]) - old_l
        lower.add(x, vecs[best_a], best_a)
    if lower_only:
        return gain
    r = tree.rewards(n)
    act, u, lo = kids.act, t.u_val[kids.slot], t.l_val[kids.slot]
    qu = r + g * np.bincount(act, weights=kids.p * u, minlength=m.n_a)
    # what the trial's next step reads, kept as APPL keeps a node's Q values: from the
    # children's bounds before this backup's own additions (recomputing them cost a
    # third of a step)
    tree.last_q = (n, qu, r, u, lo, act, beliefs)  # (the lower Q made from them if read: sample.q_values)
    new_u = float(qu[qu.argmax()])  # (argmax: a reduction costs 2 us, even on 4 numbers)
    old_u = upper.value(n)
    if new_u < old_u - 1e-10:
        gain = max(gain, old_u - new_u)
        upper.add(x, b, new_u)
    return gain


def large_back(tree: Tree, lower: Lower, block: Block, kids) -> np.ndarray:
    """Block.back for a large Block, without its (branches, nY) array of vectors: each child
    follows its own best vector, and a branch without a belief the vector best at the
    uniform belief at its x' (any vector of the pool keeps the backup valid; a best one
    per branch, as unseen_vectors finds, would take the (branches, nY) rows it avoids).
    Every branch's share at those defaults is kept (`Tree.large_base`) until one changes,
    so a backup carries back only its children's differences from them."""
    t = tree.slots
    pools = [vs.vectors for vs in lower.at]
    xs = sorted(set(block.x2.tolist()))
    default = {}
    for x2 in xs:
        s = tree.uniform_slot(x2)
        lower.update(t, x2, np.array([s]), np.full((1, block.n_y), 1.0 / block.n_y))
        default[x2] = pools[x2][t.l_idx[s]]
    got = tree.large_base.get(id(block))
    if got is None or got[0] is not block or any(not np.array_equal(got[1][x2], default[x2]) for x2 in xs):
        vidx = np.zeros(block.n_br, dtype=np.int64)
        for x2 in xs:
            vidx[block.x2 == x2] = t.l_idx[tree.uniform_slot(x2)]
        got = tree.large_base[id(block)] = (block, {x2: v.copy() for x2, v in default.items()},
                                            block.back_at(pools, vidx))
    diffs = np.empty((len(kids.k), block.n_y))
    for x2, lo, hi in kids.runs.tolist():
        diffs[lo:hi] = pools[x2][t.l_idx[kids.slot[lo:hi]]] - default[x2]
    return got[2] + block.back_rows(kids.k.astype(np.int64), diffs)


def unseen_branches(tree: Tree, x: int, seen: np.ndarray) -> tuple:
    """The branches of x's Block not among `seen` (a node's children), sorted by the x'
    they lead to, their slots (Tree.reach_slots) and the runs (x', lo, hi) of equal x'.
    Nodes whose children are the same branches share one (most do: the branches possible
    at b follow from b's support), so a node keeps a reference, not a copy."""
    key = (x, hashlib.blake2b(seen.tobytes(), digest_size=16).digest())
    got = tree.unseen.get(key)
    if got is None:
        block = tree.dyn.block(x)
        mask = np.ones(block.n_br, dtype=bool)
        mask[seen] = False
        ks = np.flatnonzero(mask)
        ks = ks[np.argsort(block.x2[ks], kind="stable")]
        x2 = block.x2[ks]
        cuts = [0, *(np.flatnonzero(np.diff(x2)) + 1).tolist(), len(ks)]
        runs = [(int(x2[lo]), lo, hi) for lo, hi in zip(cuts[:-1], cuts[1:]) if hi > lo]
        got = tree.unseen[key] = (ks, tree.reach_slots(x, ks), runs)
    return got


def unseen_vectors(tree: Tree, lower: Lower, x: int, ks: np.ndarray, slots: np.ndarray, runs: list,
                   out: np.ndarray) -> None:
    """Vectors to follow successors (branches ks of x's Block, with their slots and runs
    from unseen_branches) that have no belief in the tree: any vector of the pool keeps
    the backup valid; each is the one best for what arrives through its branch from all
    y. That row has a slot of its own (Tree.reach_slots), so its best vector is cached and
    brought up to date with the new vectors only, as a belief's is: on TagAvoid, 130 such
    branches a backup against the whole pool each time took 60% of the solve. Written
    into `out`, the backup's (branches, nY) array, at rows ks."""
    block, t = tree.dyn.block(x), tree.slots
    for x_, lo, hi in runs:
        s = slots[lo:hi]
        lower.update(t, x_, s, block.reach_rows(ks[lo:hi]))
        out[ks[lo:hi]] = lower.at[x_].vectors.take(t.l_idx[s], axis=0)


def backup_path(tree: Tree, lower: Lower, upper: Upper, path: list[Node], halted=lambda: False,
                each=lambda: None) -> int:
    """Back up a trial's path, deepest first, a belief met more than once (the trial went
    round a cycle) once per visit, as APPL does, until `halted()`; `each()` after every
    backup (the solver's prune check). Returns the number of backups."""
    done = 0
    for node in reversed(path):
        if done and halted():
            break
        backup(tree, lower, upper, node)
        each()
        done += 1
    return done


def backup_roots(tree: Tree, lower: Lower, upper: Upper, but: Node, halted=lambda: False) -> int:
    """After a trial, the lower bound at every other root whose bounds have not met, as
    APPL does: the bound at the initial belief is their mean, and a trial descends into
    one root only. Returns the number of backups."""
    done = 0
    for _, n in tree.roots:
        if halted():
            break
        if n is but:
            continue
        # skipped, as giving the same vector, when no x its branches reach has a new vector
        # since its last backup here: on TagAvoid (29 roots) these backups were 40% of the
        # solve, and most roots' neighbours had not changed
        xs = tree.root_reach.get(n.slot)
        if xs is None:
            xs = tree.root_reach[n.slot] = sorted(set(tree.dyn.block(n.x).x2.tolist()))
        sig = tuple(lower.at[x].added for x in xs)
        if tree.root_sig.get(n.slot) == sig:
            continue
        if upper.value(n) - lower.value(n) > 0:
            tree.root_sig[n.slot] = sig
            backup(tree, lower, upper, n, lower_only=True)
            done += 1
    return done
