"""The policy graph in files: our JSON (names, beliefs as marginals), Graphviz DOT with
the task's words, and GraphML. (The pictures are `view`'s.)"""
from __future__ import annotations

import json

import networkx as nx
import numpy as np

from ..errors import InputError
from ..runtime.atomic import write_text
from .graph import belief_summary


def to_json(model, g) -> str:
    nodes = [{"id": n, "x": model.x_names[d["x"]] if model.x_vars else None,
              "action": model.action_names[d["action"]], "belief": belief_summary(model, d["belief"]),
              "depth": d["depth"], "root": n in g.graph["roots"],
              **({} if d.get("node") is None else {"controller_node": d["node"]})}
             for n, d in sorted(g.nodes(data=True))]
    edges = [{"source": u, "target": v, "next_x": model.x_names[d["next_x"]] if model.x_vars else None,
              "observation": model.obs_names[d["obs"]] if model.obs_vars else None,
              "probability": round(d["probability"], 12)} for u, v, d in g.edges(data=True)]
    return json.dumps({"nodes": nodes, "edges": edges}, indent=1) + "\n"


def dot_text(s) -> str:
    """Text for inside a double-quoted DOT string: a backslash and a double quote escaped, so
    a name or utterance can neither end the string (adding nodes or attributes such as
    `image=`) nor write Graphviz escapes (`\\N`, `\\l`)."""
    return str(s).replace("\\", "\\\\").replace('"', '\\"')


def label(model, d) -> str:
    """Domain words when the model has a task: the action or utterance, the task state,
    the belief summary as means over the levels; else the names of x, y and the action."""
    parts = []
    task = model.task
    if task is not None:
        parts.append(task.state_label(d["x"]))
        a = model.action_names[d["action"]]
        parts.append(f"says '{task.utterance(a)}'" if a in task.verbal else a)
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
    return "\\l".join(dot_text(p) for p in parts) + "\\l"  # the line ends: Graphviz's, on purpose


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
        lines.append(f'  n{u} -> n{v} [label="{dot_text(" ".join(what))} {d["probability"]:.3g}"];')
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
                       belief=json.dumps(belief_summary(model, d["belief"])))
        for u, v, d in g.edges(data=True):
            h.add_edge(u, v, probability=d["probability"],
                       next_x=model.x_names[d["next_x"]] if model.x_vars else "",
                       observation=model.obs_names[d["obs"]] if model.obs_vars else "")
        write_text(path, "\n".join(nx.generate_graphml(h)) + "\n")
    else:
        raise InputError(f"graph format {fmt!r}: dot, json or graphml")
