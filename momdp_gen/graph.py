"""The policy graph: from the initial belief, follow the policy through every next
x and observation of positive probability. A node is an (x, belief) pair, merged
when equal within a tolerance; every observation edge is kept with its probability
(APPL's polgraph keeps one edge per node pair and so loses some)."""
from __future__ import annotations

import json

import networkx as nx
import numpy as np

from .atomic import write_text
from .executor import Executor


def build(model, policy, max_depth: int = 50, min_prob: float = 0.0, lookahead: bool = False,
          tol: float = 1e-9) -> nx.MultiDiGraph:
    ex = Executor(model, policy, lookahead)
    g = nx.MultiDiGraph()
    keys = {}

    def node_for(x, b):
        key = (x, tuple(np.round(b / tol).astype(np.int64)))
        if key not in keys:
            keys[key] = len(keys)
            ex.x, ex.b = x, b
            a = ex.act()
            g.add_node(keys[key], x=x, belief=b, action=a, depth=None)
        return keys[key], key

    roots = []
    px = model.initial.sum(axis=1)
    for x in np.flatnonzero(px > 0):
        nid, _ = node_for(int(x), model.initial[x] / px[x])
        g.nodes[nid]["depth"] = 0
        roots.append(nid)
    g.graph["roots"] = roots
    frontier = list(roots)
    depth = 0
    while frontier and depth < max_depth:
        nxt = []
        for nid in frontier:
            data = g.nodes[nid]
            for br in ex.dyn.branches(data["action"], data["x"]):
                bu = br.forward(data["belief"])
                p = float(bu.sum())
                if p <= 0 or p < min_prob:
                    continue
                cid, _ = node_for(br.x2, bu / p)
                g.add_edge(nid, cid, next_x=br.x2, obs=br.o, probability=p)
                if g.nodes[cid]["depth"] is None:
                    g.nodes[cid]["depth"] = depth + 1
                    nxt.append(cid)
        frontier = nxt
        depth += 1
    return g


def _belief(model, b):
    return {k: [round(float(p), 12) for p in v] for k, v in model.hidden_marginals(b).items()}


def to_json(model, g) -> str:
    nodes = [{"id": n, "x": model.x_names[d["x"]] if model.x_vars else None,
              "action": model.action_names[d["action"]], "belief": _belief(model, d["belief"]),
              "depth": d["depth"], "root": n in g.graph["roots"]} for n, d in sorted(g.nodes(data=True))]
    edges = [{"source": u, "target": v, "next_x": model.x_names[d["next_x"]] if model.x_vars else None,
              "observation": model.obs_names[d["obs"]] if model.obs_vars else None,
              "probability": round(d["probability"], 12)} for u, v, d in g.edges(data=True)]
    return json.dumps({"nodes": nodes, "edges": edges}, indent=1) + "\n"


def label(model, d) -> str:
    """Domain words: the action or utterance, the table angle, the belief summary."""
    parts = []
    if model.meta.get("kind") == "table":
        from .table import UTTERANCES, angle, TableTask
        task = TableTask(model.meta["config"])
        s = task.states[d["x"]]
        parts.append(s if isinstance(s, str) else f"table {angle(task.cfg, s[0]):.0f} deg")
        a = model.action_names[d["action"]]
        parts.append(f'says "{UTTERANCES[a]}"' if a.startswith("say") else a)
        levels = np.array(task.cfg["levels"])
        for k, v in model.hidden_marginals(d["belief"]).items():
            parts.append(f"mean {k} {float(levels @ v):.2f}")
    else:
        if model.x_vars:
            parts.append(f"X {model.x_names[d['x']]}")
        j = int(np.argmax(d["belief"]))
        parts.append(f"Y {model.y_names[j]} {d['belief'][j]:.2f}")
        parts.append(f"A {model.action_names[d['action']]}")
    return "\\l".join(p.replace('"', "'") for p in parts) + "\\l"


def to_dot(model, g) -> str:
    lines = ["digraph policy {", '  node [shape=box fontname="Helvetica"];']
    for n, d in sorted(g.nodes(data=True)):
        shape = ' shape=doubleoctagon' if n in g.graph["roots"] else ""
        lines.append(f'  n{n} [label="{label(model, d)}"{shape}];')
    for u, v, d in g.edges(data=True):
        what = []
        if model.x_vars:
            what.append(model.x_names[d["next_x"]])
        if model.obs_vars:
            what.append(f"o {model.obs_names[d['obs']]}")
        lines.append(f'  n{u} -> n{v} [label="{" ".join(what)} {d["probability"]:.3g}"];')
    lines.append("}")
    return "\n".join(lines) + "\n"


def write(model, g, path, fmt: str) -> None:
    if fmt == "json":
        write_text(path, to_json(model, g))
    elif fmt == "dot":
        write_text(path, to_dot(model, g))
    elif fmt == "graphml":
        h = nx.MultiDiGraph()
        for n, d in g.nodes(data=True):
            h.add_node(n, x=model.x_names[d["x"]] if model.x_vars else "", action=model.action_names[d["action"]],
                       belief=json.dumps(_belief(model, d["belief"])))
        for u, v, d in g.edges(data=True):
            h.add_edge(u, v, probability=d["probability"],
                       next_x=model.x_names[d["next_x"]] if model.x_vars else "",
                       observation=model.obs_names[d["obs"]] if model.obs_vars else "")
        write_text(path, "\n".join(nx.generate_graphml(h)) + "\n")
    else:
        raise ValueError(fmt)
