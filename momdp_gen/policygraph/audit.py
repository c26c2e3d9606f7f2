"""What a policy does, before any human meets it: the reachable graph, action use,
whether every node can reach a terminal state, and, for the table-carrying models,
exact outcomes per human type (each grid value of alpha and c), propagated through
the policy graph with the type's true moves."""
from __future__ import annotations

import networkx as nx
import numpy as np

from ..belief import Dynamics, roots
from ..fsc import summary
from . import graph as gr


def audit(model, policy, max_depth: int = 60, other=None) -> dict:
    dyn = Dynamics(model)  # the successor branches, built once for the three views below
    g = gr.build(model, policy, max_depth=max_depth, dyn=dyn)
    counts = {}
    for _, d in g.nodes(data=True):
        a = model.action_names[d["action"]]
        counts[a] = counts.get(a, 0) + 1
    term = gr.terminal_nodes(model, g)
    truncated = {n for n, d in g.nodes(data=True) if d["depth"] >= max_depth}
    reach = term | truncated  # nodes cut by the depth limit are not judged, nor what leads to them
    for t in term | truncated:
        reach |= nx.ancestors(g, t)
    checked = model.has_absorbing_state()
    stuck = sorted(set(g.nodes) - reach) if checked else []
    used = set()
    for _, d in g.nodes(data=True):
        used.add(policy.best(d["x"], d["belief"])[0])
    report = {"nodes": g.number_of_nodes(), "edges": g.number_of_edges(), "actions": counts,
              "nodes_not_reaching_terminal": len(stuck) if checked else None, "truncated_nodes": len(truncated), "vectors": len(policy.actions),
              "vectors_used": len(used),
              "value_bound": float(sum(p * policy.value(x, b) for p, x, b in roots(model)))}
    if policy.controller is not None:  # a .pg: the controller itself, evaluated exactly
        report["controller"] = summary(model, policy.controller)
        report["controller_nodes"] = report["controller"]["controller_nodes"]
        report["controller_value"] = report["controller"]["controller_value"]
    else:  # the controller of the vectors used (graph nodes merged by vector)
        from ..runtime.progress import working
        with working("audit: the controller's value"):
            fsc = vector_fsc(model, policy, g, dyn)
        report["controller_nodes"] = fsc["nodes"]
        # the controller is closed: besides the vectors used at reachable nodes it has those its
        # successors reach outside the graph (past the depth limit, at impossible branches)
        report["controller_nodes_beyond_graph"] = fsc["nodes"] - len(used)
        report["controller_value"] = fsc["value"]
    if model.task is not None:
        report["human_types"] = human_types(model, g, max_depth)
    if other is not None:
        report["differences"] = compare(model, policy, other, g, dyn)
    report["ok"] = not stuck
    return report


def human_types(model, g, horizon):
    """Per grid value of (alpha, c), the exact outcome of the graph's policy against a human
    of that type: the task's move distribution and next x, the hidden values redrawn by
    say_state, propagated step by step up to the horizon."""
    task = model.task
    ty = task.hidden_joint
    by_next = {n: {d["next_x"]: v for _, v, d in g.out_edges(n, data=True)} for n in g.nodes}
    root = g.graph["roots"][0]
    rows = []
    from ..runtime.progress import bar
    for yi in bar(range(task.n_y), desc="audit: human types", unit=" types"):
        dist = {(root, yi): 1.0}
        out = {"alpha": float(task.alpha_of_y[yi]),
               "compliance": float(task.c_of_y[yi]) if task.n_c > 1 else None,
               **{f"p_{goal}": 0.0 for goal in task.goals}, "steps": 0.0, "verbal": 0.0, "return": 0.0}
        for t in range(horizon):
            nxt = {}
            for (n, y), p in dist.items():
                d = g.nodes[n]
                x, a = d["x"], d["action"]
                if task.is_terminal(x):
                    continue
                out["steps"] += p
                if task.actions[a] in task.verbal:
                    out["verbal"] += p
                out["return"] += p * model.discount ** t * model.reward[a, x, y]
                for mode, ph in enumerate(task.move_distribution(x)[:, y]):
                    if ph <= 0:
                        continue
                    x2 = task.next_x(x, a, mode)
                    child = by_next[n].get(x2)
                    if child is None:
                        continue
                    if task.is_terminal(x2):
                        out[f"p_{task.states[x2]}"] += p * ph
                        out["return"] += p * ph * model.discount ** (t + 1) * model.reward[0, x2, 0]
                        continue
                    for y2 in np.flatnonzero(ty[a][y] > 0):
                        k = (child, int(y2))
                        nxt[k] = nxt.get(k, 0.0) + p * ph * ty[a][y, y2]
            dist = nxt
            if not dist:
                break
        rows.append(out)
    return rows


