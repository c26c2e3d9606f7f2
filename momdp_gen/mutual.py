"""The mutual-adaptation MOMDP of any task (TASKS.md), n modes: observable states
x = (s, h, r, B) found by a breadth-first search from the start, the human model over
n modes, and the shared `Model`. The table is the task of the line family.

States are tuples of small integers: s the task state's index, h and r the last k modes
(-1 for `none`), B the flag. Goals and `done` come after the searched states, as
`-1 - g` and `-1 - len(goals)` while searching. The human's distribution over modes
depends only on (h, r, B), so it is computed once per distinct triple.
"""
from __future__ import annotations

from collections import Counter
from functools import cached_property

import numpy as np

from .config import uses_compliance
from .errors import ConfigError
from .model import Model, Var
from .table import (CONFIG_MARK, _joint, combine_factors, describe, level_name, max_states)
from .taskfile import DONE, NONE, resolve
from .config import to_toml

TASK, COMMAND, STATE = "task", "command", "say_state"


def majority(seq) -> int:
    """Most frequent entry >= 0 (a mode); a tie goes to the most recent tied entry; -1 if none."""
    entries = [m for m in seq if m >= 0]
    if not entries:
        return -1
    counts = Counter(entries)
    top = max(counts.values())
    for m in reversed(entries):
        if counts[m] == top:
            return m
    return -1  # unreachable


