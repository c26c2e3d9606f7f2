"""Learning the priors and T_alpha from interaction logs (the paper's section on
model learning), with pandas.

Log format (CSV, one row per step): user, condition (action | verbal | state),
round, step, robot (an action name), human (cw | ccw). Per (user, condition,
round) the steps are consecutive integers in file order.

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
  identity (no evidence of change), and is reported.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from .errors import ParseError

COLUMNS = ("user", "condition", "round", "step", "robot", "human")
CONDITIONS = ("action", "verbal", "state")
MODE = {"rotate_cw": "cw", "rotate_ccw": "ccw", "say_cw": "cw", "say_ccw": "ccw", "say_state": None}
TASK = {"rotate_cw", "rotate_ccw"}
COMMAND = {"say_cw", "say_ccw"}


@dataclass
class Learned:
    levels: list[float]
    prior_alpha: list[float] | None
    prior_compliance: list[float] | None
    t_alpha: list[list[float]] | None
    estimates: pd.DataFrame
    left_out: dict = field(default_factory=dict)
    empty_rows: list[int] = field(default_factory=list)

    def to_toml(self) -> str:
        lines = ["# learned by momdp-gen learn", f"levels = {_list(self.levels)}"]
        if self.prior_alpha is not None:
            lines.append(f"prior_alpha = {_list(self.prior_alpha)}")
        if self.prior_compliance is not None:
            lines.append(f"prior_compliance = {_list(self.prior_compliance)}")
        if self.t_alpha is not None:
            lines.append("t_alpha = [" + ",\n           ".join(_list(r) for r in self.t_alpha) + "]")
        return "\n".join(lines) + "\n"


def _list(v) -> str:
    return "[" + ", ".join(repr(float(x)) for x in v) + "]"


def parse_levels(text: str, option: str = "--levels") -> list[float]:
    """`0,0.25,0.5` as a grid, checked as a configuration's levels are; errors name the option."""
    from .config import check_levels
    from .errors import InputError
    try:
        grid = [float(v) for v in text.split(",")]
    except ValueError:
        raise InputError(f"{option} {text!r}: expected comma-separated numbers") from None
    return check_levels(grid, f"{option} {text}")


def read_logs(path) -> pd.DataFrame:
    """Read and check a log; errors name the CSV line (the header is line 1)."""
    path = Path(path)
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
    df = df[list(COLUMNS)].copy()
    df["line"] = np.arange(len(df)) + 2

    def first_bad(mask, what):
        if mask.any():
            row = df[mask].iloc[0]
            raise ParseError(path, int(row["line"]), what(row))

    first_bad(~df["condition"].isin(CONDITIONS),
              lambda r: f"unknown condition {r['condition']!r} (action, verbal, state)")
    first_bad(~df["robot"].isin(list(MODE)), lambda r: f"unknown robot action {r['robot']!r}")
    first_bad(~df["human"].isin(["cw", "ccw"]), lambda r: f"human move {r['human']!r} is not cw or ccw")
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


def opportunities(df: pd.DataFrame) -> pd.DataFrame:
    """Per row: adaptability / compliance opportunity and switch flags."""
    keys = ["user", "condition", "round"]
    nxt = df.groupby(keys, sort=False)["human"].shift(-1)
    mode = df["robot"].map(MODE)
    differs = mode.notna() & (df["human"] != mode)
    has_next = nxt.notna()
    out = df[keys].copy()
    out["a_opp"] = df["robot"].isin(TASK) & differs & has_next
    out["c_opp"] = df["robot"].isin(COMMAND) & differs & has_next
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


def learn(df: pd.DataFrame, levels=(0.0, 0.25, 0.5, 0.75, 1.0), delta: float = 0.25) -> Learned:
    levels = [float(v) for v in levels]
    ops = opportunities(df)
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
    t_alpha, empty = None, []
    if "state" in conds:
        rounds = sorted(set(df.loc[df["condition"] == "state", "round"]))
        if len(rounds) >= 2:
            r1 = per_user("state", "a_opp", "a_sw", [rounds[0]], label="alpha_round1")
            r2 = per_user("state", "a_opp", "a_sw", rounds[1:], label="alpha_round2")
            parts += [r1, r2]
            both = r1.merge(r2, on="user", suffixes=("_1", "_2"))
            t_alpha = []
            for i, lv in enumerate(levels):
                near = both[np.abs(both["level_1"] - lv) <= delta + 1e-9]
                if len(near) == 0:
                    empty.append(i)
                    t_alpha.append([1.0 if j == i else 0.0 for j in range(len(levels))])
                else:
                    t_alpha.append(histogram(near["level_2"].values, levels))
    est = pd.concat(parts, ignore_index=True) if parts else pd.DataFrame(
        columns=["user", "estimate", "raw", "level", "opportunities"])
    alpha_src = "alpha" if "action" in conds else "alpha_round1"
    prior_alpha = histogram(est.loc[est["estimate"] == alpha_src, "level"].values, levels)
    prior_c = histogram(est.loc[est["estimate"] == "compliance", "level"].values, levels)
    return Learned(levels, prior_alpha, prior_c, t_alpha, est, left, empty)


