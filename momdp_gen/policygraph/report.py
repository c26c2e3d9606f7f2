"""The audit as one web page (`momdp-gen report`): the summary, the policy graph to
explore (plotly, its JavaScript inlined: the file makes no network request, and its
Content-Security-Policy forbids any), the audit's tables and, for table-carrying models,
one sample run per chosen human type as the paper's figure. Same inputs, same bytes."""
from __future__ import annotations

import base64
import html
import json
import math
import tempfile
from importlib import resources
from pathlib import Path
from string import Template

import numpy as np

from . import audit as au, graph as gr
from .view import KINDS, View

MAX_NODES = 3000  # the interactive graph stays responsive; beyond, it is cut at a depth
MAX_LAYER = 400
PITCH_X, PITCH_Y = 3.4, 1.8  # column and row spacing of the interactive graph (equal axis scales)
LABEL_SPAN = 22  # node and edge labels show once the view spans at most this height (about 12 rows)
START_ROWS = 8  # the first view: the top rows around the root, labels shown; double-click shows all


def default_humans(model) -> list[dict]:
    """The extreme human types: the lowest and highest alpha (each with the highest and
    the lowest compliance where the model has commands)."""
    levels = model.task.levels
    lo, hi = float(levels[0]), float(levels[-1])
    if model.task.n_c == 1:
        return [{"alpha": lo}, {"alpha": hi}]
    return [{"alpha": a, "compliance": c} for a in (lo, hi) for c in (hi, lo)]


def build(model, policy, model_label: str, policy_label: str, humans=None, script=("ccw",), seed: int = 0,
          max_depth: int = 60) -> str:
    """The page as text. `humans`: dicts of true hidden values, one sample run each."""
    from ..runtime.progress import working
    table = model.task is not None
    if table:
        humans = humans or default_humans(model)
        _check_humans(model, humans)
    report = au.audit(model, policy, max_depth)
    g = gr.build(model, policy, max_depth=max_depth)
    with working("report: laying out the graph"):
        view = View(model, g, MAX_NODES, MAX_LAYER)
        graph_div, pos = _graph(model, view)
    if table:
        runs = _runs(model, policy, humans, script, seed)
    else:
        runs = ('<h2>Sample runs</h2><p class="note">Not a task model: human types and sample runs '
                'apply to the models momdp-gen generates.</p>')
    page = Template(resources.files("momdp_gen.policygraph").joinpath("templates/report.html").read_text())
    note = view.note()
    return page.substitute(
        title=html.escape(f"Policy audit: {model.name}"),
        subtitle=html.escape(f"model {model_label}, policy {policy_label}; written by momdp-gen report"),
        summary=_summary(model, policy, report),
        legend_edge=html.escape(view.legend_edge()[0].upper() + view.legend_edge()[1:] + "."),
        graph_note=f'<p class="note">The graph is {html.escape(note)}.</p>' if note else "",
        graph_div=f'<div id="graphwrap">{graph_div}</div>', audit=_audit(model, report), runs=runs, label_span=LABEL_SPAN,
        nodes_json=json.dumps({str(n.id): _node_json(n, pos[n.id]) for n in view.nodes.values()}, sort_keys=True)
        .replace("<", "\\u003c"))  # no "</script>" or "<!--<script>" ends or stalls the script


def _check_humans(model, humans) -> None:
    """Each human type at the model's levels (a ValueError naming the value), before the audit runs."""
    for h in humans:
        model.task.hidden_index(h.get("alpha", 0.0), h.get("compliance", 1.0))


def _node_json(n, xy) -> dict:
    return {"id": n.id, "xy": [round(v, 6) for v in xy], "depth": n.depth, "kind": n.kind, "state": n.state,
            "action": n.action,
            "utterance": n.utterance, "lines": n.lines,
            "belief": {k: [[name, round(p, 6)] for name, p in v] for k, v in n.belief.items()}}


