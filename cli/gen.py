"""`momdp-gen`: generate, inspect, convert, validate and solve models."""
from __future__ import annotations

import os
import sys
from pathlib import Path

import click

from momdp_gen import formats
from momdp_gen.errors import MomdpError
from momdp_gen.load import load_model
from momdp_gen.runtime import outputs
from momdp_gen.tasks.config import build_config

from .common import Commands, Finite, config_sources, done, friendly, model_options, quiet_option, version_option


@click.group(cls=Commands)
@version_option
def main():
    """The table-carrying MOMDP of the paper: generate, solve, audit."""


@main.command()
@click.argument("model", default="paper")
@click.option("--preset", help="The same as MODEL for a preset (an alias: `--preset paper`).")
@click.option("--config", "configs", multiple=True, type=click.Path(), help="TOML configuration (repeatable).")
@model_options
@click.option("--format", "fmt", type=click.Choice(formats.FORMATS), help="Output format (default: from -o).")
@click.option("--for", "for_tool", type=click.Choice(["despot"]),
              help="POMDPX for a planner that reads observations only from <ObsVar> (DESPOT): also observe x.")
@click.option("-o", "--output", required=True, type=click.Path(), help="Output file.")
@friendly
def generate(model, preset, configs, variant, overrides, fmt, for_tool, output):
    """Generate a task's MOMDP as POMDPX or Cassandra .pomdp. MODEL is `paper` (the
    default: the table) or a TOML configuration, as for info and solve."""
    from momdp_gen.tasks import build_model
    preset, configs = config_sources(model, preset, configs)
    fmt = formats.format_for(output, fmt)
    outputs.check([output], configs)
    model = build_model(build_config(preset, configs, overrides, variant))
    written = formats.write_model(model, output, fmt, for_tool)
    size = "" if output == "-" else f", {os.path.getsize(output)} bytes"
    done(output, f"{output}: {written}, {model.n_x} observable states x {model.n_y} hidden values, "
                 f"{model.n_a} actions{size}")


@main.command()
@click.argument("model", default="paper")
@click.option("--config", "configs", multiple=True, type=click.Path(), help="TOML configuration.")
@model_options
@quiet_option
@friendly
def info(model, configs, variant, overrides):
    """Counts of a model: a file, a TOML configuration, or `paper`."""
    if configs:
        from momdp_gen.tasks import build_model
        m = build_model(build_config("paper", configs, overrides, variant))
        size = None
    else:
        m = load_model(model, overrides, variant)
        size = os.path.getsize(model) if os.path.isfile(model) else None
    where = f"{model}" if size is not None else "as POMDPX"
    if size is None:
        from momdp_gen.formats.pomdpx import write as pomdpx_write
        size = pomdpx_write.size(m)  # counted, not spelled
    click.echo(f"name: {m.name}")
    if m.task is not None:
        t = m.task
        goals = ", ".join(f"{g} {t.goal_reward(g):g}" for g in t.goals)
        click.echo(f"task: {t.name} ({len(t.modes)} modes: {', '.join(t.modes)}; goals: {goals})")
    click.echo(f"observable states: {m.n_x}" if m.x_vars else "observable states: none (a flat POMDP)")
    for v in m.y_vars:
        click.echo(f"hidden variable {v.name}: {v.size} values ({' '.join(v.values)})")
    click.echo(f"hidden states: {m.n_y}")
    click.echo(f"states (x, y): {m.n_states}")
    click.echo(f"actions: {m.n_a} ({' '.join(m.action_names)})")
    click.echo(f"observations: {m.n_o if m.obs_vars else 0}")
    click.echo(f"discount: {m.discount}")
    click.echo(f"file size ({where}): {size} bytes")


@main.command()
@click.argument("source")
@click.option("--format", "fmt", type=click.Choice(formats.FORMATS), help="Output format (default: from -o).")
@click.option("--for", "for_tool", type=click.Choice(["despot"]),
              help="POMDPX for a planner that reads observations only from <ObsVar> (DESPOT): also observe x.")
