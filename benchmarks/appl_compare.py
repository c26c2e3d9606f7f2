"""The embedded solver against APPL's pomdpsol on APPL's own examples, side by side
(issue 16). Printed, never asserted. Each solve runs in a child process of its own,
so its peak memory (ru_maxrss from wait4) is its own.

Both solvers are run once for the longest CPU budget; the bounds at a shorter budget
are read from the same run's progress table (the last row at or before that CPU
time: both tables count CPU seconds since the solve began, loading excluded), so a
10 s and a 60 s figure come from one 60 s run. Set-up is loading plus the initial
bounds (until the first trial); backups per second count from the end of set-up.

pomdpsol is found as elsewhere (MOMDP_POMDPSOL, then PATH); APPL's examples in
--examples, else $MOMDP_APPL_EXAMPLES, else ../shared/appl/models (what is there).
Without pomdpsol only the native columns are printed.

    python benchmarks/appl_compare.py [--seconds 10,60] [--models Tiger,Hallway] [--pairs 5]
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
SHARED = ROOT.parent / "shared"
EXAMPLES_ENV = "MOMDP_APPL_EXAMPLES"
MODELS = ("Tiger", "Hallway", "Hallway2", "TagAvoid", "RockSample_7_8", "RockSample_11_11")

# The native solve as a user's process runs it, printing the same table APPL prints.
NATIVE = r"""
import sys, time
sys.path.insert(0, {root!r})
from momdp_gen import load_model, sarsop, policy
t0 = time.process_time()
print("Loading the model ...", flush=True)
m = load_model({model!r})
print(f"  loading time : {{time.process_time() - t0:.2f}}s", flush=True)
def row(r):  # a Progress record as a row of APPL's table
    print(f" {{r.time:.4f}} {{r.trials}} {{r.backups}} {{r.lower:.6g}} {{r.upper:.6g}} {{r.gap:.6g}} "
          f"{{r.alphas}} {{r.beliefs}}", flush=True)
