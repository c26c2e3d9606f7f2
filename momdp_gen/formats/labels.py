"""What a model checker sees of a model, defined once for the PRISM and DRN exports and
for `verify`'s closed loop: state labels over the observable states, action labels, and
the reward structures per (action, x, y).

State labels: each terminal state by its name (the table's `goal1`, `goal2`, `done`;
`x_<name>` for a name that another label or Storm takes),
`goal` (any goal), `terminal` (any terminal state: the task's, or an x no action
leaves). Action labels: each action by its name, `verbal` (a command or say_state) and
`command` (a verbal command), only where the episode is not over. Rewards: `steps`
(1 per step before a terminal state), `verbal` (1 per verbal action there) and
`reward` (the model's own R(x, y, a), undiscounted: PCTL has no discount).
"""
from __future__ import annotations

import keyword
import re

import numpy as np

IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
RESERVED = {"init", "deadlock", "true", "false", "min", "max", "floor", "ceil", "pow", "mod", "log",
            "cut", "start", "bool", "int", "double", "const", "module", "endmodule", "label",
            "rewards", "endrewards", "formula", "global", "observables", "endobservables"}


def terminal_xs(model) -> np.ndarray:
    """(nX,) bool: the observable states where an episode is over."""
    out = np.zeros(model.n_x, dtype=bool)
    out[sorted(model.terminal_states())] = True
    return out


def state_labels(model) -> dict[str, np.ndarray]:
    """Label -> (nX,) bool over the observable states."""
    term = terminal_xs(model)
    out = {}
    task = model.task
    if task is not None:
        for name in task.terminals:  # a name the labels below (or Storm) take is prefixed
            x = model.x_names.index(name)
            out[ident(name, f"x_{name}", ("goal", "terminal", "verbal", "command"))] = np.arange(model.n_x) == x
        out["goal"] = np.isin(np.arange(model.n_x), [model.x_names.index(g) for g in task.goals])
    out["terminal"] = term
    return out


def _kind(model, name: str) -> str:
    task = model.task
    if task is None or name not in task.verbal:
        return "task"
    return getattr(task, "kinds", {}).get(name, ("command",))[0]


def action_names(model) -> list[str]:
    """Each action as the exports name it: its own name, or `a<k>` where that is no identifier."""
    return list(action_labels(model))[:model.n_a]


def action_labels(model) -> dict[str, np.ndarray]:
    """Label -> (nA,) bool over the actions: each action's own name (when it is a usable
    label), `verbal` and `command` (task models)."""
    names = model.action_names
    taken = set(state_labels(model)) | {"verbal", "command"}
    out = {}
    for k, n in enumerate(names):
        out[ident(n, f"a{k}", taken)] = np.arange(model.n_a) == k
    if model.task is not None:
        kinds = [_kind(model, n) for n in names]
        out["verbal"] = np.array([k != "task" for k in kinds])
        out["command"] = np.array([k == "command" for k in kinds])
    return out


def rewards(model) -> dict[str, np.ndarray]:
    """Reward structure -> (nA, nX, nY): steps, verbal (task models), the model's reward."""
    live = ~terminal_xs(model)
    shape = (model.n_a, model.n_x, model.n_y)
    steps = np.broadcast_to(live[None, :, None], shape).astype(float)
    out = {"steps": steps}
    if model.task is not None:
        verbal = action_labels(model)["verbal"]
        out["verbal"] = steps * verbal[:, None, None]
    out["reward"] = np.asarray(model.reward, dtype=float)
    return out


def ident(name: str, fallback: str, taken=()) -> str:
    """`name` when PRISM and Storm accept it as an identifier (and no other label has it),
    else `fallback`."""
    ok = IDENT.match(name) and name not in RESERVED and name not in taken and not keyword.iskeyword(name)
    return name if ok else fallback
