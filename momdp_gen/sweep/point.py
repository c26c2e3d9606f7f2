"""One point of a sweep: generate, solve, evaluate, in a process of its own.

A Dask task (`run_point`) starts a fresh Python for each point, so the point's
memory can be bounded (an address-space limit, whatever the worker is shared
with) and a point that overruns can be killed without taking the worker along.
What the point computes (`evaluate`) is the library's own path: the configuration,
the generator, `sarsop.solve` or APPL's `pomdpsol`, the policy graph and the
audit's outcomes per human type.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

from ..runtime.threads import ONE_THREAD


def kill_after(timeout: float) -> float:
    """Seconds after which a point's process is killed: generation and evaluation come on
    top of the solver's timeout. Without a timeout a point runs to the precision."""
    return 3 * timeout + 60


AUDIT_DEPTH = 60  # as `momdp-gen audit` (its default --max-depth), so the figures agree
ROOT = Path(__file__).resolve().parents[2]  # where momdp_gen is, for the point's process


def evaluate(config: dict, settings: dict) -> dict:
    """Generate, solve and evaluate one validated configuration, in this process. Library
    errors (a solver failure) propagate as `MomdpError`."""
    import numpy as np

    from ..policygraph import audit, graph
    from ..tasks import build_model

    model = build_model(config)  # validated by the plan
    from ..sarsop.solver import TIMEOUT
    policy, lb, ub, reason, used = _solve(model, settings)
    g = graph.build(model, policy, AUDIT_DEPTH)
    types = audit.human_types(model, g, AUDIT_DEPTH)
    px = model.initial.sum(axis=1)
    x0 = int(np.flatnonzero(px > 0)[0])
    prior = model.initial[x0] / px[x0]
    goal = model.task.best_goal  # goal1 on the table; another task's goal of highest reward
    # APPL's watchdog says "Preset timeout reached (loading included)"
    return {"status": "timeout" if reason.startswith(TIMEOUT) else "ok",
            "lb": lb, "ub": ub, "reason": reason, "solver": used, "goal": goal,
            "goal1": float(sum(p * t[f"p_{goal}"] for p, t in zip(prior, types))),
            "verbal": float(sum(p * t["verbal"] for p, t in zip(prior, types))),
            "vectors": int(len(policy.actions)), "types": types}


def _solve(model, settings):
    """(policy, lb, ub, reason, solver used): the CLI's path, `solve.solve_model`."""
    from dataclasses import fields

    from ..solve import SolveSettings, solve_model
    known = {f.name for f in fields(SolveSettings)}
    out = solve_model(model, SolveSettings(**{k: v for k, v in settings.items() if k in known}))
    return out.policy, float(out.lower), float(out.upper), out.reason, out.solver


def run_point(job: dict) -> dict:
    """The Dask task: run one point in a child process and return its record. A failure
    of the point is in the record; only the loss of this worker escapes (Dask retries)."""
    settings = job["settings"]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT)] + [p for p in [os.environ.get("PYTHONPATH")] if p]),
               **ONE_THREAD)
    timeout = settings.get("timeout")
    limit = kill_after(timeout) if timeout else None
    from ..external.appl import die_with
    t0 = time.perf_counter()
    try:
        proc = subprocess.run([sys.executable, "-c", "from momdp_gen.sweep.point import child; child()"],
                              input=json.dumps(job), capture_output=True, text=True, env=env,
                              timeout=limit, start_new_session=True,  # Ctrl-C at the terminal is the sweep's
                              preexec_fn=die_with(os.getpid()))  # and it dies with this worker
    except subprocess.TimeoutExpired:
        return _failed("timeout", f"killed after {limit:g} s (its solver timeout is {timeout:g} s)", t0)
    lines = proc.stdout.strip().splitlines()
    if proc.returncode == 0 and lines and lines[-1].startswith("{"):
        rec = json.loads(lines[-1])
    elif proc.returncode < 0:
        rec = _failed("error", f"its process was killed by signal {-proc.returncode}"
                      + (" (out of memory?)" if proc.returncode == -9 else ""), t0)
    else:
        tail = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        rec = _failed("error", f"its process failed with exit code {proc.returncode}: {tail}", t0)
    rec["worker"] = _worker_name()
    return rec


def _failed(status, error, t0):
    return {"status": status, "error": error, "seconds": time.perf_counter() - t0}


def _worker_name():
    try:
        from distributed import get_worker
        return get_worker().address
    except (ImportError, ValueError):
        return None


def child():
    """The point's process: read the job on stdin, print its record as one JSON line."""
    import resource
    job = json.load(sys.stdin)
    settings = job["settings"]
    t0 = time.perf_counter()
    memory = settings.get("memory")
    if memory:
        limit = int(memory * 2 ** 20)
        _, hard = resource.getrlimit(resource.RLIMIT_AS)
        resource.setrlimit(resource.RLIMIT_AS, (limit if hard == resource.RLIM_INFINITY else min(limit, hard), hard))
    from ..errors import MomdpError
    try:
        rec = evaluate(job["config"], settings)
        rec["seconds"] = time.perf_counter() - t0
    except MemoryError:
        rec = _failed("memory", f"over its memory bound of {memory:g} MB", t0)
    except MomdpError as err:
        rec = _failed("error", str(err), t0)
    except Exception as err:  # noqa: BLE001 - a point's bug is recorded, the sweep goes on
        rec = _failed("error", f"{type(err).__name__}: {err}", t0)
    print(json.dumps(rec))