@click.option("-o", "--output", required=True, type=click.Path())
@quiet_option
@friendly
def convert(source, fmt, for_tool, output):
    """Convert between POMDPX and .pomdp (or from a TOML configuration); or export as a PRISM POMDP or Storm DRN."""
    fmt = formats.format_for(output, fmt)
    outputs.check([output], [source])
    m = load_model(source)
    written = formats.write_model(m, output, fmt, for_tool)
    done(output, f"{output}: {written}, {m.n_states} states, {m.n_a} actions")


@main.command()
@click.argument("path", type=click.Path())
@quiet_option
@friendly
def validate(path):
    """Check a model file strictly; exit 2 with the file and line when it is wrong."""
    m = load_model(path)
    m.check()
    if m.discount >= 1:
        click.echo(f"{path}: note: discount 1 (a finite horizon): valid, but SARSOP (APPL's and the "
                   "embedded one) needs a discount below 1")
    click.echo(f"{path}: valid ({m.n_x} observable x {m.n_y} hidden states, {m.n_a} actions)")


@main.command()
@click.argument("model")
@model_options
@click.option("--solver", type=click.Choice(["auto", "native", "appl"]), default="auto", show_default=True)
@click.option("--pomdpsol", type=click.Path(), help="Path of APPL's pomdpsol.")
@click.option("--precision", type=Finite(), default=1e-3, show_default=True)
@click.option("--timeout", type=Finite(), help="CPU seconds for the solver, its set-up included.")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@click.option("--quiet", is_flag=True, help="No progress display.")
@click.option("-o", "--output", required=True, type=click.Path())
@friendly
def solve(model, variant, overrides, solver, pomdpsol, precision, timeout, seed, quiet, output):
    """Solve a model with SARSOP: APPL's pomdpsol when found, else the embedded solver."""
    from momdp_gen import solve as sv
    from momdp_gen.runtime.progress import set_quiet
    sv.check_options(precision, timeout)
    outputs.check([output], [model])
    set_quiet(quiet)
    live = sys.stderr.isatty() and not quiet  # one line redrawn on a terminal, lines otherwise

    def say(text):
        if not quiet:
            click.echo(text, err=True)

    def show(row):
        """The same progress display for both solvers (APPL's rows, the native records)."""
        if quiet or row is None:
            return
        text = (f"  {row.time:8.2f}s  backups {row.backups:<8d} LB {row.lower:<10.6g} UB {row.upper:<10.6g} "
                f"gap {row.gap:<10.4g} vectors {row.alphas}")
        if live:
            click.echo("\r" + text, err=True, nl=False)
        else:
            say(text)

    def started(name, binary):
        say(f"solver: APPL pomdpsol ({binary})" if name == "appl" else "solver: native SARSOP (momdp-gen)")

    def setup(m, seconds):
        say(f"loaded {model}: {m.n_states:,} states ({m.n_x} observed x {m.n_y} hidden), {m.n_a} actions, "
            f"{m.n_o if m.obs_vars else 0} observations, {seconds:.2f}s")
        say(f"set-up: {m.n_states:,} states, {m.n_a} actions (Ctrl-C or SIGTERM from here on still writes a policy)")
    settings = sv.SolveSettings(solver, pomdpsol, precision, timeout, seed)
    res = sv.solve(model, output, settings, variant, overrides, show, started, setup,
                   notes=lambda what, secs: say(f"  {what}: done at {secs:.2f}s"))
    if live:
        click.echo("", err=True)
    if res.solver == "appl":
        bounds = (f"value in [{res.lower:.6g}, {res.upper:.6g}] at the initial belief" if res.lower is not None
                  else "no bounds in its output")
        done(output, f"{output}: APPL, {res.reason}, {bounds} ({model})")
    else:
        done(output, f"{output}: native, {res.reason}, value in [{res.lower:.6g}, {res.upper:.6g}] "
                     f"at the initial belief, {res.vectors} vectors, {res.seconds:.2f}s")


@main.command()
@click.argument("model")
@click.argument("policy", type=click.Path())
@click.option("--format", "fmt", type=click.Choice(["dot", "json", "graphml", "svg", "png"]),
              help="Default: from -o.")
