"""Learning the priors and T_alpha from interaction logs (the paper's section on
model learning), with pandas.

Log format (CSV, one row per step): user, condition (action | verbal | state),
round, step, robot (an action name), human (a mode). Per (user, condition,
round) the steps are consecutive integers in file order. The names are the task's
(`Vocabulary`): the table's `rotate_cw`, `say_ccw`, `cw` ..., or a task file's.

Estimators, for the history-1 human model:
- a task-action disagreement at step t (robot rotates, human moved the other way)
  with a step t+1 is an adaptability opportunity; it is a switch when the human's
  move at t+1 is the robot's mode. alpha_u = switches / opportunities;
- a verbal command at step t that asks the human to change (their move at t was the
  other mode) with a step t+1 is a compliance opportunity; a switch when they then
  play the commanded mode. c_u = switches / opportunities;
- per user, all rounds of a condition are pooled; estimates are rounded to the
  nearest level (a tie goes to the lower level); users with no opportunity are
  left out and counted;
- prior_alpha: histogram of alpha_u over `action` users (over `state` round-1
  estimates when there are no `action` users); prior_compliance: over `verbal`
  users; t_alpha: from `state` users, round 1 estimate alpha, round 2 estimate
  alpha', rows pooled over |alpha_u - alpha| <= delta; a row with no user is the
  identity (no evidence of change), and is reported;
- t_compliance: likewise from `state` users whose rounds both hold command
  opportunities (round 1 c against round 2 c'), when there are any.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import pandas as pd

from .errors import ParseError
from .tasks.config import PAPER

COLUMNS = ("user", "condition", "round", "step", "robot", "human")
CONDITIONS = ("action", "verbal", "state")
MIXED_TRIES = 3  # disagreements before a probe of a mixed `state` round moves on


@dataclass(frozen=True)
class Vocabulary:
    """The names a task's logs use: its modes (the `human` column) and its robot actions
    (the `robot` column), each task action and command with the mode it stands for."""

    modes: tuple[str, ...]
    task: dict   # task action -> mode
    command: dict  # command -> mode

    @classmethod
    def of(cls, cfg: dict) -> "Vocabulary":
        """The vocabulary of a configuration's task (the table's without a [task])."""
        from .tasks.spec import resolve
        t = resolve(cfg)
        return cls(t.modes, dict(zip(t.actions, t.modes)), dict(zip(t.commands, t.modes)))

    @cached_property  # read on every simulated step
    def mode_of(self) -> dict:
        """Every robot action -> the mode it names (None for say_state)."""
        return {**self.task, **self.command, "say_state": None}


PAPER_VOCABULARY = Vocabulary.of(PAPER)  # the preset's task (the table): logs without a --task


@dataclass
class Learned:
    levels: list[float]
    prior_alpha: list[float] | None
    prior_compliance: list[float] | None
    t_alpha: list[list[float]] | None
    estimates: pd.DataFrame
    left_out: dict = field(default_factory=dict)
    empty_rows: list[int] = field(default_factory=list)
    t_compliance: list[list[float]] | None = None
    empty_rows_compliance: list[int] = field(default_factory=list)

    def to_toml(self) -> str:
        lines = ["# learned by momdp-gen learn", f"levels = {_list(self.levels)}"]
        if self.prior_alpha is not None:
            lines.append(f"prior_alpha = {_list(self.prior_alpha)}")
        if self.prior_compliance is not None:
            lines.append(f"prior_compliance = {_list(self.prior_compliance)}")
        for key in ("t_alpha", "t_compliance"):
            rows = getattr(self, key)
            if rows is not None:
                lines.append(f"{key} = [" + (",\n" + " " * (len(key) + 4)).join(_list(r) for r in rows) + "]")
        return "\n".join(lines) + "\n"


def _list(v) -> str:
    return "[" + ", ".join(repr(float(x)) for x in v) + "]"


def parse_levels(text: str, option: str = "--levels") -> list[float]:
    """`0,0.25,0.5` as a grid, checked as a configuration's levels are; errors name the option."""
    from .errors import InputError
    from .tasks.config import check_levels
    try:
        grid = [float(v) for v in text.split(",")]
    except ValueError:
        raise InputError(f"{option} {text!r}: expected comma-separated numbers") from None
    return check_levels(grid, f"{option} {text}")


