"""Performance figures, printed (never asserted). Each measurement runs in a fresh
process so its peak memory is its own. `make bench` runs this."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
BIG = ["variant=full", "history=4", "positions=19", "start=10"]

CHILD = r"""
import json, resource, sys, time
sys.path.insert(0, {root!r})
t0 = time.perf_counter()
{body}
print(json.dumps(dict(seconds=time.perf_counter() - t0,
                      peak_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, **extra)))
"""


def child(body: str) -> dict:
    code = CHILD.format(root=str(ROOT), body=body)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def gen(overrides, path):
    return child(f"""
from momdp_gen.tasks.config import build_config
from momdp_gen.tasks import build_model
from momdp_gen import pomdpx_write
m = build_model(build_config(overrides={overrides!r}))
pomdpx_write.write(m, {str(path)!r})
extra = dict(states=m.n_states)
""")


def read(path):
    return child(f"""
from momdp_gen import load_model
m = load_model({str(path)!r})
extra = dict(states=m.n_states)
""")


def native_cli(overrides, tmp: Path, repeat: int = 1) -> float:
    """Wall-clock seconds of the whole `momdp-gen solve` process, as APPL's is timed
    (the median of `repeat` runs)."""
    cmd = [str(Path(sys.executable).with_name("momdp-gen")), "solve", "paper", "--solver", "native", "--quiet",
           "-o", str(tmp / "n.policy")]
    for o in overrides:
        cmd += ["--set", o] if not o.startswith("variant=") else ["--variant", o.split("=", 1)[1]]
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        times.append(time.perf_counter() - t0)
    return sorted(times)[len(times) // 2]


def startup_floor() -> float:
    """Median wall-clock of a process that only imports numpy: what no native solve can go under."""
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", "import numpy"], check=True)
        times.append(time.perf_counter() - t0)
    return sorted(times)[2]


def native_solve(model, overrides=(), timeout=None):
    return child(f"""
