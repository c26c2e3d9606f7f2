"""A SARSOP trial's descent (Kurniawati, Hsu and Lee 2008, Algorithm 2): from the
initial belief, follow the action of best upper bound and the child of largest
weighted excess gap, until the node's bounds meet the trial's targets. The targets L
and U are carried down as in the paper (each child's share of the parent's target).
V_ is the lower bound, V- the upper bound."""
from __future__ import annotations

import numpy as np

from .bounds import Lower, Upper, children
from .tree import Node, Tree


def q_values(tree: Tree, lower: Lower, upper: Upper, n: Node):
    """Upper and lower Q per action at n, from the children's current bounds, with the
    immediate rewards and the children's beliefs."""
    beliefs = children(tree, lower, upper, n)
    m, kids, t = tree.m, n.kids, tree.slots
    g = m.discount
    r = m.reward[:, n.x, :] @ n.b
    u, lo, act = t.u_val[kids.slot], t.l_val[kids.slot], tree.dyn.block(n.x).act[kids.k]
    qu = r + g * np.bincount(act, weights=kids.p * u, minlength=m.n_a)
    ql = r + g * np.bincount(act, weights=kids.p * lo, minlength=m.n_a)
    return qu, ql, r, u, lo, act, beliefs


def root_values(tree: Tree, lower: Lower, upper: Upper) -> np.ndarray:
    """(P(x), lower, upper) per root, one row each: each root's bounds looked up once."""
    return np.array([(p, lower.value(n), upper.value(n)) for p, n in tree.roots]).reshape(-1, 3)


def root_bounds(tree: Tree, lower: Lower, upper: Upper) -> tuple[float, float]:
    v = root_values(tree, lower, upper)
    return float(v[:, 0] @ v[:, 1]), float(v[:, 0] @ v[:, 2])


def sample(tree: Tree, lower: Lower, upper: Upper, improvement: float, max_depth: int, rng) -> list[Node]:
    """One trial's path from a root, deepest node last. The trial aims at `improvement`
    times the current gap at the initial belief; `rng` breaks ties between children."""
    g = tree.m.discount
    v = root_values(tree, lower, upper)
    p, lv, uv = v[:, 0], v[:, 1], v[:, 2]
    lb, ub = float(p @ lv), float(p @ uv)
    eps = improvement * (ub - lb)
    L, U = lb, lb + eps
    # the initial x is a chance node without reward or discount: descend into the root of
    # largest weighted excess gap, with the others' share taken off the targets
    k = int(np.argmax(p * (uv - lv - eps))) if len(p) > 1 else 0
    p0, n = tree.roots[k]
    if len(p) > 1:
        others = np.arange(len(p)) != k
        L, U = (L - float(p[others] @ lv[others])) / p0, (U - float(p[others] @ uv[others])) / p0
    path = []
    u_n, l_n = float(uv[k]), float(lv[k])
    t = 0
    while t < max_depth:
        thresh = eps * g ** (-t)
        # Departure from the paper: it stops when V^(b) <= L *and* V-(b) <= max(U, V_(b) +
        # eps g^-t), V^ being a prediction of the optimal value learnt by binning. There is
        # no binning here, so the first term is left out and the trial stops on the bound
        # test alone (HSVI's excess-uncertainty test, with SARSOP's targets). Taking V^ as
        # the upper bound instead (as NativeSARSOP.jl does) would reduce the conjunction to
        # V-(b) <= L: trials would run until the upper bound met the lower target.
        if u_n <= max(U, l_n + thresh) or u_n - l_n <= 1e-12:
            break
        qu, ql, r, u, lo, act, beliefs = q_values(tree, lower, upper, n)
        qlmax = float(ql.max())
        L2 = max(L, qlmax)
        U2 = max(U, qlmax + thresh)
        a = int(np.argmax(qu))
        kids = n.kids
        idx = np.flatnonzero(act == a)
        if not len(idx):
            break
        pa, lv, uv = kids.p[idx], lo[idx], u[idx]
        next_thresh = eps * g ** (-(t + 1))
        scores = pa * (uv - lv - next_thresh)
        ties = np.flatnonzero(scores >= scores.max() - 1e-12)
        k = int(ties[0] if len(ties) == 1 else rng.choice(ties.tolist()))
        pk = float(pa[k])
        others = np.arange(len(idx)) != k
        sl = float(pa[others] @ lv[others])
        su = float(pa[others] @ uv[others])
        L = (L2 - float(r[a]) - g * sl) / (g * pk)
        U = (U2 - float(r[a]) - g * su) / (g * pk)
        path.append(n)
        u_n, l_n = float(uv[k]), float(lv[k])
        n = tree.child(n, int(idx[k]), beliefs)
        t += 1
    path.append(n)
    return path