MAX_FIELDS = 256  # a log row has 6 columns (and those a tool adds); a row of a million made pandas take 4 GB


def _check_widths(path) -> None:
    """Refuse a row far wider than a log before pandas builds a column for each field
    (called after check_input: the file exists and is within the size cap)."""
    with open(path, "rb") as fh:
        for ln, line in enumerate(fh, 1):
            n = line.count(b",") + 1
            if n > MAX_FIELDS:
                raise ParseError(path, ln, f"{n:,} fields: not a log (its rows have {len(COLUMNS)} columns; "
                                           f"at most {MAX_FIELDS} are read)")


def read_logs(path, vocabulary: Vocabulary = PAPER_VOCABULARY) -> pd.DataFrame:
    """Read and check a log in the task's names; errors name the CSV line (the header is line 1)."""
    from .runtime.limits import check_input
    path = Path(path)
    check_input(path)  # a regular file within the size cap
    _check_widths(path)
    try:
        df = pd.read_csv(path, dtype=str, keep_default_na=False, skipinitialspace=True)
    except FileNotFoundError:
        raise ParseError(path, None, "no such file") from None
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as e:
        raise ParseError(path, None, f"not a CSV log: {str(e).splitlines()[0]}") from None
    df.columns = [c.strip() for c in df.columns]
    for c in COLUMNS:
        if c not in df.columns:
            raise ParseError(path, 1, f"missing column {c!r} (a log has {', '.join(COLUMNS)})")
    from .runtime.csvsafe import unescape
    df = df[list(COLUMNS)].map(unescape)
    df.columns = list(COLUMNS)  # what runtime.csvsafe escaped (a user id "=x" is written "'=x")
    df["line"] = np.arange(len(df)) + 2

    def first_bad(mask, what):
        if mask.any():
            row = df[mask].iloc[0]
            raise ParseError(path, int(row["line"]), what(row))

    first_bad(~df["condition"].isin(CONDITIONS),
              lambda r: f"unknown condition {r['condition']!r} (action, verbal, state)")
    v = vocabulary
    first_bad(~df["robot"].isin(list(v.mode_of)),
              lambda r: f"unknown robot action {r['robot']!r} (the task's: {', '.join(v.mode_of)})")
    modes = ", ".join(v.modes[:-1]) + f" or {v.modes[-1]}"
    first_bad(~df["human"].isin(list(v.modes)), lambda r: f"human move {r['human']!r} is not {modes}")
    for col in ("round", "step"):
        num = pd.to_numeric(df[col], errors="coerce")
        first_bad(num.isna() | (num % 1 != 0), lambda r, c=col: f"{c} {r[c]!r} is not an integer")
        df[col] = num.astype(np.int64)
    keys = ["user", "condition", "round"]
    prev = df.groupby(keys, sort=False)["step"].shift(1)
    first_bad(prev.notna() & (df["step"] != prev + 1),
              lambda r: f"step {r['step']} of user {r['user']!r} (round {r['round']}) is out of order")
    n_cond = df.groupby(["user", "round"])["condition"].transform("nunique")
    if (n_cond > 1).any():
        bad = df[n_cond > 1]
        first = bad.groupby(["user", "round"])["condition"].transform("first")
        row = bad[bad["condition"] != first].iloc[0]
        raise ParseError(path, int(row["line"]), f"user {row['user']!r} is in two conditions in round {row['round']}")
    return df


def opportunities(df: pd.DataFrame, vocabulary: Vocabulary = PAPER_VOCABULARY) -> pd.DataFrame:
    """Per row: adaptability / compliance opportunity and switch flags."""
    keys = ["user", "condition", "round"]
    nxt = df.groupby(keys, sort=False)["human"].shift(-1)
    mode = df["robot"].map(vocabulary.mode_of)
    differs = mode.notna() & (df["human"] != mode)
    has_next = nxt.notna()
    out = df[keys].copy()
    out["a_opp"] = df["robot"].isin(list(vocabulary.task)) & differs & has_next
    out["c_opp"] = df["robot"].isin(list(vocabulary.command)) & differs & has_next
    switched = nxt == mode
    out["a_sw"] = out["a_opp"] & switched
    out["c_sw"] = out["c_opp"] & switched
    return out


