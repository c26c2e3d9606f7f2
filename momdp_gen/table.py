"""The table-carrying MOMDP of the paper, exactly as MODEL.md specifies it.

`TableTask` holds the observable states and the human model; `build_model`
turns it into the shared `Model`. The executor and the simulated humans use the
same `TableTask`, so the robot plans against exactly the human it is tested on.
"""
from __future__ import annotations

import tomllib
from collections import Counter
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .config import PAPER, to_toml, uses_compliance, validate
from .errors import ConfigError
from .model import Model, Transition, Var

CW, CCW, NONE = "cw", "ccw", "none"
MODES = (CW, CCW)
TERMINALS = ("goal1", "goal2", "done")
# Observable x hidden states beyond which a model is refused before it is built: about
# 1.3 kB each while generating (the 1.4M-state history=6 model takes 1.9 GB), and each
# step of history multiplies them by about four. MOMDP_MAX_STATES raises it.
from .limits import MAX_STATES  # noqa: E402  (the same cap applies to model files)
ACTIONS_BY_VARIANT = {
    "baseline": ("rotate_cw", "rotate_ccw"),
    "compliance": ("rotate_cw", "rotate_ccw", "say_cw", "say_ccw"),
    "state_conveying": ("rotate_cw", "rotate_ccw", "say_state"),
    "full": ("rotate_cw", "rotate_ccw", "say_cw", "say_ccw", "say_state"),
}
VERBAL = ("say_cw", "say_ccw", "say_state")
UTTERANCES = {
    "rotate_cw": "(rotates the table clockwise)",
    "rotate_ccw": "(rotates the table counter-clockwise)",
    "say_cw": "Let's rotate the table clockwise.",
    "say_ccw": "Let's rotate the table counter-clockwise.",
    "say_state": "I know the best way of doing the task.",
}


def majority(seq) -> str | None:
    """Most frequent non-`none` mode; a tie goes to the most recent tied entry."""
    entries = [m for m in seq if m != NONE]
    if not entries:
        return None
    counts = Counter(entries)
    top = max(counts.values())
    for m in reversed(entries):
        if counts[m] == top:
            return m
    return None  # unreachable


def level_name(prefix: str, level: float) -> str:
    """`a0_25` for alpha = 0.25: a token valid in POMDPX and Cassandra files."""
    return prefix + f"{level:g}".replace(".", "_").replace("-", "m")


def state_name(s) -> str:
    if isinstance(s, str):
        return s
    theta, h, r, b = s
    return f"t{theta}_h-{'-'.join(h)}_r-{'-'.join(r)}_b{b}"


def angle(cfg, theta: int) -> float:
    """Table angle in degrees: index 0 is -90, the last +90 (20 degrees apart by default)."""
    return -90.0 + 180.0 * theta / (cfg["positions"] - 1)


