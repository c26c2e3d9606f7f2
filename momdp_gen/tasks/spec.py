"""Task files (TASKS.md): the `[task]` table of a configuration, checked key by key, and
the built-in `line` family (the table is a line of `positions` states).

A task is plain data here; `filetask.FileTask` gives it the human model every task
shares (`task.Task`), which builds the mutual-adaptation MOMDP. The configuration keeps the task as a normalised
dict (`cfg["task"]`, None for the table), so it round-trips through TOML and through
a generated POMDPX's Description.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass

from ..errors import ConfigError

NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*\Z")  # a mode, state or action: a token in every model format
TASK_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_-]*\Z")  # the task's own (`three-doors`): only ever a value
# Bounds on the text a task file brings (its authors are not trusted: a 9 KB utterance once
# made a 929 MB picture); longer is refused, in one line naming the key (README, "Tasks
# beyond the table").
MAX_NAME = 64  # characters of a mode, state, action or task name
MAX_SAY = 300  # characters of an utterance (`say`, `say_state`)
NONE, DONE = "none", "done"  # the empty history slot, the absorbing observable state
FAMILIES = ("line",)
TASK_KEYS = ("name", "family", "modes", "start", "goals", "actions", "say", "say_state", "p_start",
             "move", "disagree")
LINE_KEYS = ("name", "family", "modes", "actions", "say", "say_state")
# configuration keys that only the table (the line family) uses: a task that lists its own
# states has its start, goal rewards and first-move distribution in [task]
LINE_CONFIG_KEYS = ("positions", "start", "reward_optimal", "reward_suboptimal", "p_start_suboptimal")
SAY_STATE = "I know the best way of doing the task."
TABLE = {"name": "table", "family": "line", "modes": ["cw", "ccw"],
         "actions": {"cw": "rotate_cw", "ccw": "rotate_ccw"},
         "say": {"cw": "Let's rotate the table clockwise.", "ccw": "Let's rotate the table counter-clockwise."},
         "say_state": SAY_STATE}
# The table's other words, for a task that is the table (the preset, or a task file that
# spells it): MODEL.md's step symbols (the human's move: + ccw, - cw; then the robot's
# action), their legend, and the terminal states in the policy graph's pictures.
TABLE_SYMBOLS = {"cw": "-", "ccw": "+", "rotate_cw": "-", "rotate_ccw": "+", "say_cw": "C", "say_ccw": "C'",
                 "say_state": "S"}
TABLE_LEGEND = ("symbols per step: the human's move, then the robot's action; human: + ccw, - cw; "
                "robot: - rotate_cw, + rotate_ccw, C say_cw, C' say_ccw, S say_state")
TABLE_TERMINALS = {"goal1": "goal 1 (the door side)", "goal2": "goal 2", "done": "done"}
TABLE_SCRIPT = ("ccw",)  # the paper's sample runs: the human first pushes counter-clockwise
TOL = 1e-9


@dataclass(eq=False)
class TaskSpec:
    """A task resolved against its configuration: `states` the non-goal task states
    (declaration order; the line family's are its positions 1 .. positions-2, named
    `t1` ...), `goals` goal -> reward (in order), `move[s][m]` the next task state when
    both take mode m, `disagree[s][(human, robot)]` the next state when they differ
    (absent: the state stays)."""

    name: str
    family: str | None
    modes: tuple[str, ...]
    states: tuple[str, ...]
    start: str
    goals: dict
    actions: tuple[str, ...]       # the task action of each mode
    say: tuple[str, ...]           # the utterance of each mode's command
    say_state: str
    p_start: tuple[float, ...]
    move: dict
    disagree: dict

    @property
    def commands(self) -> tuple[str, ...]:
        return tuple(f"say_{m}" for m in self.modes)


# --- checking a [task] table ----------------------------------------------------

def _err(key: str, what: str) -> ConfigError:
    key, what = _cut(key, 100), _cut(what, 400)  # a key or a value quoted from the file: one short line
    return ConfigError(f"key 'task.{key}': {what}" if key else f"key 'task': {what}")


def _cut(text: str, n: int) -> str:
    return text if len(text) <= n else text[:n - 3] + "..."


def _too_long(key: str, v, limit: int, what: str) -> None:
    if isinstance(v, str) and len(v) > limit:
        raise _err(key, f"{what} of {len(v):,} characters, over the limit of {limit} ({v[:20]!r}...)")


def _name(key: str, v, what: str) -> str:
    _too_long(key, v, MAX_NAME, f"a {what} name")
    if not isinstance(v, str) or not NAME.fullmatch(v):
        raise _err(key, f"{v!r} is not a valid {what} name (a letter, then letters, digits or _)")
    return v


def _task_name(v) -> str:
    """The task's name: also `-` (`three-doors`), as people write names; it only appears as a
    value (the model's name, quoted in the XML and TOML that carry it), never as a token."""
    _too_long("name", v, MAX_NAME, "a task name")
    if not isinstance(v, str) or not TASK_NAME.fullmatch(v):
        raise _err("name", f"{v!r} is not a valid task name (a letter, then letters, digits, _ or -)")
    return v


def _table(key: str, v) -> dict:
    if not isinstance(v, dict):
        raise _err(key, f"expected a table, got {v!r}")
    return v


def _text(key: str, v) -> str:
    _too_long(key, v, MAX_SAY, "an utterance")
    if not isinstance(v, str) or not v.strip() or any(ord(c) < 32 for c in v):
        raise _err(key, f"expected one line of text, got {v!r}")
    return v


def _finite(key: str, v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise _err(key, f"{v!r} is not a finite number")
    return float(v)


def _modes(data) -> list[str]:
    modes = data.get("modes")
    if not isinstance(modes, list):
        raise _err("modes", f"expected a list of mode names, got {modes!r}")
    if len(modes) < 2:
        raise _err("modes", f"a task needs at least two modes, got {len(modes)}")
    for i, m in enumerate(modes):
        _name(f"modes[{i}]", m, "mode")
        if m == NONE:
            raise _err(f"modes[{i}]", f"{NONE!r} is reserved (an empty history slot)")
        if m in modes[:i]:
            raise _err(f"modes[{i}]", f"duplicate mode {m!r}")
        if m == "state":  # its command would be `say_state`, the state-conveying action's name
            raise _err(f"modes[{i}]", "'state' cannot be a mode: its command say_state would be the "
                                      "state-conveying action's name")
    return modes


def _per_mode(data, key: str, modes, default, check) -> dict:
    """A `{mode = value}` table: unknown modes are errors, missing modes take the default."""
    given = _table(key, data.get(key, {}))
    for m in given:
        if m not in modes:
            raise _err(f"{key}.{m}", f"{m!r} is not a mode (modes: {', '.join(modes)})")
    return {m: check(f"{key}.{m}", given[m]) if m in given else default(m) for m in modes}


def _names(data, modes) -> dict:
    """name, modes, actions, say, say_state: what every task has, with defaults."""
    out = {"name": _task_name(data.get("name", "task"))}
    out["modes"] = modes
    out["actions"] = _per_mode(data, "actions", modes, lambda m: f"do_{m}",
                               lambda k, v: _name(k, v, "action"))
    taken = {}
    for m, a in out["actions"].items():
        for other, b in taken.items():
            if a == b:
                raise _err(f"actions.{m}", f"duplicate action name {a!r} (mode {other!r} has it too)")
        if a == "say_state" or a in (f"say_{x}" for x in modes):
            raise _err(f"actions.{m}", f"{a!r} is the name of a verbal action")
        taken[m] = a
    out["say"] = _per_mode(data, "say", modes, lambda m: f"Let's go {m}.", _text)
    out["say_state"] = _text("say_state", data.get("say_state", SAY_STATE))
    return out


def check_task(data) -> dict:
    """A raw `[task]` table -> its normalised form (every default filled in), or a
    ConfigError naming the key."""
    data = _table("", data)
    for k in data:
        if k not in TASK_KEYS:
            raise _err(k, f"unknown key (known: {', '.join(TASK_KEYS)})")
    family = data.get("family")
    if family is not None:
        if family not in FAMILIES:
            raise _err("family", f"{family!r} is not a family (known: {', '.join(FAMILIES)})")
        for k in data:
            if k not in LINE_KEYS:
                raise _err(k, "the line family makes its states, start, goals and first move from the "
                              "configuration keys positions, start, reward_optimal, reward_suboptimal and "
                              "p_start_suboptimal")
        merged = {k: v for k, v in TABLE.items() if k not in data and not ("modes" in data and k in ("actions", "say"))}
        merged.update(data)
        modes = _modes(merged)
        if len(modes) != 2:
            raise _err("modes", f"the line family has two modes (toward the first state, toward the last), "
                                f"got {len(modes)}")
        return {"family": family, **_names(merged, modes)}
    modes = _modes(data)
    out = _names(data, modes)
    move = _table("move", data.get("move"))
    goals = _table("goals", data.get("goals"))
    if not goals:
        raise _err("goals", "a task needs at least one goal (a task state where the task ends)")
    if not move:
        raise _err("move", "no task states: give each non-goal state its moves, state = { mode = next state }")
    for g in goals:
        _name(f"goals.{g}", g, "state")
        if g == DONE:
            raise _err(f"goals.{g}", f"{DONE!r} is reserved (the absorbing state after a goal)")
    states = list(move) + list(goals)
    for s in move:
        _name(f"move.{s}", s, "state")
        if s == DONE:
            raise _err(f"move.{s}", f"{DONE!r} is reserved (the absorbing state after a goal)")
        if s in goals:
            raise _err(f"move.{s}", f"{s!r} is a goal: the task ends there, it has no moves")

    def known(key, target):
        if not isinstance(target, str) or target not in states:
            raise _err(key, f"unknown state {target!r} (states: {', '.join(states)})")
        return target

    out["move"] = {}
    for s, row in move.items():
        row = _table(f"move.{s}", row)
        for m in row:
            if m not in modes:
                raise _err(f"move.{s}.{m}", f"{m!r} is not a mode (modes: {', '.join(modes)})")
        for m in modes:
            if m not in row:
                raise _err(f"move.{s}", f"no move for mode {m!r} (every non-goal state needs one per mode)")
        out["move"][s] = {m: known(f"move.{s}.{m}", row[m]) for m in modes}
    out["disagree"] = {}
    for s, row in _table("disagree", data.get("disagree", {})).items():
        if s not in move:
            what = "a goal" if s in goals else "not a state"
            raise _err(f"disagree.{s}", f"{s!r} is {what}; disagree rules belong to non-goal states")
        rules = {}
        for pair, target in _table(f"disagree.{s}", row).items():
            h, sep, r = pair.partition(">")
            if not sep or h not in modes or r not in modes or h == r:
                raise _err(f"disagree.{s}.{pair}", f"expected \"human>robot\" with two different modes "
                                                   f"({', '.join(modes)})")
            rules[pair] = known(f"disagree.{s}.{pair}", target)
        out["disagree"][s] = rules
    start = data.get("start")
    if start not in move:
        what = "a goal" if start in goals else f"unknown state {start!r}"
        raise _err("start", f"{what}: the start must be a non-goal state ({', '.join(move)})")
    out["start"] = start
    out["goals"] = {g: _finite(f"goals.{g}", r) for g, r in goals.items()}
    out["p_start"] = _per_mode(data, "p_start", modes, lambda m: 0.0 if "p_start" in data else 1 / len(modes),
                               _probability)
    total = sum(out["p_start"].values())
    if abs(total - 1.0) > TOL:
        raise _err("p_start", f"sums to {total:.12g}, not 1")
    reach = _reachable(out)
    for g in goals:
        if g not in reach:
            raise _err(f"goals.{g}", f"goal {g!r} cannot be reached from the start {start!r} by any moves")
    return out


def _probability(key, v) -> float:
    p = _finite(key, v)
    if not 0.0 <= p <= 1.0:
        raise _err(key, f"{v!r} is not a probability")
    return p


def _reachable(t: dict) -> set:
    seen, todo = {t["start"]}, [t["start"]]
    while todo:
        s = todo.pop()
        for nxt in list(t["move"].get(s, {}).values()) + list(t["disagree"].get(s, {}).values()):
            if nxt not in seen:
                seen.add(nxt)
                if nxt in t["move"]:
                    todo.append(nxt)
    return seen


# --- resolving a task against its configuration -----------------------------------

def resolve(cfg: dict) -> TaskSpec:
    """The task of a validated configuration: its [task], or the table (a line family)."""
    t = cfg.get("task") or TABLE
    modes = tuple(t["modes"])
    names = (tuple(t["actions"][m] for m in modes), tuple(t["say"][m] for m in modes), t["say_state"])
    if t.get("family") == "line":
        n = cfg["positions"]
        line = ["goal1"] + list(range(1, n - 1)) + ["goal2"]
        move = {line[i]: {modes[0]: line[i - 1], modes[1]: line[i + 1]} for i in range(1, n - 1)}
        p = cfg["p_start_suboptimal"]
        return TaskSpec(t["name"], "line", modes, tuple(line[1:-1]), cfg["start"],
                        {"goal1": cfg["reward_optimal"], "goal2": cfg["reward_suboptimal"]}, *names,
                        (1.0 - p, p), move, {})
    disagree = {s: {tuple(pair.split(">")): target for pair, target in rules.items()}
                for s, rules in t["disagree"].items()}
    return TaskSpec(t["name"], None, modes, tuple(t["move"]), t["start"], dict(t["goals"]), *names,
                    tuple(t["p_start"][m] for m in modes), t["move"], disagree)


# --- writing a task back as TOML -------------------------------------------------

def to_toml(t: dict, value) -> str:
    """The normalised task as a `[task]` table (deterministic); `value` formats a TOML value."""
    def inline(d):
        return "{ " + ", ".join(f"{_key(k)} = {value(v)}" for k, v in d.items()) + " }"
    lines = ["[task]"]
    for k in ("name", "family", "modes", "start", "goals", "actions", "say", "say_state", "p_start"):
        if k in t:
            lines.append(f"{k} = {inline(t[k]) if isinstance(t[k], dict) else value(t[k])}")
    for k in ("move", "disagree"):
        rows = {s: r for s, r in t.get(k, {}).items() if r}
        if rows:
            lines.append(f"\n[task.{k}]")
            lines += [f"{_key(s)} = {inline(r)}" for s, r in rows.items()]
    return "\n".join(lines) + "\n"


def _key(k: str) -> str:
    return k if NAME.fullmatch(k) else '"' + k + '"'
