"""The embedded solver against APPL's pomdpsol, side by side, on every file of
../shared/corpus and APPL's own examples (issues 16, 25). Printed, never asserted.
Each solve runs in a child process of its own, so its peak memory is its own.

Both solvers are run once for the longest CPU budget; the bounds at a shorter budget
are read from the same run's progress table (the last row at or before that CPU
time: both tables count CPU seconds since the solve began, loading excluded), so a
10 s and a 60 s figure come from one 60 s run. Set-up is loading plus the initial
bounds (until the first trial); backups and trials per second count from the end of
set-up. Native counts the backups it makes: after a trial it skips a root's lower-bound
backup that would give the same vector (APPL makes it), so on TagAvoid (29 roots) its
backups per second understate its speed, and trials per second say more.

A file that a solver refuses (a discount of 1, a grammar APPL or we do not read) is
listed with that solver's one-line reason. "solved s" is the CPU time at which the gap
reached the precision (blank when the budget ended first), "whole s" the wall time of
the whole process, loading included.

pomdpsol is found as elsewhere (MOMDP_POMDPSOL, then PATH); APPL's examples in
--examples, else $MOMDP_APPL_EXAMPLES, else ../shared/appl/models (every .pomdpx/.pomdp
there); the corpus in --corpus, else ../shared/corpus (every .POMDP/.pomdp file in it);
more files or folders of models in --extra or $MOMDP_BENCH_EXTRA (separated by ':'),
so that models fetched from elsewhere join the table without a change here (public
files kept out of the repository: gym-pomdps' shopping_5, a 2 MB auvNavigation POMDPX),
each POMDPX with observed variables followed by its flat .pomdp export (auvNavigation:
13,824 flat observations, the large-observation case).
Without pomdpsol only the native columns are printed. --quick (or MOMDP_BENCH_QUICK=1)
is the 5 s budget alone, for checking; $MOMDP_BENCH_SECONDS sets the budgets too.

For the files that both solvers bring to the precision, the whole `momdp-gen solve`
command (Python's start-up and imports included) is timed beside APPL's whole process,
wall and CPU seconds (user + system of the child), median of 3.

    python benchmarks/appl_compare.py [--quick] [--seconds 5,30] [--models Tiger,Hallway] [--files aloha,4x3]
        [--extra DIR_OR_FILE:...] [--pairs 5]
"""
from __future__ import annotations

import argparse
import os
import shutil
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
EXTRA_ENV = "MOMDP_BENCH_EXTRA"  # more model files or folders, ':'-separated
MODEL_SUFFIXES = (".pomdpx", ".pomdp", ".xml")
WALL_CAP = 20  # an APPL run is stopped after this many times its budget of wall time and 5 minutes