@dataclass
class TableTask:
    cfg: dict

    @cached_property
    def actions(self) -> tuple[str, ...]:
        return ACTIONS_BY_VARIANT[self.cfg["variant"]]

    @cached_property
    def levels(self) -> np.ndarray:
        return np.array(self.cfg["levels"])

    @cached_property
    def n_c(self) -> int:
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
    def start_state(self):
        k = self.cfg["history"]
        return (self.cfg["start"], (NONE,) * k, (NONE,) * k, 0)

    def p_ccw(self, s) -> np.ndarray:
        """P(human plays ccw | x = s, y) for every joint y (MODEL.md's human model)."""
        theta, h, r, b = s
        cfg = self.cfg
        n_y = len(self.alpha_of_y)
        if all(m == NONE for m in h):
            p = np.full(n_y, cfg["p_start_suboptimal"])
        else:
            m_h = majority(h)
            if b == 1:
                m_o, weight = r[-1], self.c_of_y
            else:
                m_o, weight = majority(r), self.alpha_of_y
            if m_o is None or m_o == m_h:
                p = np.full(n_y, 1.0 if m_h == CCW else 0.0)
            else:  # P(play m_o) = weight, P(play m_h) = 1 - weight
                p = weight if m_o == CCW else 1.0 - weight
        return (1.0 - cfg["noise"]) * p + cfg["noise"] * 0.5

    def step(self, s, action: str, human: str):
        """Next observable state from (x, robot action, human move)."""
        if isinstance(s, str):
            return "done"
        theta, h, r, _ = s
        if action in ("rotate_cw", "rotate_ccw"):
            mode = CW if action == "rotate_cw" else CCW
            if human == mode:
                theta += -1 if mode == CW else 1
            entry, b2 = mode, 0
        elif action in ("say_cw", "say_ccw"):
            entry, b2 = (CW if action == "say_cw" else CCW), 1
        else:  # say_state
            entry, b2 = r[-1], 0
        if theta == 0:
            return "goal1"
        if theta == self.cfg["positions"] - 1:
            return "goal2"
        return (theta, h[1:] + (human,), r[1:] + (entry,), b2)

    @cached_property
    def states(self) -> list:
        """Reachable observable states in breadth-first order, then the three terminals."""
        start = self.start_state
        order, seen, frontier = [start], {start}, [start]
        cap = max_states()
        most = cap // len(self.alpha_of_y)  # observable states
        while frontier:
            nxt = []
            for s in frontier:
                pc = self.p_ccw(s)
                moves = [m for m, p in ((CW, 1 - pc), (CCW, pc)) if p.max() > 0]
                for a in self.actions:
                    for m in moves:
                        s2 = self.step(s, a, m)
                        if not isinstance(s2, str) and s2 not in seen:
                            seen.add(s2)
                            order.append(s2)
                            nxt.append(s2)
                            if len(order) > most:
                                raise self.too_large(cap)
            frontier = nxt
        return order + list(TERMINALS)

    def too_large(self, cap: int) -> ConfigError:
        c, mb = self.cfg, cap * 1.3e-3
        size = f"{mb / 1000:.0f} GB" if mb >= 1000 else f"{mb:.0f} MB"
        return ConfigError(f"key 'history': history={c['history']} with positions={c['positions']} gives more "
                           f"than {cap:,} states (observable x hidden), over {size} to generate; lower history "
                           f"or positions (or raise MOMDP_MAX_STATES)")

    @cached_property
    def index(self) -> dict:
        return {s: i for i, s in enumerate(self.states)}

    @cached_property
    def hidden_vars(self) -> tuple[Var, ...]:
        alpha = Var("alpha", tuple(level_name("a", v) for v in self.levels), "alpha_0", "alpha_1")
        if self.n_c == 1:
            return (alpha,)
        comp = Var("compliance", tuple(level_name("c", v) for v in self.levels),
                   "compliance_0", "compliance_1")
        return (alpha, comp)

    def hidden_factor_matrices(self) -> list[np.ndarray]:
        """Per hidden variable, P(v' | a, v) as (nA, n, n): identity but for say_state."""
        return self._factors

    @cached_property
    def _factors(self) -> list[np.ndarray]:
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
        """P(y' | a, y) over joint hidden values, (nA, nY, nY)."""
        return np.stack([_joint(self._factors, a) for a in range(len(self.actions))])

    def redraw(self, action: int, ai: int, ci: int, rng) -> tuple[int, int]:
        """A simulated human's true levels after the robot's action: say_state draws them
        from t_alpha (and t_compliance); every other action keeps them."""
        if self.actions[action] != "say_state":
            return ai, ci
        ai = int(rng.choice(len(self.levels), p=self._factors[0][action][ai]))
        if self.n_c > 1:
            ci = int(rng.choice(len(self.levels), p=self._factors[1][action][ci]))
        return ai, ci


def _joint(mats: list[np.ndarray], a: int) -> np.ndarray:
    """P(y' | a, y) over joint hidden values: the kron of the factors, last varying fastest."""
    joint = np.ones((1, 1))
    for m in mats:
        joint = np.kron(joint, m[a])
    return joint


def max_states() -> int:
    """The size cap: MAX_STATES, or the MOMDP_MAX_STATES environment variable (limits.py)."""
    from .limits import max_states as cap
    return cap()


