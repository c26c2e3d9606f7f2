"""The closed loop: a policy's finite-state controller composed with the model, a Markov
chain over (controller node, x, y). The controller is the policy graph (a node is an
(x, belief) the policy reaches; its action is the policy's there), or a pomdp-solve
`.pg`'s own nodes. y is the true hidden value and moves as the model says. A run that
leaves what the controller covers (past the graph's depth limit, an observation the
`.pg` names no successor for) enters the absorbing state labelled `cut`.

Pure numpy: `storm.py` hands the chain to Storm."""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from ..belief import Dynamics
from ..errors import MomdpError
from ..formats import labels as lb


@dataclass
class Chain:
    """States 0..n-1; per state its controller node, x, y and action (-1 at `cut`, the last
    state); transitions as COO sorted by (src, dst); `starts[type]` maps the initial states
    of a human type (a hidden index y; None: the prior) to their weights."""

    node: np.ndarray
    x: np.ndarray
    y: np.ndarray
    action: np.ndarray
    src: np.ndarray
    dst: np.ndarray
    p: np.ndarray
    starts: dict = field(default_factory=dict)
    labels: dict = field(default_factory=dict)
    rewards: dict = field(default_factory=dict)
    cut_probability: float = 0.0  # the largest, over the types, of P(F cut): set by run.verify

    @property
    def n(self) -> int:
        return len(self.x)

    @property
    def cut(self) -> int:
        return self.n - 1


def _too_large(n: int, cap: int, what: str) -> MomdpError:
    from ..runtime.limits import _raise_hint
    return MomdpError(f"the closed loop passes {cap:,} states ({what}): beyond the memory cap; "
                      f"lower --max-depth, check fewer human types ({_raise_hint()})")


def type_starts(model, root_of_x: dict, types) -> dict:
    """Per human type (y, or None for the prior) its initial (controller start, y) weights:
    the prior's x given y (every x of the prior for a y outside its support)."""
    init = model.initial
    px = init.sum(axis=1)
    out = {}
    for t in types:
        if t is None:
            out[None] = {(root_of_x[x], y): float(init[x, y]) for x, y in np.argwhere(init > 0)}
            continue
        col = init[:, t]
        w = col / col.sum() if col.sum() > 0 else px
        out[t] = {(root_of_x[x], t): float(w[x]) for x in np.flatnonzero(w > 0)}
    return out


def build(model, step, starts: dict, node_num, node_x, node_action) -> Chain:
    """Breadth-first from the initial (node, y) of every type. `step(node, y)` lists
    (next node or None, y2, p) for the state; `node_num`, `node_x`, `node_action` give a
    node's number, x and action."""
    from ..runtime.limits import chain_state_cap
    cap = chain_state_cap()
    index: dict = {}
    order: list = []
    queue = deque()
    for w in starts.values():
        for key in w:
            if key not in index:
                index[key] = len(order)
                order.append(key)
                queue.append(key)
    src, dst, ps = [], [], []
    cut_rows = []
    while queue:
        key = queue.popleft()
        i = index[key]
        for nxt, y2, p in step(*key):
            if nxt is None:
                cut_rows.append((i, p))
                continue
            k2 = (nxt, y2)
            j = index.get(k2)
            if j is None:
                if len(order) >= cap:
                    raise _too_large(len(order), cap, f"{len(starts)} human types")
                j = index[k2] = len(order)
                order.append(k2)
                queue.append(k2)
            src.append(i)
            dst.append(j)
            ps.append(p)
    n = len(order) + 1
    cut = n - 1
    src += [i for i, _ in cut_rows] + [cut]
    dst += [cut] * len(cut_rows) + [cut]
    ps += [p for _, p in cut_rows] + [1.0]
    src, dst, ps = np.array(src, dtype=np.int64), np.array(dst, dtype=np.int64), np.array(ps)
    key = src * n + dst
    uniq, inv = np.unique(key, return_inverse=True)
    ps = np.bincount(inv, weights=ps)
    node = np.array([node_num(k[0]) for k in order] + [-1], dtype=np.int64)
    ys = np.array([k[1] for k in order] + [-1], dtype=np.int64)
    xs = np.array([node_x(k[0]) for k in order] + [-1], dtype=np.int64)
    acts = np.array([node_action(k[0]) for k in order] + [-1], dtype=np.int64)
    chain = Chain(node, xs, ys, acts, uniq // n, uniq % n, ps,
                  starts={t: {index[k]: w for k, w in v.items()} for t, v in starts.items()})
    _label(model, chain)
    return chain


def _label(model, c: Chain) -> None:
    """`formats.labels`' labels and rewards on the chain's states, plus `init` and `cut`."""
    live = c.x >= 0
    xs, acts, ys = np.where(live, c.x, 0), np.where(live, c.action, 0), np.where(live, c.y, 0)
    term = lb.terminal_xs(model)[xs] & live
    for name, on in lb.state_labels(model).items():
        c.labels[name] = on[xs] & live
    for name, on in lb.action_labels(model).items():
        c.labels[name] = on[acts] & live & ~term
    c.labels["cut"] = ~live
    init = np.zeros(c.n, dtype=bool)
    for w in c.starts.values():
        init[list(w)] = True
    c.labels["init"] = init
    for name, r in lb.rewards(model).items():
        c.rewards[name] = np.where(live, r[acts, xs, ys], 0.0)


def from_graph(model, g, types) -> Chain:
    """The closed loop of the policy graph `g` (policygraph.graph.build) for the human types."""
    dyn = Dynamics(model)
    edges = {n: {(d["next_x"], d["obs"]): v for _, v, d in g.out_edges(n, data=True)} for n in g.nodes}
    nodes = g.nodes
    roots = {nodes[r]["x"]: r for r in g.graph["roots"]}
    cache: dict = {}

    def moves(n):
        got = cache.get(n)
        if got is None:
            d = nodes[n]
            got = cache[n] = [(edges[n].get((x2, o)), ys, y2s, w)
                              for x2, o, ys, y2s, w in dyn.parts(d["action"], d["x"])]
        return got

    return build(model, _stepper(moves), type_starts(model, roots, types),
                 lambda n: n, lambda n: nodes[n]["x"], lambda n: nodes[n]["action"])


def from_controller(model, ctrl, types) -> Chain:
    """The closed loop of a `.pg`'s controller (`fsc.Controller`): nodes (k, x), exact."""
    dyn = Dynamics(model)
    cache: dict = {}

    def moves(node):
        got = cache.get(node)
        if got is None:
            k, x = node
            got = []
            for x2, o, ys, y2s, w in dyn.parts(int(ctrl.actions[k]), x):
                nxt = int(ctrl.succ[k, x2 * model.n_o + o])
                got.append((None if nxt < 0 else (nxt, x2), ys, y2s, w))
            cache[node] = got
        return got

    roots = {x: (ctrl.start, x) for x in range(model.n_x)}
    return build(model, _stepper(moves), type_starts(model, roots, types), lambda nd: nd[0],
                 lambda nd: nd[1], lambda nd: int(ctrl.actions[nd[0]]))


def _stepper(moves):
    """step(node, y) from `moves(node)`: the (next node, ys, y2s, w) of each branch."""
    def step(node, y):
        for child, ys, y2s, w in moves(node):
            sel = ys == y
            for y2, p in zip(y2s[sel].tolist(), w[sel].tolist()):
                yield child, y2, p
    return step
