"""Simulated humans for the table-carrying models: the human follows MODEL.md's
model with fixed true alpha and c (or a script of moves while it lasts), the robot
runs the Executor. Used by `momdp-run simulate`, the study and the learning loop."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .executor import Executor
from .model import Model
from .policy import Policy
from .table import CCW, CW, TableTask, angle, state_name

SYMBOL = {"rotate_cw": "-", "rotate_ccw": "+", "say_cw": "C", "say_ccw": "C'", "say_state": "S"}
# MODEL.md's step symbols, explained wherever they are shown (simulate, figure, README)
LEGEND = ("symbols per step: the human's move, then the robot's action; human: + ccw, - cw; "
          "robot: - rotate_cw, + rotate_ccw, C say_cw, C' say_ccw, S say_state")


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
    xi: int = 0
    ai: int = 0

    def as_dict(self):
        return {"step": self.step, "x": self.x, "angle": self.angle, "action": self.action,
                "human": self.human, "next_x": self.next_x,
                "belief": {k: [float(p) for p in v] for k, v in self.belief.items()},
                "probability": self.probability}


def level_index(task: TableTask, value: float) -> int:
    i = int(np.argmin(np.abs(task.levels - value)))
    if abs(task.levels[i] - value) > 1e-9:
        raise ValueError(f"{value:g} is not one of the levels {', '.join(f'{v:g}' for v in task.levels)}")
    return i


def run_episode(model: Model, policy: Policy, alpha: float, compliance: float = 1.0,
                script=(), rng=None, max_steps: int = 100, after_say_state: dict | None = None,
                lookahead: bool = False) -> list[Step]:
    """One episode until a goal (or max_steps). `after_say_state` fixes the true values
    after a say_state (e.g. {"alpha": 1.0}); otherwise they are drawn from t_alpha/t_compliance."""
    cfg = model.meta["config"]
    task = TableTask(cfg)
    rng = rng or np.random.default_rng(0)
    ex = Executor(model, policy, lookahead)
    ai = level_index(task, alpha)
    ci = level_index(task, compliance) if task.n_c > 1 else 0
    s = task.states[ex.x]
    steps = []
    for t in range(max_steps):
        if isinstance(s, str):
            break
        a = ex.act()
        action = task.actions[a]
        y = ai * task.n_c + ci
        if t < len(script):
            human = script[t]
        else:
            human = CCW if rng.random() < task.p_ccw(s)[y] else CW
        s2 = task.step(s, action, human)
        if action == "say_state":
            if after_say_state:
                if "alpha" in after_say_state:
                    ai = level_index(task, after_say_state["alpha"])
                if "compliance" in after_say_state and task.n_c > 1:
                    ci = level_index(task, after_say_state["compliance"])
            else:
                ai, ci = task.redraw(a, ai, ci, rng)
        p = ex.observe(task.index[s2])
        steps.append(Step(t + 1, state_name(s), angle(cfg, s[0]), action, human, state_name(s2),
                          model.hidden_marginals(ex.b), p, task.index[s], a))
        s = s2
    return steps


def step_symbol(st: Step) -> str:
    return ("+" if st.human == CCW else "-") + SYMBOL[st.action]


def human_type(hidden: dict, script=()) -> str:
    """`alpha 0, compliance 1` (and the scripted first moves): the figure's title."""
    text = ", ".join(f"{k} {v:g}" for k, v in hidden.items())
    return text + (f", first moves {','.join(script)}" if script else "")


def symbols(steps: list[Step]) -> str:
    """MODEL.md's notation: per step the human's then the robot's symbol."""
    return "  ".join(step_symbol(st) for st in steps)
