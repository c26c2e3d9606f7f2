"""A sweep run on Dask: local worker processes or an existing dask.distributed cluster
(its futures and retries), each point in a process of its own (`point`), the records
and the tables written as the points come back."""
from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import MomdpError, one_line
from ..runtime.atomic import write_text
from .plan import DONE, HASHED, Plan
from .records import check_output, locked, read_records, write_record, write_tables


@dataclass
class Progress:
    total: int
    skipped: int  # done before this run
    done: int = 0
    failed: int = 0
    started: float = field(default_factory=time.perf_counter)

    @property
    def remaining(self) -> int:
        return self.total - self.skipped - self.done - self.failed

    @property
    def elapsed(self) -> float:
        return time.perf_counter() - self.started

    @property
    def left(self) -> float | None:
        """Seconds left, at this run's pace so far (None before the first point)."""
        finished = self.done + self.failed
        return self.elapsed / finished * self.remaining if finished else None


CONNECT_TIMEOUT = "10s"  # how long --scheduler tries an address before it gives up


def _ctrl_c_is_the_sweeps():
    """A plugin for local workers: Ctrl-C at the terminal goes to the sweep, which
    closes the cluster, instead of each worker printing its own traceback. It is set
    up again on a worker that is restarted. (Defined here so that reading a plan does
    not import distributed; cloudpickle sends the class itself.)"""
    from distributed.diagnostics.plugin import WorkerPlugin

    class IgnoreSigint(WorkerPlugin):
        def setup(self, worker):
            import signal
            signal.signal(signal.SIGINT, signal.SIG_IGN)
    return IgnoreSigint()


class _cluster:
    """A Dask client: on an existing scheduler, or on a LocalCluster of worker processes
    (one thread each: a point is one process) that is closed on the way out."""

    def __init__(self, workers=None, scheduler=None):
        self.workers, self.scheduler, self.cluster, self.client = workers, scheduler, None, None

    def __enter__(self):
        import logging

        from distributed import Client, LocalCluster
        if self.scheduler:
            try:
                self.client = Client(self.scheduler, timeout=CONNECT_TIMEOUT)
            except (OSError, TimeoutError, ValueError) as err:
                raise MomdpError(f"--scheduler {self.scheduler}: cannot connect ({one_line(err, 300)})") from None
            self._check_workers()
            return self
        # everything on 127.0.0.1; the scheduler's HTTP server on a free port, not 8787
        self.cluster = LocalCluster(n_workers=self.workers or os.cpu_count() or 1, threads_per_worker=1,
                                    processes=True, host="127.0.0.1", dashboard_address="127.0.0.1:0",
                                    memory_limit=0, silence_logs=logging.ERROR)
        self.client = Client(self.cluster)
        self.client.register_plugin(_ctrl_c_is_the_sweeps(), name="momdp-gen-sweep-sigint")
        return self

    def _check_workers(self):
        """The scheduler (which unpickles the tasks) and every worker must import momdp_gen;
        asked with a builtin, which they can unpickle without it."""
        expr = "__import__('importlib.util').util.find_spec('momdp_gen') is not None"
        try:
            found = {"the scheduler": self.client.run_on_scheduler(eval, expr)}
            found.update(self.client.run(eval, expr))
        except Exception as err:  # noqa: BLE001 - a cluster that cannot run a builtin
            self.client.close()
            raise MomdpError(f"--scheduler {self.scheduler}: the cluster cannot be asked ({one_line(err, 300)})") from None
        missing = [w for w, ok in found.items() if not ok]
        if missing:
            self.client.close()
            raise MomdpError(f"--scheduler {self.scheduler}: momdp_gen cannot be imported on {missing[0]}"
                             + (f" and {len(missing) - 1} more" if len(missing) > 1 else "")
                             + "; install momdp-gen where the scheduler and the workers run")

    def __exit__(self, *exc):
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()

    def where(self) -> str:
        n = len(self.client.scheduler_info().get("workers", {}))
        if self.scheduler:
            return f"{self.scheduler} ({n} worker{'s' * (n != 1)} now)"
        return f"{n} local worker process{'es' * (n != 1)}"


def run(plan: Plan, out, workers: int | None = None, scheduler: str | None = None,
        on_start=None, on_point=None, replace: bool = False) -> dict[str, dict]:
    """Run the points not yet recorded in `out`; return every record of the plan.
    `on_start(progress, where)` (where is None when no point needs a worker) and
    `on_point(progress, record)` report progress. A folder holds one sweep file's
    tables: another's is refused unless `replace` (its points stay in points/)."""
    out = check_output(out, [plan.path])
    with locked(out):
        claim(out, plan, replace)
        return _run_locked(plan, out, workers, scheduler, on_start, on_point)


OWNER = ".sweep.json"  # RESULTS_DIR's record of the sweep file its tables are made from


