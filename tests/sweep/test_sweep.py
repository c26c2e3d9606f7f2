"""Sweeps on a real dask.distributed LocalCluster with 2 workers (history 1, fast)."""
import json
import logging
import os
import re
import signal
import subprocess
import sys
import time

import pandas as pd
import psutil
import pytest
from click.testing import CliRunner

from momdp_gen import MomdpError, sarsop, sweep
from momdp_gen.cli.gen import main
from momdp_gen.tasks import build_model
from momdp_gen.tasks.config import PAPER, build_config

from tests.helpers import EXAMPLES, ROOT, needs_appl, real_pomdpsol

GRID = """
[base]
preset = "paper"
history = 1
[grid]
variant = ["baseline", "compliance", "state_conveying", "full"]
verbal_cost = [0, -0.5, -1]
[solve]
solver = "native"
"""


@pytest.fixture(scope="module")
def cluster():
    from distributed import Client, LocalCluster
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address="127.0.0.1:0", memory_limit=0, silence_logs=logging.ERROR) as c:
        with Client(c) as client:
            yield c, client


def write(tmp_path, text, name="sweep.toml"):
    f = tmp_path / name
    f.write_bytes(text.encode("utf-8", "surrogateescape"))  # (a test writes bytes that are not UTF-8)
    return f


def solve_cli(tmp_path, variant, verbal_cost):
    """One `momdp-gen solve` run and its `audit --json`: what the sweep must agree with."""
    pol = tmp_path / f"{variant}{verbal_cost}.policy"
    r = CliRunner().invoke(main, ["solve", "paper", "--variant", variant, "--set", f"verbal_cost={verbal_cost}",
                                  "--solver", "native", "--quiet", "-o", str(pol)])
    assert r.exit_code == 0, r.output
    lb, ub = map(float, re.search(r"value in \[(\S+), (\S+)\]", r.output).groups())
    cfg = tmp_path / f"{variant}{verbal_cost}.toml"
    cfg.write_text(f'variant = "{variant}"\nverbal_cost = {verbal_cost}\n')
    a = CliRunner().invoke(main, ["audit", str(cfg), str(pol), "--json"])
    types = json.loads(a.output)["human_types"]
    # over the prior, from the configuration's priors (alpha and compliance are independent)
    lv = PAPER["levels"]
    w = [PAPER["prior_alpha"][lv.index(t["alpha"])] *
         (1.0 if t["compliance"] is None else PAPER["prior_compliance"][lv.index(t["compliance"])]) for t in types]
    return {"lb": lb, "ub": ub, "goal1": sum(p * t["p_goal1"] for p, t in zip(w, types)),
            "verbal": sum(p * t["verbal"] for p, t in zip(w, types)), "types": types}


@pytest.fixture(scope="module")
def twelve(cluster, tmp_path_factory):
    """The 12-point sweep (4 variants x 3 verbal costs), run once for the tests below."""
    tmp = tmp_path_factory.mktemp("twelve")
    plan = sweep.load_plan(write(tmp, GRID))
    return plan, tmp / "out", sweep.run(plan, tmp / "out", scheduler=cluster[0].scheduler_address)


@pytest.mark.long
def test_twelve_points_equal_single_solve_runs(twelve, tmp_path):
    plan, out, records = twelve
    assert len(plan.points) == 12
    df = pd.read_csv(out / "results.csv")
    assert list(df.columns[:2]) == ["variant", "verbal_cost"]
    assert {"hash", "status", "lb", "ub", "goal1", "verbal", "seconds"} <= set(df.columns)
    assert len(df) == 12 and (df["status"] == "ok").all() and df["hash"].is_unique
    types = pd.read_csv(out / "types.csv")
    for _, row in df.iterrows():
        want = solve_cli(tmp_path, row["variant"], row["verbal_cost"])
        # the command prints 6 significant digits; the library's solve gives the same numbers
        assert abs(row["lb"] - want["lb"]) <= 5e-5 and abs(row["ub"] - want["ub"]) <= 5e-5
        lib = sarsop.solve(build_model(build_config(variant=row["variant"],
                                                    overrides=[f"verbal_cost={row['verbal_cost']}"])))
        assert row["lb"] == pytest.approx(lib.lower, abs=1e-9) and row["ub"] == pytest.approx(lib.upper, abs=1e-9)
        assert row["goal1"] == pytest.approx(want["goal1"], abs=1e-9)
        assert row["verbal"] == pytest.approx(want["verbal"], abs=1e-9)
        mine = types[types["hash"] == row["hash"]]
        assert len(mine) == len(want["types"]) == (25 if row["variant"] in ("compliance", "full") else 5)
        assert list(mine["p_goal1"]) == pytest.approx([t["p_goal1"] for t in want["types"]], abs=1e-9)
        rec = records[row["hash"]]
        assert rec["config"]["variant"] == row["variant"] and rec["worker"]
        assert json.loads((out / "points" / f"{row['hash']}.json").read_text())["lb"] == rec["lb"]
    # speaking costs something: with a cost the robot says less and loses goal 1 more often
    free = df[df["verbal_cost"] == 0].set_index("variant")
    dear = df[df["verbal_cost"] == -1].set_index("variant")
    assert (dear.loc["compliance", "verbal"] < free.loc["compliance", "verbal"])


