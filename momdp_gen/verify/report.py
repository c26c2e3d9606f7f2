"""Results for people (a table per property, the step table of each violation) and for
programs (`--json`)."""
from __future__ import annotations

import math


def human_text(human) -> str:
    if human is None:
        return "the prior"
    return ", ".join(f"{k}={v:g}" for k, v in human.items())


def _value(v) -> str:
    return "-" if v is None else f"{v:.6g}"


def _human_move(task, x: int, a: int, x2: int) -> str:
    """The human's mode in the step x -> x2 under action a, when one mode alone leads there."""
    modes = [m for k, m in enumerate(task.modes) if task.next_x(x, a, k) == x2]
    return modes[0] if len(modes) == 1 else ""


def step_table(model, chain, path) -> list[str]:
    """One row per step of a path: the state, the hidden value, the robot's action and, in a
    task, the human's move."""
    states, prob = path
    task = model.task
    rows = [("step", "state", "hidden", "action", "human" if task is not None else "")]
    for t, s in enumerate(states):
        if chain.x[s] < 0:
            rows.append((str(t), "cut (beyond what the controller covers)", "", "", ""))
            continue
        x, y, a = int(chain.x[s]), int(chain.y[s]), int(chain.action[s])
        terminal = task is not None and model.x_names[x] in task.terminals
        where = task.state_label(x) if task is not None else model.x_names[x]
        if task is not None and not terminal and where != model.x_names[x]:
            where += f" [{model.x_names[x]}]"
        act = human = ""
        if not terminal and t < len(states) - 1:
            act = model.action_names[a]
            if task is not None and act in task.verbal:
                act += f' "{task.utterance(act)}"'
            x2 = int(chain.x[states[t + 1]])
            if task is not None and x2 >= 0:
                human = _human_move(task, x, a, x2)
        rows.append((str(t), where, model.y_names[y], act, human))
    widths = [max(len(r[k]) for r in rows) for k in range(4)]
    return [f"    {r[0]:>{widths[0]}}  {r[1]:<{widths[1]}}  {r[2]:<{widths[2]}}  {r[3]:<{widths[3]}}  {r[4]}".rstrip()
            for r in rows]


def to_text(model, chain, results, bounds=None) -> str:
    lines = []
    by_prop: dict = {}
    for r in results:
        by_prop.setdefault(r.prop, []).append(r)
    for prop, rs in by_prop.items():
        bounded = rs[0].holds is not None
        lines.append(prop)
        for r in rs:
            verdict = "" if r.holds is None else ("  holds" if r.holds else "  FAILS")
            lines.append(f"  {human_text(r.human):<28} {_value(r.value):>12}{verdict}")
        failed = [r for r in rs if r.holds is False]
        if bounded:
            lines.append(f"  fails for {len(failed)} of {len(rs)}: " + "; ".join(human_text(r.human) for r in failed)
                         if failed else f"  holds for all {len(rs)}")
        for r in failed:
            if r.path is None:
                lines.append(f"  {human_text(r.human)}: no path to the violation shown"
                             + (f" ({r.path_note})" if r.path_note else ""))
                continue
            lines.append(f"  {human_text(r.human)}: the most probable path to the violation "
                         f"(probability {r.path[1]:.4g})" + (f", {r.path_note}" if r.path_note else "") + ":")
            lines += step_table(model, chain, r.path)
        lines.append("")
    if chain.cut_probability > 0:
        lines.append(f"note: runs leave what the controller covers (the state `cut`: past --max-depth, or an "
                     f"observation a .pg has no successor for) with probability up to {chain.cut_probability:.3g}; "
                     'an expected reward to a target is then infinite: write [F "terminal" | "cut"]')
    if bounds is not None:
        from .bound import to_text as bounds_text
        lines.append(bounds_text(bounds))
    return "\n".join(lines) + "\n"


def to_json(model, chain, results, bounds=None):
    """The list of results; with bounds, {"results": ..., "bounds": ...}."""
    out = _results_json(model, chain, results)
    return out if bounds is None else {"results": out, "bounds": bounds}


def _results_json(model, chain, results) -> list[dict]:
    out = []
    for r in results:
        finite = r.value is None or math.isfinite(r.value)
        d = {"property": r.prop, "human": r.human, "value": r.value if finite else None, "holds": r.holds}
        if not finite:
            d["infinite"] = True  # an expected reward whose target is missed with positive probability
        if r.path is not None:
            states, prob = r.path
            d["path"] = {"probability": prob, "steps": [
                {"x": None if chain.x[s] < 0 else model.x_names[int(chain.x[s])],
                 "hidden": None if chain.y[s] < 0 else model.y_names[int(chain.y[s])],
                 "action": None if chain.action[s] < 0 else model.action_names[int(chain.action[s])]}
                for s in states]}
        out.append(d)
    return out