# The native solve as a user's process runs it, printing the same table APPL prints.
NATIVE = r"""
import sys, time
sys.path.insert(0, {root!r})
from momdp_gen import load_model, sarsop, write_policy
t0 = time.process_time()
print("Loading the model ...", flush=True)
from momdp_gen.errors import MomdpError
try:
    m = load_model({model!r})
    m.check_solvable("the embedded solver")
except MomdpError as e:
    print("refused:", str(e).splitlines()[0], flush=True)
    raise SystemExit(2)
print(f"  loading time : {{time.process_time() - t0:.2f}}s", flush=True)
def row(r):  # a Progress record as a row of APPL's table
    print(f" {{r.time:.4f}} {{r.trials}} {{r.backups}} {{r.lower:.6g}} {{r.upper:.6g}} {{r.gap:.6g}} "
          f"{{r.alphas}} {{r.beliefs}}", flush=True)
r = sarsop.solve(m, {precision!r}, {timeout!r}, progress=row)
write_policy(r.policy, {out!r})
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
    refused: str | None = None  # the solver's one line when it did not solve the file
    cpu: float | None = None  # CPU seconds of the whole process

    def solved_at(self) -> float | None:
        """CPU seconds at which the precision was reached, if it was."""
        return self.rows[-1].time if self.rows and self.reason == "target precision reached" else None

    def at(self, seconds: float):
        """The last row at or before `seconds` of solve CPU time (None if set-up was longer)."""
        got = [r for r in self.rows if r.time <= seconds + 1e-9]
        return got[-1] if got else None

    def per_second(self, what: str = "backups") -> float | None:
        """Backups (or trials) per CPU second after set-up."""
        if len(self.rows) < 2:
            return None
        first, last = self.rows[0], self.rows[-1]
        span = last.time - first.time
        return (getattr(last, what) - getattr(first, what)) / span if span > 0 else None


def run_child(cmd: list[str], cwd: str, env: dict | None = None) -> tuple[str, float, float, str, float | None]:
    """stdout, peak resident MB, wall seconds, stderr and CPU seconds (user + system) of one
    child process. The peak and the CPU come from /usr/bin/time: a child forked from this
    (numpy-loaded) process would report at least this process's size in its own ru_maxrss."""
    t0 = time.perf_counter()
    peak_file = Path(cwd) / "peak"
    timer = ["/usr/bin/time", "-f", "%M %U %S", "-o", str(peak_file)] if os.path.exists("/usr/bin/time") else []
    err_file = Path(cwd) / "stderr"
    with open(err_file, "w") as err:
        proc = subprocess.Popen(timer + cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=err, text=True, env=env)
        out = proc.stdout.read()
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.stdout.close()
    peak, cpu = usage.ru_maxrss, usage.ru_utime + usage.ru_stime
    if timer:
        try:
            kb, user, system = peak_file.read_text().split()[-3:]
            peak, cpu = int(kb), float(user) + float(system)
        except (OSError, ValueError):
            pass
    return out, peak / 1024, wall, err_file.read_text(errors="replace"), cpu


def parse(out: str, peak: float, wall: float, err: str = "", cpu: float | None = None) -> Run:
    from momdp_gen.external.appl import parse_output
    run = parse_output(out)
    init = run.rows[0].time if run.rows else None  # the first row is printed when set-up ends
    setup = None if init is None else (run.load_seconds or 0.0) + init
    refused = None
    if not run.rows and run.reason is None:
        said = [ln.strip() for ln in (out + "\n" + err).splitlines() if ln.strip()]
        refused = next((ln for ln in said if ln.startswith("refused:") or "rror" in ln), said[-1] if said else "no output")
        refused = refused.removeprefix("refused:").strip()[:110]
    return Run(run.rows, run.load_seconds, setup, peak, wall, run.reason, refused, cpu)


def native(model: Path, timeout: float, tmp: str, precision: float = 1e-3) -> Run:
    code = NATIVE.format(root=str(ROOT), model=str(model), precision=precision, timeout=timeout,
                         out=str(Path(tmp) / "native.policy"))
    return parse(*run_child([sys.executable, "-c", code], tmp))


def appl(binary: str, model: Path, timeout: float, tmp: str, precision: float = 1e-3) -> Run:
    """APPL's run, stopped at WALL_CAP x the budget of wall time: its --timeout does not cover
    its set-up, which on the flat auvNavigation had not ended after 163 s of CPU."""
    cap = WALL_CAP * timeout + 300
    cmd = [binary, str(model), "--precision", str(precision), "--timeout", str(timeout), "-o", "appl.policy"]
    run = parse(*run_child(["timeout", str(cap), *cmd] if shutil.which("timeout") else cmd, tmp))
    if not run.rows and run.wall >= cap:
        run.refused = f"no bounds within {cap:.0f} s of wall time (stopped there)"
    return run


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


def model_files(folder: Path, suffixes=MODEL_SUFFIXES) -> list[Path]:
    """Every model file under a folder (not the solvers' outputs), in name order."""
    return sorted((p for p in folder.rglob("*") if p.is_file() and p.suffix.lower() in suffixes
                   and "outputs" not in p.relative_to(folder).parts), key=lambda p: p.name.lower())


def extra_files(spec: str | None) -> list[Path]:
    """The models of --extra / $MOMDP_BENCH_EXTRA: files, or every model file in a folder."""
    out = []
    for part in (spec or "").split(":"):
        p = Path(part)
        if part and p.is_dir():
            out += model_files(p)
        elif part and p.is_file():
            out.append(p)
        elif part:
            print(f"  (extra: {part} is neither a file nor a folder; left out)")
    return out


