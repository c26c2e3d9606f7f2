"""The task behind a generated model: its observable states, the robot's actions and
the human model (MODEL.md; ../shared/TASKS.md generalises it to n modes).

`Task` holds what every such task shares, written once: the reachable observable
states, the hidden part (alpha, compliance), the human's move distribution at
(x, y), the next x, a simulated human's step and the say_state redraw, and the
`Model` built from them. A task supplies only its own rules: its modes and actions,
its start, where a move leads, the rewards of its goals, and its words. The table
of the paper is `table.TableTask`; a task read from a task file (TASKS.md) is
another subclass of the same interface.

An observable state is `(s, h, r, B)` (s the task state, h and r the human's and
the robot's last modes, B the command flag) or the name of a terminal state.
"""
from __future__ import annotations

import gc
from abc import ABC, abstractmethod
from contextlib import contextmanager
from functools import cached_property

import numpy as np

from ..errors import ConfigError
from ..model import Factors, Model, Transition, Var, index_dtype
from ..runtime.limits import max_states, too_many_states
from .config import uses_compliance
from .human import draw, human_model, level_name
from .spec import DONE

ACTIONS_IN_CAP = 5  # the table's full variant; the cap shrinks for tasks with more actions


class Task(ABC):
    """A mutual-adaptation task under MODEL.md's human model. `cfg` is a validated
    configuration (variant, history, levels, priors, t_alpha, t_compliance, noise,
    discount, verbal_cost); the subclass adds its own keys."""

    def __init__(self, cfg: dict):
        self.cfg = cfg

    # --- what a task supplies -------------------------------------------------------
    name: str = "task"
    modes: tuple[str, ...]  # in declaration order; index = the mode's number
    actions: tuple[str, ...]  # robot actions, in the model's order
    verbal: frozenset[str]  # the verbal actions (commands and say_state): they cost verbal_cost
    goals: tuple[str, ...]  # terminal states a move can reach, before `done`

    @property
    @abstractmethod
    def start_state(self):
        """The observable state the team starts in."""

    @property
    @abstractmethod
    def p_start(self) -> np.ndarray:
        """The human's first move: a distribution over the modes."""

    @abstractmethod
    def step(self, s, action: str, mode: str):
        """The next observable state from (s, the robot's action, the human's mode)."""

    @abstractmethod
    def goal_reward(self, goal: str) -> float:
        """The reward in a goal state (any action)."""

    @abstractmethod
    def state_name(self, s) -> str:
        """A state's name in model files: a POMDPX and Cassandra token."""

    @abstractmethod
    def state_label(self, x: int) -> str:
        """A state in a person's words, for graphs and runs."""

    @abstractmethod
    def utterance(self, action: str) -> str:
        """What the robot says (a verbal action) or does (a task action)."""

    @abstractmethod
    def description(self) -> str:
        """The model file's description; a reader restores the task from it."""

    # --- the hidden part -----------------------------------------------------------------
    @property
    def best_goal(self) -> str:
        """The goal with the highest reward (the first of them on a tie): a study's target."""
        return max(self.goals, key=self.goal_reward)

    def goal_label(self, goal: str) -> str:
        """A goal in a person's words (column headers, charts)."""
        return goal

    def step_symbol(self, mode: str, action: str) -> str:
        """One step of a run, the human's mode then the robot's action, as `mode/action`."""
        return f"{mode}/{action}"

    def legend(self) -> str:
        """What `step_symbol`'s symbols mean."""
        return "symbols per step: the human's mode / the robot's action"

    def default_script(self) -> list[str]:
        """The human's first moves when a run names none: none (drawn from p_start)."""
        return []

    def terminal_word(self, name: str) -> str:
        """A terminal state in a policy-graph picture."""
        return self.goal_label(name)

    def policy_label(self, variant: str) -> str:
        """A policy of this task in a study's table: the task and the variant."""
        return f"{self.name} {variant}"

    def introduction(self) -> str:
        """What a person playing the human is told first."""
        goals = ", ".join(f"{g} ({self.goal_reward(g):g})" for g in self.goals)
        return (f"You and the robot do the task {self.name!r}. Your moves: {', '.join(self.modes)}. "
                f"It ends at a goal: {goals}.")

    @property
    def terminals(self) -> tuple[str, ...]:
        return self.goals + (DONE,)

    @cached_property
    def levels(self) -> np.ndarray:
        return np.array(self.cfg["levels"])

    @cached_property
    def n_c(self) -> int:
        """Compliance levels: 1 in the variants without commands (compliance is not modelled)."""
        return len(self.levels) if uses_compliance(self.cfg["variant"]) else 1

    @cached_property
    def alpha_of_y(self) -> np.ndarray:
        """alpha per joint hidden index (compliance varies fastest)."""
        return np.repeat(self.levels, self.n_c)

    @cached_property
    def c_of_y(self) -> np.ndarray:
        if self.n_c == 1:
            return np.ones(len(self.levels))  # unused: no command action exists
        return np.tile(self.levels, len(self.levels))

    @property
    def n_y(self) -> int:
        return len(self.alpha_of_y)

    def hidden_index(self, alpha: float, compliance: float = 1.0) -> int:
        """The joint hidden index of true values on the grid (compliance ignored without it)."""
        ai = self._level_index("alpha", alpha)
        ci = self._level_index("compliance", compliance) if self.n_c > 1 else 0
        return ai * self.n_c + ci

    def _level_index(self, what: str, value: float) -> int:
        i = int(np.argmin(np.abs(self.levels - value)))
        if abs(self.levels[i] - value) > 1e-9:
            raise ConfigError(f"{what}={value:g} is not one of the levels "
                              f"{', '.join(f'{v:g}' for v in self.levels)}")
        return i

    @cached_property
    def hidden_vars(self) -> tuple[Var, ...]:
        alpha = Var("alpha", tuple(level_name("a", v) for v in self.levels), "alpha_0", "alpha_1")
        if self.n_c == 1:
            return (alpha,)
        comp = Var("compliance", tuple(level_name("c", v) for v in self.levels),
                   "compliance_0", "compliance_1")
        return (alpha, comp)

    @cached_property
    def hidden_factors(self) -> list[np.ndarray]:
        """Per hidden variable, P(v' | a, v) as (nA, n, n): identity but for say_state."""
        n = len(self.levels)
        mats = []
        keys = ["t_alpha"] + (["t_compliance"] if self.n_c > 1 else [])
        for key in keys:
            m = np.repeat(np.eye(n)[None], len(self.actions), axis=0)
            if "say_state" in self.actions and self.cfg.get(key) is not None:
                m[self.actions.index("say_state")] = np.array(self.cfg[key])
            mats.append(m)
        return mats

    @cached_property
    def hidden_joint(self) -> np.ndarray:
        """P(y' | a, y) over joint hidden values, (nA, nY, nY): the kron of the factors."""
        out = []
        for a in range(len(self.actions)):
            joint = np.ones((1, 1))
            for m in self.hidden_factors:
                joint = np.kron(joint, m[a])
            out.append(joint)
        return np.stack(out)

    # --- the human model (MODEL.md) ------------------------------------------------------
    def mode_probs(self, s) -> np.ndarray:
        """P(human plays mode | x = s, y), (n_modes, nY): MODEL.md's human model. It depends
        on (h, r, B) only, so it is computed once per distinct triple (a few hundred even
        for 10^6 states); the array is shared, not to be written to."""
        key = (s[1], s[2], s[3])
        got = self._probs.get(key)
        if got is None:
            got = self._probs[key] = human_model(s[1], s[2], s[3], self.modes, self.p_start, self.alpha_of_y,
                                                 self.c_of_y, self.cfg["noise"])
        return got

    @cached_property
    def _probs(self) -> dict:
        return {}

    def move_distribution(self, x: int) -> np.ndarray:
        """P(mode | x, y) as (n_modes, nY), cached per x; zeros at a terminal state."""
        got = self._moves.get(x)
        if got is None:
            s = self.states[x]
            got = np.zeros((len(self.modes), self.n_y)) if isinstance(s, str) else self.mode_probs(s)
            self._moves[x] = got
        return got

    def next_x(self, x: int, action: int, mode: int) -> int:
        """The next observable state's index from x, the robot's action and the human's mode."""
        row = self._next.get(x)
        if row is None:
            s = self.states[x]
            # -1 for a move of no probability at x: it may lead outside the reachable states
            row = [[self.index.get(self.step(s, a, m), -1) for m in self.modes] for a in self.actions]
            self._next[x] = row
        return row[action][mode]

    def human_step(self, x: int, y: int, rng) -> int:
        """A simulated human's mode at (x, y), drawn with one `rng.random()` (see `draw`)."""
        return draw(self.move_distribution(x)[:, y], rng.random())

    def redraw(self, action: int, y: int, rng) -> int:
        """A simulated human's true hidden values after the robot's action: say_state draws
        alpha from t_alpha (and c from t_compliance); every other action keeps them."""
        if self.actions[action] != "say_state":
            return y
        ai, ci = divmod(y, self.n_c)
        ai = int(rng.choice(len(self.levels), p=self.hidden_factors[0][action][ai]))
        if self.n_c > 1:
            ci = int(rng.choice(len(self.levels), p=self.hidden_factors[1][action][ci]))
        return ai * self.n_c + ci

    def is_terminal(self, x: int) -> bool:
        return isinstance(self.states[x], str)

    @cached_property
    def _moves(self) -> dict:
        return {}

    @cached_property
    def _next(self) -> dict:
        return {}

    # --- the observable states -------------------------------------------------------------
    @cached_property
    def _search(self):
        """Breadth-first from the start (actions in declaration order, modes in theirs): the
        reachable non-terminal states, and per state and action its successors as (next
        state's index, or a terminal state's name; mode) for the modes of positive
        probability, kept for `build_model`."""
        start = self.start_state
        order, seen, succ = [start], {start: 0}, []
        cap = max_states()
        # observable states; a task of more than the table's five actions has more cells
        # per state (rewards, transitions), so the cap counts states x actions / 5
        most = cap * ACTIONS_IN_CAP // (self.n_y * max(ACTIONS_IN_CAP, len(self.actions)))
        live: dict = {}  # (h, r, B) -> the modes of positive probability
        i = 0
        while i < len(order):
            s = order[i]
            i += 1
            key = (s[1], s[2], s[3])
            moves = live.get(key)
            if moves is None:
                moves = live[key] = [(k, m) for k, (m, p) in enumerate(zip(self.modes, self.mode_probs(s)))
                                     if p.max() > 0]
            row = []
            for a in self.actions:
                out = []
                for k, m in moves:
                    s2 = self.step(s, a, m)
                    if not isinstance(s2, str):  # a terminal state stays a name until all are numbered
                        j = seen.get(s2)
                        if j is None:
                            j = seen[s2] = len(order)
                            order.append(s2)
                            if len(order) > most:
                                raise self.too_large(cap)
                        s2 = j
                    out.append((s2, k))
                row.append(out)
            succ.append(row)
        return order, succ

    @cached_property
    def states(self) -> list:
        """Reachable observable states in breadth-first order (actions in declaration order,
        modes in theirs), then the terminal states."""
        return self._search[0] + list(self.terminals)

    def too_large(self, cap: int) -> ConfigError:
        return ConfigError(f"key 'history': history={self.cfg['history']} gives more than {cap:,} states "
                           f"(observable x hidden), {too_many_states(cap)}; lower history "
                           f"(or raise MOMDP_MAX_STATES)")

    @cached_property
    def index(self) -> dict:
        return {s: i for i, s in enumerate(self.states)}

    # --- the model ------------------------------------------------------------------------
    def build_model(self) -> Model:
        """The shared Model of this task: x' from the human model and the move rule, y'
        from the hidden factors, rewards at the goals and for verbal actions."""
        with _no_gc():  # the search makes ~10^6 tuples, none cyclic: the collector only slows it
            states, index = self.states, self.index
            fx = self.x_factor()
        n_x, n_y, actions = len(states), self.n_y, self.actions
        transitions = [combine_factors(fx, a, self.hidden_joint[a], n_y, n_x) for a in range(len(actions))]
        del fx  # the model does not keep it: x_factor() makes it again for a writer (Factors.x_of)

        cfg = self.cfg
        reward = np.zeros((len(actions), n_x, n_y))
        for ai, a in enumerate(actions):
            if a in self.verbal:
                reward[ai] += cfg["verbal_cost"]
        for goal in self.goals:
            reward[:, index[goal], :] = self.goal_reward(goal)
        reward[:, index[DONE], :] = 0.0

        prior = np.array(cfg["prior_alpha"])
        if self.n_c > 1:
            prior = np.outer(prior, np.array(cfg["prior_compliance"])).ravel()
        initial = np.zeros((n_x, n_y))
        initial[index[self.start_state]] = prior

        x_var = Var("x", tuple(self.state_name(s) for s in states), "x_0", "x_1")
        return Model(
            x_vars=(x_var,), y_vars=self.hidden_vars,
            action_vars=(Var("action_robot", actions),), obs_vars=(),
            discount=cfg["discount"], initial=initial, transitions=transitions,
            reward=reward, name=f"{self.name}_{cfg['variant']}",
            reward_names=("reward_robot",),
            task=self, factors=Factors(x=None, y=self.hidden_factors))

    def x_factor(self) -> dict:
        """P(x' | a, x, y) as COO arrays: what build_model combines with the hidden factors,
        and the POMDPX writer writes (made again for it: the model does not hold them)."""
        with _no_gc():
            return self._x_factor()

    def _x_factor(self) -> dict:
        """Each (a, x, x') has a row of P over y; rows are the human model's, a few hundred
        distinct ones, so each (a, x, x') holds a row id and the arrays are expanded at once
        at the end."""
        order, succ = self._search
        index, n_a = self.index, len(self.actions)
        rows: list[np.ndarray] = []
        row_of: dict = {}
        heads, rid = [], []
        for xi, (s, per_action) in enumerate(zip(order, succ)):
            pm = self.mode_probs(s)
            for ai, out in enumerate(per_action):
                seen: dict = {}
                for s2, k in out:
                    x2 = index[s2] if isinstance(s2, str) else s2
                    r = row_of.get((id(pm), k))
                    if r is None:
                        r = row_of[(id(pm), k)] = len(rows)
                        rows.append(pm[k])
                    if x2 in seen:  # two moves reach the same x': one row, their sum
                        j = seen[x2]
                        rows.append(rows[rid[j]] + rows[r])
                        rid[j] = len(rows) - 1
                        continue
                    seen[x2] = len(heads)
                    heads.append((ai, xi, x2))
                    rid.append(r)
        rows.append(np.ones(self.n_y))  # terminal states: every action leads to done
        done = index[DONE]
        for xi in range(len(order), len(self.states)):
            for ai in range(n_a):
                heads.append((ai, xi, done))
                rid.append(len(rows) - 1)
        dt = index_dtype(max(len(self.states), n_a, self.n_y))  # int32: 24 bytes an entry, not 40
        table, rid = np.array(rows), np.array(rid, dtype=np.int64)
        heads = np.array(heads, dtype=dt).reshape(-1, 3)
        nz_row, nz_y = np.nonzero(table > 0)  # per row its y's, in order
        starts = np.searchsorted(nz_row, np.arange(len(rows)))
        counts = np.bincount(nz_row, minlength=len(rows))[rid]
        rep = np.repeat(np.arange(len(rid)), counts)
        k = starts[rid][rep]
        k += np.arange(len(rep))
        k -= np.repeat(np.cumsum(counts) - counts, counts)
        out = {"a": heads[rep, 0], "x": heads[rep, 1], "y": nz_y[k].astype(dt), "x2": heads[rep, 2]}
        del rep
        out["p"] = table[nz_row[k], nz_y[k]]
        return out

    def matches(self, model: Model) -> bool:
        """Whether a model read from a file is this task's (same states and actions)."""
        return len(self.states) == model.n_x and model.action_names == list(self.actions)


