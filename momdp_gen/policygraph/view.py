"""The policy graph as a person reads it: what each node and edge says in the task's
words, which nodes are terminals, a layered layout without overlap, and the cut at a
depth when the graph is too large to draw. Both the static picture (`render`) and the
report's interactive graph draw from one `View`, so they say the same thing."""
from __future__ import annotations

import textwrap
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..runtime.plots import clip
from .graph import terminal_nodes

# Kinds of node, each drawn in its own colour (the legend's entries, in order).
KINDS = {"start": ("#f6d8a8", "the initial belief (start)"),
         "move": ("#dbe6f6", "the robot moves the table"),
         "verbal": ("#e8dcf4", "the robot speaks"),
         "act": ("#dbe6f6", "the policy's action"),
         "terminal": ("#cfe8cf", "terminal state: the episode ends")}
WRAP = 26  # characters per line in a node's box
EDGE_WRAP = 16  # characters per line of an edge's text: two edges leave a box 0.38 of a pitch apart
EDGE_CHARS = 3 * EDGE_WRAP  # characters of an edge's text (three lines); longer, cut with an ellipsis
MAX_NODES = 500  # drawn in a few seconds; beyond, the picture is cut at a depth
MAX_LAYER = 40  # nodes side by side at one depth (the picture's width)
MAX_ROWS = 250  # depths drawn (the picture's height stays under matplotlib's 65,536 px)
MAX_SAID = 200  # characters of an utterance in a box (about 8 lines); longer, cut with an ellipsis


@dataclass
class Node:
    id: int
    depth: int
    kind: str
    lines: list[str]  # the box's text, one entry per line
    action: str | None
    utterance: str | None
    belief: dict  # hidden variable -> [(value name, probability)]
    state: str
    short: list[str] | None = None  # fewer lines, for the interactive graph (the utterance on click)

    def __post_init__(self):
        if self.short is None:
            self.short = self.lines


@dataclass
class Edge:
    source: int
    target: int
    text: str  # the human's move or the observation, and its probability
    probability: float


