"""`momdp-run`: execute a policy online: simulated humans, a study, a person at the
terminal, or JSON lines for a robot controller."""
from __future__ import annotations

import json
import sys

import click
import numpy as np

from momdp_gen import io, outputs
from momdp_gen import policy as pol
from momdp_gen.errors import MomdpError

from .common import Commands, done, friendly, quiet_option, version_option


def _load(model_path, policy_path):
    m = io.load_model(model_path)
    p = pol.read(policy_path)
    p.check_against(m, policy_path)
    return m, p


@click.group(cls=Commands)
@version_option
def main():
    """Run a policy: simulate, study, interactive, serve, figure."""


@main.command()
@click.argument("model")
@click.argument("policy", type=click.Path())
@click.option("--hidden", default="alpha=0,compliance=1", show_default=True,
              help="True hidden values, e.g. alpha=0,compliance=1.")
@click.option("--after-say-state", default="", help="True values after a say_state (e.g. alpha=1); "
              "default: drawn from t_alpha / t_compliance.")
@click.option("--human-script", default="", help="The human's first moves, e.g. ccw,ccw.")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@click.option("--steps", type=click.IntRange(min=1), default=100, show_default=True, help="Step limit.")
@click.option("--lookahead", is_flag=True, help="One-step lookahead instead of the argmax vector.")
@click.option("--jsonl", is_flag=True, help="One JSON object per step.")
@quiet_option
@friendly
def simulate(model, policy, hidden, after_say_state, human_script, seed, steps, lookahead, jsonl):
    """Simulate one episode with a human of fixed true alpha and compliance."""
    from momdp_gen.simulate import LEGEND, humans, run_episode, symbols
    m, p = _load(model, policy)
    task, h, after, script = humans(m, "simulate", hidden, after_say_state, human_script)
    run = run_episode(m, p, h.get("alpha", 0.0), h.get("compliance", 1.0), script,
                      np.random.default_rng(seed), steps, after or None, lookahead)
    if jsonl:
        for st in run:
            click.echo(json.dumps(st.as_dict()))
        return
    names = list(run[0].belief) if run else []
    click.echo(f"{'step':>4}  {'angle':>6}  {'human':>5}  {'robot':<11} " +
               "  ".join(f"mean {n}" for n in names) + "  utterance")
    for st in run:
        means = "  ".join(f"{np.dot(task.levels, st.belief[n]):>{5 + len(n)}.3f}" for n in names)
        say = task.utterance(st.action) if st.action in task.verbal else ""
        click.echo(f"{st.step:>4}  {st.angle:>6.0f}  {st.human:>5}  {st.action:<11} {means}  {say}")
    end = run[-1].next_x if run else "start"
    click.echo(f"end: {end} after {len(run)} steps; {symbols(run)}")
    click.echo(LEGEND)


@main.command()
@click.argument("model")
@click.argument("policy", type=click.Path())
@click.option("--lookahead", is_flag=True)
@friendly
def serve(model, policy, lookahead):
    """JSON lines on stdin/stdout for a robot controller: reset, act, observe."""
    from momdp_gen.serve import Session, run
    m, p = _load(model, policy)
    run(Session(m, p, lookahead), sys.stdin.buffer, sys.stdout)


@main.command()
@click.argument("model")
@click.argument("policy", type=click.Path())
@friendly
def interactive(model, policy):
    """Play the human at the terminal: type cw or ccw each step."""
    from momdp_gen.executor import Executor
    from momdp_gen.simulate import task_of
    m, p = _load(model, policy)
    task = task_of(m, "interactive")
    ex = Executor(m, p)
    click.echo("You and the robot carry a table. Goal 1 (the robot faces the door) is at -90 degrees.")
    while not task.is_terminal(ex.x):
        a = ex.act()
        name = task.actions[a]
        click.echo(f"{task.state_label(ex.x)}.")
        move = click.prompt("your move", type=click.Choice([*task.modes, "quit"]))
        if move == "quit":
            return
        x2 = task.next_x(ex.x, a, task.modes.index(move))
        if name in task.verbal:
            click.echo(f'robot: "{task.utterance(name)}"')
        else:
            click.echo(f"robot: {task.utterance(name)}")
        ex.observe(x2)
    click.echo(f"the table reached {task.state_label(ex.x)}.")


@main.command()
@click.argument("models", nargs=-1, required=True)
@click.option("--policy", "policies", multiple=True, type=click.Path(),
              help="Policy for each model, in order (default: solve each with the embedded solver).")
@click.option("--episodes", type=click.IntRange(min=1), default=1000, show_default=True)
@click.option("--population", default="prior", show_default=True,
              help="`prior` (the model's priors) or a TOML file with prior_alpha, prior_compliance.")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@click.option("--png", type=click.Path(), help="Bar chart of the optimal-goal rates.")
