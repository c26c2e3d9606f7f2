"""`momdp-run`: execute a policy online: simulated humans, a study, a person at the
terminal, or JSON lines for a robot controller."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from momdp_gen.errors import MomdpError
from momdp_gen.load import load_model
from momdp_gen.runtime import outputs
from momdp_gen.runtime.threads import one_blas_thread

from .common import Commands, done, friendly, quiet_option, version_option


def _load(model_path, policy_path):
    """The model and its policy: APPL's, pomdp-solve's .alpha or .pg, or ZMDP's."""
    m, (p,) = _load_all(model_path, [policy_path])
    return m, p


def _load_all(model_path, policy_paths):
    """The model and each policy read for it (any solver's format)."""
    from momdp_gen.formats.policy import imported as policy_import
    m = load_model(model_path)
    return m, [policy_import.load(p, m).policy for p in policy_paths]


def _ask_move(modes) -> str:
    """A move at the terminal: a mode or quit, in any case and with spaces around; the end
    of input (Ctrl-D, a closed pipe) is quit, as in any shell."""
    choices = [*modes, "quit"]
    while True:
        try:
            text = input(f"your move ({', '.join(choices)}): ")
        except EOFError:
            click.echo("")
            return "quit"
        move = text.strip().lower()
        if move in choices:
            return move
        if move in ("q", "exit"):
            return "quit"
        shown = text.strip() if len(text.strip()) <= 40 else text.strip()[:40] + "..."
        click.echo(f"{shown!r} is not a move: type {', '.join(choices)}", err=True)


@click.group(cls=Commands)
@version_option
def main():
    """Run a policy: simulate, evaluate, study, interactive, serve, figure."""


@main.command()
@click.argument("model")
@click.argument("policy", type=click.Path())
@click.option("--hidden", default="alpha=0,compliance=1", show_default=True,
              help="True hidden values, e.g. alpha=0,compliance=1 (task models).")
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
    """Simulate one episode: on a task model with a human of fixed true alpha and
    compliance; on any other model from a start drawn from its initial belief."""
    one_blas_thread()
    import numpy as np

    from momdp_gen.online.simulate import episode_table, first_moves, model_table, parse_hidden, run_episode, run_model
    m, p = _load(model, policy)
    task = m.task
    if task is None:
        rows = run_model(m, p, steps, seed, lookahead)
        click.echo("\n".join(json.dumps(r) for r in rows) if jsonl else model_table(m, rows))
        return
    h = parse_hidden(hidden, "--hidden")
    script = first_moves(task, human_script)
    run = run_episode(m, p, h.get("alpha", 0.0), h.get("compliance", 1.0), script,
                      np.random.default_rng(seed), steps, parse_hidden(after_say_state, "--after-say-state") or None,
                      lookahead)
    if jsonl:
        for st in run:
            click.echo(json.dumps(st.as_dict()))
        return
    click.echo(episode_table(m, run))


