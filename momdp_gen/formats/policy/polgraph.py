"""APPL polgraph's DOT (`polgraph --policy-file ... --graph-file`), read into a graph with
the attribute names of our own policy graph where they exist."""
from __future__ import annotations

import json
import re
from pathlib import Path

import networkx as nx

from ...errors import ParseError
from ...runtime.limits import check_input
from .. import numtext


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
    check_input(path)  # a regular file within the size cap
    try:
        text = Path(path).read_text(encoding="utf-8")
    except UnicodeDecodeError as err:
        raise ParseError(path, None, f"not a polgraph DOT file: not UTF-8 (byte {err.start})") from None
    node_re = re.compile(r'^\s*(\w+)\s*\[label="(.*?)"(.*)\];\s*$')
    edge_re = re.compile(r'^\s*(\w+)\s*->\s*(\w+)\s*\[label="(.*?)"\];\s*$')
    # a field is `K (name) number` or `K (name)`: the number is all that follows the
    # name's last ')', read in C's syntax (a prefix read as the number would turn
    # `1_0.5` into 1 and `0.5_5` into 0.5)
    field_re = re.compile(r"([XYAo]) \((.*)\)\s*(.*)$", re.S | re.ASCII)
    g = nx.MultiDiGraph()
    g.graph["roots"] = []

    def fields(lbl, ln):
        out = {}
        for part in lbl.replace("\\n", "").split("\\l"):
            m = field_re.match(part.strip(" \t\r\n"))
            if m:
                out[m[1]] = (m[2], numtext.number(m[3], path, ln) if m[3] else None)
        return out

    for ln, line in enumerate(text.splitlines(), 1):
        if "->" in line:
            m = edge_re.match(line)
            if not m:
                raise ParseError(path, ln, "cannot read this edge")
            f = fields(m[3], ln)
            prob = (f.get("o") or f.get("X") or (None, None))[1]
            g.add_edge(m[1], m[2], next_x=f.get("X", (None,))[0], observation=f.get("o", (None,))[0],
                       probability=prob)
        elif "[label=" in line:
            m = node_re.match(line)
            if not m:
                raise ParseError(path, ln, "cannot read this node")
            f = fields(m[2], ln)
            g.add_node(m[1], x=f.get("X", (None,))[0], action=f.get("A", (None,))[0],
                       belief_label=f.get("Y", (None, None)))
            if "doublecircle" in m[3]:
                g.graph["roots"].append(m[1])
    if not g.graph["roots"]:
        raise ParseError(path, None, "no root node (shape=doublecircle): not a polgraph DOT file")
    return g
