"""Simulated user studies and the figures of the paper (bar chart, sample run)."""
from __future__ import annotations

import math

import numpy as np

from ..errors import ConfigError
from ..tasks.config import parse_toml, validate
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
    """A simulated population on the model itself, through the simulation core `evaluate`
    uses (`batch`): each human's type (alpha, c) drawn from the population, the robot
    starting from the model's prior; per policy the rate of the best goal, the mean
    discounted return and the verbal actions per episode."""
    if episodes < 1:
        raise ConfigError(f"episodes: {episodes}; a study needs at least one")
    task = task_of(model, "a study")
    pa, pc = population(model, spec)
    px = model.initial.sum(axis=1)
    types = np.outer(pa, pc if task.n_c > 1 else [1.0]).ravel()  # y = alpha index * n_c + c index
    start = px[:, None] * types[None, :]
    verbal = [i for i, a in enumerate(task.actions) if a in task.verbal]
    goal = task.index[task.best_goal]
    from ..runtime.progress import bar
    from .evaluate import chunks, run_job
    parts = []
    for c, n in bar(chunks(episodes), desc=f"study {label}", unit=" chunks"):
        parts.append(run_job(model, policy, False, seed, c, n, max_steps, stop_x=sorted(model.terminal_states()),
                             start=start, count=verbal)["episodes"])
    wins = int(sum(int(np.sum(p.last_x == goal)) for p in parts))
    return {"label": label, "goal": task.goal_label(task.best_goal), "episodes": episodes, "rate": wins / episodes,
            "interval": wilson(wins, episodes),
            "mean_return": float(np.mean(np.concatenate([p.discounted for p in parts]))),
            "verbal": sum(int(p.counted.sum()) for p in parts) / episodes}


def goal_header(rows) -> str:
    """The goal the rates are of: the best goal of the rows' tasks, when they share one."""
    goals = {r["goal"] for r in rows}
    return goals.pop() if len(goals) == 1 else "the best goal"


def bar_chart(rows, path, fmt: str = "png"):
    from ..runtime.plots import pyplot, save
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5, 3.5))
    rates = [r["rate"] for r in rows]
    lo = [r["rate"] - r["interval"][0] for r in rows]
    hi = [r["interval"][1] - r["rate"] for r in rows]
    ax.bar([r["label"] for r in rows], rates, yerr=[lo, hi], capsize=4, color="#4c72b0")
    ax.set_ylabel(f"rate of humans at {goal_header(rows)}")
    ax.set_ylim(0, 1)
    fig.tight_layout()
    save(fig, path, fmt, dpi=120)


def sample_run_figure(model, steps, path, fmt: str = "png", human: str = ""):
    """The paper's figure of a sample run: per step the belief over alpha (and c) as a
    column of grey cells, a colour scale, the step numbers, and the step symbols
    (the human's move, the robot's action) explained under the plot."""
    from ..runtime.plots import pyplot, save
    plt = pyplot()
    names = list(steps[0].belief) if steps else ["alpha"]
    levels = model.task.levels
    n = max(1, len(steps))
    ticks = [model.task.step_symbol(st.human, st.action).replace("/", "\n") for st in steps]  # a task's names: mode over action
    per_step = max([0.55] + [0.075 * len(line) for t in ticks for line in t.split("\n")])
    fig, axes = plt.subplots(len(names), 1, figsize=(max(6.5, per_step * n + 2.5), 1.7 * len(names) + 1.7),
                             squeeze=False)
    image = None
    for ax, name in zip(axes[:, 0], names):
        grid = np.array([st.belief[name] for st in steps]).T if steps else np.zeros((len(levels), 1))
        image = ax.imshow(grid, aspect="auto", cmap="Greys", vmin=0, vmax=1, origin="lower",
                          extent=(0.5, n + 0.5, -0.5, len(levels) - 0.5))
        ax.set_yticks(range(len(levels)), [f"{v:g}" for v in levels])
        ax.set_ylabel(f"belief over\n{name}")
        ax.set_xticks(range(1, n + 1), [str(st.step) for st in steps] if steps else [""])
        ax.tick_params(axis="x", labelsize=8)
    ax = axes[-1, 0]
    ax.set_xticks(range(1, n + 1), [f"{st.step}\n{t}" for st, t in zip(steps, ticks)] if steps else [""])
    ax.set_xlabel("step, and its symbols (the human's move, the robot's action)")
    cbar = fig.colorbar(image, ax=axes[:, 0].tolist(), fraction=0.04, pad=0.02)
    cbar.set_label("probability")
    end = steps[-1].next_x if steps else "start"
    end = model.task.goal_label(end)
    fig.suptitle(f"sample run, human {human}: {end} after {len(steps)} steps" if human else
                 f"sample run: {end} after {len(steps)} steps", fontsize=10)
    text = model.task.legend().replace("; human:", ";\nhuman:")
    fig.text(0.01, 0.01, text, fontsize=7.5, ha="left", va="bottom", color="#333333")
    fig.subplots_adjust(left=0.14, right=0.86, top=0.86, bottom=0.36 if len(names) == 1 else 0.24, hspace=0.25)
    save(fig, path, fmt, dpi=120)