@main.command()
@click.argument("model")
@click.argument("policies", nargs=-1, required=True, metavar="POLICY...")
@click.option("--episodes", type=click.IntRange(min=1), default=10000, show_default=True)
@click.option("--steps", type=click.IntRange(min=1), default=100, show_default=True, help="Step limit per episode.")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@click.option("--workers", type=click.IntRange(min=1), help="Local Dask worker processes (as `sweep`).")
@click.option("--scheduler", metavar="ADDRESS", help="A running dask.distributed scheduler (as `sweep`).")
@click.option("--lookahead", is_flag=True, help="One-step lookahead (as pomdpeval) instead of the argmax vector.")
@click.option("--csv", "csv_path", type=click.Path(), help="The table as CSV (one row per policy).")
@click.option("--json", "as_json", is_flag=True, help="One JSON object per policy.")
@quiet_option
@friendly
def evaluate(model, policies, episodes, steps, seed, workers, scheduler, lookahead, csv_path, as_json):
    """Run policies on the true model: mean returns, 95% intervals, paired differences."""
    one_blas_thread()  # before numpy: the simulation's products run on one thread anyway
    from momdp_gen.online import evaluate as ev
    from momdp_gen.runtime.progress import bar, working
    from momdp_gen.runtime.signals import stop_requests
    if workers and scheduler:
        raise MomdpError("--workers and --scheduler: give one (a cluster has its own workers)")
    if csv_path:
        outputs.check([csv_path], [model, *policies])
    m, pols = _load_all(model, policies)
    stop_x, absorbing = ev.ends(m)
    with stop_requests() as stop, bar(total=len(ev.chunks(episodes)) * len(pols), desc="evaluate",
                                      unit=" chunks") as b:
        kw = dict(seed=seed, lookahead=lookahead, stop_x=stop_x, progress=lambda: b.update(1), stop=stop)
        if workers or scheduler:
            from momdp_gen.sweep.run import jobs
            with jobs(workers, scheduler) as cluster:
                results, full = ev.evaluate(m, pols, ev.labels(policies), episodes, steps,
                                            mapper=ev.on_cluster(cluster, m, pols), **kw)
        else:
            results, full = ev.evaluate(m, pols, ev.labels(policies), episodes, steps, **kw)
    if full:
        with working("evaluate: exact values"):
            for r, p in zip(results, pols):
                r.exact, r.exact_steps, r.exact_from = ev.exact_values(m, p, lookahead, steps, stop_x,
                                                                       beliefs=ev.warm(m, p, lookahead))
    done_n = results[0].episodes
    if not done_n:
        click.echo("interrupted: no chunk of episodes had finished", err=True)
        sys.exit(130)
    rows = ev.rows_of(results, absorbing)
    note = "" if full else f"partial ({stop.name or 'stopped'}): {done_n:,} of {episodes:,} episodes"
    if as_json:
        for row in rows:
            click.echo(json.dumps({**row, **({"partial": True} if not full else {})}))
    elif csv_path != "-":  # (the CSV itself is the output on stdout)
        head = (f"{model}: {done_n:,} episodes x {steps} steps, seed {seed}, "
                f"{'one-step lookahead' if lookahead else 'argmax vector'}" + (f"; {note}" if note else ""))
        click.echo(ev.text(rows, ev.paired(results), head))
    if not full:
        click.echo(f"interrupted: {note}", err=True)
        sys.exit(130)
    if csv_path:
        from momdp_gen.runtime.atomic import write_text
        write_text(csv_path, ev.csv_text(rows))
        click.echo(f"{csv_path}: {len(rows)} policies", err=as_json or csv_path == "-")


@main.command()
@click.argument("model")
@click.argument("policy", type=click.Path())
@click.option("--lookahead", is_flag=True)
@friendly
def serve(model, policy, lookahead):
    """JSON lines on stdin/stdout for a robot controller: reset, act, observe."""
    from momdp_gen.online.serve import Session, run
    m, p = _load(model, policy)
    run(Session(m, p, lookahead), sys.stdin.buffer, sys.stdout)


@main.command()
@click.argument("model")
@click.argument("policy", type=click.Path())
@friendly
def interactive(model, policy):
    """Play the human at the terminal: type your mode (cw or ccw on the table) each step."""
    from momdp_gen.online.executor import Executor
    from momdp_gen.online.simulate import task_of
    m, p = _load(model, policy)
    task = task_of(m, "interactive")
    ex = Executor(m, p)
    click.echo(task.introduction())
    while not task.is_terminal(ex.x):
        a = ex.act()
        name = task.actions[a]
        click.echo(f"{task.state_label(ex.x)}.")
        move = _ask_move(task.modes)
        if move == "quit":
            click.echo("quit.")
            return
        x2 = task.next_x(ex.x, a, task.modes.index(move))
        if name in task.verbal:
            click.echo(f'robot: "{task.utterance(name)}"')
        else:
            click.echo(f"robot: {task.utterance(name)}")
        ex.observe(x2)
    click.echo(f"the {'table' if task.name == 'table' else 'task'} reached {task.state_label(ex.x)}.")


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
    """A simulated user study: humans drawn from a population, per policy the rate of the
    best goal (goal 1 on the table)."""
    from momdp_gen import sarsop
    from momdp_gen.online.simulate import task_of
    from momdp_gen.online.study import bar_chart, goal_header, run_study
    if policies and len(models) != len(policies):
        raise MomdpError(f"{len(models)} models but {len(policies)} --policy options")
    if png:
        fmt = outputs.format_for(png, None, FIGURE_EXTENSIONS, text=("svg",), default="svg", option=None)
        outputs.check([png], [*models, *policies, population])
    rows = []
    for k, mp in enumerate(models):
        m, p = _load(mp, policies[k]) if policies else (load_model(mp), None)
        task_of(m, "study")
        if p is None:
            click.echo(f"{mp}: solving with the embedded solver (give --policy to use your own)", err=True)
            p = sarsop.solve(m).policy
        variant = m.task.cfg["variant"]
        label = m.task.policy_label(variant)
        rows.append(run_study(m, p, episodes, population, seed, label=label))
    rate = f"{goal_header(rows)} rate"
    w = max([16] + [len(r["label"]) for r in rows])
    click.echo(f"{'policy':<{w}} {'episodes':>8} {rate:>12} {'95% interval':>18} "
               f"{'mean return':>12} {'verbal/ep':>10}")
    for r in rows:
        click.echo(f"{r['label']:<{w}} {r['episodes']:>8} {r['rate']:>{max(12, len(rate))}.3f} "
                   f"{'(%.3f, %.3f)' % tuple(r['interval']):>18} {r['mean_return']:>12.3f} {r['verbal']:>10.3f}")
    if png:
        bar_chart(rows, png, fmt)
        click.echo(f"{png}: bar chart written")