def _value(v) -> str:
    return "undefined (no finite limit at discount 1)" if v is None else f"{v:.6g}"


def _controller_line(report) -> str:
    c = report.get("controller")
    if c is None:
        return (f"finite-state controller: {report['controller_nodes']} nodes, one per vector: "
                f"{report['controller_nodes'] - report['controller_nodes_beyond_graph']} used by reachable "
                f"nodes and {report['controller_nodes_beyond_graph']} that their successors reach beyond the "
                f"graph; value by policy evaluation {_value(report['controller_value'])}")
    line = (f"finite-state controller (the policy file's own): {c['controller_nodes']} nodes, "
            f"{c['reachable_nodes']} reachable from node {c['start_node']}; value by policy evaluation "
            f"{_value(c['controller_value'])}, its vectors' bound {c['value_bound']:.6g} "
            f"(vectors: {c['vectors_from']})")
    if c["missing_successor_probability"]:
        line += (f"; it meets an observation it has no successor for with discounted probability "
                 f"{c['missing_successor_probability']:.3g} (counted as 0)")
    return line


def to_text(model, report) -> str:
    lines = ([f"policy: {report['policy_format']}"] if report.get("policy_format", "appl") != "appl" else []) + [
             f"policy graph: {report['nodes']} nodes, {report['edges']} edges",
             f"vectors: {report['vectors']} ({report['vectors_used']} used by reachable nodes)",
             f"value bound at the initial belief: {report['value_bound']:.6g}" + (
                 f" (the solver's own bounds: [{report['solver_bounds']['lower']:.6g}, "
                 f"{report['solver_bounds']['upper']:.6g}], from {report['solver_bounds']['from']})"
                 if report.get("solver_bounds") else ""),
             _controller_line(report),
             "actions at reachable nodes: " + ", ".join(f"{a} {n}" for a, n in sorted(report["actions"].items())),
             ("nodes that cannot reach a terminal state: not checked (the model has no absorbing state)"
              if report["nodes_not_reaching_terminal"] is None else
              f"nodes that cannot reach a terminal state: {report['nodes_not_reaching_terminal']} "
              f"({report['truncated_nodes']} nodes cut by the depth limit)")]
    if "human_types" in report:
        lines.append("")
        goals = [(f"P({model.task.goal_label(g)})", f"p_{g}") for g in model.task.goals]
        widths = [max(10, len(head)) for head, _ in goals]
        lines.append(f"{'alpha':>6} {'c':>6} " + " ".join(f"{h:>{w}}" for (h, _), w in zip(goals, widths)) +
                     f" {'steps':>7} {'verbal':>7} {'return':>8}")
        for r in report["human_types"]:
            c = "-" if r["compliance"] is None else f"{r['compliance']:.2f}"
            lines.append(f"{r['alpha']:>6.2f} {c:>6} " + " ".join(f"{r[k]:>{w}.3f}" for (_, k), w in zip(goals, widths)) +
                         f" {r['steps']:>7.2f} {r['verbal']:>7.2f} {r['return']:>8.3f}")
    if "differences" in report:
        diffs = report["differences"]
        lines.append("")
        lines.append(f"the other policy acts differently at {len(diffs)} of {report['nodes']} reachable nodes")
        for d in diffs[:40]:
            summary = " ".join(f"{k} {[round(p, 2) for p in v]}" for k, v in d["belief"].items())
            lines.append(f"  {d['x']}: {d['action']} vs {d['other']} ({summary})")
        if len(diffs) > 40:
            lines.append(f"  ... {len(diffs) - 40} more (see --json)")
    lines.append("")
    lines.append("checks: " + ("passed" if report["ok"] else "FAILED"))
    return "\n".join(lines) + "\n"


def vector_fsc(model, policy, g, dyn=None):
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
                         "belief": gr.belief_summary(model, d["belief"]),
                         "action": model.action_names[d["action"]], "other": model.action_names[a2]})
    return rows