def test_sweep_plot(twelve, tmp_path):
    _, out, _ = twelve
    f = tmp_path / "f.png"
    r = CliRunner().invoke(main, ["sweep-plot", str(out), "--x", "verbal_cost", "--y", "goal1", "--by", "variant",
                                  "-o", str(f)])
    assert r.exit_code == 0 and r.output.strip() == f"{f}: 4 lines, 12 points"
    first = f.read_bytes()
    assert first[:8] == b"\x89PNG\r\n\x1a\n"
    CliRunner().invoke(main, ["sweep-plot", str(out), "--x", "verbal_cost", "--y", "goal1", "--by", "variant",
                              "-o", str(f)])
    assert f.read_bytes() == first  # the same results give the same file
    # without --by the variants still get a line each (a line never mixes two settings)
    r = CliRunner().invoke(main, ["sweep-plot", str(out), "--x", "verbal_cost", "--y", "lb", "-o", str(f)])
    assert "4 lines, 12 points (lines also split by variant" in r.output
    r = CliRunner().invoke(main, ["sweep-plot", str(out), "--x", "variant", "--y", "verbal", "--where",
                                  "verbal_cost=-0.5", "-o", str(tmp_path / "g.svg")])
    assert r.exit_code == 0 and "1 lines, 4 points" in r.output and (tmp_path / "g.svg").exists()
    for args, message in ((["--x", "verbal_cst", "--y", "goal1"], "--x 'verbal_cst': no such column"),
                          (["--x", "variant", "--y", "status"], "--y 'status': not a number column"),
                          (["--x", "variant", "--y", "lb", "--where", "verbal_cost=7"], "no solved points to plot")):
        r = CliRunner().invoke(main, ["sweep-plot", str(out), *args, "-o", str(tmp_path / "h.png")])
        assert r.exit_code == 2 and message in r.output and len(r.output.strip().splitlines()) == 1
        assert not (tmp_path / "h.png").exists()


def test_a_point_past_its_time_is_killed_and_reported(monkeypatch):
    """The point's process is killed at its limit (3 x timeout + 60 s; 0.5 s here), and the
    task returns a record saying so instead of failing."""
    from momdp_gen.sweep import point as sweep_point
    monkeypatch.setattr(sweep_point, "kill_after", lambda timeout: 0.5)
    cfg = build_config(overrides=["history=4", "variant=full"])  # seconds to generate alone
    t0 = time.perf_counter()
    rec = sweep_point.run_point({"hash": "x", "config": cfg, "settings": {**sweep.SETTINGS, "timeout": 100.0}})
    assert rec["status"] == "timeout" and "killed after 0.5 s" in rec["error"]
    assert time.perf_counter() - t0 < 5
    time.sleep(0.2)
    assert not [p for p in psutil.Process().children(recursive=True) if _is_point(p)]