r = sarsop.solve(m, {precision!r}, {timeout!r}, progress=row)
policy.write(r.policy, {out!r})
print(r.reason, flush=True)
"""


@dataclass
class Run:
    rows: list            # external.appl.Row, in order
    load: float | None    # CPU seconds of loading
    setup: float | None   # loading + initial bounds (CPU seconds until the first trial)
    peak_mb: float
    wall: float
    reason: str | None

    def at(self, seconds: float):
        """The last row at or before `seconds` of solve CPU time (None if set-up was longer)."""
        got = [r for r in self.rows if r.time <= seconds + 1e-9]
        return got[-1] if got else None

    def backups_per_second(self) -> float | None:
        if len(self.rows) < 2:
            return None
        first, last = self.rows[0], self.rows[-1]
        span = last.time - first.time
        return (last.backups - first.backups) / span if span > 0 else None


def run_child(cmd: list[str], cwd: str) -> tuple[str, float, float]:
    """stdout, peak resident MB and wall seconds of one child process. The peak comes
    from /usr/bin/time: a child forked from this (numpy-loaded) process would report
    at least this process's size in its own ru_maxrss."""
    t0 = time.perf_counter()
    peak_file = Path(cwd) / "peak"
    timer = ["/usr/bin/time", "-f", "%M", "-o", str(peak_file)] if os.path.exists("/usr/bin/time") else []
    proc = subprocess.Popen(timer + cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    out = proc.stdout.read()
    _, status, usage = os.wait4(proc.pid, 0)
    proc.stdout.close()
    peak = usage.ru_maxrss
    if timer:
        try:
            peak = int(peak_file.read_text().split()[-1])
        except (OSError, ValueError, IndexError):
            pass
    return out, peak / 1024, time.perf_counter() - t0


def parse(out: str, peak: float, wall: float) -> Run:
    from momdp_gen.external.appl import parse_output
    run = parse_output(out)
    init = run.rows[0].time if run.rows else None  # the first row is printed when set-up ends
    setup = None if init is None else (run.load_seconds or 0.0) + init
    return Run(run.rows, run.load_seconds, setup, peak, wall, run.reason)


def native(model: Path, timeout: float, tmp: str, precision: float = 1e-3) -> Run:
    code = NATIVE.format(root=str(ROOT), model=str(model), precision=precision, timeout=timeout,
                         out=str(Path(tmp) / "native.policy"))
    return parse(*run_child([sys.executable, "-c", code], tmp))


def appl(binary: str, model: Path, timeout: float, tmp: str, precision: float = 1e-3) -> Run:
    cmd = [binary, str(model), "--precision", str(precision), "--timeout", str(timeout), "-o", "appl.policy"]
    return parse(*run_child(cmd, tmp))


def examples_dir(option: str | None) -> Path:
    for cand in (option, os.environ.get(EXAMPLES_ENV)):
        if cand:
            return Path(cand)
    return SHARED / "appl/models"


def find_model(folder: Path, name: str) -> Path | None:
    for ext in (".pomdpx", ".pomdp"):
        if (folder / (name + ext)).is_file():
            return folder / (name + ext)
    return None


def fmt(v, spec=".4g", none="-"):
    return none if v is None else format(v, spec)


def ratio(a, b):
    return None if a is None or b is None or b == 0 else a / b


def compare_examples(binary, folder: Path, models, budgets):
    """The side-by-side table on APPL's examples."""
    longest = max(budgets)
    print(f"== the embedded solver against APPL on APPL's examples (issue 16), CPU seconds, "
          f"examples from {folder}")
    cols = [f"LB@{b:g}s" for b in budgets] + [f"UB@{b:g}s" for b in budgets] + ["backup/s", "set-up s", "peak MB"]
    head = f"  {'model':<17} {'solver':<7}" + "".join(f"{c:>10}" for c in cols)
    print(head)
    found = False
    for name in models:
        model = find_model(folder, name)
        if model is None:
            print(f"  {name:<17} (not in {folder}; set {EXAMPLES_ENV} to APPL's examples/POMDPX)")
            continue
        found = True
        with tempfile.TemporaryDirectory() as tmp:
            runs = {"native": native(model, longest, tmp)}
            if binary:
                runs["APPL"] = appl(binary, model, longest, tmp)
        figs = {}
        for who, r in runs.items():
            rows = [r.at(b) for b in budgets]
            figs[who] = ([x.lower if x else None for x in rows] + [x.upper if x else None for x in rows]
                         + [r.backups_per_second(), r.setup, r.peak_mb])
            print(f"  {name:<17} {who:<7}" + "".join(f"{fmt(v):>10}" for v in figs[who]))
        if binary:
            n, a = figs["native"], figs["APPL"]
            # Bounds: native - APPL (LB: >= 0 is as good; UB: <= 0 is as good); the rest native/APPL.
            k = len(budgets)
            diffs = [None if x is None or y is None else x - y for x, y in zip(n[:2 * k], a[:2 * k])]
            rats = [ratio(x, y) for x, y in zip(n[2 * k:], a[2 * k:])]
            print(f"  {'':<17} {'n-A, n/A':<7}" + "".join(f"{fmt(v, '+.3g'):>10}" for v in diffs)
                  + "".join(f"{fmt(v, '.2f'):>10}" for v in rats))
            nodes = (runs["native"].rows[-1].beliefs if runs["native"].rows else None,
                     runs["APPL"].rows[-1].beliefs if runs["APPL"].rows else None)
            print(f"  {'':<17} belief nodes at the end: native {fmt(nodes[0], 'd')}, APPL {fmt(nodes[1], 'd')}")
    if not found:
        print(f"  (no example models found: set {EXAMPLES_ENV} to APPL's examples/POMDPX folder)")
    if not binary:
        print("  (no pomdpsol found: APPL columns left out; set MOMDP_POMDPSOL to compare)")


def native_cli(model_args: list[str], out: str) -> float:
    """Wall seconds of `momdp-gen solve` (run as `python -m momdp_gen.cli.gen`, this checkout's code)."""
    cmd = [sys.executable, "-m", "momdp_gen.cli.gen", "solve", *model_args, "--solver", "native", "--quiet", "-o", out]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, cwd=ROOT)
    return time.perf_counter() - t0


def appl_cli(binary: str, model: str, cwd: str) -> float:
    t0 = time.perf_counter()
    subprocess.run([binary, model, "--precision", "1e-3", "-o", "a.policy"], check=True, capture_output=True, cwd=cwd)
    return time.perf_counter() - t0