def report_paths(res: Learned, folder) -> list[Path]:
    """The files report_plots writes (known before learning, for the output checks)."""
    folder = Path(folder)
    return [folder / "histograms.png"] + ([folder / "t_alpha.png"] if res is None or res.t_alpha is not None else [])


def report_plots(res: Learned, folder, out=None) -> list[Path]:
    """Histograms of the per-user estimates and the T_alpha matrix, as the paper's figure;
    `out`: the command's atomic.Outputs, so that they are written with its other outputs."""
    from .plots import pyplot, save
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
    if res.t_alpha is not None:
        users = int((est["estimate"] == "alpha_round2").sum())
        fig, ax = plt.subplots(figsize=(4.6, 3.8))
        image = ax.imshow(np.array(res.t_alpha), cmap="Greys", vmin=0, vmax=1)
        ticks = [f"{v:g}" for v in res.levels]
        ax.set_xticks(range(len(ticks)), ticks)
        ax.set_yticks(range(len(ticks)), ticks)
        ax.set_xlabel("alpha' in round 2 (after say_state)")
        ax.set_ylabel("alpha in round 1")
        ax.set_title(f"T_alpha after say_state: {users} users", fontsize=10)
        for (i, j), v in np.ndenumerate(np.array(res.t_alpha)):  # the numbers, readable on any shade
            ax.text(j, i, f"{v:.2f}", ha="center", va="center", fontsize=7,
                    color="white" if v > 0.5 else "black")
        fig.colorbar(image, ax=ax, fraction=0.046, pad=0.04).set_label("P(alpha' | alpha)")
        fig.tight_layout()
        paths.append(folder / "t_alpha.png")
        save(fig, paths[-1], out=out)
    return paths


# --- simulated data collection --------------------------------------------------

def simulate_logs(n_users: int, prior_alpha, prior_compliance, t_alpha, levels, steps: int = 200,
                  seed: int = 0, conditions=CONDITIONS, p_start_suboptimal: float = 0.5,
                  noise: float = 0.0) -> pd.DataFrame:
    """Logs of simulated humans (MODEL.md's human model, `task.human_model`, history 1)
    with a probing robot.

    The robot holds a mode until the human agrees, then takes the other mode, so every
    user meets many disagreements (the paper's study let the table reach a goal instead:
    fewer opportunities, noisier estimates). In `verbal` it meets every disagreement with
    a command instead of a task action; in `state`, round 2 opens with say_state, which
    redraws alpha from t_alpha. The human's first move is ccw with probability
    `p_start_suboptimal`, as in the model. Users are spread over the conditions in turn."""
    from .task import NONE, draw, human_model
    rng = np.random.default_rng(seed)
    levels = np.asarray(levels, dtype=float)
    t_alpha = np.asarray(t_alpha, dtype=float)
    rows = {c: [] for c in COLUMNS}
    modes = ("cw", "ccw")
    p_start = np.array([1.0 - p_start_suboptimal, p_start_suboptimal])
    cache = {}

    def moves(h_prev, r_prev, b_prev, alpha, c):
        """P(cw), P(ccw) at a history-1 state for one human: 18 states per type, cached."""
        key = (h_prev, r_prev, b_prev, alpha, c)
        got = cache.get(key)
        if got is None:
            got = human_model((h_prev or NONE,), (r_prev or NONE,), int(b_prev), modes, p_start,
                              alpha, c, noise)
            cache[key] = got
        return got

    def episode(user, cond, rnd, alpha, c, open_state=False):
        mode, agreed = "cw", False
        h_prev, r_prev, b_prev = None, None, False
        for t in range(1, steps + 1):
            if open_state and t == 1:
                action = "say_state"
            else:
                if agreed:  # probe again: take the other mode
                    mode = "ccw" if mode == "cw" else "cw"
                # in `verbal` every disagreement (and the first step) is met by a command
                command = cond == "verbal" and (h_prev is None or h_prev != mode)
                action = ("say_" if command else "rotate_") + mode
            move = modes[draw(moves(h_prev, r_prev, b_prev, alpha, c), rng.random())]
            for col, v in zip(COLUMNS, (user, cond, rnd, t, action, move)):
                rows[col].append(v)
            if action == "say_state":
                alpha = levels[rng.choice(len(levels), p=t_alpha[int(np.argmin(np.abs(levels - alpha)))])]
                entry = r_prev
            else:
                entry = MODE[action]
            agreed = action in TASK and move == entry
            h_prev, r_prev, b_prev = move, entry, action in COMMAND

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
    from .atomic import write_text
    write_text(path, df[list(COLUMNS)].to_csv(index=False))