@needs_appl
def test_points_solved_by_appl(cluster, tmp_path):
    """The APPL solver through external/appl.py: the same values as the native solver's,
    within the precision."""
    f = write(tmp_path, f"""
[base]
variant = "compliance"
[grid]
verbal_cost = [0, -1]
[solve]
solver = "appl"
pomdpsol = "{real_pomdpsol()}"
""")
    records = sweep.run(sweep.load_plan(f), tmp_path / "out", scheduler=cluster[0].scheduler_address)
    for rec in records.values():
        assert rec["status"] == "ok" and rec["solver"] == "appl", rec
        native = sarsop.solve(build_model(build_config(overrides=[f"verbal_cost={rec['config']['verbal_cost']}"])))
        assert rec["lb"] <= rec["ub"] and abs(rec["lb"] - native.lower) <= 2e-3
        assert 0 <= rec["goal1"] <= 1


def _point_children(pid):
    """The point processes running under a worker process (one that ends while it is
    looked at, a zombie until reaped, is not running)."""
    return [p for p in psutil.Process(pid).children(recursive=True) if _is_point(p)]


def _is_point(p) -> bool:
    try:
        return "momdp_gen.sweep.point" in " ".join(p.cmdline())
    except psutil.NoSuchProcess:  # ZombieProcess too
        return False


def test_a_worker_killed_mid_sweep_costs_only_its_point(cluster, tmp_path):
    c, client = cluster
    text = GRID.replace("history = 1", "history = 2").replace(
        'variant = ["baseline", "compliance", "state_conveying", "full"]', 'variant = ["compliance", "full"]'
    ).replace("verbal_cost = [0, -0.5, -1]", "verbal_cost = [0, -1]")
    plan = sweep.load_plan(write(tmp_path, text))
    killed = []

    def kill_one(prog, rec):
        if killed:
            return
        deadline = time.time() + 10
        while time.time() < deadline:
            for pid in client.run(os.getpid).values():
                if _point_children(pid):
                    killed.append((pid, [p.pid for p in _point_children(pid)]))
                    os.kill(pid, signal.SIGKILL)
                    return
            time.sleep(0.02)
    out = tmp_path / "out"
    records = sweep.run(plan, out, scheduler=c.scheduler_address, on_point=kill_one)
    assert killed, "no worker was running a point to kill"
    df = pd.read_csv(out / "results.csv")
    assert len(df) == len(plan.points) == 4 and df["hash"].is_unique
    assert (df["status"] == "ok").all(), df[["status", "error"]].to_string()
    assert sorted(f.stem for f in (out / "points").glob("*.json")) == sorted(p.hash for p in plan.points)
    assert all(records[p.hash]["lb"] > 10 for p in plan.points)
    pid, children = killed[0]
    time.sleep(0.2)
    assert not any(psutil.pid_exists(ch) and psutil.Process(ch).status() != psutil.STATUS_ZOMBIE
                   for ch in children), "the killed worker's point process outlived it"
    client.wait_for_workers(2, timeout=120)  # the nanny restarts the killed one, for the tests after


def test_a_killed_sweep_reruns_only_what_was_missing(cluster, tmp_path):
    c, _ = cluster
    f = write(tmp_path, GRID.replace('"baseline", "compliance", "state_conveying", "full"', '"compliance", "full"'))
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "momdp_gen.cli.gen", "sweep", str(f), "-o", str(out), "--scheduler", c.scheduler_address]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 60
    while len(list((out / "points").glob("*.json"))) < 2 and time.time() < deadline:
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    first = {p: p.stat().st_mtime_ns for p in (out / "points").glob("*.json")}
    assert 2 <= len(first) < 6
    rerun = CliRunner().invoke(main, cmd[3:])  # the same command, again
    assert rerun.exit_code == 0, rerun.output
    assert f"6 points, {len(first)} done before, {6 - len(first)} to run" in rerun.output
    assert all(p.stat().st_mtime_ns == t for p, t in first.items())  # not solved again
    now = list((out / "points").glob("*.json"))
    assert len(now) == 6 and len(set(now) - set(first)) == 6 - len(first)
    df = pd.read_csv(out / "results.csv")
    assert len(df) == 6 and (df["status"] == "ok").all()
    assert "6 done before, 0 to run" in CliRunner().invoke(main, cmd[3:]).output


