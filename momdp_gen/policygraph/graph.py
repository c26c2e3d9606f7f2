"""The policy graph: from the initial belief, follow the policy through every next
x and observation of positive probability. A node is an (x, belief) pair, merged
when equal within a tolerance; every observation edge is kept with its probability
(APPL's polgraph keeps one edge per node pair and so loses some)."""
from __future__ import annotations

import json

import networkx as nx
import numpy as np

from ..runtime.atomic import write_text
from ..belief import Dynamics
from ..errors import InputError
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
    start = None if ex.ctrl is None else ex.ctrl.start  # a controller starts before x is seen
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


def _belief(model, b):
    return {k: [round(float(p), 12) for p in v] for k, v in model.hidden_marginals(b).items()}


def to_json(model, g) -> str:
    nodes = [{"id": n, "x": model.x_names[d["x"]] if model.x_vars else None,
              "action": model.action_names[d["action"]], "belief": _belief(model, d["belief"]),
              "depth": d["depth"], "root": n in g.graph["roots"],
              **({} if d.get("node") is None else {"controller_node": d["node"]})}
             for n, d in sorted(g.nodes(data=True))]
    edges = [{"source": u, "target": v, "next_x": model.x_names[d["next_x"]] if model.x_vars else None,
              "observation": model.obs_names[d["obs"]] if model.obs_vars else None,
              "probability": round(d["probability"], 12)} for u, v, d in g.edges(data=True)]
    return json.dumps({"nodes": nodes, "edges": edges}, indent=1) + "\n"


def label(model, d) -> str:
    """Domain words when the model has a task: the action or utterance, the task state,
    the belief summary as means over the levels; else the names of x, y and the action."""
    parts = []
    task = model.task
    if task is not None:
        parts.append(task.state_label(d["x"]))
        a = model.action_names[d["action"]]
        parts.append(f'says "{task.utterance(a)}"' if a in task.verbal else a)
        for k, v in model.hidden_marginals(d["belief"]).items():
            parts.append(f"mean {k} {float(task.levels @ v):.2f}")
    else:
        if model.x_vars:
            parts.append(f"X {model.x_names[d['x']]}")
        j = int(np.argmax(d["belief"]))
        parts.append(f"Y {model.y_names[j]} {d['belief'][j]:.2f}")
        parts.append(f"A {model.action_names[d['action']]}")
    if d.get("node") is not None:
        parts.append(f"controller node {d['node']}")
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
        raise InputError(f"graph format {fmt!r}: dot, json or graphml")


def render(model, g, path, fmt: str, max_nodes: int | None = None):
    """SVG or PNG drawn with matplotlib (no Graphviz needed); see graph_view. Returns the
    view drawn, whose `note()` says where a graph too large to read was cut."""
    from .view import render as draw
    return draw(model, g, path, fmt, max_nodes=max_nodes)


def polgraph_to_json(g) -> str:
    """An imported polgraph graph as JSON, in the names `to_json` uses where they exist."""
    doc = {"nodes": [{"id": n, "x": d["x"], "action": d["action"], "belief_label": d["belief_label"],
                      "root": n in g.graph["roots"]} for n, d in g.nodes(data=True)],
           "edges": [{"source": u, "target": v, **d} for u, v, d in g.edges(data=True)]}
    return json.dumps(doc, indent=1) + "\n"


def import_polgraph_dot(path) -> nx.MultiDiGraph:
    """APPL polgraph's DOT into a graph with the same attribute names we use where they
    exist: per node `x` and `action` (names), `belief_label`, and per edge `next_x`,
    `observation` and `probability`."""
    import re
    from pathlib import Path

    from ..errors import ParseError
    from ..runtime.limits import check_input
    check_input(path)  # a regular file within the size cap
    try:
        text = Path(path).read_text(encoding="utf-8")
    except UnicodeDecodeError as err:
        raise ParseError(path, None, f"not a polgraph DOT file: not UTF-8 (byte {err.start})") from None
    node_re = re.compile(r'^\s*(\w+)\s*\[label="(.*?)"(.*)\];\s*$')
    edge_re = re.compile(r'^\s*(\w+)\s*->\s*(\w+)\s*\[label="(.*?)"\];\s*$')
    field_re = re.compile(r"([XYAo]) \((.*?)\)\s*([-\d.e]*)", re.S)
    g = nx.MultiDiGraph()
    g.graph["roots"] = []

    def fields(lbl):
        out = {}
        for part in lbl.replace("\\n", "").split("\\l"):
            m = field_re.match(part.strip())
            if m:
                out[m[1]] = (m[2], float(m[3]) if m[3] else None)
        return out

    for ln, line in enumerate(text.splitlines(), 1):
        if "->" in line:
            m = edge_re.match(line)
            if not m:
                raise ParseError(path, ln, "cannot read this edge")
            f = fields(m[3])
            prob = (f.get("o") or f.get("X") or (None, None))[1]
            g.add_edge(m[1], m[2], next_x=f.get("X", (None,))[0], observation=f.get("o", (None,))[0],
                       probability=prob)
        elif "[label=" in line:
            m = node_re.match(line)
            if not m:
                raise ParseError(path, ln, "cannot read this node")
            f = fields(m[2])
            g.add_node(m[1], x=f.get("X", (None,))[0], action=f.get("A", (None,))[0],
                       belief_label=f.get("Y", (None, None)))
            if "doublecircle" in m[3]:
                g.graph["roots"].append(m[1])
    if not g.graph["roots"]:
        raise ParseError(path, None, "no root node (shape=doublecircle): not a polgraph DOT file")
    return g