def claim(out, plan: Plan, replace: bool) -> None:
    """Make `out` the folder of this sweep file. A second sweep file's run rewrote
    results.csv and types.csv with its own points, and the first one's rows were gone
    from them without a word."""
    import json
    mine = os.path.realpath(plan.path)
    f = Path(out) / OWNER
    try:
        owner = json.loads(f.read_text()).get("sweep")
    except (OSError, ValueError, AttributeError):
        owner = None  # a new folder, or one from before this record: its tables are this run's
    if owner and owner != mine and not replace and (Path(out) / "results.csv").exists():
        raise MomdpError(f"{out}: holds the tables of another sweep ({owner}); give another -o, or --replace "
                         "to make them this sweep's (the finished points stay in points/ either way)")
    if owner != mine:
        write_text(f, json.dumps({"sweep": mine}) + "\n")


def _run_locked(plan: Plan, out, workers, scheduler, on_start, on_point) -> dict[str, dict]:
    records = {h: r for h, r in read_records(out, plan).items() if r.get("status") in DONE}
    todo = [p for p in plan.points if p.hash not in records]
    valid = [p for p in todo if p.config is not None]
    prog = Progress(len(plan.points), len(records))

    def finish(p, rec):
        rec.update(hash=p.hash, label=p.label, config=p.config if p.config is not None else p.raw,
                   settings={k: plan.settings[k] for k in HASHED}, keys=plan.row(p))
        write_record(out, rec)
        records[p.hash] = rec
        if rec["status"] in DONE:
            prog.done += 1
        else:
            prog.failed += 1
        if on_point:
            on_point(prog, rec)

    def invalid():  # an invalid configuration fails here, without a worker
        for p in todo:
            if p.config is None:
                finish(p, {"status": "error", "error": p.error, "seconds": 0.0})
    if not valid:
        if on_start:
            on_start(prog, None)
        invalid()
        write_tables(out, plan, records)
        return records
    with _cluster(workers, scheduler) as ctx:
        prog.started = time.perf_counter()  # the pace is the points', not the cluster's start-up
        if on_start:
            on_start(prog, ctx.where())
        try:
            invalid()
            _run_on(ctx.client, valid, plan, finish, lambda: write_tables(out, plan, records))
        finally:  # also when interrupted: the table shows what is done and what is pending
            write_tables(out, plan, records)
    return records


def _run_on(client, todo, plan, finish, write):
    """Submit the points (Dask retries a point whose worker died) and record each as it
    comes back, in whatever order; `write` the tables now and then, for a look mid-sweep.
    A task that fails in Dask itself rather than in the point (run_point records the
    point's own failures) is submitted once more: distributed can raise, for a task that
    was moving off a killed worker, an error of its own event loop."""
    from distributed import as_completed

    from .point import run_point

    def submit(p):
        job = {"hash": p.hash, "config": p.config, "settings": plan.settings}
        key = f"point-{p.hash}-{os.urandom(4).hex()}"  # unique: a killed sweep's tasks may still run
        return client.submit(run_point, job, retries=1, pure=False, key=key)

    futures = {submit(p): p for p in todo}
    again = set()
    done = as_completed(list(futures))
    due = time.perf_counter() + 5
    for fut in done:
        p = futures.pop(fut)
        rec, in_dask = _result(fut)
        if in_dask and p.hash not in again:
            again.add(p.hash)
            nxt = submit(p)
            futures[nxt] = p
            done.add(nxt)
            continue
        finish(p, rec)
        if time.perf_counter() > due:  # every 5 s, or less often when the tables are large
            t = time.perf_counter()
            write()
            due = time.perf_counter() + max(5, 20 * (time.perf_counter() - t))


def _result(fut) -> tuple[dict, bool]:
    """What the point's task returned, or why the task itself failed, and whether it
    failed in Dask (not in the point, whose failures run_point records)."""
    from distributed.scheduler import KilledWorker
    try:
        return fut.result(), False
    except KilledWorker:
        return {"status": "lost", "error": "the workers running it died each time (Dask gave up after its retries)"}, False
    except Exception as err:  # noqa: BLE001 - one point's failure is recorded, the sweep goes on
        return {"status": "error", "error": f"{type(err).__name__}: {one_line(err, 300)}"}, True


class Jobs:
    """Many small tasks (evaluate's chunks of episodes) on the sweep's Dask path: the same
    local worker processes or scheduler, the data they share scattered once."""

    def __init__(self, ctx: _cluster):
        self.client, self.where = ctx.client, ctx.where()

    def scatter(self, obj):
        return self.client.scatter(obj, broadcast=True)

    def map(self, fn, calls):
        """fn(*args, **kwargs) for each (args, kwargs) of calls; yields (index, result) as
        they finish. Closing the generator early (an interrupted run) cancels the rest."""
        from distributed import as_completed
        futures = {self.client.submit(fn, *args, pure=False, retries=1, **kwargs): i
                   for i, (args, kwargs) in enumerate(calls)}
        try:
            for fut in as_completed(list(futures)):
                yield futures[fut], fut.result()
        finally:
            self.client.cancel(list(futures))


class jobs:
    """`with jobs(workers, scheduler) as j:` a Jobs on local workers or a cluster."""

    def __init__(self, workers=None, scheduler=None):
        self.ctx = _cluster(workers, scheduler)

    def __enter__(self) -> Jobs:
        return Jobs(self.ctx.__enter__())

    def __exit__(self, *exc):
        return self.ctx.__exit__(*exc)