def build_model(cfg: dict) -> Model:
    """The shared Model of the table-carrying MOMDP for a validated configuration."""
    task = TableTask(cfg)
    states, index = task.states, task.index
    n_x, n_y, actions = len(states), len(task.alpha_of_y), task.actions
    # x' | x, y, a as COO (kept factored for the POMDPX writer): one row of P over y
    # per (a, x, x'), turned into arrays at once at the end
    heads, rows = [], []
    ones = np.ones(n_y)
    for xi, s in enumerate(states):
        if isinstance(s, str):
            for ai in range(len(actions)):
                heads.append((ai, xi, index["done"]))
                rows.append(ones)
            continue
        pc = task.p_ccw(s)
        moves = [(m, p) for m, p in ((CW, 1.0 - pc), (CCW, pc)) if p.max() > 0]
        for ai, a in enumerate(actions):
            dest: dict[int, np.ndarray] = {}
            for m, p in moves:
                x2 = index[task.step(s, a, m)]
                dest[x2] = dest[x2] + p if x2 in dest else p
            for x2, p in dest.items():
                heads.append((ai, xi, x2))
                rows.append(p)
    heads, rows = np.array(heads, dtype=np.int64), np.array(rows)
    r_idx, y_idx = np.nonzero(rows > 0)
    fx = {"a": heads[r_idx, 0], "x": heads[r_idx, 1], "y": y_idx, "x2": heads[r_idx, 2],
          "p": rows[r_idx, y_idx]}

    y_mats = task.hidden_factor_matrices()
    transitions = [combine_factors(fx, a, task.hidden_joint[a], n_y, n_x) for a in range(len(actions))]

    reward = np.zeros((len(actions), n_x, n_y))
    for ai, a in enumerate(actions):
        if a in VERBAL:
            reward[ai] += cfg["verbal_cost"]
    for name, value in (("goal1", cfg["reward_optimal"]), ("goal2", cfg["reward_suboptimal"]), ("done", 0.0)):
        reward[:, index[name], :] = value

    prior = np.array(cfg["prior_alpha"])
    if task.n_c > 1:
        prior = np.outer(prior, np.array(cfg["prior_compliance"])).ravel()
    initial = np.zeros((n_x, n_y))
    initial[index[task.start_state]] = prior

    x_var = Var("x", tuple(state_name(s) for s in states), "x_0", "x_1")
    return Model(
        x_vars=(x_var,), y_vars=task.hidden_vars,
        action_vars=(Var("action_robot", actions),), obs_vars=(),
        discount=cfg["discount"], initial=initial, transitions=transitions,
        reward=reward, name=f"table_{cfg['variant']}",
        reward_names=("reward_robot",),
        meta={"kind": "table", "config": cfg, "description": describe(cfg),
              "factors": {"x": fx, "y": y_mats}},
    )


CONFIG_MARK = "[momdp-gen configuration]"


def describe(cfg: dict) -> str:
    """The POMDPX Description: a sentence, then the configuration, so readers can restore it."""
    return (f"Table-carrying MOMDP ({cfg['variant']}) of 'Planning with Verbal Communication for "
            f"Human-Robot Collaboration', generated by momdp-gen.\n{CONFIG_MARK}\n{to_toml(cfg)}")


def config_from_description(text: str | None) -> dict | None:
    """The configuration embedded by `describe`, or None."""
    if not text or CONFIG_MARK not in text:
        return None
    try:
        data = tomllib.loads(text.split(CONFIG_MARK, 1)[1])
    except tomllib.TOMLDecodeError:
        return None
    cfg = dict(PAPER)
    cfg.update({k: v for k, v in data.items() if k in PAPER})
    cfg.setdefault("t_compliance", None)
    return validate(cfg)


def combine_factors(fx: dict, a: int, joint: np.ndarray, n_y: int, n_x: int) -> Transition:
    """Joint P(x', y' | x, y, a) = P(x' | x, y, a) * P(y' | a, y)."""
    sel = fx["a"] == a
    x, y, x2, p = fx["x"][sel], fx["y"][sel], fx["x2"][sel], fx["p"][sel]
    rows, cols = np.nonzero(joint)
    # for each entry (x, y, x2, p), one output per nonzero y2 of joint[y]
    starts = np.searchsorted(rows, np.arange(n_y))
    ends = np.searchsorted(rows, np.arange(n_y), side="right")
    counts = (ends - starts)[y]
    rep = np.repeat(np.arange(len(y)), counts)
    offs = np.arange(len(rep)) - np.repeat(np.cumsum(counts) - counts, counts)
    k = starts[y][rep] + offs
    return Transition.from_arrays(x[rep], y[rep], x2[rep], cols[k],
                                  p[rep] * joint[rows[k], cols[k]], n_y, n_x)