@main.command()
@click.option("--users", type=click.IntRange(min=1), default=300, show_default=True)
@click.option("--population", default="prior", show_default=True,
              help="`prior` (the paper preset's priors, as `study` takes the model's) or a TOML with "
                   "prior_alpha, prior_compliance, t_alpha (and levels).")
@click.option("--steps", type=click.IntRange(min=1), default=200, show_default=True, help="Steps per round.")
@click.option("--conditions", default="action,verbal,state", show_default=True)
@click.option("--task", "task_file", type=click.Path(),
              help="A configuration with a [task] table: the logs use its names and its first move.")
@click.option("--state-commands", is_flag=True,
              help="In `state`, meet every other disagreement with a command, in both rounds "
                   "(so that `learn` can estimate t_compliance).")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@click.option("-o", "--output", required=True, type=click.Path())
@friendly
def collect(users, population, steps, conditions, task_file, state_commands, seed, output):
    """Simulated data collection: interaction logs in `momdp-gen learn`'s format."""
    from momdp_gen import learn as ln
    from momdp_gen.tasks.config import build_config
    from momdp_gen.tasks.spec import resolve

    # the population is a configuration: its priors, t_alpha and t_compliance, checked as
    # for `full`, after the task's configuration
    files = ([task_file] if task_file else []) + ([] if population == "prior" else [population])
    outputs.check([output], files)
    cfg = build_config("paper", files, variant="full")
    spec = resolve(cfg)
    conds = tuple(c.strip() for c in conditions.split(",") if c.strip())
    if not conds:
        raise MomdpError("--conditions: name at least one of action, verbal, state")
    for c in conds:
        if c not in ln.CONDITIONS:
            raise MomdpError(f"--conditions: unknown condition {c!r} (action, verbal, state)")
    df = ln.simulate_logs(users, cfg["prior_alpha"], cfg["prior_compliance"], cfg["t_alpha"], cfg["levels"],
                          steps, seed, conds, noise=cfg["noise"], vocabulary=ln.Vocabulary.of(cfg),
                          p_start=spec.p_start, t_compliance=cfg["t_compliance"], state_commands=state_commands)
    ln.write_logs(df, output)
    done(output, f"{output}: {len(df)} rows, {users} simulated users")


@main.command()
@click.argument("model")
@click.argument("policy", type=click.Path())
@click.option("--hidden", default="alpha=0,compliance=1", show_default=True)
@click.option("--after-say-state", default="")
@click.option("--human-script", help="The human's first moves (default: ccw on the table, drawn on another task).")
@click.option("--seed", type=click.IntRange(min=0), default=0)
@click.option("-o", "--output", required=True, type=click.Path())
@quiet_option
@friendly
def figure(model, policy, hidden, after_say_state, human_script, seed, output):
    """The paper's figure of a sample run: beliefs over alpha and c and the moves (PNG)."""
    import numpy as np

    from momdp_gen.online.simulate import first_moves, human_type, parse_hidden, run_episode, task_of
    from momdp_gen.online.study import sample_run_figure
    fmt = outputs.format_for(output, None, FIGURE_EXTENSIONS, text=("svg",), default="svg", option=None)
    outputs.check([output], [model, policy])
    m, p = _load(model, policy)
    task = task_of(m, "figure")
    h, after = parse_hidden(hidden, "--hidden"), parse_hidden(after_say_state, "--after-say-state")
    script = first_moves(task, human_script)
    run = run_episode(m, p, h.get("alpha", 0.0), h.get("compliance", 1.0), script,
                      np.random.default_rng(seed), 100, after or None)
    shown = {"alpha": h.get("alpha", 0.0)}
    if task.n_c > 1:  # a model without commands has no compliance to name
        shown["compliance"] = h.get("compliance", 1.0)
    sample_run_figure(m, run, output, fmt, human_type(shown, script) + (
        ", after say_state " + ", ".join(f"{k} {v:g}" for k, v in after.items()) if after else ""))
    done(output, f"{output}: {fmt}, {len(run)} steps")


