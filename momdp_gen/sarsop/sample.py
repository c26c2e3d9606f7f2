"""A SARSOP trial's descent (Kurniawati, Hsu and Lee 2008, Algorithm 2): from the
initial belief, follow the action of best upper bound and the child of largest
weighted excess gap, until the node's bounds meet the trial's targets and the binned
prediction V^ (`bins.py`) says the lower bound below cannot rise above its target. The
targets L and U are carried down as in the paper (each child's share of the parent's
target). V_ is the lower bound, V- the upper bound."""
from __future__ import annotations

import numpy as np

from .bins import Bins
from .bounds import Lower, Upper, children
from .tree import Node, Tree


def q_values(tree: Tree, lower: Lower, upper: Upper, n: Node):
    """Upper and lower Q per action at n, from the children's current bounds, with the
    immediate rewards and the children's beliefs; those of n's backup if it was the last
    (backup.py)."""
    last = tree.last_q
    m, kids, t = tree.m, n.kids, tree.slots
    g = m.discount
    if last is not None and last[0] is n:
        _, qu, r, u, lo, act, beliefs = last
    else:
        beliefs = children(tree, lower, upper, n)
        kids = n.kids
        r = tree.rewards(n)
        u, lo, act = t.u_val[kids.slot], t.l_val[kids.slot], kids.act
        qu = r + g * np.bincount(act, weights=kids.p * u, minlength=m.n_a)
    ql = r + g * np.bincount(act, weights=kids.p * lo, minlength=m.n_a)
    return qu, ql, r, u, lo, act, beliefs


def root_values(tree: Tree, lower: Lower, upper: Upper) -> np.ndarray:
    """(P(x), lower, upper) per root, one row each: each root's bounds looked up once,
    brought up to date only where vectors or points were added at its x (or a corner
    fell) since: the others' cached values are theirs (on TagAvoid, 29 roots twice a
    trial, a lookup each cost 4% of the solve)."""
    t, (p, slot, xs, nodes) = tree.slots, tree.root_table
    pools, sets = [lower.at[x].vectors for x in xs], [upper.at[x] for x in xs]
    n_v = np.array([len(v) for v in pools], dtype=np.int64)
    n_p = np.array([len(ps.values) for ps in sets], dtype=np.int64)
    ver = np.array([ps.version for ps in sets], dtype=np.int64)
    for i in np.flatnonzero(t.l_seen[slot] < n_v).tolist():
        lower.value(nodes[i])
    for i in np.flatnonzero((t.u_seen[slot] < n_p) | (t.u_ver[slot] != ver)).tolist():
        upper.value(nodes[i])
    return np.column_stack([p, t.l_val[slot], t.u_val[slot]])


def root_bounds(tree: Tree, lower: Lower, upper: Upper) -> tuple[float, float]:
    v = root_values(tree, lower, upper)
    return float(v[:, 0] @ v[:, 1]), float(v[:, 0] @ v[:, 2])


def sample(tree: Tree, lower: Lower, upper: Upper, bins: Bins, improvement: float, max_depth: int,
           rng, turn: int = 0, halted=lambda: False, arrive=None) -> list[Node]:
    """One trial's path from a root, deepest node last. The trial aims at `improvement`
    times its root's current gap; `rng` breaks ties between children. The initial x is a
    chance node over the roots: they take trials in turn (`turn`, the trial's number),
    skipping those whose bounds have met, as APPL does. Choosing the root of largest
    weighted gap instead starved the others: on TagAvoid (29 roots) the bound at the
    initial belief, their mean, rose far more slowly. `halted()` ends the descent where
    it is. `arrive(node)`, if given, backs up a node the trial comes back to (a belief
    already on its path) before the trial reads its bounds: going round a cycle is then
    value iteration there, and the gap closes. Without it the bounds on the cycle did not
    move during a trial, which went round it to max_depth; a cap on visits per belief
    then sent it to new beliefs instead, which grew the tree and the vectors and left
    the cycle's values unconverged (aloha-10max, discount 0.999: 200 backups per second,
    the lower bound flat at 532.5). Backing up every node on arrival, as APPL does, did
    as well there but cost TagAvoid 0.12 of its lower bound at 10 s (-6.10 against
    -5.98) and Hallway's upper bound a little: a node met for the first time is backed
    up on the way back only."""
    g = tree.m.discount
    v = root_values(tree, lower, upper)
    open_ = np.flatnonzero(v[:, 2] - v[:, 1] > 0)
    k = int(open_[np.searchsorted(open_, turn % len(v)) % len(open_)]) if len(open_) else 0
    n = tree.roots[k][1]
    l_n, u_n = float(v[k, 1]), float(v[k, 2])
    eps = improvement * (u_n - l_n)
    L, U = l_n, l_n + eps
    path = []
    met = {n.slot}
    t = 0
    grow = 1.0 / g if g > 0 else np.inf  # the target's growth per step (a product: g ** -t overflows)
    thresh = eps
    while t < max_depth and not halted():
        bins.visit(n.slot, n.x, n.b, l_n, u_n)
        if u_n - l_n <= max(0.5 * thresh, 1e-12):
            break  # this far down, the node's gap is a fraction of the trial's target
        qu, ql, r, u, lo, act, beliefs = q_values(tree, lower, upper, n)
        qlmax = float(ql[ql.argmax()])
        L2 = max(L, qlmax)
        U2 = max(U, qlmax + thresh)
        a = int(qu.argmax())
        kids = n.kids
        idx, pa = kids.action(a)
        if not len(idx):
            break
        lv, uv = lo[idx], u[idx]
        next_thresh = thresh * grow
        # (a few children each: as Python floats, the same numbers in a fifth of the time)
        scores = [p * (hi - lw - next_thresh) for p, lw, hi in zip(pa.tolist(), lv.tolist(), uv.tolist())]
        top = max(scores) - 1e-12
        ties = [i for i, sc in enumerate(scores) if sc >= top]
        k = ties[0] if len(ties) == 1 else rng.choice(ties)
        pk = float(pa[k])
        if len(idx) == 1:  # (the empty products below: 0)
            sl = su = 0.0
        else:
            others = np.ones(len(idx), dtype=bool)
            others[k] = False
            sl = float(pa[others] @ lv[others])
            su = float(pa[others] @ uv[others])
        c = int(idx[k])
        predicted = float(r[a]) + g * (sl + pk * bins.predict(int(kids.slot[c]), float(lv[k]), float(uv[k])))
        # The paper's test: stop when V^(b) <= L and V-(b) <= max(U, V_(b) + eps g^-t),
        # V^ from the bins, here taken through the chosen child as the paper does.
        if predicted <= L2 and u_n <= max(U, l_n + thresh):
            break
        L = (L2 - float(r[a]) - g * sl) / (g * pk)
        U = (U2 - float(r[a]) - g * su) / (g * pk)
        path.append(n)
        n = tree.child(n, c, beliefs)
        if arrive is None or n.slot not in met:
            u_n, l_n = float(uv[k]), float(lv[k])
        else:
            arrive(n)
            l_n, u_n = lower.value(n), upper.value(n)
        met.add(n.slot)
        t += 1
        thresh = next_thresh
    path.append(n)
    return path
