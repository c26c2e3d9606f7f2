"""Finite-state controllers, the one thing the project calls a "controller": the type
(pomdp-solve's `.pg`, read by `formats.policy.imported`; a `Policy` can carry one, and
the executor then follows it) and its exact value on a model by policy evaluation,
V_k(s) = R(s, a_k) + discount * sum T(s'|s, a_k) O(o|s', a_k) V_succ(k, o)(s'), over
flat states s = (x, y) and flat observations (x', o). (The audit's view of a vector
policy as a controller is `policygraph.audit.vector_fsc`.)"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import MomdpError

DENSE = 3000  # unknowns (nodes x states) solved exactly; more are iterated to 1e-10
MAX_UNKNOWNS = 2e7  # memory stays bounded whatever a .pg declares


@dataclass
class Controller:
    """A finite-state controller: node k takes `actions[k]`; after the flat observation
    j it moves to `succ[k, j]` (-1: the file names no successor, pomdp-solve's `-`)."""

    actions: np.ndarray
    succ: np.ndarray
    start: int
    flat_vectors: np.ndarray | None = None  # (K, nX*nY): where to re-enter after a `-`
    vectors_from: str = ""  # the .alpha beside the .pg, or its policy evaluation

    def reenter(self, model, x: int, belief) -> int:
        """The node whose vector is best at (x, belief): where execution goes on after an
        observation the file names no successor for."""
        b = np.zeros(model.n_x * model.n_y)
        b[x * model.n_y:(x + 1) * model.n_y] = belief
        return int(np.argmax(self.flat_vectors @ b))


def _branches(model, a):
    """(s, s', flat observation, probability) of every successor under action a."""
    t = model.transitions[a]
    s, s2 = t.x * model.n_y + t.y, t.x2 * model.n_y + t.y2
    if model.obs is None:
        return s, s2, t.x2, t.p
    o = model.obs[a, t.x2, t.y2]  # (n, nO)
    i, k = np.nonzero(o)
    return s[i], s2[i], t.x2[i] * model.n_o + k, t.p[i] * o[i, k]


def evaluate(model, ctrl):
    """(values (K, S), leak (K, S)): each node's value per flat state, and the discounted
    probability of reaching an observation for which the controller has no successor
    (those branches count 0). Values are None when they have no finite limit (discount 1)."""
    K, S = len(ctrl.actions), model.n_x * model.n_y
    if K * S > MAX_UNKNOWNS:
        raise MomdpError(f"a controller of {K} nodes on {S} states ({K * S} values) is more than this "
                         f"evaluates ({MAX_UNKNOWNS:.0e})")
    rows, cols, ws, lrow, lw = [], [], [], [], []
    by_action = {}
    r = np.zeros(K * S)
    for k, a in enumerate(ctrl.actions):
        a = int(a)
        if a not in by_action:
            by_action[a] = _branches(model, a)
        s, s2, j, p = by_action[a]
        nxt = ctrl.succ[k, j]
        ok = nxt >= 0
        rows.append(k * S + s[ok])
        cols.append(nxt[ok] * S + s2[ok])
        ws.append(p[ok])
        lrow.append(k * S + s[~ok])
        lw.append(p[~ok])
        r[k * S:(k + 1) * S] = model.reward[a].ravel()
    rows, cols, ws = np.concatenate(rows), np.concatenate(cols), np.concatenate(ws)
    leak_now = np.bincount(np.concatenate(lrow), weights=np.concatenate(lw), minlength=K * S)
    g = model.discount
    n = K * S
    if n <= DENSE:
        A = np.eye(n)
        np.add.at(A, (rows, cols), -g * ws)
        try:
            both = np.linalg.solve(A, np.stack([r, leak_now], axis=1))
        except np.linalg.LinAlgError:
            return None, None
        if not np.isfinite(both).all():
            return None, None
        return both[:, 0].reshape(K, S), both[:, 1].reshape(K, S)
    if g >= 1:
        return None, None
    v, leak = r.copy(), leak_now.copy()
    for _ in range(int(np.log(1e-12) / np.log(g)) + 10):
        v2 = r + g * np.bincount(rows, weights=ws * v[cols], minlength=n)
        leak = leak_now + g * np.bincount(rows, weights=ws * leak[cols], minlength=n)
        done = np.max(np.abs(v2 - v)) <= 1e-10 * max(1.0, np.max(np.abs(v2)))
        v = v2
        if done:
            break
    return v.reshape(K, S), leak.reshape(K, S)


def start_node(model, flat_vectors) -> int:
    """The node whose vector is best at the initial belief (first maximum)."""
    return int(np.argmax(flat_vectors @ model.initial.ravel()))


def reachable(ctrl, start: int) -> list[int]:
    seen, todo = {start}, [start]
    while todo:
        k = todo.pop()
        for j in ctrl.succ[k]:
            if j >= 0 and int(j) not in seen:
                seen.add(int(j))
                todo.append(int(j))
    return sorted(seen)


def summary(model, ctrl) -> dict:
    """The audit of a controller: nodes reachable from its start, action use, its value
    at the initial belief by policy evaluation beside its vectors' bound there."""
    values, leak = evaluate(model, ctrl)
    b0 = model.initial.ravel()
    flat = ctrl.flat_vectors
    nodes = reachable(ctrl, ctrl.start)
    counts = {}
    for k in nodes:
        a = model.action_names[int(ctrl.actions[k])]
        counts[a] = counts.get(a, 0) + 1
    return {"vectors_from": ctrl.vectors_from, "start_node": ctrl.start,
            "controller_nodes": len(ctrl.actions), "reachable_nodes": len(nodes), "actions": counts,
            "controller_value": None if values is None else float(values[ctrl.start] @ b0),
            "missing_successor_probability": None if leak is None else float(leak[ctrl.start] @ b0),
            "value_bound": float(np.max(flat @ b0)),
            "missing_successors": int((ctrl.succ[nodes] < 0).sum())}