from momdp_gen import load_model, sarsop
t1 = time.perf_counter()
m = load_model({str(model)!r}, {list(overrides)!r})
r = sarsop.solve(m, 1e-3, {timeout!r})
extra = dict(lower=r.lower, upper=r.upper, work=time.perf_counter() - t1)
""")


def appl_solve(binary, model, timeout=None, repeat: int = 1):
    """APPL's whole process (the median of `repeat` runs), its bound and its own timings."""
    cmd = [binary, str(model), "--precision", "1e-3", "-o", "b.policy"]
    if timeout:
        cmd += ["--timeout", str(timeout)]
    times = []
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(repeat):
            t0 = time.perf_counter()
            out = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp)
            times.append(time.perf_counter() - t0)
    secs = sorted(times)[len(times) // 2]
    sys.path.insert(0, str(ROOT))
    from momdp_gen.external.appl import parse_output
    run = parse_output(out.stdout)
    solve = run.rows[-1].time if run.rows else 0.0
    return {"seconds": secs, "lower": run.lower, "load": run.load_seconds, "work": (run.load_seconds or 0) + solve}


def main():
    sys.path.insert(0, str(ROOT))
    from momdp_gen.external.appl import find_pomdpsol
    binary = find_pomdpsol()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        print("== generation (issue 2; target: the large model in < 10 s and < 20 MB)")
        for label, ov in (("paper compliance", []), ("paper full", ["variant=full"]), ("full k=4 p=19", BIG)):
            f = tmp / (label.replace(" ", "_") + ".pomdpx")
            r = gen(ov, f)
            print(f"  {label:<18} {r['states']:>7} states  {r['seconds']:6.2f} s  peak {r['peak_mb']:6.0f} MB  "
                  f"file {f.stat().st_size / 1e6:6.2f} MB")
        tasks(tmp)
        print("== reading (issue 3; target: faster than APPL's loading)")
        flat = tmp / "RockSample_7_8.pomdp"  # the same model flat, 36 MB of Cassandra text
        child(f"from momdp_gen import load_model, write_model\nwrite_model(load_model({str(SHARED / 'appl/models/RockSample_7_8.pomdpx')!r}), "
              f"{str(flat)!r})\nextra = {{}}")
        examples = os.environ.get("MOMDP_APPL_EXAMPLES")  # APPL's examples/POMDPX, kept outside the repo
        appl_examples = [(f.stem, f) for f in sorted(Path(examples).glob("*.pomdpx"))] if examples else []
        for label, f in (("RockSample_7_8", SHARED / "appl/models/RockSample_7_8.pomdpx"),
                         ("full k=4 p=19", tmp / "full_k=4_p=19.pomdpx"),
                         ("RockSample .pomdp", flat), *appl_examples):
            r = read(f)
            line = f"  {label:<18} read {r['seconds']:6.2f} s  peak {r['peak_mb']:6.0f} MB"
            if binary:
                a = appl_solve(binary, f, timeout=1)
                line += f"   APPL loading {a['load']:.2f} s  ratio {r['seconds'] / max(a['load'], 1e-9):.2f}"
            print(line)
        if not examples:
            print("  (set MOMDP_APPL_EXAMPLES to APPL's examples/POMDPX to read them too)")
        print("== solving, whole process from the model to the policy (issue 4; `momdp-gen solve` vs `pomdpsol`)")
        for label, ov in (("paper k=1", ["variant=compliance"]), ("paper k=3", ["variant=compliance", "history=3"]),
                          ("full k=4 p=19", BIG)):
            r = native_solve("paper", ov)
            repeat = 1 if ov is BIG else 7  # short runs: the median of several
            r["seconds"] = native_cli(ov, tmp, repeat)
            line = f"  {label:<18} native {r['seconds']:7.2f} s  LB {r['lower']:.4f}"
            if binary:
                f = tmp / "m.pomdpx"
                gen(ov, f)
                a = appl_solve(binary, f, repeat=repeat)
                line += (f"   APPL {a['seconds']:7.2f} s  LB {a['lower']:.4f}  ratio native/APPL "
                         f"{r['seconds'] / a['seconds']:.2f}   (after start-up: native build+solve "
                         f"{r['work']:.3f} s, APPL's reported load+solve {a['work']:.2f} s)")
            print(line)
        print(f"  start-up floor: `python -c 'import numpy'` takes {startup_floor():.2f} s here")
        for label, name, secs in (("RockSample_7_8 60 s", "RockSample_7_8.pomdpx", 60),
                                  ("Hallway 15 s (flat, 21 observations; no target)", "Hallway.pomdp", 15)):
            model = SHARED / "appl/models" / name
            r = native_solve(model, timeout=secs)
            line = f"  {label}  native LB {r['lower']:.3f}"
            if binary:
                a = appl_solve(binary, model, timeout=secs)
                line += f"   APPL LB {a['lower']:.3f}  ratio {r['lower'] / a['lower']:.3f}"
            print(line)
        if not binary:
            print("  (no pomdpsol found: APPL columns left out; set MOMDP_POMDPSOL to compare)")
        policies_and_execution(tmp)
        learning(tmp)
        sweeps(tmp)
        pictures(tmp)
        signals(tmp)


def policies_and_execution(tmp: Path):
    """Issue 5 (policy reading, graphs) and issue 6 (executor, study)."""
    print("== policies (issue 5; targets: a 7,000-vector 256-wide policy read in < 0.5 s, every paper graph < 1 s)")
    big = tmp / "rs78.policy"
    r = child(f"""
import numpy as np
from momdp_gen import Policy, read_policy, write_policy
rng = np.random.default_rng(0)
write_policy(Policy(rng.normal(size=(7000, 256)) * 10, rng.integers(0, 13, 7000), rng.integers(0, 50, 7000), 50), {str(big)!r})
import pandas  # imported once per process by the reader; not the reading itself
t = time.perf_counter()
p = read_policy({str(big)!r})
extra = dict(read=time.perf_counter() - t, n=len(p.actions))
""")
    print(f"  read {r['n']} vectors x 256: {r['read']:.3f} s ({big.stat().st_size / 1e6:.1f} MB)")
    r = child("""
from momdp_gen import graph, sarsop
from momdp_gen.tasks.config import build_config
from momdp_gen.tasks import build_model
times = {}
for v in ("baseline", "compliance", "state_conveying", "full"):
    m = build_model(build_config(variant=v)); p = sarsop.solve(m).policy
    t = time.perf_counter(); g = graph.build(m, p); times[v] = (time.perf_counter() - t, g.number_of_nodes())
extra = dict(times=times)
""")
    for v, (secs, n) in r["times"].items():
        print(f"  graph of {v:<16} {n:>4} nodes  {secs:.3f} s")
    print("== execution (issue 6; targets: act + observe < 50 us median; 10,000 episodes < 5 s)")
    r = child("""
import numpy as np
from momdp_gen import sarsop
from momdp_gen.tasks.config import build_config
from momdp_gen.online.executor import Executor
from momdp_gen.online.study import run_study
from momdp_gen.tasks import build_model
out = {}
for v in ("baseline", "compliance", "state_conveying", "full"):
    m = build_model(build_config(variant=v)); p = sarsop.solve(m).policy
    task = m.task; ex = Executor(m, p); rng = np.random.default_rng(0)
    laps = []
    for _ in range(2000):
        if task.is_terminal(ex.x):
            ex.reset()
        x = ex.x
        t = time.perf_counter_ns()
        a = ex.act()
        ex.observe(task.next_x(x, a, int(rng.random() >= 0.5)))  # cw below 0.5
        laps.append(time.perf_counter_ns() - t)
    out[v] = float(np.median(laps)) / 1000
    if v == "compliance":
        t = time.perf_counter(); run_study(m, p, 10000); study = time.perf_counter() - t
extra = dict(median_us=out, study=study)
""")
    for v, us in r["median_us"].items():
        print(f"  act + observe, {v:<16} median {us:6.1f} us")
    print(f"  10,000 simulated episodes of the compliance model: {r['study']:.2f} s")


def line_task_file(path: Path, positions: int, start: int) -> Path:
    """The table as a task file with its states listed one by one (TASKS.md's form)."""
    moves = "\n".join(f'p{i} = {{ cw = "p{i - 1}", ccw = "p{i + 1}" }}' for i in range(1, positions - 1))
    path.write_text(f'[task]\nname = "table"\nmodes = ["cw", "ccw"]\nstart = "p{start}"\n'
                    f'goals = {{ p0 = 20.0, p{positions - 1} = 15.0 }}\n'
                    'actions = { cw = "rotate_cw", ccw = "rotate_ccw" }\n'
                    f'p_start = {{ cw = 0.5, ccw = 0.5 }}\n\n[task.move]\n{moves}\n')
    return path


def tasks(tmp: Path):
    """Issue 17: a task file's model costs no more per state than the table's."""
    print("== tasks (issue 17; target: a task file generates no slower per state than the table)")
    line = line_task_file(tmp / "line19.toml", 19, 10)
    doors = ROOT / "examples" / "doors.toml"
    cases = (("table preset, full k=4 p=19", [], BIG),
             ("the same as a task file", [str(line)], ["variant=full", "history=4"]),
             ("doors (3 modes), full k=3", [str(doors)], ["variant=full", "history=3"]))
    for label, files, overrides in cases:
        r = child(f"""
from momdp_gen.tasks.config import build_config
from momdp_gen.tasks import build_model
cfg = build_config(files={files!r}, overrides={overrides!r})
t1, c1 = time.perf_counter(), time.process_time()
m = build_model(cfg)
extra = dict(states=m.n_states, build=time.perf_counter() - t1, cpu=time.process_time() - c1,
             entries=sum(len(t.p) for t in m.transitions))
""")
        print(f"  {label:<28} {r['states']:>8} states  {r['build']:6.2f} s ({r['cpu']:5.2f} s CPU)  "
              f"{r['states'] / r['cpu']:>9,.0f} states and {r['entries'] / r['cpu']:>11,.0f} transition "
              f"entries per CPU second  peak {r['peak_mb']:5.0f} MB")
    print("  (CPU seconds: this machine is shared; a task of more modes and actions has more entries per state)")


def learning(tmp: Path):
    print("== learning (issue 7; target: a 1,000,000-row log in < 10 s)")
    logs = tmp / "logs.csv"
    child(f"""
from momdp_gen import learn
from momdp_gen.tasks.config import PAPER
df = learn.simulate_logs(3750, PAPER["prior_alpha"], PAPER["prior_compliance"], PAPER["t_alpha"], PAPER["levels"], steps=200)
learn.write_logs(df, {str(logs)!r})
extra = dict(rows=len(df))
""")
    r = child(f"""
from momdp_gen import learn
res = learn.learn(learn.read_logs({str(logs)!r}))
extra = dict(users=int(res.estimates["user"].nunique()))
""")
    rows = sum(1 for _ in open(logs)) - 1
    print(f"  read, check and learn {rows} rows ({r['users']} users): {r['seconds']:.2f} s, peak {r['peak_mb']:.0f} MB")


def pictures(tmp: Path):
    """Issue 14: the static graph of about 400 nodes in < 10 s; the report's size."""
    print("== pictures (issue 14; targets: a 400-node graph drawn in < 10 s; the report's size said)")
    for fmt in ("png", "svg"):
        r = child(f"""
from momdp_gen import load_model, read_policy
from momdp_gen.policygraph import graph as gr, view
m = load_model({str(ROOT / "policies" / "compliance.pomdpx")!r})
p = read_policy({str(ROOT / "policies" / "compliance.policy")!r})
g = gr.build(m, p, max_depth=60)
t = time.perf_counter(); c = time.process_time()
view.render(m, g, {str(tmp / "g.")!r} + {fmt!r}, {fmt!r})
extra = dict(nodes=g.number_of_nodes(), draw=time.perf_counter() - t, cpu=time.process_time() - c)
""")
        print(f"  compliance graph, {r['nodes']} nodes, as {fmt.upper()}: {r['draw']:.2f} s ({r['cpu']:.2f} s CPU)")
    r = child(f"""
from momdp_gen import load_model, read_policy
from momdp_gen.policygraph import report
m = load_model({str(ROOT / "policies" / "compliance.pomdpx")!r})
p = read_policy({str(ROOT / "policies" / "compliance.policy")!r})
page = report.build(m, p, "m", "p")
extra = dict(mb=len(page.encode()) / 1e6)
""")
    print(f"  report of the compliance policy (397-node graph, 4 sample runs): {r['mb']:.1f} MB "
          f"in {r['seconds']:.2f} s")


SWEEP = """
[base]
preset = "paper"
[grid]
variant = ["compliance", "full"]
verbal_cost = [0, -0.25, -0.5, -1, -2, -4]
history = [2, 3]
[solve]
solver = "native"
"""


def sweeps(tmp: Path):
    """Issue 15: the whole `momdp-gen sweep` command (cluster start-up included) on 1 and 2
    local workers; each point is a process of its own, so the ratio shows how well the
    points spread over the cores."""
    print("== sweeps (issue 15; target: 24 points on 2 workers in <= 0.6 of the time on 1)")
    f = tmp / "sweep.toml"
    f.write_text(SWEEP)
    wall = {}
    for n in (1, 2):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "momdp_gen.cli.gen", "sweep", str(f), "-o", str(tmp / f"sweep{n}"),
                        "--workers", str(n), "--quiet"], cwd=ROOT, check=True, capture_output=True)
        wall[n] = time.perf_counter() - t0
    import csv
    with open(tmp / "sweep1" / "results.csv") as fh:
        rows = list(csv.DictReader(fh))
    work = sum(float(r["seconds"]) for r in rows)
    print(f"  {len(rows)} points ({work:.1f} s of work in the points' processes): --workers 1 {wall[1]:.1f} s, "
          f"--workers 2 {wall[2]:.1f} s, ratio {wall[2] / wall[1]:.2f}")
    big = tmp / "big.toml"  # the documented maximum: 100,000 points, planned and listed
    big.write_text("[grid]\nverbal_cost = " + str([-i / 1000 for i in range(400)])
                   + "\nnoise = " + str([i / 10000 for i in range(250)]) + "\n")
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "momdp_gen.cli.gen", "sweep", str(big), "--dry-run", "-o",
                        str(tmp / "big")], cwd=ROOT, check=True, capture_output=True, text=True)
    print(f"  --dry-run of {r.stdout.splitlines()[-1].split()[0]} points: {time.perf_counter() - t0:.1f} s "
          "(target: linear in the points; 20,000 took 54 s before, 4 s after)")