def fmt(v, spec=".4g", none="-"):
    return none if v is None else format(v, spec)


def ratio(a, b):
    return None if a is None or b is None or b == 0 else a / b


def corpus_files(folder: Path) -> list[Path]:
    """Every model file of the corpus (pomdp-solve's .POMDP files and the project's own
    export), in name order."""
    return model_files(folder, (".pomdp",))


def with_flat_exports(files: list[Path], tmp: str) -> list[Path]:
    """The files, each POMDPX with observed variables followed by its flat .pomdp export
    (written in tmp): the large-observation case (auvNavigation: 144 observations and 96
    observed states as POMDPX, 13,824 observations flat)."""
    from momdp_gen import formats, load_model
    out = []
    for p in files:
        out.append(p)
        if p.suffix.lower() != ".pomdp":
            m = load_model(p)
            if m.n_x > 1:
                flat = Path(tmp) / f"{p.stem}.flat.pomdp"
                formats.write_model(m, flat)
                out.append(flat)
    return out


def compare(title: str, files: list[Path], binary, budgets):
    """The side-by-side table, one file after another (one solver at a time)."""
    longest = max(budgets)
    print(f"== {title}: CPU seconds (both solvers' --timeout: solve time, loading excluded)")
    cols = ([f"LB@{b:g}s" for b in budgets] + [f"UB@{b:g}s" for b in budgets]
            + ["backup/s", "trial/s", "set-up s", "solved s", "whole s", "peak MB", "load"])
    print(f"  {'model':<24} {'solver':<7}" + "".join(f"{c:>10}" for c in cols))
    for model in files:
        name = model.name[:24]
        with tempfile.TemporaryDirectory() as tmp:
            runs = {"native": native(model, longest, tmp)}
            if binary:
                runs["APPL"] = appl(binary, model, longest, tmp)
        load = os.getloadavg()[0]
        figs = {}
        for who, r in runs.items():
            if r.refused is not None:
                print(f"  {name:<24} {who:<7} refused: {r.refused}")
                continue
            rows = [r.at(b) for b in budgets]
            figs[who] = ([x.lower if x else None for x in rows] + [x.upper if x else None for x in rows]
                         + [r.per_second(), r.per_second("trials"), r.setup, r.solved_at(), r.wall, r.peak_mb])
            print(f"  {name:<24} {who:<7}" + "".join(f"{fmt(v):>10}" for v in figs[who]) + f"{load:>10.1f}")
        if len(figs) == 2:
            n, a = figs["native"], figs["APPL"]
            # Bounds: (native - APPL) / |APPL| (LB: >= -1e-3 meets the rule; UB: <= 1e-3);
            # the rest native / APPL.
            k = len(budgets)
            diffs = [None if x is None or y is None else (x - y) / max(abs(y), 1e-12) for x, y in zip(n[:2 * k], a[:2 * k])]
            rats = [ratio(x, y) for x, y in zip(n[2 * k:], a[2 * k:])]
            print(f"  {'':<24} {'rel, n/A':<7}" + "".join(f"{fmt(v, '+.1e'):>10}" for v in diffs)
                  + "".join(f"{fmt(v, '.2f'):>10}" for v in rats))
            nodes = (runs["native"].rows[-1].beliefs if runs["native"].rows else None,
                     runs["APPL"].rows[-1].beliefs if runs["APPL"].rows else None)
            print(f"  {'':<24} belief nodes at the end: native {fmt(nodes[0], 'd')}, APPL {fmt(nodes[1], 'd')}")
            if runs["native"].solved_at() is not None and runs["APPL"].solved_at() is not None:
                whole_process(model, binary)
    if not files:
        print("  (no models found)")
    if not binary:
        print("  (no pomdpsol found: APPL columns left out; set MOMDP_POMDPSOL to compare)")