def table_models_pairwise(binary, pairs: int):
    """Whole process, model file to policy, alternating native and APPL run by run."""
    print(f"== the paper's `full` model, whole process from the model file to the policy, "
          f"{pairs} pairs (native, APPL) run alternately; wall seconds, medians")
    from momdp_gen.formats.pomdpx import write as pomdpx_write
    from momdp_gen.tasks import build_model
    from momdp_gen.tasks.config import build_config
    for history in (3, 4):
        with tempfile.TemporaryDirectory() as tmp:
            f = str(Path(tmp) / f"full_h{history}.pomdpx")
            m = build_model(build_config(variant="full", overrides=[f"history={history}"]))
            pomdpx_write.write(m, f)
            n_t, a_t, rats = [], [], []
            for _ in range(pairs):
                n_t.append(native_cli([f], str(Path(tmp) / "n.policy")))
                if binary:
                    a_t.append(appl_cli(binary, f, tmp))
                    rats.append(n_t[-1] / a_t[-1])
            line = f"  full history={history} ({m.n_states} states)  native {statistics.median(n_t):6.2f} s"
            if binary:
                line += (f"   APPL {statistics.median(a_t):6.2f} s   native/APPL median of pair ratios "
                         f"{statistics.median(rats):.2f} (pairs {', '.join(f'{r:.2f}' for r in rats)})")
            print(line)


SMALL = r"""
import sys, time
sys.path.insert(0, {root!r})
t0 = time.perf_counter()
from momdp_gen import load_model, sarsop
t1 = time.perf_counter()
m = load_model({model!r}, {overrides!r}, {variant!r})
t2 = time.perf_counter()
times = []
for _ in range(7):
    t = time.process_time(); r = sarsop.solve(m); times.append(time.process_time() - t)
times.sort()
print(t1 - t0, t2 - t1, times[0], times[3], r.lower, r.upper)
"""


def small_models(binary, folder: Path):
    """In-process solve time (CPU seconds, median of 7 in one process) beside the whole
    process (wall seconds, median of 7)."""
    print("== small models: in-process solve (target < 0.05 s) beside the whole process (median of 7)")
    cases = [("Tiger", str(find_model(folder, "Tiger") or SHARED / "appl/models/Tiger.pomdpx"), [], None),
             ("paper k=1", "paper", [], "compliance")]
    for label, model, ov, variant in cases:
        code = SMALL.format(root=str(ROOT), model=model, overrides=ov, variant=variant)
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
        imp, load, best, med, lb, ub = (float(v) for v in out.stdout.split())
        with tempfile.TemporaryDirectory() as tmp:
            args = [model] + (["--variant", variant] if variant else [])
            whole = statistics.median(native_cli(args, str(Path(tmp) / "n.policy")) for _ in range(7))
            line = (f"  {label:<10} in-process solve {med:.3f} s (best {best:.3f}), import {imp:.2f} s, "
                    f"load {load:.3f} s; whole process {whole:.2f} s")
            if binary:
                f = model
                if model == "paper":
                    from momdp_gen import formats
                    from momdp_gen.load import load_model
                    f = str(Path(tmp) / "k1.pomdpx")
                    formats.write_model(load_model("paper", [], variant), f)
                line += f"; APPL whole process {statistics.median(appl_cli(binary, f, tmp) for _ in range(7)):.2f} s"
            print(line)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--examples", help=f"folder of APPL's example models (default ${EXAMPLES_ENV})")
    ap.add_argument("--seconds", default="10,60", help="CPU budgets, comma-separated (default 10,60)")
    ap.add_argument("--models", default=",".join(MODELS))
    ap.add_argument("--pairs", type=int, default=5, help="paired whole-process runs per table-carrying model")
    ap.add_argument("--only", choices=["examples", "table", "small"], help="one part only")
    args = ap.parse_args(argv)
    from momdp_gen.external.appl import find_pomdpsol
    binary = find_pomdpsol()
    folder = examples_dir(args.examples)
    budgets = [float(s) for s in args.seconds.split(",")]
    print("(the machine is shared: CPU-time budgets for the solves, medians for the short figures)")
    if args.only in (None, "small"):
        small_models(binary, folder)
    if args.only in (None, "table"):
        table_models_pairwise(binary, args.pairs)
    if args.only in (None, "examples"):
        compare_examples(binary, folder, [m for m in args.models.split(",") if m], budgets)


if __name__ == "__main__":
    main()