@click.option("--max-depth", type=click.IntRange(min=0), default=50, show_default=True)
@click.option("--min-prob", type=Finite(0, 1), default=0.0, show_default=True)
@click.option("--lookahead", is_flag=True, help="One-step lookahead (as pomdpsim) instead of argmax.")
@click.option("--max-drawn", type=click.IntRange(min=1), default=500, show_default=True,
              help="PNG/SVG: nodes drawn at most; a larger graph is cut at a depth (and says so).")
@click.option("-o", "--output", required=True, type=click.Path())
@quiet_option
@friendly
def graph(model, policy, fmt, max_depth, min_prob, lookahead, max_drawn, output):
    """The policy graph from the initial belief, every observation edge kept."""
    from momdp_gen.formats.policy import imported as policy_import
    from momdp_gen.policygraph import export, graph as gr, view
    fmt = outputs.format_for(output, fmt, GRAPH_EXTENSIONS, text=("dot", "json", "graphml", "svg"), default="dot")
    outputs.check([output], [model, policy])
    m = load_model(model)
    p = policy_import.load(policy, m).policy
    g = gr.build(m, p, max_depth, min_prob, lookahead)
    note = ""
    if fmt in ("svg", "png"):
        from momdp_gen.runtime.progress import working
        with working(f"drawing {g.number_of_nodes()} nodes"):
            drawn = view.render(m, g, output, fmt, max_nodes=max_drawn)
        note = f"; the picture is {drawn.note()}" if drawn.note() else ""
    else:
        export.write(m, g, output, fmt)
    done(output, f"{output}: {fmt}, {g.number_of_nodes()} nodes, {g.number_of_edges()} edges{note}")


GRAPH_EXTENSIONS = {".dot": "dot", ".gv": "dot", ".json": "json", ".graphml": "graphml", ".svg": "svg",
                    ".png": "png"}


@main.command()
@click.argument("model")
@click.argument("policy", type=click.Path())
@click.option("--max-depth", type=click.IntRange(min=1), default=60, show_default=True)
@click.option("--compare", "other", type=click.Path(), help="Another policy: where do the two act differently?")
@click.option("--json", "as_json", is_flag=True)
@quiet_option
@friendly
def audit(model, policy, max_depth, other, as_json):
    """What the policy does: graph, action use, terminal reachability, outcomes per human type."""
    import json as js

    from momdp_gen.formats.policy import imported as policy_import
    from momdp_gen.policygraph import audit as au
    m = load_model(model)
    imp = policy_import.load(policy, m)
    q = policy_import.load(other, m).policy if other else None
    report = au.audit(m, imp.policy, max_depth, q)
    report["policy_format"] = imp.kind
    if imp.solver_bounds:
        report["solver_bounds"] = {"lower": imp.solver_bounds[0], "upper": imp.solver_bounds[1],
                                   "from": imp.bounds_from}
    click.echo(js.dumps(report, indent=1) if as_json else au.to_text(m, report), nl=not as_json)
    if not report["ok"]:
        sys.exit(1)


@main.command()
@click.argument("model")
@click.argument("policy", type=click.Path())
@click.argument("properties", nargs=-1, required=True)
@click.option("--human", "humans", multiple=True, metavar="alpha=A[,compliance=C]",
              help="A human type to check (repeatable; default: every type of a task model).")
@click.option("--over-prior", is_flag=True, help="Check over the prior (the mixture of the human types) instead of "
              "per type (beside the --human types given).")
@click.option("--max-depth", type=click.IntRange(min=1), default=60, show_default=True,
              help="Depth of the policy graph (a pomdp-solve .pg's controller is used as it is).")
@click.option("--bound", "with_bound", is_flag=True,
              help="Also bound what any policy could reach (Storm's belief exploration of the model); "
                   "the prior is checked too.")
