"""Simulated humans on a model's task: the human follows the task's human model with
fixed true alpha and c (or a script of moves while it lasts), the robot runs the
Executor. Used by `momdp-run simulate`, `figure` and the study."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import InputError, MomdpError
from ..model import Model
from ..policy import Policy
from ..tasks.base import Task
from .executor import Executor


@dataclass
class Step:
    step: int
    x: str
    angle: float | None
    action: str
    human: str
    next_x: str
    belief: dict
    probability: float
    xi: int = 0  # the index of x, for labels without a search of the names

    def as_dict(self):
        return {"step": self.step, "x": self.x, "angle": self.angle, "action": self.action,
                "human": self.human, "next_x": self.next_x,
                "belief": {k: [float(p) for p in v] for k, v in self.belief.items()},
                "probability": self.probability}


def task_of(model: Model, what: str, why: str = "") -> Task:
    """The model's task, or a one-line error saying that `what` needs one (`why`: a
    reason to add)."""
    if model.task is None:
        raise MomdpError(f"{what} needs a task model: a POMDPX that momdp-gen generated, "
                         f"a TOML configuration, or `paper`{why}")
    return model.task


def parse_hidden(text: str, option: str = "--hidden") -> dict:
    """`alpha=0,compliance=1` as {"alpha": 0.0, "compliance": 1.0}; an error names the option."""
    out = {}
    for part in filter(None, (text or "").split(",")):
        k, eq, v = part.partition("=")
        k = k.strip()
        if not eq:
            raise InputError(f"{option} {text!r}: expected NAME=VALUE[,NAME=VALUE]")
        if k not in ("alpha", "compliance"):
            raise InputError(f"{option}: unknown hidden variable {k!r} (alpha, compliance)")
        try:
            out[k] = float(v)
        except ValueError:
            raise InputError(f"{option}: {v[:40]!r} is not a number") from None
        if not math.isfinite(out[k]):  # nan passes every comparison with the levels
            raise InputError(f"{option}: {k}={v.strip()}: not a finite number")
    return out


def parse_script(text: str, task: Task | None = None, option: str = "--human-script") -> list[str]:
    """`ccw,ccw` as ["ccw", "ccw"], each a mode of the task (the table's when none is given)."""
    modes = task.modes if task is not None else ("cw", "ccw")
    script = [s.strip() for s in (text or "").split(",") if s.strip()]
    for s in script:
        if s not in modes:
            raise InputError(f"{option}: {s!r} is not a mode ({', '.join(modes)})")
    return script


def run_episode(model: Model, policy: Policy, alpha: float, compliance: float = 1.0,
                script=(), rng=None, max_steps: int = 100, after_say_state: dict | None = None,
                lookahead: bool = False) -> list[Step]:
    """One episode until a terminal state (or max_steps). `script` fixes the human's first
    moves (mode names); `after_say_state` fixes the true values after a say_state (e.g.
    {"alpha": 1.0}); otherwise they are drawn from t_alpha/t_compliance."""
    task = task_of(model, "a simulated human")
    parse_script(",".join(script), task, "human script")
    rng = rng or np.random.default_rng(0)
    ex = Executor(model, policy, lookahead)
    y = task.hidden_index(alpha, compliance)
    if after_say_state:
        fixed = task.hidden_index(after_say_state.get("alpha", task.alpha_of_y[y]),
                                  after_say_state.get("compliance", task.c_of_y[y]))
    angle = getattr(task, "angle", lambda x: None)
    steps = []
    for t in range(max_steps):
        x = ex.x
        if task.is_terminal(x):
            break
        a = ex.act()
        mode = task.modes.index(script[t]) if t < len(script) else task.human_step(x, y, rng)
        x2 = task.next_x(x, a, mode)
        if task.actions[a] == "say_state" and after_say_state:
            y = fixed
        else:
            y = task.redraw(a, y, rng)
        p = ex.observe(x2)
        steps.append(Step(t + 1, model.x_names[x], angle(x), task.actions[a], task.modes[mode],
                          model.x_names[x2], model.hidden_marginals(ex.b), p, x))
    return steps


def first_moves(task, text: str | None) -> list[str]:
    """The human's scripted first moves, `ccw,ccw`; by default the paper's `ccw` on the
    table and none (drawn from p_start) on another task. Checked by run_episode."""
    if text is None:
        return task.default_script() if task is not None else []
    return parse_script(text, task)


def human_type(hidden: dict, script=()) -> str:
    """`alpha 0, compliance 1` (and the scripted first moves): the figure's title."""
    text = ", ".join(f"{k} {v:g}" for k, v in hidden.items())
    return text + (f", first moves {','.join(script)}" if script else "")


def symbols(task, steps: list[Step]) -> str:
    """Per step the human's then the robot's symbol, in the task's notation (MODEL.md's on
    the table)."""
    return "  ".join(task.step_symbol(st.human, st.action) for st in steps)


def episode_table(model: Model, run: list[Step]) -> str:
    """`simulate`'s text: a row per step (the table's angle or the task's state, the moves,
    the mean of each hidden variable, the utterance), the end and the symbols' legend."""
    task = model.task
    names = list(run[0].belief) if run else []
    # the table shows its angle; another task, its state (as wide as its longest name)
    where = [f"{st.angle:.0f}" if st.angle is not None else task.state_label(st.xi)
             for st in run]
    head = "angle" if hasattr(task, "angle") else "state"
    w = max([6, len(head)] + [len(s) for s in where])
    hw = max([5] + [len(mode) for mode in task.modes])
    aw = max([11] + [len(a) for a in task.actions])
    lines = [f"{'step':>4}  {head:>{w}}  {'human':>{hw}}  {'robot':<{aw}} "
             + "  ".join(f"mean {n}" for n in names) + "  utterance"]
    for st, at in zip(run, where):
        means = "  ".join(f"{np.dot(task.levels, st.belief[n]):>{5 + len(n)}.3f}" for n in names)
        say = task.utterance(st.action) if st.action in task.verbal else ""
        lines.append(f"{st.step:>4}  {at:>{w}}  {st.human:>{hw}}  {st.action:<{aw}} {means}  {say}")
    end = run[-1].next_x if run else "start"
    lines += [f"end: {end} after {len(run)} steps; {symbols(task, run)}", task.legend()]
    return "\n".join(lines)


TOP = 3  # beliefs shown per step
STEP_BYTES = 1024  # what one row of the step table takes, at most about


def run_model(model: Model, policy: Policy, steps: int = 100, seed: int = 0, lookahead: bool = False) -> list[dict]:
    """One episode of any model through the simulation core (`batch`, as `evaluate` runs
    them: the same stream, episode 0 of chunk 0 of the seed): per step the true state (its
    hidden part), the action, the observation, the reward and the robot's most likely
    hidden values after the update."""
    from ..runtime.limits import memory_cap, size
    from .batch import Beliefs, TrueModel, run
    from .evaluate import ends
    if steps * STEP_BYTES > memory_cap():
        raise InputError(f"--steps {steps:,}: the step table needs about {size(steps * STEP_BYTES)}, beyond the "
                         f"memory cap of {size(memory_cap())} (MOMDP_MAX_STATES raises it)")
    beliefs = Beliefs(model, policy, lookahead)
    n_y, rows = model.n_y, []

    def record(t, idx, s, r0, a, s2, o, r, nxt):
        b = beliefs.B[int(nxt[0])]
        top = np.argsort(-b, kind="stable")[:TOP]
        rows.append({"step": t + 1, "x": _x_name(model, int(s[0]) // n_y), "hidden": model.y_names[int(s[0]) % n_y],
                     "action": model.action_names[int(a[0])], "observation": model.obs_names[int(o[0])],
                     "reward": float(r[0]), "next_x": _x_name(model, int(s2[0]) // n_y),
                     "next_hidden": model.y_names[int(s2[0]) % n_y],
                     "belief": {model.y_names[k]: float(b[k]) for k in top if b[k] > 0}})
    run(model, beliefs, TrueModel(model), 1, steps, seed, record=record, stop_x=ends(model)[0])
    return rows


def _x_name(model: Model, x: int) -> str | None:
    return model.x_names[x] if model.x_vars else None


def model_table(model: Model, rows: list[dict]) -> str:
    """`simulate`'s text for a model without a task: a row per step."""
    has_x = bool(model.x_vars)
    cols = [("step", 4, ">")] + ([("x", max([1] + [len(r["x"]) for r in rows]), "<")] if has_x else []) + [
        ("hidden", max([6] + [len(r["hidden"]) for r in rows]), "<"),
        ("action", max([6] + [len(r["action"]) for r in rows]), "<"),
        ("observation", max([11] + [len(r["observation"]) for r in rows]), "<"),
        ("reward", 9, ">")]
    lines = ["  ".join(f"{name:{al}{w}}" for name, w, al in cols) + "  belief after (most likely hidden values)"]
    total = disc = 0.0
    for r in rows:
        cells = [str(r["step"])] + ([r["x"]] if has_x else []) + [r["hidden"], r["action"], r["observation"],
                                                                   f"{r['reward']:.4g}"]
        top = ", ".join(f"{k} {v:.3f}" for k, v in r["belief"].items())
        lines.append("  ".join(f"{c:{al}{w}}" for c, (_, w, al) in zip(cells, cols)) + f"  {top}")
        disc += model.discount ** (r["step"] - 1) * r["reward"]
        total += r["reward"]
    end = rows[-1]["next_x"] if rows and has_x else None
    lines.append(f"{len(rows)} steps" + (f", ending at {end}" if end else "") +
                 f"; return {total:.6g}, discounted {disc:.6g}")
    return "\n".join(lines)
