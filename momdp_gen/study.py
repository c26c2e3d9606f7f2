"""Simulated user studies and the figures of the paper (bar chart, sample run)."""
from __future__ import annotations

import math

import numpy as np

from .config import parse_toml, validate
from .errors import ConfigError
from .executor import Executor
from .simulate import task_of


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a rate k/n."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))


def population(model, spec: str):
    """The population's prior_alpha and prior_compliance: the model's, or a TOML file's."""
    cfg = task_of(model, "a study").cfg
    if spec == "prior":
        return np.array(cfg["prior_alpha"]), np.array(cfg["prior_compliance"])
    data = parse_toml(spec)
    priors = {k: data[k] for k in ("prior_alpha", "prior_compliance") if k in data}
    try:  # checked as the configuration's own priors are, at the model's levels
        cfg = validate(dict(cfg, **priors))
    except ConfigError as err:
        raise ConfigError(f"{spec}: {err}") from None
    return np.array(cfg["prior_alpha"]), np.array(cfg["prior_compliance"])


def run_study(model, policy, episodes: int, spec: str = "prior", seed: int = 0, label="policy",
              max_steps: int = 100) -> dict:
    if episodes < 1:
        raise ConfigError(f"episodes: {episodes}; a study needs at least one")
    task = task_of(model, "a study")
    pa, pc = population(model, spec)
    rng = np.random.default_rng(seed)
    ex = Executor(model, policy)
    verbal_ids = {i for i, a in enumerate(task.actions) if a in task.verbal}
    goal = task.index[task.goals[0]]  # the optimal goal
    n = len(task.levels)
    g = model.discount
    wins, returns, verbal = 0, [], 0
    for _ in range(episodes):
        ai = rng.choice(n, p=pa)
        ci = rng.choice(n, p=pc) if task.n_c > 1 else 0
        y = int(ai) * task.n_c + int(ci)
        ex.reset()
        ret = 0.0
        for t in range(max_steps):
            x = ex.x
            a = ex.act()
            ret += g ** t * model.reward[a, x, 0]
            if task.is_terminal(x):
                break
            mode = task.human_step(x, y, rng)
            if a in verbal_ids:
                verbal += 1
            y = task.redraw(a, y, rng)
            ex.observe(task.next_x(x, a, mode))
        wins += ex.x == goal
        returns.append(ret)
    return {"label": label, "episodes": episodes, "rate": wins / episodes,
            "interval": wilson(wins, episodes), "mean_return": float(np.mean(returns)),
            "verbal": verbal / episodes}


def bar_chart(rows, path, fmt: str = "png"):
    from .plots import pyplot, save
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5, 3.5))
    rates = [r["rate"] for r in rows]
    lo = [r["rate"] - r["interval"][0] for r in rows]
    hi = [r["interval"][1] - r["rate"] for r in rows]
    ax.bar([r["label"] for r in rows], rates, yerr=[lo, hi], capsize=4, color="#4c72b0")
    ax.set_ylabel("rate of humans at goal 1")
    ax.set_ylim(0, 1)
    fig.tight_layout()
    save(fig, path, fmt, dpi=120)


def sample_run_figure(model, steps, path, fmt: str = "png"):
    """Per step: the belief over alpha (and c) as columns, the human and robot moves."""
    from .plots import pyplot, save
    from .simulate import SYMBOL
    plt = pyplot()
    names = list(steps[0].belief) if steps else ["alpha"]
    levels = model.task.levels
    fig, axes = plt.subplots(len(names), 1, figsize=(max(4, 0.8 * len(steps) + 2), 1.6 * len(names) + 0.8),
                             squeeze=False)
    for ax, name in zip(axes[:, 0], names):
        grid = np.array([st.belief[name] for st in steps]).T
        ax.imshow(grid, aspect="auto", cmap="Greys", vmin=0, vmax=1, origin="lower")
        ax.set_yticks(range(len(levels)), [f"{v:g}" for v in levels])
        ax.set_ylabel(name)
        ax.set_xticks(range(len(steps)), ["" for _ in steps])
    ax = axes[-1, 0]
    ax.set_xticks(range(len(steps)),
                  [("+" if st.human == "ccw" else "-") + SYMBOL[st.action] for st in steps])
    ax.set_xlabel("human, robot per step")
    fig.tight_layout()
    save(fig, path, fmt, dpi=120)