@contextmanager
def _no_gc():
    """The cyclic garbage collector paused (and restored as it was)."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def combine_factors(fx: dict, a: int, joint: np.ndarray, n_y: int, n_x: int) -> Transition:
    """Joint P(x', y' | x, y, a) = P(x' | x, y, a) * P(y' | a, y). Temporaries are let go
    as soon as they are used: the largest action's were the generator's peak."""
    sel = np.flatnonzero(fx["a"] == a)
    x, y, x2, p = fx["x"][sel], fx["y"][sel], fx["x2"][sel], fx["p"][sel]
    del sel
    rows, cols = np.nonzero(joint)
    if len(rows) == n_y and np.array_equal(rows, cols) and np.all(joint[rows, cols] == 1.0):
        return Transition.from_arrays(x, y, x2, y, p, n_y, n_x)  # y kept: each entry once, times 1
    # for each entry (x, y, x2, p), one output per nonzero y2 of joint[y]
    vals = joint[rows, cols]
    starts = np.searchsorted(rows, np.arange(n_y))
    ends = np.searchsorted(rows, np.arange(n_y), side="right")
    counts = (ends - starts)[y]
    rep = np.repeat(np.arange(len(y)), counts)
    k = np.arange(len(rep))  # k = starts[y][rep] + the output's place among its entry's
    k -= np.repeat(np.cumsum(counts) - counts, counts)
    del counts
    k += starts[y][rep]
    y2, w = cols[k], vals[k]
    del k
    w *= p[rep]
    x, y, x2 = x[rep], y[rep], x2[rep]
    del rep, p
    return Transition.from_arrays(x, y, x2, y2, w, n_y, n_x)