def controller(model, policy, g, dyn=None):
    """The finite-state-controller view: graph nodes merged by the alpha vector they use.
    Each controller node k keeps one successor per (x', o), taken at its first graph
    belief; its value is computed by policy evaluation (a linear solve over (k, y))."""
    dyn = dyn or Dynamics(model)
    vec_of = {n: policy.best(d["x"], d["belief"])[0] for n, d in g.nodes(data=True)}
    seen_at = {}  # vector -> the belief it is followed from: its first graph node's
    for n in sorted(g.nodes):
        seen_at.setdefault(vec_of[n], g.nodes[n]["belief"])
    uniform = np.full(model.n_y, 1.0 / model.n_y)
    ks = sorted(seen_at)
    index = {k: i for i, k in enumerate(ks)}
    edges = {}
    i = 0
    while i < len(ks):  # successors outside the graph are followed from the uniform belief
        k = ks[i]
        i += 1
        x, a = int(policy.obs_values[k]), int(policy.actions[k])
        b = seen_at.get(k, uniform)
        for br in dyn.branches(a, x):
            bu = br.forward(b)
            p = bu.sum()
            succ = policy.best(br.x2, bu / p if p > 0 else uniform)[0]
            if succ not in index:
                index[succ] = len(ks)
                ks.append(succ)
            edges[(k, br.x2, br.o)] = (br, succ)
    n_y, K = model.n_y, len(ks)
    A = np.eye(K * n_y)
    r = np.zeros(K * n_y)
    for k in ks:
        i = index[k]
        x, a = int(policy.obs_values[k]), int(policy.actions[k])
        r[i * n_y:(i + 1) * n_y] = model.reward[a, x]
    for (k, _, _), (br, succ) in edges.items():
        i, j = index[k], index[succ]
        mat = br.dense()
        A[i * n_y:(i + 1) * n_y, j * n_y:(j + 1) * n_y] -= model.discount * mat
    try:
        v = np.linalg.solve(A, r).reshape(K, n_y)
    except np.linalg.LinAlgError:  # discount 1: the controller's value has no finite limit
        return {"nodes": K, "edges": len(edges), "value": None, "values": None, "index": index}
    roots = g.graph["roots"]
    value = 0.0
    px = model.initial.sum(axis=1)
    for n in roots:
        d = g.nodes[n]
        value += px[d["x"]] * float(v[index[vec_of[n]]] @ d["belief"])
    return {"nodes": K, "edges": len(edges), "value": value if np.isfinite(value) else None,
            "values": v, "index": index}


def compare(model, policy, other, g, dyn=None):
    """Graph nodes (beliefs this policy reaches) where the other policy acts differently,
    leaving out states where the two actions do exactly the same (a goal, say)."""
    dyn = dyn or Dynamics(model)

    def same(a1, a2, x):
        if not np.array_equal(model.reward[a1, x], model.reward[a2, x]):
            return False
        b1, b2 = dyn.branches(a1, x), dyn.branches(a2, x)
        return len(b1) == len(b2) and all(
            u.x2 == v.x2 and u.o == v.o and np.array_equal(u.dense(), v.dense())
            for u, v in zip(b1, b2))

    rows = []
    for n, d in sorted(g.nodes(data=True)):
        a2 = other.action(d["x"], d["belief"])
        if a2 != d["action"] and not same(d["action"], a2, d["x"]):
            rows.append({"node": n, "x": model.x_names[d["x"]] if model.x_vars else None,
                         "belief": _belief(model, d["belief"]),
                         "action": model.action_names[d["action"]], "other": model.action_names[a2]})
    return rows