FIGURE_EXTENSIONS = {".png": "png", ".svg": "svg"}


@main.command()
@click.argument("conditions", type=click.Path())
@click.option("--db", "db_url", default="sqlite:///study.db", show_default=True,
              help="sqlite:///FILE or postgresql://USER@HOST/DB.")
@click.option("--host", default="127.0.0.1", show_default=True, help="Address to bind (localhost unless told).")
@click.option("--port", type=click.IntRange(0, 65535), default=8000, show_default=True, help="0: any free port.")
@click.option("--admin-secret", envvar="MOMDP_WEB_SECRET",
              help="Password of /admin and its exports (or $MOMDP_WEB_SECRET); default: a random one, printed.")
@click.option("--threads", type=click.IntRange(1, 64), default=8, show_default=True,
              help="Requests served at once (waitress worker threads).")
@click.option("--secure-cookies", is_flag=True, help="Send the session cookie over HTTPS only (behind a TLS proxy).")
@click.option("--sessions-per-client", type=click.IntRange(0), default=30, show_default=True,
              help="New sessions one client address may start per hour (429 beyond; 0: no bound).")
@click.option("--trusted-proxy", metavar="ADDR",
              help="The reverse proxy's address: a client's address is then its X-Forwarded-For.")
@click.option("--channel-timeout", type=click.IntRange(1, 3600), default=20, show_default=True,
              help="Seconds an idle connection stays open.")
@click.option("--connection-limit", type=click.IntRange(1, 100000), default=1000, show_default=True,
              help="Connections open at once (beyond: new ones wait).")
@friendly
def web(conditions, db_url, host, port, admin_secret, threads, secure_cookies, sessions_per_client, trusted_proxy,
        channel_timeout, connection_limit):
    """The online study: participants play in a browser; every step goes to the database."""
    import socket

    from momdp_gen.web.server import run
    try:  # before the database and the study load: a name that resolves to nothing is one line
        socket.getaddrinfo(host, None)
    except (socket.gaierror, UnicodeError) as err:
        raise MomdpError(f"--host {host[:80]!r}: not an address this machine can listen on ({err})") from None
    run(conditions, db_url, host, port, admin_secret, threads, secure_cookies, echo=click.echo,
        sessions_per_client=sessions_per_client, trusted_proxy=trusted_proxy, channel_timeout=channel_timeout,
        connection_limit=connection_limit)


@main.command("web-export")
@click.option("--db", "db_url", required=True, help="The study's database URL.")
@click.option("-o", "--output", required=True, type=click.Path(), help="The step log, in learn's CSV format.")
@click.option("--participants", type=click.Path(), help="The participants table (default: OUTPUT's stem + "
              ".participants.csv).")
@click.option("--complete-only", is_flag=True, help="Only participants who finished the study.")
@friendly
def web_export(db_url, output, participants, complete_only):
    """The study's steps as learn's CSV log, and a participants table."""
    from momdp_gen.web import export
    from momdp_gen.web.db import Store, sqlite_files
    participants = participants or export.participants_path(output)
    outputs.check([output, participants], *sqlite_files(db_url))
    store = Store(db_url, create=False)
    try:
        logs, people, n_steps, n_people = export.export(store, output, participants, complete_only)
    finally:
        store.close()
    click.echo(f"{logs}: {n_steps} steps; {people}: {n_people} participants")


@main.command("web-report")
@click.option("--db", "db_url", required=True, help="The study's database URL.")
@click.option("-o", "--output", required=True, type=click.Path(), help="Folder for report.json, report.md, plots.")
@click.option("--include-incomplete", is_flag=True, help="Count unfinished sessions too (default: complete only).")
@friendly
def web_report(db_url, output, include_incomplete):
    """The paper's measures per condition: goal-1 share with 95% intervals, trust ratings, plots."""
    from momdp_gen.web import export
    from momdp_gen.web.db import Store, sqlite_files
    outputs.check([Path(output) / n for n in export.REPORT_FILES], *sqlite_files(db_url))
    store = Store(db_url, create=False)
    try:
        paths = export.report(store, output, include_incomplete)
        text = (Path(output) / "report.md").read_text()
    finally:
        store.close()
    click.echo(text, nl=False)
    click.echo(f"{output}: " + ", ".join(p.name for p in paths))


if __name__ == "__main__":
    sys.exit(main())
