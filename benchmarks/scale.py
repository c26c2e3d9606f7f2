"""The largest models: `momdp-gen solve` (generate and solve with the embedded solver, as a
user runs it) on the paper's full variant at history 6 and 7 and the three-door task at
history 4, each in its own process: wall and CPU time, peak memory (the process's max
RSS) and bytes per state, with the load. Printed, never asserted. `make bench-scale`
runs this; name cases to run only those (`python benchmarks/scale.py h7`)."""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

CASES = {  # name: (model, variant, overrides, states)
    "h6": ("paper", "full", ["history=6"], 1_433_275),
    "h7": ("paper", "full", ["history=7"], 6_319_200),
    "doors4": (str(ROOT / "examples" / "doors.toml"), "full", ["history=4"], 1_072_100),
}


def run(name: str, tmp: str) -> None:
    from momdp_gen.runtime.limits import STATE_BYTES, machine_memory, max_states, size
    model, variant, overrides, states = CASES[name]
    mem = machine_memory()
    if mem is not None and states * STATE_BYTES > mem * 3 // 4:
        print(f"{name:>7}  skipped: {states:,} states need about {size(states * STATE_BYTES)}, "
              f"this machine has {size(mem)}")
        return
    sets = [a for o in overrides for a in ("--set", o)]
    cmd = [sys.executable, "-m", "momdp_gen.cli.gen", "solve", model, "--variant", variant, *sets,
           "--solver", "native", "--quiet", "-o", str(Path(tmp) / f"{name}.policy")]
    env = dict(os.environ, MOMDP_MAX_STATES=str(max(max_states(), states)))
    load = os.getloadavg()[0]
    t = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _, status, use = os.wait4(proc.pid, 0)  # this child's own rusage: its CPU and max RSS
    wall = time.perf_counter() - t
    out, err = proc.stdout.read(), proc.stderr.read()
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode:
        print(f"{name:>7}  failed ({proc.returncode}): {err.strip() or out.strip()}")
        return
    peak = use.ru_maxrss * 1024  # bytes (ru_maxrss is in KiB on Linux)
    summary = (out or err).strip().split(": ", 1)[-1]  # without the temporary policy's path
    print(f"{name:>7} {states:>10,} {wall:>7.1f} {use.ru_utime + use.ru_stime:>7.1f} {peak / 1e9:>7.2f} "
          f"{peak / states:>8.0f}   {load:>4.1f} / {os.getloadavg()[0]:<4.1f}  {summary}", flush=True)


def main(names=tuple(CASES)) -> None:
    unknown = [n for n in names if n not in CASES]
    if unknown:
        sys.exit(f"unknown case {unknown[0]!r}: one of {', '.join(CASES)}")
    print(f"{os.cpu_count()} cores; `momdp-gen solve MODEL --variant full --set history=K --solver native`")
    print(f"{'case':>7} {'states':>10} {'wall s':>7} {'CPU s':>7} {'peak GB':>7} {'B/state':>8}   "
          f"load before/after  summary")
    with tempfile.TemporaryDirectory(prefix="momdp-scale-") as tmp:
        for name in names:
            run(name, tmp)


if __name__ == "__main__":
    main(*[tuple(sys.argv[1:])] if sys.argv[1:] else [])