def signals(tmp: Path):
    """Issue 12: SIGTERM during set-up and during the solve, to the policy written (< 2 s)."""
    import os
    import signal
    sys.path.insert(0, str(ROOT / "tests"))
    from test_signals import SLOW  # the set-up-heavy model of the tests: 60,000 states
    model = tmp / "slow.pomdpx"
    model.write_text(SLOW)
    print("== signals (issue 12; target: SIGTERM to the policy written in < 2 s)")
    for what, path, marker in (("during set-up", model, "set-up:"),
                               ("during the solve", SHARED / "appl" / "models" / "RockSample_7_8.pomdpx", " LB ")):
        out = tmp / "sig.policy"
        proc = subprocess.Popen([sys.executable, "-m", "momdp_gen.cli.gen", "solve", str(path), "--solver", "native",
                                 "--precision", "1e-9", "-o", str(out)], cwd=ROOT, text=True,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        for line in proc.stderr:
            if marker in line:
                break
        time.sleep(0.5)
        t0 = time.perf_counter()
        proc.send_signal(signal.SIGTERM)
        stdout, _ = proc.communicate()
        took = time.perf_counter() - t0
        print(f"  SIGTERM {what} ({path.name}): exit {proc.returncode} and the policy written in {took:.2f} s"
              f" ({'interrupted (SIGTERM)' in stdout and out.exists()}; load average {os.getloadavg()[0]:.1f} "
              f"on {os.cpu_count()} cores)")


if __name__ == "__main__":
    if sys.argv[1:] == ["sweep"]:  # `make bench-sweep`: this part alone
        with tempfile.TemporaryDirectory() as tmp:
            sweeps(Path(tmp))
    else:
        main()
