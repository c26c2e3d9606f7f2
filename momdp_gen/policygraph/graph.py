"""The policy graph: from the initial belief, follow the policy through every next
x and observation of positive probability. A node is an (x, belief) pair, merged
when equal within a tolerance; every observation edge is kept with its probability
(APPL's polgraph keeps one edge per node pair and so loses some)."""
from __future__ import annotations

import networkx as nx
import numpy as np

from ..online.executor import Executor


def build(model, policy, max_depth: int = 50, min_prob: float = 0.0, lookahead: bool = False,
          tol: float = 1e-9, dyn=None) -> nx.MultiDiGraph:
    from ..runtime.limits import graph_node_cap
    from ..runtime.progress import bar
    ex = Executor(model, policy, lookahead, dyn)
    g = nx.MultiDiGraph()
    keys = {}
    shown = bar(desc="policy graph", unit=" nodes")
    cap = graph_node_cap(model.n_y)

    def node_for(x, b, node):
        """`node`: a controller's (a .pg's) node, part of what a graph node is; else None."""
        key = (x, node, tuple(np.round(b / tol).astype(np.int64)))
        if key not in keys:
            if len(keys) >= cap:
                from ..errors import MomdpError
                raise MomdpError(f"the policy graph passes {cap:,} nodes (beliefs over {model.n_y:,} hidden "
                                 f"values) before depth {max_depth}: beyond the memory cap; lower --max-depth "
                                 "or raise --min-prob (or MOMDP_MAX_STATES)")
            keys[key] = len(keys)
            shown.update()
            g.add_node(keys[key], x=x, belief=b, action=ex.choose(x, b, node), depth=None, node=node)
        return keys[key]

    roots = []
    start = None if ex.controller is None else ex.controller.start  # a controller starts before x is seen
    for _, x, b in ex.starts:
        nid = node_for(x, b, start)
        g.nodes[nid]["depth"] = 0
        roots.append(nid)
    g.graph["roots"] = roots
    g.graph["max_depth"] = max_depth
    frontier = list(roots)
    depth = 0
    while frontier and depth < max_depth:
        nxt = []
        for nid in frontier:
            data = g.nodes[nid]
            for s in ex.dyn.successors(data["x"], data["belief"], data["action"]):
                if s.p < min_prob:
                    continue
                cid = node_for(s.x2, s.b, ex.next_node(data["node"], s.x2, s.o, s.b))
                g.add_edge(nid, cid, next_x=s.x2, obs=s.o, probability=s.p)
                if g.nodes[cid]["depth"] is None:
                    g.nodes[cid]["depth"] = depth + 1
                    nxt.append(cid)
        frontier = nxt
        depth += 1
    shown.close()
    return g


def belief_summary(model, b) -> dict:
    """The marginal of each hidden variable at a belief, rounded for the files."""
    return {k: [round(float(p), 12) for p in v] for k, v in model.hidden_marginals(b).items()}


def terminal_nodes(model, g) -> set:
    """Graph nodes where the episode is over: with a task, the nodes at its terminal
    states (`Model.terminal_states`); without one, the nodes whose every edge loops
    back (a belief that stays; a node the depth cut left without edges counts too)."""
    if model.task is not None:
        xs = model.terminal_states()
        return {n for n, d in g.nodes(data=True) if d["x"] in xs}
    return {n for n in g.nodes if all(v == n for _, v in g.out_edges(n))}