class View:
    """Node and edge descriptions of a built graph (`graph.build`), computed once."""

    def __init__(self, model, g, max_nodes: int | None = None, max_layer: int | None = None):
        self.model, self.g = model, g
        self.task = model.task  # a generated model's task: its words, moves and terminals
        self.table = self.task is not None
        self.terminals = self._terminals()
        self.nodes, self.edges = self._reachable()
        self.total = len(self.nodes)
        self.cut_depth = self._cut(max_nodes or MAX_NODES, max_layer or MAX_LAYER)
        if self.cut_depth is not None:
            self.nodes = {n: d for n, d in self.nodes.items() if d.depth <= self.cut_depth}
            self.edges = [e for e in self.edges if e.source in self.nodes and e.target in self.nodes]
        limit = g.graph.get("max_depth")  # nodes where graph.build stopped following the policy
        self.continues = {e.source for e in self._all_edges if e.source in self.nodes and e.target not in self.nodes}
        self.continues |= {n for n, d in self.nodes.items() if d.kind != "terminal" and limit is not None
                           and g.nodes[n]["depth"] >= limit}

    # --- what the graph says ------------------------------------------------
    def _terminals(self) -> set:
        return terminal_nodes(self.model, self.g)

    def _reachable(self):
        """Nodes reached from the roots without leaving a terminal (goal1 -> done is not drawn),
        with their breadth-first depth."""
        g = self.g
        depth = {r: 0 for r in g.graph["roots"]}
        order = list(g.graph["roots"])
        i = 0
        while i < len(order):
            n = order[i]
            i += 1
            if n in self.terminals:
                continue
            for v in g.successors(n):
                if v not in depth:
                    depth[v] = depth[n] + 1
                    order.append(v)
        nodes = {n: self._node(n, depth[n]) for n in order}
        merged = {}  # parallel edges (two observations to one node) drawn as one, a line each
        for u, v, d in g.edges(data=True):
            if u in nodes and u not in self.terminals:
                merged.setdefault((u, v), []).append(self._edge(u, v, d))
        self._all_edges = [Edge(u, v, "\n".join(e.text for e in es), sum(e.probability for e in es))
                           for (u, v), es in merged.items()]
        return nodes, list(self._all_edges)

    def _node(self, n, depth) -> Node:
        m, d = self.model, self.g.nodes[n]
        belief = {}
        for var in m.y_vars:  # a task's levels read as numbers, other models' value names as they are
            names = [f"{v:g}" for v in self.task.levels] if self.table else list(var.values)
            belief[var.name] = [(nm, float(p)) for nm, p in zip(names, m.hidden_marginals(d["belief"])[var.name])]
        action = m.action_names[d["action"]]
        utterance = None
        if self.table:
            task = self.task
            if n in self.terminals:
                name = m.x_names[d["x"]]
                name = task.terminal_word(name)
                return Node(n, depth, "terminal", [clip(name)], None, None, belief, m.x_names[d["x"]])
            state = task.state_label(d["x"])
            utterance = task.utterance(action) if action in task.verbal else None
            lines = [clip(state), clip(action) + (":" if utterance else "")]
            if utterance:
                lines += textwrap.wrap(f'"{clip(utterance, MAX_SAID)}"', WRAP)
            means = [f"mean {k} {float(task.levels @ np.array([p for _, p in v])):.2f}" for k, v in belief.items()]
            lines += means
            kind = "verbal" if action in task.verbal else "move"
            short = [clip(f"{state.removeprefix('table ')} {action}"),  # "-30 deg rotate_cw", "alpha 0.45 c 0.81"
                     " ".join(means).replace("mean compliance", "c").replace("mean ", "")]
            return Node(n, depth, "start" if n in self.g.graph["roots"] else kind, lines, action, utterance,
                        belief, state, short)
        else:
            state = m.x_names[d["x"]] if m.x_vars else ""
            if n in self.terminals:
                return Node(n, depth, "terminal", textwrap.wrap(clip(f"absorbing {state}".strip()), WRAP), action,
                            None, belief, state)
            j = int(np.argmax(d["belief"]))
            lines = ([f"x {state}"] if m.x_vars else []) + [f"y {m.y_names[j]} {d['belief'][j]:.2f}",
                                                            f"does {action}"]
            lines = [ln for part in lines for ln in textwrap.wrap(clip(part), WRAP)]
            kind = "act"
        if n in self.g.graph["roots"]:
            kind = "start"
        return Node(n, depth, kind, lines, action, utterance, belief, state)

    def _edge(self, u, v, d) -> Edge:
        """The edge's text in at most three short lines: a long observation name drawn on
        one line ran over the label of the edge beside it."""
        lines = textwrap.wrap(clip(self._why(u, d), EDGE_CHARS), EDGE_WRAP) or [""]
        lines[-1] = f"{lines[-1]} {d['probability']:.2f}".strip()
        return Edge(u, v, "\n".join(lines), float(d["probability"]))

    def _why(self, u, d) -> str:
        """What happened between two nodes: the human's move (table models) or the
        observation and next observable state."""
        m = self.model
        if self.table:
            task = self.task  # the moves that lead there (not next_x: a move of no probability may
            s, a = task.states[self.g.nodes[u]["x"]], task.actions[self.g.nodes[u]["action"]]  # leave the model)
            moves = [mode for mode in task.modes if task.step(s, a, mode) == task.states[d["next_x"]]]
            return "/".join(moves) if moves else m.x_names[d["next_x"]]
        what = []
        if m.obs_vars:
            what.append(m.obs_names[d["obs"]])
        if m.x_vars:
            what.append(f"-> {m.x_names[d['next_x']]}")
        return " ".join(what) or "next"

    def legend_edge(self) -> str:
        return ("edge: the human's move (cw, ccw) and its probability" if self.table else
                "edge: the observation" + (" and next state" if self.model.x_vars else "") +
                ", and its probability")

    # --- the cut ------------------------------------------------------------
    def _cut(self, max_nodes, max_layer):
        """The deepest depth to draw so that at most `max_nodes` nodes and `max_layer`
        per depth are drawn; None when the whole graph fits."""
        per = np.bincount([d.depth for d in self.nodes.values()])
        if per.sum() <= max_nodes and per.max() <= max_layer and len(per) <= MAX_ROWS:
            return None
        ok = ((np.cumsum(per) <= max_nodes) & (np.maximum.accumulate(per) <= max_layer)
              & (np.arange(len(per)) < MAX_ROWS))
        return max(0, int(np.flatnonzero(ok)[-1]) if ok.any() else 0)

    def note(self) -> str | None:
        if self.cut_depth is None:
            return None
        return (f"cut at depth {self.cut_depth}: {len(self.nodes)} of {self.total} nodes drawn "
                f"(too many to read; JSON, DOT and GraphML hold the whole graph)")

    # --- layout -------------------------------------------------------------
    def layout(self) -> dict[int, tuple[float, int]]:
        """(column, row) per node: one row per depth, columns ordered by the barycentre of
        the parents, then of the children, to cut crossings; columns are centred."""
        rows = {}
        for n, d in self.nodes.items():
            rows.setdefault(d.depth, []).append(n)
        depths = sorted(rows)
        order = {r: sorted(rows[r]) for r in depths}
        parents = {n: [] for n in self.nodes}
        children = {n: [] for n in self.nodes}
        for e in self.edges:
            if self.nodes[e.target].depth == self.nodes[e.source].depth + 1:
                parents[e.target].append(e.source)
                children[e.source].append(e.target)
        for _ in range(4):
            for seq, nbr in ((depths[1:], parents), (depths[-2::-1], children)):
                for r in seq:
                    pos = {n: i for rr in depths for i, n in enumerate(order[rr])}
                    order[r].sort(key=lambda n: (np.mean([pos[p] for p in nbr[n]]) if nbr[n] else pos[n], n))
        width = max(len(v) for v in order.values())
        return {n: (i - (len(order[r]) - 1) / 2 + (width - 1) / 2, r) for r in depths for i, n in enumerate(order[r])}