def whole_process(model: Path, binary: str, repeat: int = 3) -> None:
    """`momdp-gen solve` as a user runs it beside pomdpsol, both to the precision: wall and
    CPU seconds of the whole process (start-up and imports included), medians."""
    got = {"native": [], "APPL": []}
    env = dict(os.environ, PYTHONPATH=str(ROOT))  # this checkout's code
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(repeat):
            _, _, wall, _, cpu = run_child([sys.executable, "-m", "momdp_gen.cli.gen", "solve", str(model),
                                            "--solver", "native", "--quiet", "-o", str(Path(tmp) / "n.policy")], tmp, env)
            got["native"].append((wall, cpu))
            _, _, wall, _, cpu = run_child([binary, str(model), "--precision", "1e-3", "-o", "a.policy"], tmp)
            got["APPL"].append((wall, cpu))
    med = {who: (statistics.median(w for w, _ in v), statistics.median(c for _, c in v)) for who, v in got.items()}
    (nw, nc), (aw, ac) = med["native"], med["APPL"]
    print(f"  {'':<24} whole process to precision (median of {repeat}): `momdp-gen solve` {nw:.2f} s wall, "
          f"{nc:.2f} s CPU; pomdpsol {aw:.2f} s wall, {ac:.2f} s CPU; native - APPL {nw - aw:+.2f} s wall, "
          f"{nc - ac:+.2f} s CPU (load {os.getloadavg()[0]:.1f})")


def pick(files: list[Path], only: str | None) -> list[Path]:
    """The files whose name contains one of the comma-separated words (all without)."""
    words = [w.lower() for w in (only or "").split(",") if w]
    return [f for f in files if not words or any(w in f.name.lower() for w in words)]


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
    print("== small models: in-process solve (reported, not a target since issue 25) beside the whole process (median of 7)")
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
    ap.add_argument("--corpus", default=str(SHARED / "corpus"), help="folder of the corpus (default ../shared/corpus)")
    ap.add_argument("--extra", default=os.environ.get(EXTRA_ENV),
                    help=f"more model files or folders, ':'-separated (default ${EXTRA_ENV})")
    ap.add_argument("--seconds", default=os.environ.get("MOMDP_BENCH_SECONDS", "5,30"),
                    help="CPU budgets, comma-separated (default 5,30, or $MOMDP_BENCH_SECONDS)")
    ap.add_argument("--quick", action="store_true", default=os.environ.get("MOMDP_BENCH_QUICK") == "1",
                    help="the 5 s budget alone, for checking (or MOMDP_BENCH_QUICK=1)")
    ap.add_argument("--models", help="only APPL's examples of these names (comma-separated; default all)")
    ap.add_argument("--files", help="only the files whose names contain one of these words (every part)")
    ap.add_argument("--pairs", type=int, default=5, help="paired whole-process runs per table-carrying model")
    ap.add_argument("--only", choices=["examples", "corpus", "extra", "table", "small"], help="one part only")
    args = ap.parse_args(argv)
    from momdp_gen.external.appl import find_pomdpsol
    binary = find_pomdpsol()
    folder = examples_dir(args.examples)
    budgets = [5.0] if args.quick else [float(s) for s in args.seconds.split(",")]
    print(f"(the machine is shared: CPU-time budgets for the solves, medians for the short figures; "
          f"load average {os.getloadavg()[0]:.1f} at the start)")
    if args.only in (None, "small"):
        small_models(binary, folder)
    if args.only in (None, "table"):
        table_models_pairwise(binary, args.pairs)
    if args.only in (None, "corpus"):
        corpus = Path(args.corpus)
        compare(f"the corpus, {corpus}", pick(corpus_files(corpus), args.files) if corpus.is_dir() else [],
                binary, budgets)
    if args.only in (None, "examples"):
        files = model_files(folder) if folder.is_dir() else []
        if args.models:
            names = [m for m in args.models.split(",") if m]
            files = [f for f in files if f.stem in names]
            missing = [n for n in names if n not in {f.stem for f in files}]
            if missing:
                print(f"  (not in {folder}: {', '.join(missing)}; set {EXAMPLES_ENV} to APPL's examples/POMDPX)")
        compare(f"APPL's examples, {folder}", pick(files, args.files), binary, budgets)
    if args.only in (None, "extra") and args.extra:
        with tempfile.TemporaryDirectory() as tmp:
            compare(f"more models ({args.extra}), with the flat exports of their POMDPX",
                    pick(with_flat_exports(extra_files(args.extra), tmp), args.files), binary, budgets)
    print(f"(load average {os.getloadavg()[0]:.1f} at the end)")


if __name__ == "__main__":
    main()