def test_failing_points_are_recorded_and_the_sweep_goes_on(cluster, tmp_path):
    c, _ = cluster
    f = write(tmp_path, """
[base]
variant = "compliance"
[[points]]
label = "fine"
history = 1
[[points]]
label = "invalid"
history = 0
[[points]]
label = "too big"
history = 6
[[points]]
label = "doors"
files = ["DOORS"]
[[points]]
label = "doors, positions"
files = ["DOORS"]
positions = 12
[solve]
solver = "native"
timeout = 1e-6
memory = 300
""".replace("DOORS", str(EXAMPLES / "doors.toml")))
    out = tmp_path / "out"
    r = CliRunner().invoke(main, ["sweep", str(f), "-o", str(out), "--scheduler", c.scheduler_address])
    assert r.exit_code == 1 and "5 points, 2 solved, 3 failed" in r.output
    df = pd.read_csv(out / "results.csv").set_index("label")
    assert df.loc["fine", "status"] == "timeout" and df.loc["fine", "lb"] < df.loc["fine", "ub"]
    assert df.loc["invalid", "status"] == "error" and "key 'history'" in df.loc["invalid", "error"]
    assert df.loc["too big", "status"] == "memory" and "300 MB" in df.loc["too big", "error"]
    assert pd.isna(df.loc["invalid", "lb"])
    # a task file (TASKS.md): goal1 is its best goal, the door ahead; its own rules hold
    doors = json.loads((out / "points" / f"{df.loc['doors', 'hash']}.json").read_text())
    assert doors["status"] == "timeout" and doors["goal"] == "door_ahead" and doors["config"]["task"]["name"] == "doors"
    assert df.loc["doors, positions", "status"] == "error" and "key 'positions'" in df.loc["doors, positions", "error"]
    types = pd.read_csv(out / "types.csv")
    assert {"p_goal1", "p_door_ahead"} <= set(types.columns)
    # failed points are tried again on a rerun, the finished one is not
    r = CliRunner().invoke(main, ["sweep", str(f), "-o", str(out), "--scheduler", c.scheduler_address])
    assert "2 done before, 3 to run" in r.output