@quiet_option
@friendly
def study(models, policies, episodes, population, seed, png):
    """A simulated user study: humans drawn from a population, per policy the goal-1 rate."""
    from momdp_gen import sarsop
    from momdp_gen.simulate import task_of
    from momdp_gen.study import bar_chart, run_study
    if policies and len(models) != len(policies):
        raise MomdpError(f"{len(models)} models but {len(policies)} --policy options")
    if png:
        fmt = outputs.format_for(png, None, FIGURE_EXTENSIONS, text=("svg",), default="svg", option=None)
        outputs.check([png], [*models, *policies, population])
    rows = []
    for k, mp in enumerate(models):
        m, p = _load(mp, policies[k]) if policies else (io.load_model(mp), None)
        task_of(m, "study")
        if p is None:
            click.echo(f"{mp}: solving with the embedded solver (give --policy to use your own)", err=True)
            p = sarsop.solve(m).policy
        rows.append(run_study(m, p, episodes, population, seed, label=m.task.cfg["variant"]))
    click.echo(f"{'policy':<16} {'episodes':>8} {'goal 1 rate':>12} {'95% interval':>18} "
               f"{'mean return':>12} {'verbal/ep':>10}")
    for r in rows:
        click.echo(f"{r['label']:<16} {r['episodes']:>8} {r['rate']:>12.3f} "
                   f"{'(%.3f, %.3f)' % tuple(r['interval']):>18} {r['mean_return']:>12.3f} {r['verbal']:>10.3f}")
    if png:
        bar_chart(rows, png, fmt)
        click.echo(f"{png}: bar chart written")


@main.command()
@click.option("--users", type=click.IntRange(min=1), default=300, show_default=True)
@click.option("--population", default="paper", show_default=True,
              help="`paper` or a TOML with prior_alpha, prior_compliance, t_alpha (and levels).")
@click.option("--steps", type=click.IntRange(min=1), default=200, show_default=True, help="Steps per round.")
@click.option("--conditions", default="action,verbal,state", show_default=True)
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@click.option("-o", "--output", required=True, type=click.Path())
@friendly
def collect(users, population, steps, conditions, seed, output):
    """Simulated data collection: interaction logs in `momdp-gen learn`'s format."""
    from momdp_gen import learn as ln
    from momdp_gen.config import build_config
    # the population is a configuration: its priors and t_alpha, checked as for `full`
    outputs.check([output], [population])
    cfg = build_config("paper", [] if population == "paper" else [population], variant="full")
    conds = tuple(c.strip() for c in conditions.split(",") if c.strip())
    for c in conds:
        if c not in ln.CONDITIONS:
            raise MomdpError(f"--conditions: unknown condition {c!r} (action, verbal, state)")
    df = ln.simulate_logs(users, cfg["prior_alpha"], cfg["prior_compliance"], cfg["t_alpha"], cfg["levels"],
                          steps, seed, conds, cfg["p_start_suboptimal"], cfg["noise"])
    ln.write_logs(df, output)
    done(output, f"{output}: {len(df)} rows, {users} simulated users")


@main.command()
@click.argument("model")
@click.argument("policy", type=click.Path())
@click.option("--hidden", default="alpha=0,compliance=1", show_default=True)
@click.option("--after-say-state", default="")
@click.option("--human-script", default="ccw")
@click.option("--seed", type=click.IntRange(min=0), default=0)
@click.option("-o", "--output", required=True, type=click.Path())
@quiet_option
@friendly
def figure(model, policy, hidden, after_say_state, human_script, seed, output):
    """The paper's figure of a sample run: beliefs over alpha and c and the moves (PNG)."""
    from momdp_gen.simulate import human_type, humans, run_episode
    from momdp_gen.study import sample_run_figure
    fmt = outputs.format_for(output, None, FIGURE_EXTENSIONS, text=("svg",), default="svg", option=None)
    outputs.check([output], [model, policy])
    m, p = _load(model, policy)
    task, h, after, script = humans(m, "figure", hidden, after_say_state, human_script)
    run = run_episode(m, p, h.get("alpha", 0.0), h.get("compliance", 1.0), script,
                      np.random.default_rng(seed), 100, after or None)
    shown = {"alpha": h.get("alpha", 0.0)}
    if task.n_c > 1:  # a model without commands has no compliance to name
        shown["compliance"] = h.get("compliance", 1.0)
    sample_run_figure(m, run, output, fmt, human_type(shown, script) + (
        ", after say_state " + ", ".join(f"{k} {v:g}" for k, v in after.items()) if after else ""))
    done(output, f"{output}: {fmt}, {len(run)} steps")


FIGURE_EXTENSIONS = {".png": "png", ".svg": "svg"}


if __name__ == "__main__":
    sys.exit(main())