@click.option("--json", "as_json", is_flag=True)
@quiet_option
@friendly
def verify(model, policy, properties, humans, over_prior, max_depth, with_bound, as_json):
    """Check PCTL properties (PRISM's language; arguments or a property file) on the closed
    loop of the policy and the model, with Storm; exit 1 when a bound fails."""
    import json as js

    from momdp_gen.formats.policy import imported as policy_import
    from momdp_gen.online.simulate import parse_hidden
    from momdp_gen.verify import report as vr, run as vrun, storm
    props = vrun.read_properties(properties)
    storm.stormpy()  # without stormpy, one line saying how to get it, before any work
    m = load_model(model)
    types = vrun.human_types(m, [parse_hidden(h, "--human") for h in humans], over_prior)
    p = policy_import.load(policy, m).policy
    chain, results, bounds = vrun.verify(m, p, props, types, max_depth, with_bound)
    if as_json:
        click.echo(js.dumps(vr.to_json(m, chain, results, bounds), indent=1))
    else:
        click.echo(vr.to_text(m, chain, results, bounds), nl=False)
    if any(r.holds is False for r in results):
        sys.exit(1)


@main.command("import-policy")
@click.argument("model")
@click.argument("policy", type=click.Path())
@click.option("-o", "--output", required=True, type=click.Path(), help="APPL .policy to write.")
@friendly
def import_policy(model, policy, output):
    """A pomdp-solve .alpha or .pg, or a ZMDP policy, as APPL's .policy for MODEL."""
    import numpy as np

    from momdp_gen.formats.policy import appl as appl_policy, imported as policy_import
    outputs.check([output], [model, policy])
    m = load_model(model)
    imp = policy_import.load(policy, m)
    p = imp.for_appl(m)
    appl_policy.write(p, output)
    b0 = m.initial.sum(axis=1)
    value = sum(b0[x] * p.value(x, m.initial[x] / b0[x]) for x in np.flatnonzero(b0 > 0))
    notes = []
    if imp.controller is not None:
        notes.append(f"the controller's vectors ({imp.vectors_from}); APPL's argmax over them may act "
                     "better than the controller")
    if imp.flat_mask is not None:
        notes.append("planes' missing entries filled with the worst value (min R / (1 - discount))")
    done(output, f"{output}: APPL .policy from {imp.kind}, {len(p.actions)} vectors over {m.n_x} observable "
               f"states, value {value:.6g} at the initial belief" + "".join(f"; {n}" for n in notes))


@main.command()
@click.argument("model")
@click.argument("policy", type=click.Path())
@click.option("--human", "humans", multiple=True, metavar="alpha=A[,compliance=C]",
              help="A human type for a sample run (repeatable; default: the lowest and highest alpha, "
                   "each with the highest and lowest compliance). Task models only (the table's or a task file's).")
@click.option("--human-script", help="The human's first moves in each run (default: ccw on the table, drawn "
              "on another task).")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@click.option("--max-depth", type=click.IntRange(min=1), default=60, show_default=True)
@click.option("-o", "--output", required=True, type=click.Path(), help="The HTML file.")
@quiet_option
@friendly
def report(model, policy, humans, human_script, seed, max_depth, output):
    """The audit as one self-contained web page: summary, interactive policy graph, tables, sample runs."""
    from momdp_gen.formats.policy import imported as policy_import
    from momdp_gen.online.simulate import parse_hidden
    from momdp_gen.policygraph import report as rp
    from momdp_gen.runtime.atomic import write_text
    outputs.format_for(output, None, {".html": "html", ".htm": "html"}, text=("html",), default="html", option=None)
    outputs.check([output], [model, policy])
    m = load_model(model)
    p = policy_import.load(policy, m).policy
    kinds = [parse_hidden(h, "--human") for h in humans]
    from momdp_gen.online.simulate import first_moves, task_of
    if kinds:
        task_of(m, "--human", " (human types exist only there)")
    script = first_moves(m.task, human_script)  # each checked against the task's modes
    try:
        page = rp.build(m, p, model, policy, kinds or None, script, seed, max_depth)
    except ValueError as e:  # a level off the grid, found while the page is built
        raise MomdpError(f"--human: {e}") from None
    write_text(output, page)
    done(output, f"{output}: written, {len(page.encode()) / 1e6:.1f} MB")


@main.command()
@click.argument("logs", type=click.Path())
@click.option("--task", "task_file", type=click.Path(),
              help="A configuration with the task's [task] table: the logs use its names (default: the table's).")