def _rows(head, rows, left=1) -> str:
    """An HTML table; the first `left` columns are text, aligned left."""
    cls = lambda i: ' class="l"' if i < left else ""  # noqa: E731
    out = ["<table><tr>" + "".join(f"<th{cls(i)}>{html.escape(h)}</th>" for i, h in enumerate(head)) + "</tr>"]
    for r in rows:
        out.append("<tr>" + "".join(f"<td{cls(i)}>{html.escape(str(c))}</td>" for i, c in enumerate(r)) + "</tr>")
    return "\n".join(out + ["</table>"])


def _summary(model, policy, report) -> str:
    hidden = "; ".join(f"{v.name} ({v.size} values)" for v in model.y_vars) or "none"
    source = policy.model_name
    solver = ("APPL's pomdpsol (its policy files name the model file)" if source.endswith((".pomdpx", ".pomdp"))
              else "momdp-gen's solver, or another that names the model")
    rows = [("observable states", model.n_x if model.x_vars else "none (a flat POMDP)"),
            ("hidden variables", hidden), ("hidden states", model.n_y), ("actions", model.n_a),
            ("observations", model.n_o if model.obs_vars else 0), ("discount", f"{model.discount:g}"),
            ("policy written by", f"{solver}: model=\"{source}\""),
            ("lower bound at the initial belief (the policy's vectors)", f"{report['value_bound']:.6g}"),
            ("value of the policy by evaluation (finite-state controller)", f"{report['controller_value']:.6g}"),
            ("upper bound", "not kept in a policy file: see the solver's output"),
            ("vectors", f"{report['vectors']} ({report['vectors_used']} used by reachable nodes)"),
            ("policy graph", f"{report['nodes']} nodes, {report['edges']} edges")]
    return _rows(("what", "value"), rows, left=2)


def _audit(model, report) -> str:
    parts = []
    ok = report["ok"]
    parts.append(f'<p>Checks: <span class="{"ok" if ok else "bad"}">{"passed" if ok else "FAILED"}</span></p>')
    if "human_types" in report:
        parts.append("<h3>Outcomes per human type</h3><p class=\"help\">Exact, through the policy graph with "
                     "the type's true moves.</p>")
        goals = model.task.goals
        rows = [(f"{r['alpha']:g}", "-" if r["compliance"] is None else f"{r['compliance']:g}",
                 *(f"{r[f'p_{g}']:.3f}" for g in goals), f"{r['steps']:.2f}", f"{r['verbal']:.2f}",
                 f"{r['return']:.3f}") for r in report["human_types"]]
        parts.append(_rows(("alpha", "compliance", *(f"P({model.task.goal_label(g)})" for g in goals),
                            "expected steps", "expected verbal actions", "discounted return"), rows, left=0))
    total = sum(report["actions"].values())
    parts.append("<h3>Action use at reachable nodes</h3>")
    parts.append(_rows(("action", "nodes", "share"), [(a, n, f"{n / total:.1%}")
                                                      for a, n in sorted(report["actions"].items())]))
    parts.append("<h3>Liveness</h3>")
    if report["nodes_not_reaching_terminal"] is None:
        parts.append("<p>Not checked: the model has no absorbing state (a goal or an exit that stays put).</p>")
    else:
        parts.append(_rows(("check", "nodes"), [
            ("nodes that cannot reach a terminal state", report["nodes_not_reaching_terminal"]),
            ("nodes cut by the depth limit (not judged)", report["truncated_nodes"])]))
    parts.append("<h3>The controller</h3>")
    parts.append(_rows(("what", "value"), [
        ("finite-state controller nodes (one per vector: those used by reachable nodes and those "
         "their successors reach beyond the graph)", report["controller_nodes"]),
        ("its value by policy evaluation", f"{report['controller_value']:.6g}"),
        ("the policy's bound at the initial belief", f"{report['value_bound']:.6g}")]))
    return "\n".join(parts)