def nearest(values, levels) -> np.ndarray:
    levels = np.asarray(levels)
    return levels[np.argmin(np.abs(np.asarray(values)[:, None] - levels[None, :]), axis=1)]


def histogram(values, levels) -> list[float] | None:
    if len(values) == 0:
        return None
    idx = np.argmin(np.abs(np.asarray(values)[:, None] - np.asarray(levels)[None, :]), axis=1)
    counts = np.bincount(idx, minlength=len(levels)).astype(float)
    return list(counts / counts.sum())


def transition(before: pd.DataFrame, after: pd.DataFrame, levels, delta: float):
    """Rows of a transition matrix: per level, the histogram of the users' round-2 levels
    over the users whose round-1 level lies within delta; a row with no user is the
    identity, and its index is returned among the empty rows."""
    both = before.merge(after, on="user", suffixes=("_1", "_2"))
    rows, empty = [], []
    for i, lv in enumerate(levels):
        near = both[np.abs(both["level_1"] - lv) <= delta + 1e-9]
        if len(near) == 0:
            empty.append(i)
            rows.append([1.0 if j == i else 0.0 for j in range(len(levels))])
        else:
            rows.append(histogram(near["level_2"].values, levels))
    return rows, empty


def learn(df: pd.DataFrame, levels=(0.0, 0.25, 0.5, 0.75, 1.0), delta: float = 0.25,
          vocabulary: Vocabulary = PAPER_VOCABULARY) -> Learned:
    levels = [float(v) for v in levels]
    ops = opportunities(df, vocabulary)
    sums = ops.groupby(["user", "condition", "round"], sort=True)[["a_opp", "a_sw", "c_opp", "c_sw"]].sum()
    est = []
    left = {}

    def per_user(cond, opp, sw, rounds=None, label=None):
        s = sums.xs(cond, level="condition")
        if rounds is not None:
            s = s[s.index.get_level_values("round").isin(rounds)]
        s = s.groupby(level="user")[[opp, sw]].sum()
        users_all = len(s)
        s = s[s[opp] > 0]
        left[label] = users_all - len(s)
        raw = (s[sw] / s[opp]).astype(float)
        return pd.DataFrame({"user": s.index, "estimate": label, "raw": raw.values,
                             "level": nearest(raw.values, levels) if len(raw) else raw.values,
                             "opportunities": s[opp].values})

    conds = set(df["condition"])
    parts = []
    if "action" in conds:
        parts.append(per_user("action", "a_opp", "a_sw", label="alpha"))
    if "verbal" in conds:
        parts.append(per_user("verbal", "c_opp", "c_sw", label="compliance"))
    t_alpha, empty, t_comp, empty_c = None, [], None, []
    if "state" in conds:
        rounds = sorted(set(df.loc[df["condition"] == "state", "round"]))
        if len(rounds) >= 2:
            r1 = per_user("state", "a_opp", "a_sw", [rounds[0]], label="alpha_round1")
            r2 = per_user("state", "a_opp", "a_sw", rounds[1:], label="alpha_round2")
            parts += [r1, r2]
            t_alpha, empty = transition(r1, r2, levels, delta)
            # commands in both rounds: the same procedure gives t_compliance (the paper's
            # future work); without any, the key is not written
            c1 = per_user("state", "c_opp", "c_sw", [rounds[0]], label="compliance_round1")
            c2 = per_user("state", "c_opp", "c_sw", rounds[1:], label="compliance_round2")
            if len(c1.merge(c2, on="user")):
                parts += [c1, c2]
                t_comp, empty_c = transition(c1, c2, levels, delta)
            else:
                left.pop("compliance_round1")
                left.pop("compliance_round2")
    est = pd.concat(parts, ignore_index=True) if parts else pd.DataFrame(
        columns=["user", "estimate", "raw", "level", "opportunities"])
    alpha_src = "alpha" if "action" in conds else "alpha_round1"
    prior_alpha = histogram(est.loc[est["estimate"] == alpha_src, "level"].values, levels)
    prior_c = histogram(est.loc[est["estimate"] == "compliance", "level"].values, levels)
    return Learned(levels, prior_alpha, prior_c, t_alpha, est, left, empty, t_comp, empty_c)