@click.option("--levels", help="Comma-separated grid (default: the task configuration's, else 0,0.25,0.5,0.75,1).")
@click.option("--delta", type=Finite(min=0), default=0.25, show_default=True, help="T_alpha pooling width.")
@click.option("--report", "report_dir", type=click.Path(), help="Folder for estimates.csv and the plots.")
@click.option("-o", "--output", required=True, type=click.Path(), help="PRIORS.toml (usable as --config).")
@quiet_option
@friendly
def learn(logs, task_file, levels, delta, report_dir, output):
    """Learn prior_alpha, prior_compliance, t_alpha (and t_compliance) from interaction logs (CSV)."""
    from momdp_gen import learn as ln
    from momdp_gen.runtime.atomic import outputs as all_or_none
    cfg = build_config(files=[task_file] if task_file else [])
    if levels is None:
        grid = cfg["levels"]
    else:
        grid = ln.parse_levels(levels)
    report = ([Path(report_dir) / "estimates.csv"] + ln.report_paths(None, report_dir)) if report_dir else []
    outputs.check([output, *report], [logs] + ([task_file] if task_file else []))
    from momdp_gen.runtime.progress import working
    vocabulary = ln.Vocabulary.of(cfg)
    with working(f"reading {logs}"):
        df = ln.read_logs(logs, vocabulary)
    with working("learning"):
        res = ln.learn(df, grid, delta, vocabulary)
    est = res.estimates
    with all_or_none() as out:  # the configuration and the report: all of them or none
        out.write_text(output, res.to_toml())
        if report_dir:
            from momdp_gen.runtime.csvsafe import to_csv
            out.write_text(report[0], to_csv(est, index=False))  # user ids come from the logs: no formulas
            plots = ln.report_plots(res, report_dir, out)
    for name, key in (("alpha", "alpha"), ("compliance", "compliance"), ("alpha round 1", "alpha_round1"),
                      ("alpha round 2", "alpha_round2"), ("compliance round 1", "compliance_round1"),
                      ("compliance round 2", "compliance_round2")):
        n = int((est["estimate"] == key).sum())
        if n or res.left_out.get(key):
            done(output, f"{name}: {n} users estimated, {res.left_out.get(key, 0)} left out (nothing to estimate from)")
    for key in ("prior_alpha", "prior_compliance", "t_alpha"):
        if getattr(res, key) is None:
            done(output, f"{key}: no data in the log; not written (the paper preset's value applies)")
    if res.t_compliance is None:
        done(output, "t_compliance: no state logs with commands in both rounds; not written (identity applies)")
    for key, empty in (("t_alpha", res.empty_rows), ("t_compliance", res.empty_rows_compliance)):
        if empty:
            done(output, f"{key} rows with no user (identity written): " + ", ".join(f"{grid[i]:g}" for i in empty))
    if report_dir:
        for p in [report[0], *plots]:
            done(output, f"{p}: written")
    done(output, f"{output}: written")


@main.command("polgraph-import")
@click.argument("dot", type=click.Path())
@click.option("-o", "--output", type=click.Path(), help="Write the graph as JSON.")
@friendly
def polgraph_import(dot, output):
    """Read APPL polgraph's DOT into the same graph form (JSON), e.g. to compare with ours."""
    from momdp_gen.formats.policy import polgraph
    from momdp_gen.runtime.atomic import write_text
    if output:
        outputs.format_for(output, None, {".json": "json"}, text=("json",), default="json", option=None)
        outputs.check([output], [dot])
    g = polgraph.import_polgraph_dot(dot)
    done(output, f"{dot}: {g.number_of_nodes()} nodes, {g.number_of_edges()} edges (polgraph keeps one edge "
                 "per node pair)")
    if output:
        write_text(output, polgraph.polgraph_to_json(g))