def _runs(model, policy, humans, script, seed) -> str:
    from ..online.simulate import human_type, run_episode, symbols
    from ..online.study import sample_run_figure
    from ..runtime.progress import bar
    words = model.task.legend()
    out = ["<h2>Sample runs</h2>",
           f"<p class=\"help\">One simulated episode per human type (seed {seed}, the human's first moves "
           f"{html.escape(','.join(script) or 'drawn')}), as the paper's figure. "
           f"{html.escape(words[0].upper() + words[1:])}.</p>",
           '<div class="runs">']
    has_c = model.task.n_c > 1
    with tempfile.TemporaryDirectory() as tmp:
        for k, h in enumerate(bar(humans, desc="report: sample runs", unit=" runs")):
            shown = {"alpha": h.get("alpha", 0.0)}
            if has_c:
                shown["compliance"] = h.get("compliance", 1.0)
            steps = run_episode(model, policy, shown["alpha"], shown.get("compliance", 1.0), list(script),
                                np.random.default_rng(seed))
            path = Path(tmp) / f"run{k}.png"
            sample_run_figure(model, steps, path, human=human_type(shown, script))
            data = base64.b64encode(path.read_bytes()).decode()
            out.append(f"<h3>human {html.escape(human_type(shown))}</h3>"
                       f"<p>{html.escape(symbols(model.task, steps))}</p>"
                       f'<img alt="sample run, human {html.escape(human_type(shown))}" '
                       f'src="data:image/png;base64,{data}">')
    out.append("</div>")
    return "\n".join(out)