def report_paths(res: Learned, folder) -> list[Path]:
    """The files report_plots writes (known before learning, for the output checks)."""
    folder = Path(folder)
    return [folder / "histograms.png"] + [folder / f"{key}.png" for key in ("t_alpha", "t_compliance")
                                          if res is None or getattr(res, key) is not None]


def report_plots(res: Learned, folder, out=None) -> list[Path]:
    """Histograms of the per-user estimates and the T_alpha matrix, as the paper's figure;
    `out`: the command's atomic.Outputs, so that they are written with its other outputs."""
    from .runtime.plots import pyplot, save
    plt = pyplot()
    folder = Path(folder)
    paths = []
    est = res.estimates
    alpha_src = "alpha" if (est["estimate"] == "alpha").any() else "alpha_round1"
    fig, axes = plt.subplots(1, 2, figsize=(8.4, 3.4))
    for ax, (name, prior, key) in zip(axes, (("adaptability alpha", res.prior_alpha, alpha_src),
                                             ("compliance c", res.prior_compliance, "compliance"))):
        users = int((est["estimate"] == key).sum())
        ax.bar([f"{v:g}" for v in res.levels], prior if prior is not None else [0] * len(res.levels),
               color="#4c72b0")
        ax.set_title(f"{name}: {users} users" + ("" if prior is not None else " (no data)"), fontsize=10)
        ax.set_xlabel(f"estimated {name.split()[-1]} (nearest level)")
        ax.set_ylabel("share of users")
        ax.set_ylim(0, 1)
    fig.tight_layout()
    paths.append(folder / "histograms.png")
    save(fig, paths[-1], out=out)
    for key, name, what in (("t_alpha", "alpha", "T_alpha"), ("t_compliance", "compliance", "T_compliance")):
        rows = getattr(res, key)
        if rows is None:
            continue
        users = int((est["estimate"] == f"{name}_round2").sum())
        fig, ax = plt.subplots(figsize=(4.6, 3.8))
        image = ax.imshow(np.array(rows), cmap="Greys", vmin=0, vmax=1)
        ticks = [f"{v:g}" for v in res.levels]
        ax.set_xticks(range(len(ticks)), ticks)
        ax.set_yticks(range(len(ticks)), ticks)
        ax.set_xlabel(f"{name}' in round 2 (after say_state)")
        ax.set_ylabel(f"{name} in round 1")
        ax.set_title(f"{what} after say_state: {users} users", fontsize=10)
        for (i, j), v in np.ndenumerate(np.array(rows)):  # the numbers, readable on any shade
            ax.text(j, i, f"{v:.2f}", ha="center", va="center", fontsize=7,
                    color="white" if v > 0.5 else "black")
        fig.colorbar(image, ax=ax, fraction=0.046, pad=0.04).set_label(f"P({name}' | {name})")
        fig.tight_layout()
        paths.append(folder / f"{key}.png")
        save(fig, paths[-1], out=out)
    return paths


# --- simulated data collection --------------------------------------------------