@main.command()
@click.argument("sweep_file", metavar="SWEEP.toml", type=click.Path())
@click.option("-o", "--output", required=True, type=click.Path(), help="RESULTS_DIR (created; a rerun resumes).")
@click.option("--workers", type=click.IntRange(min=1), help="Local worker processes [default: the core count].")
@click.option("--scheduler", metavar="ADDRESS", help="A running dask.distributed scheduler, e.g. tcp://host:8786.")
@click.option("--solver", type=click.Choice(["auto", "native", "appl"]), help="Overrides [solve] solver.")
@click.option("--pomdpsol", help="Path of APPL's pomdpsol on the workers.")
@click.option("--precision", type=Finite(), help="Overrides [solve] precision.")
@click.option("--timeout", type=Finite(), help="Seconds of solver time per point.")
@click.option("--memory", type=Finite(), help="Megabytes per point [default: 2048].")
@click.option("--seed", type=click.IntRange(min=0), help="Overrides [solve] seed.")
@click.option("--dry-run", is_flag=True, help="List the points and what is done; run nothing.")
@click.option("--replace", is_flag=True, help="RESULTS_DIR holds another sweep file's tables: make them this one's.")
@click.option("--quiet", is_flag=True, help="No progress display.")
@friendly
def sweep(sweep_file, output, workers, scheduler, solver, pomdpsol, precision, timeout, memory, seed,
          dry_run, replace, quiet):
    """Generate, solve and evaluate every point of a sweep; one results table."""
    from momdp_gen import sweep as sw
    if workers and scheduler:
        raise MomdpError("--workers and --scheduler: give one (a cluster has its own workers)")
    plan = sw.load_plan(sweep_file, dict(solver=solver, pomdpsol=pomdpsol, precision=precision,
                                         timeout=timeout, memory=memory, seed=seed))
    if dry_run:
        done = {h for h, r in sw.read_records(output, plan).items() if r.get("status") in sw.DONE}
        for p in plan.points:
            row = plan.row(p)
            click.echo(f"{p.hash}  {'done   ' if p.hash in done else 'to run '} "
                       + "  ".join(f"{k}={v}" for k, v in row.items()))
        click.echo(f"{len(plan.points)} points, {len(done)} done, {len(plan.points) - len(done)} to run")
        return
    live = sys.stderr.isatty() and not quiet

    def started(prog, where):
        if not quiet:
            click.echo(f"sweep: {prog.total} points, {prog.skipped} done before, {prog.remaining} to run"
                       + (f" on {where}" if where else ""), err=True)

    def finished(prog, rec):
        if quiet:
            return
        left = "?" if prog.left is None else f"{prog.left:.0f}s"
        text = (f"  done {prog.skipped + prog.done}/{prog.total}  failed {prog.failed}  remaining {prog.remaining}"
                f"  elapsed {prog.elapsed:.0f}s  left ~{left}")
        if rec["status"] not in sw.DONE:
            click.echo(("\r" if live else "") + f"  point {rec['hash']} {rec['status']}: {rec.get('error')}",
                       err=True)
        click.echo(("\r" + text) if live else text, err=True, nl=not live)
    try:
        records = sw.run(plan, output, workers, scheduler, started, finished, replace)
    except KeyboardInterrupt:
        click.echo(f"\ninterrupted: the finished points are in {output}/points; "
                   "run the same command again to resume", err=True)
        sys.exit(130)
    if live:
        click.echo("", err=True)
    failed = [r for r in records.values() if r.get("status") not in sw.DONE]
    click.echo(f"{output}/results.csv: {len(plan.points)} points, {len(plan.points) - len(failed)} solved, "
               f"{len(failed)} failed")
    if failed:
        sys.exit(1)


@main.command("sweep-plot")
@click.argument("results_dir", metavar="RESULTS_DIR", type=click.Path())
@click.option("--x", "x", required=True, help="The key along the x axis (a column of results.csv).")
@click.option("--y", "y", required=True, help="The metric: lb, ub, goal1, verbal, seconds.")
@click.option("--by", help="One line per value of this key.")
@click.option("--where", multiple=True, metavar="KEY=VALUE", help="Keep only these rows (repeatable).")
@click.option("-o", "--output", required=True, type=click.Path(), help="Figure: .png, .svg or .pdf (- for SVG on stdout).")
@friendly
def sweep_plot(results_dir, x, y, by, where, output):
    """Plot a metric of a sweep against one key, one line per value of another."""
    from momdp_gen.sweep import plot as sp
    got = sp.plot(results_dir, x, y, output, by, where)
    extra = (f" (lines also split by {', '.join(got['split'])}, which also varies; --where fixes a value)"
             if got["split"] else "")
    done(output, f"{output}: {got['lines']} lines, {got['points']} points{extra}")




if __name__ == "__main__":
    sys.exit(main())