def render(model, g, path, fmt: str, view: View | None = None, max_nodes: int | None = None) -> View:
    """The static picture (PNG or SVG) with matplotlib: boxes by depth from the top, edges
    labelled, a legend. Straight edges go in one quiver (fast); the others are arcs."""
    from matplotlib.patches import FancyArrowPatch, Patch

    from ..runtime.plots import pyplot, save
    plt = pyplot()
    view = view or View(model, g, max_nodes)
    pos = view.layout()
    fs = 7.0
    line_in = fs * 1.3 / 72
    box_w = WRAP * fs * 0.55 / 72 + 0.2  # inches
    box_h = max(len(n.lines) for n in view.nodes.values()) * line_in + 0.15
    pitch_x, pitch_y = box_w + 0.5, box_h + 0.75
    cols = max(c for c, _ in pos.values()) + 1
    rows = max(r for _, r in pos.values()) + 1
    head = 1.1  # title and legend
    W, H = max(9.0, cols * pitch_x + 0.4), rows * pitch_y + head + 0.2
    fig = plt.figure(figsize=(W, H))
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_xlim(0, W)
    ax.set_ylim(0, H)
    ax.set_axis_off()

    def xy(n):
        c, r = pos[n]
        return (W - cols * pitch_x) / 2 + (c + 0.5) * pitch_x, H - head - (r + 0.5) * pitch_y

    def half_h(n):
        return len(view.nodes[n].lines) * line_in / 2 + 0.08

    def half_w(n):
        return max(len(t) for t in view.nodes[n].lines) * fs * 0.55 / 72 / 2 + 0.08

    straight, arcs = [], []
    for e in view.edges:
        (straight if view.nodes[e.target].depth == view.nodes[e.source].depth + 1 else arcs).append(e)
    if straight:
        seg = np.array([(*xy(e.source), *xy(e.target), half_h(e.source), half_h(e.target)) for e in straight])
        x1, y1 = seg[:, 0], seg[:, 1] - seg[:, 4]
        x2, y2 = seg[:, 2], seg[:, 3] + seg[:, 5]
        ax.quiver(x1, y1, x2 - x1, y2 - y1, angles="xy", scale_units="xy", scale=1, units="inches", width=0.012,
                  headwidth=5, headlength=7, headaxislength=6, color="#777777", zorder=1)
        for e, a, b, c, d in zip(straight, x1, y1, x2, y2):
            t = 0.38
            ax.text(a + t * (c - a), b + t * (d - b), e.text, fontsize=fs - 1, ha="center", va="center",
                    color="#333333", zorder=3, bbox=dict(fc="white", ec="none", pad=0.4, alpha=0.85))
    for e in arcs:  # edges to the same or an earlier depth: leave and enter the boxes by the outer side
        (a, b), (c, d) = xy(e.source), xy(e.target)
        side = 1.0 if (a + c) / 2 >= W / 2 else -1.0
        a, c = a + side * half_w(e.source), c + side * half_w(e.target)
        if e.source == e.target:
            b, d = b + 0.1, b - 0.1
        rad = 0.45 * side * (1.0 if d >= b else -1.0) if abs(d - b) > 1e-9 else 0.4
        rad = -rad if abs(d - b) > 1e-9 and e.source == e.target else rad
        ax.add_patch(FancyArrowPatch((a, b), (c, d), connectionstyle=f"arc3,rad={rad}", arrowstyle="-|>",
                                     mutation_scale=8, color="#b07a3a", lw=0.7, zorder=1, shrinkA=2, shrinkB=2))
        mx, my = (a + c) / 2 + rad * (d - b) / 2, (b + d) / 2 - rad * (c - a) / 2
        ax.text(mx, my, e.text, fontsize=fs - 1, ha="center", va="center", color="#7a4a10", zorder=3,
                bbox=dict(fc="white", ec="none", pad=0.4, alpha=0.85))
    for n, node in view.nodes.items():
        fc = KINDS[node.kind][0]
        style = "round4,pad=0.35" if node.kind == "terminal" else "round,pad=0.3"
        lw = 1.8 if node.kind in ("terminal", "start") else 0.6
        ax.text(*xy(n), "\n".join(node.lines), ha="center", va="center", fontsize=fs, zorder=4,
                fontweight="bold" if node.kind == "terminal" else "normal",
                bbox=dict(boxstyle=style, fc=fc, ec="#2e6b2e" if node.kind == "terminal" else "#555555", lw=lw))
        if n in view.continues:
            x, y = xy(n)
            ax.text(x, y - half_h(n) - 0.18, "(continues)", fontsize=fs - 1, ha="center", va="top",
                    color="#aa0000", zorder=3)
    kinds = [k for k in KINDS if any(nd.kind == k for nd in view.nodes.values())]
    handles = [Patch(fc=KINDS[k][0], ec="#555555", label=KINDS[k][1]) for k in kinds]
    handles.append(Patch(fc="white", ec="white", label=view.legend_edge()))
    if view.edges and any(e in arcs for e in view.edges):
        handles.append(Patch(fc="#b07a3a", ec="#b07a3a", label="arc: an edge back to an earlier depth"))
    source = model.meta.get("source")
    name = clip(model.name + (f" ({Path(source).name})" if source and Path(source).stem != model.name else ""))
    title = f"policy graph of {name}: {_count(len(view.nodes), 'node')}, {_count(len(view.edges), 'edge')}"
    if view.note():
        title = f"policy graph of {name}: {view.note()}"
    ax.text(0.2, H - 0.15, title, fontsize=10, fontweight="bold", va="top", ha="left")
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(0.15 / W, (H - 0.45) / H), fontsize=8,
              ncol=2, frameon=False, handlelength=1.5)
    save(fig, path, fmt, dpi=100)
    return view


def _count(n: int, word: str) -> str:
    return f"{n} {word}" + ("" if n == 1 else "s")
