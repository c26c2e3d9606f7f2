"""`momdp-run evaluate` beside APPL's pomdpeval (issue 26): the same model, the same
policy (APPL's own, saved beside its pomdpeval output in ../shared/appl/outputs), the
same episodes and steps, one-step lookahead as pomdpeval chooses; per run the wall and
CPU time of the whole process, the mean and its 95% interval. Printed, never asserted.

pomdpeval is found beside pomdpsol (MOMDP_POMDPEVAL, then the folder of MOMDP_POMDPSOL,
then PATH); without it only our columns are printed.

    python benchmarks/evaluate_compare.py [--runs 3]
"""
from __future__ import annotations

import argparse
import json
import os
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
CASES = [  # model, policy, episodes, steps
    ("Tiger.pomdpx", "tiger.eval100000.policy", 100_000, 60),
    ("RockSample_7_8.pomdpx", "rocksample_7_8.eval10000.policy", 10_000, 100),
]
SEED = 7


def pomdpeval() -> str | None:
    cand = os.environ.get("MOMDP_POMDPEVAL")
    sol = os.environ.get("MOMDP_POMDPSOL") or shutil.which("pomdpsol")
    if not cand and sol:
        cand = str(Path(sol).with_name("pomdpeval"))
    cand = cand or shutil.which("pomdpeval")
    return cand if cand and os.access(cand, os.X_OK) else None


def run_timed(cmd, cwd=None):
    """stdout, wall seconds and CPU seconds (user + system) of the child process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    out = subprocess.run(cmd, capture_output=True, text=True, cwd=cwd).stdout
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return out, wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def ours(model, policy, episodes, steps):
    cmd = [sys.executable, "-m", "momdp_gen.cli.run", "evaluate", str(model), str(policy), "--episodes",
           str(episodes), "--steps", str(steps), "--seed", str(SEED), "--lookahead", "--json", "--quiet"]
    out, wall, cpu = run_timed(cmd)
    row = json.loads(out.splitlines()[0])
    return wall, cpu, row


def start_up():
    """Wall seconds of the interpreter importing what `evaluate` cannot do without (numpy
    with BLAS on one thread, as `evaluate` loads it, and click): a floor under any run."""
    code = ("import os; os.environ.update(OPENBLAS_NUM_THREADS='1', OMP_NUM_THREADS='1', MKL_NUM_THREADS='1'); "
            "import numpy, click")
    return run_timed([sys.executable, "-c", code])[1]


def appl(binary, model, policy, episodes, steps, tmp):
    cmd = [binary, str(model), "--policy-file", str(policy), "--simLen", str(steps), "--simNum", str(episodes),
           "--srand", str(SEED)]
    out, wall, cpu = run_timed(cmd, cwd=tmp)
    m = re.search(r"^\s*\d+\s+([-\d.]+)\s+\(([-\d.]+), ([-\d.]+)\)", out, re.M)
    return wall, cpu, tuple(float(g) for g in m.groups()) if m else (float("nan"),) * 3


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3, help="runs of each; the fastest is shown")
    args = ap.parse_args()
    if not (SHARED / "appl").is_dir():
        print(f"evaluate vs pomdpeval: skipped ({SHARED / 'appl'} is absent)")
        return
    binary = pomdpeval()
    print(f"evaluate vs pomdpeval (seed {SEED}, one-step lookahead; fastest of {args.runs}; load "
          f"{os.getloadavg()[0]:.1f}){'' if binary else ': pomdpeval not found, ours only'}")
    print("'start-up': the interpreter importing numpy and click alone; 'one episode': the same command on 1 "
          "episode (start-up, reading, set-up, the exact value); 'simulation': the CPU seconds evaluate reports")
    print(f"{'model':<16} {'episodes x steps':>17}  {'ours: wall/cpu s':>16} {'start-up / one episode / simulation':>36} "
          f"{'mean (95% interval) at the belief':>36}"
          + (f"  {'pomdpeval: wall/cpu s':>21} {'mean (95% interval)':>30}" if binary else ""))
    for model, policy, episodes, steps in CASES:
        mp, pp = SHARED / "appl" / "models" / model, SHARED / "appl" / "outputs" / policy
        runs, ones, bares = [], [], []
        for _ in range(args.runs):  # interleaved, so that the host's speed weighs on each alike
            runs.append(ours(mp, pp, episodes, steps))
            ones.append(ours(mp, pp, 1, steps)[0])
            bares.append(start_up())
        wall, cpu, row = min(runs, key=lambda r: r[0])
        one, bare = min(ones), min(bares)
        sim = min(r[2]["seconds"] for r in runs)
        line = (f"{model.split('.')[0]:<16} {f'{episodes:,} x {steps}':>17}  {f'{wall:.2f}/{cpu:.2f}':>16} "
                f"{f'{bare:.2f} / {one:.2f} / {sim:.2f}':>36} "
                f"{'%.4f (%.4f, %.4f)' % (row['belief_mean'], row['belief_ci_low'], row['belief_ci_high']):>36}")
        if binary:
            with tempfile.TemporaryDirectory() as tmp:
                aw, ac, (am, alo, ahi) = min((appl(binary, mp, pp, episodes, steps, tmp) for _ in range(args.runs)),
                                             key=lambda r: r[0])
            line += f"  {f'{aw:.2f}/{ac:.2f}':>21} {'%.4f (%.4f, %.4f)' % (am, alo, ahi):>30}"
        print(line)


if __name__ == "__main__":
    main()