def _graph(model, view: View) -> str:
    """The plotly figure as a div with plotly.js inlined (and the nodes' positions): nodes
    one trace per kind (the legend), straight edges, arcs to earlier depths, arrowheads,
    the label traces that the page shows once zoomed in, and the clicked node's frame."""
    import plotly.graph_objects as go
    pos = view.layout()
    xy = {n: (c * PITCH_X, -r * PITCH_Y) for n, (c, r) in pos.items()}
    mid = (max(x for x, _ in xy.values()) + min(x for x, _ in xy.values())) / 2
    traces = []
    sx, sy, ax_, ay_, angles, lx, ly, lt = [], [], [], [], [], [], [], []
    arc_x, arc_y = [], []
    for e in view.edges:
        (x1, y1), (x2, y2) = xy[e.source], xy[e.target]
        straight = view.nodes[e.target].depth == view.nodes[e.source].depth + 1
        if straight:
            pts = [(x1, y1), (x2, y2)]
            sx += [x1, x2, None]
            sy += [y1, y2, None]
        else:  # a quadratic arc bowing sideways (a self-loop: a small loop to the right)
            if e.source == e.target:
                p0, p2 = (x1 + 0.1, y1 + 0.15), (x1 + 0.1, y1 - 0.15)
                c = (x1 + 0.8, y1)
            else:  # leave and enter by the outer side, bowing away from the middle (as the picture)
                side = 1.0 if (x1 + x2) / 2 >= mid else -1.0
                p0, p2 = (x1 + side * 0.5, y1), (x2 + side * 0.5, y2)
                d = math.hypot(x2 - x1, y2 - y1)
                c = ((x1 + x2) / 2 + side * (0.5 + 0.45 * d), (y1 + y2) / 2)
            ts = np.linspace(0, 1, 13)
            pts = [((1 - t) ** 2 * p0[0] + 2 * t * (1 - t) * c[0] + t * t * p2[0],
                    (1 - t) ** 2 * p0[1] + 2 * t * (1 - t) * c[1] + t * t * p2[1]) for t in ts]
            arc_x += [p[0] for p in pts] + [None]
            arc_y += [p[1] for p in pts] + [None]
        # the arrowhead a little before the target, pointing along the last piece
        (px, py), (qx, qy) = _at(pts, 0.86), _at(pts, 0.92)
        ax_.append(qx)
        ay_.append(qy)
        angles.append(round(math.degrees(math.atan2(qx - px, qy - py)), 3))
        mx, my = _at(pts, 0.68 if straight else 0.5)
        lx.append(mx)
        ly.append(my)
        lt.append(_plotly_text(e.text).replace("\n", "<br>"))
    traces.append(go.Scatter(x=sx, y=sy, mode="lines", line=dict(color="#888888", width=1), hoverinfo="skip",
                             name="edge to the next depth"))
    if arc_x:
        traces.append(go.Scatter(x=arc_x, y=arc_y, mode="lines", line=dict(color="#b07a3a", width=1),
                                 hoverinfo="skip", name="edge back to an earlier depth"))
    traces.append(go.Scatter(x=ax_, y=ay_, mode="markers", hoverinfo="skip", showlegend=False,
                             marker=dict(symbol="triangle-up", size=7, angle=angles, color="#666666")))
    traces.append(go.Scatter(x=lx, y=ly, mode="text", text=lt, textfont=dict(size=10, color="#333333"),
                             hovertext=lt, hoverinfo="text", name="edge labels: " + view.legend_edge()[6:],
                             meta="labels"))
    for kind, (colour, words) in KINDS.items():
        ns = [n for n in view.nodes.values() if n.kind == kind]
        if not ns:
            continue
        symbol = {"terminal": "circle", "start": "diamond"}.get(kind, "square")
        traces.append(go.Scatter(
            x=[xy[n.id][0] for n in ns], y=[xy[n.id][1] for n in ns], mode="markers", name=words,
            customdata=[n.id for n in ns], hovertext=["<br>".join(map(_plotly_text, n.lines)) for n in ns],
            hoverinfo="text",
            marker=dict(symbol=symbol, size=16 if kind in ("terminal", "start") else 13, color=colour,
                        line=dict(color={"terminal": "#2e6b2e", "start": "#a0522d"}.get(kind, "#555555"),
                                  width=2.5 if kind in ("terminal", "start") else 1))))
    labelled = list(view.nodes.values())
    traces.append(go.Scatter(x=[xy[n.id][0] for n in labelled], y=[xy[n.id][1] - 0.2 for n in labelled],
                             mode="text", text=["<br>".join(map(_plotly_text, n.short)) for n in labelled],
                             textposition="bottom center",
                             textfont=dict(size=9), hoverinfo="skip", name="node labels", meta="labels"))
    traces.append(go.Scatter(x=[], y=[], mode="markers", hoverinfo="skip", showlegend=False, meta="selected",
                             marker=dict(symbol="square-open", size=21, color="#d62728", line=dict(width=2))))
    fig = go.Figure(traces)
    root = xy[view.g.graph["roots"][0]] if view.g.graph["roots"] else (0.0, 0.0)
    xs = [x for x, _ in xy.values()]
    half = min(max(xs) - min(xs), 5 * PITCH_X) / 2 + PITCH_X / 2
    rows = 1 + max(r for _, r in pos.values())
    fig.update_layout(template="simple_white", paper_bgcolor="rgba(0,0,0,0)", margin=dict(l=10, r=10, t=10, b=60), dragmode="pan",
                      hovermode="closest", legend=dict(orientation="h", yanchor="top", y=-0.01, x=0),
                      xaxis=dict(visible=False, range=[root[0] - half, root[0] + half]),
                      yaxis=dict(visible=False, scaleanchor="x", scaleratio=1,
                                 range=[-(min(rows, START_ROWS) - 0.3) * PITCH_Y, 0.6 * PITCH_Y]))
    return fig.to_html(full_html=False, include_plotlyjs=True, div_id="graph", default_height="720px",
                       config={"scrollZoom": True, "displaylogo": False, "responsive": True},
                       post_script="wire(document.getElementById('{plot_id}'));"), xy


def _plotly_text(s: str) -> str:
    """A name or utterance for plotly's text, which reads tags (`<b>`, `<a href>`) and
    entities: shown as written (only the `<br>` the code puts between lines is a tag)."""
    return html.escape(s, quote=False)


def _at(pts, t):
    """The point at fraction t of a polyline's length."""
    seg = [math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(pts, pts[1:])]
    total = sum(seg) or 1.0
    goal, run = t * total, 0.0
    for (a, b), s in zip(zip(pts, pts[1:]), seg):
        if run + s >= goal and s > 0:
            f = (goal - run) / s
            return a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])
        run += s
    return pts[-1]