class MutualTask:
    """The observable states and the human model of a task's MOMDP for one configuration."""

    def __init__(self, cfg: dict):
        self.cfg = cfg
        self.task = t = resolve(cfg)
        self.n_m = len(t.modes)
        goals = list(t.goals)

        def code(name):
            return t.states.index(name) if name in t.states else -1 - goals.index(name)
        self.move = [[code(t.move[s][m]) for m in t.modes] for s in t.states]
        self.disagree = [{(t.modes.index(h), t.modes.index(r)): code(s2)
                          for (h, r), s2 in t.disagree.get(s, {}).items()} for s in t.states]
        self.start = t.states.index(t.start)
        # actions as (kind, mode), in TASKS.md's order, selected by the variant
        kinds = [(TASK, m) for m in range(self.n_m)]
        names = list(t.actions)
        if uses_compliance(cfg["variant"]):
            kinds += [(COMMAND, m) for m in range(self.n_m)]
            names += list(t.commands)
        if cfg["variant"] in ("state_conveying", "full"):
            kinds.append((STATE, -1))
            names.append("say_state")
        self.kinds, self.actions = tuple(kinds), tuple(names)
        self.levels = np.array(cfg["levels"])
        self.n_c = len(self.levels) if uses_compliance(cfg["variant"]) else 1
        self.alpha_of_y = np.repeat(self.levels, self.n_c)
        self.c_of_y = np.ones(len(self.levels)) if self.n_c == 1 else np.tile(self.levels, len(self.levels))
        self._dist: dict = {}

    @property
    def start_state(self):
        k = self.cfg["history"]
        return (self.start, (-1,) * k, (-1,) * k, 0)

    # --- the human model ------------------------------------------------------
    def distribution(self, h, r, b) -> np.ndarray:
        """P(human plays mode m | x, y) as (n_modes, n_y): MODEL.md's steps 1-5 over n modes."""
        key = (h, r, b)
        got = self._dist.get(key)
        if got is not None:
            return got
        n_y = len(self.alpha_of_y)
        p = np.zeros((self.n_m, n_y))
        if all(m < 0 for m in h):
            p[:] = np.array(self.task.p_start)[:, None]
        else:
            m_h = majority(h)
            if b == 1:
                m_o, weight = r[-1], self.c_of_y
            else:
                m_o, weight = majority(r), self.alpha_of_y
            if m_o < 0 or m_o == m_h:
                p[m_h] = 1.0
            else:  # P(play m_o) = weight, P(play m_h) = 1 - weight
                p[m_o] = weight
                p[m_h] = 1.0 - weight
        noise = self.cfg["noise"]
        if noise:
            p = (1.0 - noise) * p + noise / self.n_m
            if self.n_m == 2:  # as the table has always computed it, to the last bit
                p[0] = 1.0 - p[1]
        self._dist[key] = p
        return p

    def next_state(self, s, a: int, m: int):
        """The next observable state (a tuple, or a goal's code -1 - g) from x, action, human mode."""
        si, h, r, _ = s
        kind, mode = self.kinds[a]
        if kind == TASK:
            s2 = self.move[si][m] if m == mode else self.disagree[si].get((m, mode), si)
            entry, b2 = mode, 0
        elif kind == COMMAND:
            s2, entry, b2 = si, mode, 1
        else:
            s2, entry, b2 = si, r[-1], 0
        if s2 < 0:
            return s2
        return (s2, h[1:] + (m,), r[1:] + (entry,), b2)

    # --- the state search -------------------------------------------------------
    @cached_property
    def search(self):
        """Breadth-first from the start (actions in order, then modes in order): the states,
        and per state and action the list of (x2 code, mode) with positive probability."""
        start = self.start_state
        order, index = [start], {start: 0}
        edges = []
        n_a = len(self.actions)
        cap = max_states()
        most = cap // len(self.alpha_of_y)
        positive: dict = {}
        i = 0
        while i < len(order):
            s = order[i]
            i += 1
            key = (s[1], s[2], s[3])
            moves = positive.get(key)
            if moves is None:
                p = self.distribution(*key)
                moves = positive[key] = [m for m in range(self.n_m) if p[m].max() > 0]
            row = []
            for a in range(n_a):
                out = []
                for m in moves:
                    s2 = self.next_state(s, a, m)
                    if isinstance(s2, tuple):
                        j = index.get(s2)
                        if j is None:
                            j = index[s2] = len(order)
                            order.append(s2)
                            if len(order) > most:
                                raise self.too_large(cap)
                        out.append((j, m))
                    else:
                        out.append((s2, m))
                row.append(out)
            edges.append(row)
        return order, index, edges

    def too_large(self, cap: int) -> ConfigError:
        c, mb = self.cfg, cap * 1.3e-3
        size = f"{mb / 1000:.0f} GB" if mb >= 1000 else f"{mb:.0f} MB"
        where = (f"positions={c['positions']}" if self.task.family == "line"
                 else f"the task {self.task.name!r} ({len(self.task.states)} states, {self.n_m} modes)")
        lower = "history or positions" if self.task.family == "line" else "history or the task's states"
        return ConfigError(f"key 'history': history={c['history']} with {where} gives more "
                           f"than {cap:,} states (observable x hidden), over {size} to generate; lower {lower} "
                           f"(or raise MOMDP_MAX_STATES)")

    @cached_property
    def states(self) -> list:
        """Observable states: the searched tuples, then the goals' names and `done`."""
        return self.search[0] + list(self.task.goals) + [DONE]

    @cached_property
    def index(self) -> dict:
        return {s: i for i, s in enumerate(self.states)}

    def x_name(self, s) -> str:
        if isinstance(s, str):
            return s
        t = self.task
        si, h, r, b = s
        return (f"{t.states[si]}_h-{'-'.join(t.modes[m] if m >= 0 else NONE for m in h)}"
                f"_r-{'-'.join(t.modes[m] if m >= 0 else NONE for m in r)}_b{b}")

    # --- the hidden part ----------------------------------------------------------
    @cached_property
    def hidden_vars(self) -> tuple[Var, ...]:
        alpha = Var("alpha", tuple(level_name("a", v) for v in self.levels), "alpha_0", "alpha_1")
        if self.n_c == 1:
            return (alpha,)
        return (alpha, Var("compliance", tuple(level_name("c", v) for v in self.levels),
                           "compliance_0", "compliance_1"))

    @cached_property
    def factors(self) -> list[np.ndarray]:
        """Per hidden variable, P(v' | a, v) as (nA, n, n): identity but for say_state."""
        n = len(self.levels)
        mats = []
        for key in ["t_alpha"] + (["t_compliance"] if self.n_c > 1 else []):
            m = np.repeat(np.eye(n)[None], len(self.actions), axis=0)
            if "say_state" in self.actions and self.cfg.get(key) is not None:
                m[self.actions.index("say_state")] = np.array(self.cfg[key])
            mats.append(m)
        return mats

    @cached_property
    def hidden_joint(self) -> np.ndarray:
        return np.stack([_joint(self.factors, a) for a in range(len(self.actions))])

    # --- the model ------------------------------------------------------------------
    def x_factor(self) -> dict:
        """P(x' | a, x, y) as COO arrays, in state order, each (a, x, x2) with its y's."""
        order, _, edges = self.search
        n_s, n_g = len(order), len(self.task.goals)
        done = n_s + n_g
        n_a = len(self.actions)
        rows: list[np.ndarray] = []   # distinct P(move | y) rows
        row_of: dict = {}
        A, X, X2, R = [], [], [], []
        for xi, (s, per_action) in enumerate(zip(order, edges)):
            p = self.distribution(s[1], s[2], s[3])
            for a, out in enumerate(per_action):
                seen: dict = {}
                for code, m in out:
                    x2 = code if code >= 0 else n_s - 1 - code
                    key = (id(p), m)
                    rid = row_of.get(key)
                    if rid is None:
                        rid = row_of[key] = len(rows)
                        rows.append(p[m])
                    if x2 in seen:  # two moves reach the same x': one row, their sum
                        k = seen[x2]
                        rows.append(rows[R[k]] + rows[rid])
                        R[k] = len(rows) - 1
                        continue
                    seen[x2] = len(A)
                    A.append(a)
                    X.append(xi)
                    X2.append(x2)
                    R.append(rid)
        for xi in range(n_s, done + 1):  # goals and done: every action leads to done
            for a in range(n_a):
                A.append(a)
                X.append(xi)
                X2.append(done)
                R.append(-1)
        rows.append(np.ones(len(self.alpha_of_y)))
        table = np.array(rows)
        rid = np.array(R, dtype=np.int64)
        rid[rid < 0] = len(rows) - 1
        nz_row, nz_y = np.nonzero(table > 0)
        starts = np.searchsorted(nz_row, np.arange(len(rows)))
        counts = np.bincount(nz_row, minlength=len(rows))[rid]
        rep = np.repeat(np.arange(len(rid)), counts)
        offs = np.arange(len(rep)) - np.repeat(np.cumsum(counts) - counts, counts)
        k = starts[rid][rep] + offs
        heads = np.array([A, X, X2], dtype=np.int64)
        return {"a": heads[0][rep], "x": heads[1][rep], "y": nz_y[k], "x2": heads[2][rep],
                "p": table[nz_row[k], nz_y[k]]}

    def build_model(self) -> Model:
        cfg, t = self.cfg, self.task
        states = self.states
        n_x, n_y, actions = len(states), len(self.alpha_of_y), self.actions
        fx = self.x_factor()
        transitions = [combine_factors(fx, a, self.hidden_joint[a], n_y, n_x) for a in range(len(actions))]
        reward = np.zeros((len(actions), n_x, n_y))
        for ai, (kind, _) in enumerate(self.kinds):
            if kind != TASK:
                reward[ai] += cfg["verbal_cost"]
        n_s = len(self.search[0])
        for g, value in enumerate(t.goals.values()):
            reward[:, n_s + g, :] = value
        reward[:, n_x - 1, :] = 0.0
        prior = np.array(cfg["prior_alpha"])
        if self.n_c > 1:
            prior = np.outer(prior, np.array(cfg["prior_compliance"])).ravel()
        initial = np.zeros((n_x, n_y))
        initial[0] = prior  # the start is the search's first state
        x_var = Var("x", tuple(self.x_name(s) for s in states), "x_0", "x_1")
        return Model(
            x_vars=(x_var,), y_vars=self.hidden_vars,
            action_vars=(Var("action_robot", actions),), obs_vars=(),
            discount=cfg["discount"], initial=initial, transitions=transitions,
            reward=reward, name=f"{t.name}_{cfg['variant']}",
            reward_names=("reward_robot",),
            meta={"kind": "table" if cfg.get("task") is None else "task", "config": cfg,
                  "description": describe_task(cfg), "factors": {"x": fx, "y": self.factors}},
        )


def describe_task(cfg: dict) -> str:
    """The POMDPX Description: a sentence, then the configuration (its [task] included)."""
    if cfg.get("task") is None:
        return describe(cfg)
    t = cfg["task"]
    return (f"Mutual-adaptation MOMDP ({cfg['variant']}) of the task {t['name']!r} ({len(t['modes'])} modes: "
            f"{', '.join(t['modes'])}), after 'Planning with Verbal Communication for Human-Robot "
            f"Collaboration', generated by momdp-gen.\n{CONFIG_MARK}\n{to_toml(cfg)}")


def build_model(cfg: dict) -> Model:
    """The shared Model of a validated configuration's task (the table when it has none)."""
    return MutualTask(cfg).build_model()