def simulate_logs(n_users: int, prior_alpha, prior_compliance, t_alpha, levels, steps: int = 200,
                  seed: int = 0, conditions=CONDITIONS, p_start_suboptimal: float = 0.5,
                  noise: float = 0.0, vocabulary: Vocabulary = PAPER_VOCABULARY, p_start=None, t_compliance=None,
                  state_commands: bool = False) -> pd.DataFrame:
    """Logs of simulated humans (MODEL.md's human model, `task.human_model`, history 1)
    with a probing robot, in a task's names (`vocabulary`; the table's by default).

    The robot holds a mode until the human agrees, then takes the next mode, so every
    user meets many disagreements (the paper's study let the table reach a goal instead:
    fewer opportunities, noisier estimates). In `verbal` it meets every disagreement with
    a command instead of a task action; in `state`, round 2 opens with say_state, which
    redraws alpha from t_alpha (and c from t_compliance, when given). With
    `state_commands`, the robot in `state` insists by commands in every other probe, in
    both rounds, so that t_compliance can be learned; a probe there gives up after
    MIXED_TRIES disagreements, so that neither kind of insisting takes a whole round. The human's first move follows
    `p_start` (a distribution over the modes; for two modes, default: the second with
    probability `p_start_suboptimal`), as in the model. Users are spread over the
    conditions in turn."""
    from .runtime.limits import Budget
    from .tasks.human import draw, human_model
    from .tasks.spec import NONE

    # the rows, as Python lists then a DataFrame, before any is drawn (two rounds in `state`)
    Budget("collect").take(200 * n_users * steps * 2, f"{n_users:,} users x {steps:,} steps of logs")
    rng = np.random.default_rng(seed)
    levels = np.asarray(levels, dtype=float)
    t_alpha = np.asarray(t_alpha, dtype=float)
    t_comp = None if t_compliance is None else np.asarray(t_compliance, dtype=float)
    rows = {c: [] for c in COLUMNS}
    modes = vocabulary.modes
    act = {m: a for a, m in vocabulary.task.items()}
    say = {m: a for a, m in vocabulary.command.items()}
    if p_start is None:
        p_start = [1.0 - p_start_suboptimal, p_start_suboptimal]
    p_start = np.asarray(p_start, dtype=float)
    cache = {}

    def moves(h_prev, r_prev, b_prev, alpha, c):
        """P(mode) at a history-1 state for one human, cached per (state, alpha, c)."""
        key = (h_prev, r_prev, b_prev, alpha, c)
        got = cache.get(key)
        if got is None:
            got = tuple(float(v) for v in human_model((h_prev or NONE,), (r_prev or NONE,), int(b_prev),
                                                      modes, p_start, alpha, c, noise))
            cache[key] = got
        return got

    def redraw(value, matrix):
        return levels[rng.choice(len(levels), p=matrix[int(np.argmin(np.abs(levels - value)))])]

    mixed = state_commands and "state" in conditions

    def episode(user, cond, rnd, alpha, c, open_state=False):
        k, agreed, probe, tries = 0, False, 0, 0
        h_prev, r_prev, b_prev = None, None, False
        for t in range(1, steps + 1):
            if open_state and t == 1:
                action = "say_state"
            else:
                differs = h_prev is None or h_prev != modes[k]
                tries += differs
                if agreed or (mixed and cond == "state" and tries > MIXED_TRIES):
                    # probe again: the next mode (in mixed rounds, the other kind of insisting)
                    k, probe, tries = (k + 1) % len(modes), probe + 1, 0
                    differs = h_prev is None or h_prev != modes[k]
                # in `verbal` every disagreement (and the first step) is met by a command; in
                # mixed `state` rounds, every disagreement of every other probe
                command = differs and (cond == "verbal" or (mixed and cond == "state" and probe % 2 == 1))
                action = (say if command else act)[modes[k]]
            move = modes[draw(moves(h_prev, r_prev, b_prev, alpha, c), rng.random())]
            for col, v in zip(COLUMNS, (user, cond, rnd, t, action, move)):
                rows[col].append(v)
            if action == "say_state":
                alpha = redraw(alpha, t_alpha)
                if t_comp is not None:
                    c = redraw(c, t_comp)
                entry = r_prev
            else:
                entry = vocabulary.mode_of[action]
            agreed = action in vocabulary.task and move == entry
            h_prev, r_prev, b_prev = move, entry, action in vocabulary.command

    for u in range(n_users):
        cond = conditions[u % len(conditions)]
        alpha = levels[rng.choice(len(levels), p=prior_alpha)]
        c = levels[rng.choice(len(levels), p=prior_compliance)]
        user = f"u{u:05d}"
        episode(user, cond, 1, alpha, c)
        if cond == "state":
            episode(user, cond, 2, alpha, c, open_state=True)
    return pd.DataFrame(rows)


def write_logs(df: pd.DataFrame, path) -> None:
    from .runtime.atomic import write_text
    from .runtime.csvsafe import to_csv
    write_text(path, to_csv(df[list(COLUMNS)], index=False))  # read_logs undoes the escaping