@pytest.mark.parametrize("text,message", [
    ("[grid]\nverbal_cots = [0, -1]\n", "[grid]: unknown key 'verbal_cots'"),
    ("[grid]\nverbal_cost = -1\n", "[grid] verbal_cost: expected a list of values"),
    ("[grid]\nverbal_cost = []\n", "[grid] verbal_cost: the list is empty"),
    ("[base]\npreset = \"papr\"\n[grid]\nhistory = [1]\n", "[base] preset 'papr': unknown"),
    ("[base]\nhistry = 1\n[grid]\nhistory = [1]\n", "[base]: unknown key 'histry'"),
    ("[base]\nhistory = 1\n", "no [grid] and no [[points]]"),
    ("[grid]\nhistory = [1]\n[solve]\nprecison = 1\n", "[solve]: unknown key 'precison'"),
    ("[grid]\nhistory = [1]\n[solve]\nsolver = \"zmdp\"\n", "solver 'zmdp': not one of"),
    ("[grid]\nhistory = [1]\n[solve]\ntimeout = -3\n", "timeout -3: not a positive number"),
    ("[grid]\nhistory = [1]\n[[points]]\nhistory = 2\n", "[[points]] #1: key 'history' is also in [grid]"),
    ("[[points]]\nnoise = 0.1\nlabl = \"x\"\n", "[[points]] #1: unknown key 'labl'"),
    ("[grid]\nverbal_cost = [0, 0.0]\n", "points 1 and 2 are the same configuration"),
    ("[grids]\nhistory = [1]\n", "unknown table 'grids'"),
    ("[[points]]\nfiles = [\"nope.toml\"]\n", "nope.toml: no such file"),
    ("[base]\nfiles = 3\n[grid]\nhistory = [1]\n", "[base] files: expected a list of file names"),
    ("[grid]\n" + "\n".join(f"{k} = [{', '.join(str(i / 100) for i in range(40))}]"
                            for k in ("noise", "verbal_cost", "p_start_suboptimal", "discount")),
     "at most 100000 in one sweep"),
    ("[grid\nhistory = [1]\n", "not valid TOML"),
    ("\udcff\udcfe[grid]", "not valid TOML: not UTF-8"),
])
def test_bad_sweep_files_get_one_line_errors(tmp_path, text, message):
    f = write(tmp_path, text)
    r = CliRunner().invoke(main, ["sweep", str(f), "-o", str(tmp_path / "out")])
    assert r.exit_code == 2
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {f}") and message in lines[0], r.output
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("args,message", [
    (["--timeout", "-1"], "error: --timeout -1.0: not a positive number"),
    (["--memory", "nan"], "error: Invalid value for '--memory': 'nan' is not a finite number"),
    (["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "error: --workers and --scheduler: give one"),
    (["--scheduler", "tcp://127.0.0.1:1"], "error: --scheduler tcp://127.0.0.1:1: cannot connect")])
def test_bad_options_get_one_line_errors(tmp_path, monkeypatch, args, message):
    monkeypatch.setattr(sys.modules["momdp_gen.sweep.run"], "CONNECT_TIMEOUT", "1s")  # (10 s for a user)
    f = write(tmp_path, "[grid]\nhistory = [1]\n")
    r = CliRunner().invoke(main, ["sweep", str(f), "-o", str(tmp_path / "out"), *args])
    assert r.exit_code == 2 and r.output.startswith(message) and len(r.output.strip().splitlines()) == 1, r.output


def test_results_dir_that_is_a_file_is_refused(tmp_path):
    f = write(tmp_path, GRID)
    target = tmp_path / "results"
    target.write_text("mine")
    r = CliRunner().invoke(main, ["sweep", str(f), "-o", str(target)])
    assert r.exit_code == 2 and "is not a folder" in r.output and target.read_text() == "mine"


def test_hash_follows_what_changes_a_result(tmp_path):
    a = sweep.load_plan(write(tmp_path, "[grid]\nverbal_cost = [0, -1]\n"))
    b = sweep.load_plan(write(tmp_path, "[base]\nhistory = 1\n[grid]\nverbal_cost = [0.0, -1.0]\n", "b.toml"))
    assert [p.hash for p in a.points] == [p.hash for p in b.points]  # 0 is 0.0; the preset's history is 1
    c = sweep.load_plan(write(tmp_path, "[grid]\nverbal_cost = [0, -1]\n"), {"precision": 1e-2})
    d = sweep.load_plan(write(tmp_path, "[grid]\nverbal_cost = [0, -1]\n"), {"memory": 512})
    assert not {p.hash for p in c.points} & {p.hash for p in a.points}
    assert [p.hash for p in d.points] == [p.hash for p in a.points]  # a resource bound, not a parameter


def test_a_task_that_fails_in_dask_is_submitted_once_more(tmp_path, monkeypatch):
    """A task error that is not the point's (run_point records those) gets one more
    submission after Dask's own retry: a point whose first two runs fail so is solved;
    one that always fails is recorded with the error, once."""
    from distributed import Client, LocalCluster

    from momdp_gen.sweep import point as sweep_point
    real, log = sweep_point.run_point, tmp_path / "calls"  # (the task is a copy: it counts in a file)

    def flaky(job):
        with open(log, "a") as f:
            f.write(job["hash"] + "\n")
        if log.read_text().split().count(job["hash"]) <= 2 or job["config"]["verbal_cost"] == -1:
            raise RuntimeError("<asyncio.locks.Event object> is bound to a different event loop")
        return real(job)
    monkeypatch.setattr(sweep_point, "run_point", flaky)
    text = GRID.replace('variant = ["baseline", "compliance", "state_conveying", "full"]', 'variant = ["compliance"]')
    plan = sweep.load_plan(write(tmp_path, text))
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None,
                      silence_logs=logging.ERROR) as c, Client(c):
        records = sweep.run(plan, tmp_path / "out", scheduler=c.scheduler_address)
    by_cost = {r["config"]["verbal_cost"]: r for r in records.values()}
    assert by_cost[0]["status"] == by_cost[-0.5]["status"] == "ok"
    assert by_cost[-1]["status"] == "error" and "different event loop" in by_cost[-1]["error"]
    calls = log.read_text().split()
    assert sorted(calls.count(p.hash) for p in plan.points) == [3, 3, 4]  # Dask's retry, then ours
    assert "retry" not in by_cost[-1]


def test_the_tables_are_written_all_or_none(twelve, tmp_path):
    """results.csv and types.csv together or not at all: a target that cannot be written
    (types.csv a folder) leaves results.csv as it was."""
    plan, _, records = twelve
    out = tmp_path / "out"
    (out / "types.csv").mkdir(parents=True)
    (out / "results.csv").write_text("old\n")
    with pytest.raises(MomdpError):
        sweep.write_tables(out, plan, records)
    assert (out / "results.csv").read_text() == "old\n" and sorted(p.name for p in out.iterdir()) == [
        "results.csv", "types.csv"]
    (out / "types.csv").rmdir()
    written = sweep.write_tables(out, plan, records)
    assert written[:2] == [out / "results.csv", out / "types.csv"] and all(p.stat().st_size > 100 for p in written)


def test_a_point_solves_through_the_path_the_cli_takes(monkeypatch):
    """One owner of the solver choice: a point (in this process here) goes through
    `solve.pick` and `solve_model`, and a missing pomdpsol reads as it does in the CLI."""
    from momdp_gen import SolveSettings, solve
    from momdp_gen.errors import SolverError
    from momdp_gen.sweep import point
    calls = []
    real = solve.pick
    monkeypatch.setattr(solve, "pick", lambda *a: calls.append(a) or real(*a))
    rec = point.evaluate(build_config(variant="baseline"), {**sweep.SETTINGS, "solver": "native"})
    assert calls == [("native", None)] and rec["solver"] == "native" and rec["status"] == "ok"
    monkeypatch.delenv("MOMDP_POMDPSOL", raising=False)
    monkeypatch.setenv("PATH", "/nonexistent")
    with pytest.raises(SolverError) as sweep_err:
        point.evaluate(build_config(variant="baseline"), {**sweep.SETTINGS, "solver": "appl"})
    with pytest.raises(SolverError) as cli_err:
        solve.solve("paper", "unused.policy", SolveSettings(solver="appl"))
    assert str(sweep_err.value) == str(cli_err.value) and "pomdpsol not found" in str(cli_err.value)


def test_one_sweep_at_a_time_in_a_folder(tmp_path):
    """A second sweep into a folder a sweep is writing is refused in one line, the first's
    tables untouched (the lock follows the folder through a link too)."""
    from momdp_gen.sweep.records import check_output, locked
    plan = sweep.load_plan(write(tmp_path, "[grid]\nverbal_cost = [0]\n"))
    out = check_output(tmp_path / "out")
    link = tmp_path / "link"
    link.symlink_to(out)
    with locked(out):
        with pytest.raises(MomdpError, match="another sweep is running in this folder"):
            sweep.run(plan, link)
        r = CliRunner().invoke(main, ["sweep", str(tmp_path / "sweep.toml"), "-o", str(out)])
        assert r.exit_code == 2 and "another sweep is running" in r.stderr
    assert not (out / "results.csv").exists()


def test_a_folder_holds_one_sweep_files_tables(tmp_path):
    """A second sweep file run into a folder, after the first, rewrote results.csv with its
    own points only, without a word; it is refused, or with --replace made that sweep's
    (the first one's points stay in points/, so it resumes at once)."""
    one = write(tmp_path, '[base]\nhistory = 1\nvariant = "baseline"\n[grid]\nverbal_cost = [0]\n'
                          '[solve]\nsolver = "native"\n', "one.toml")
    two = write(tmp_path, '[base]\nhistory = 1\nvariant = "baseline"\n[grid]\nverbal_cost = [-1]\n'
                          '[solve]\nsolver = "native"\n', "two.toml")
    out = tmp_path / "out"
    assert CliRunner().invoke(main, ["sweep", str(one), "-o", str(out), "--quiet"]).exit_code == 0
    first = (out / "results.csv").read_bytes()
    assert CliRunner().invoke(main, ["sweep", str(one), "-o", str(out), "--quiet"]).exit_code == 0  # resumes
    r = CliRunner().invoke(main, ["sweep", str(two), "-o", str(out), "--quiet"])
    assert r.exit_code == 2 and "holds the tables of another sweep" in r.stderr and "one.toml" in r.stderr
    assert (out / "results.csv").read_bytes() == first
    r = CliRunner().invoke(main, ["sweep", str(two), "-o", str(out), "--quiet", "--replace"])
    assert r.exit_code == 0 and (out / "results.csv").read_bytes() != first
    assert len(list((out / "points").glob("*.json"))) == 2
    r = CliRunner().invoke(main, ["sweep", str(one), "-o", str(out), "--quiet", "--replace"])
    assert r.exit_code == 0 and (out / "results.csv").read_bytes() == first  # both points were kept
