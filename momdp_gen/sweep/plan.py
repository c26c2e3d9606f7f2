"""Sweeps: many configurations generated, solved and evaluated, on local worker
processes or an existing dask.distributed cluster.

A sweep file (TOML) holds `[base]` (a preset and keys), `[grid]` (lists of values,
crossed) and/or `[[points]]` (listed configurations), and `[solve]` (solver,
precision, timeout, seed, memory). Each point is keyed by a hash of its full
configuration and solve settings; its record is written to RESULTS_DIR/points/
as soon as it comes back, so a rerun skips what is done. Dask does the
scheduling and the retries (a worker that dies costs only its point); each point
runs in a process of its own (momdp_gen.sweep.point), which bounds its memory.
"""
from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..runtime.atomic import outputs as all_or_none
from ..runtime.atomic import write_text
from ..tasks.config import KEYS, PRESETS, from_sources, parse_toml
from ..errors import ConfigError, MomdpError

SOLVERS = ("auto", "native", "appl")
SETTINGS = {"solver": "auto", "precision": 1e-3, "timeout": None, "seed": 0, "memory": 2048.0, "pomdpsol": None}
HASHED = ("solver", "precision", "timeout", "seed")  # what changes a result (memory and paths do not)
MAX_POINTS = 100_000
DONE = ("ok", "timeout")  # statuses a rerun keeps; failed points are tried again
COLUMNS = ("hash", "status", "lb", "ub", "goal1", "verbal", "seconds", "solver", "error")
SALT = "momdp-gen sweep 1"


@dataclass
class Point:
    raw: dict  # the preset with the point's keys over it, as written (the table's columns)
    config: dict | None  # validated; None when the configuration is invalid
    error: str | None  # why it is invalid
    hash: str
    label: str | None = None
    files: list[str] | None = None  # the point's own configuration files


@dataclass
class Plan:
    path: str
    keys: list[str]  # the swept keys, in the file's order
    points: list[Point]
    settings: dict = field(default_factory=dict)

    def row(self, p: Point) -> dict:
        out = {"label": p.label} if any(q.label is not None for q in self.points) else {}
        if any(q.files for q in self.points):
            out["files"] = " ".join(p.files or [])
        for k in self.keys:
            v = p.raw.get(k)
            out[k] = json.dumps(v) if isinstance(v, (list, dict)) else v
        return out


def point_hash(config: dict, settings: dict) -> str:
    """The same configuration and solve settings give the same hash, however written (0 and
    0.0, keys in any order, a key left at the preset's value or given it)."""
    doc = {"salt": SALT, "config": config, "solve": {k: settings.get(k) for k in HASHED}}
    return hashlib.sha256(json.dumps(doc, sort_keys=True, separators=(",", ":")).encode()).hexdigest()[:16]


def check_settings(settings: dict, where: str) -> dict:
    """The [solve] table (or the command's options) checked, each error naming its key."""
    out = dict(SETTINGS)
    for key, v in settings.items():
        if key not in SETTINGS:
            raise ConfigError(f"{where}: unknown key {key!r} (known: {', '.join(SETTINGS)})")
        if v is None:
            continue
        named = f"{where} {v!r}" if where.startswith("--") else f"{where}: {key} {v!r}"
        if key == "solver" and v not in SOLVERS:
            raise ConfigError(f"{named}: not one of {', '.join(SOLVERS)}")
        if key in ("precision", "timeout", "memory") and (
                isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0):
            raise ConfigError(f"{named}: not a positive number")
        if key == "seed" and (isinstance(v, bool) or not isinstance(v, int) or v < 0):
            raise ConfigError(f"{named}: not a non-negative integer")
        if key == "pomdpsol" and not isinstance(v, str):
            raise ConfigError(f"{named}: not a path")
        out[key] = float(v) if key in ("precision", "timeout", "memory") else v
    return out


def load_plan(path, overrides: dict | None = None) -> Plan:
    """Read a sweep file into its points; `overrides` (the command's options) replace [solve].
    Configuration files named by `files` are read here, so the workers need none of them."""
    path = str(path)
    data = parse_toml(path)
    for table in data:
        if table not in ("base", "grid", "points", "solve"):
            raise ConfigError(f"{path}: unknown table {table!r} (known: base, grid, points, solve)")
    for table in ("base", "grid", "solve"):
        if not isinstance(data.get(table, {}), dict):
            raise ConfigError(f"{path}: {table!r} must be a table ([{table}])")
    base = dict(data.get("base", {}))
    preset = base.pop("preset", "paper")
    if preset not in PRESETS:
        raise ConfigError(f"{path}: [base] preset {preset!r}: unknown (known: {', '.join(PRESETS)})")
    base_files = _files(base.pop("files", []), path, "[base]")
    _known(base, f"{path}: [base]")
    grid = data.get("grid", {})
    _known(grid, f"{path}: [grid]")
    for key, values in grid.items():
        if not isinstance(values, list):
            raise ConfigError(f"{path}: [grid] {key}: expected a list of values, got {values!r}")
        if not values:
            raise ConfigError(f"{path}: [grid] {key}: the list is empty")
    listed = data.get("points", [])
    if not isinstance(listed, list) or not all(isinstance(p, dict) for p in listed):
        raise ConfigError(f"{path}: 'points' must be an array of tables ([[points]])")
    listed = [_listed(p, i, path, grid) for i, p in enumerate(listed, 1)]
    if not grid and not listed:
        raise ConfigError(f"{path}: no [grid] and no [[points]]: nothing to sweep")
    n = max(len(listed), 1) * math.prod(len(v) for v in grid.values())
    if n > MAX_POINTS:
        raise ConfigError(f"{path}: {n} points (the grid over {', '.join(grid)}); at most {MAX_POINTS} in one sweep")
    settings = check_settings(dict(data.get("solve", {})), f"{path}: [solve]")
    for key, v in (overrides or {}).items():  # the command's options, each named as typed
        if v is not None:
            settings[key] = check_settings({key: v}, f"--{key}")[key]
    keys = list(dict.fromkeys([k for p in listed for k in p["keys"]] + list(grid)))
    points, seen = [], {}
    for lp in listed or [{"keys": {}, "files": [], "label": None, "where": None}]:
        for combo in itertools.product(*grid.values()):
            sources = base_files + [(f"{path}: [base]", base)] + lp["files"]
            sources += [(lp["where"], lp["keys"]), (f"{path}: [grid]", dict(zip(grid, combo)))]
            p = _point(preset, sources, settings, lp)
            if p.hash in seen:
                raise ConfigError(f"{path}: points {seen[p.hash] + 1} and {len(points) + 1} are the same "
                                  "configuration (a value listed twice?)")
            seen[p.hash] = len(points)
            points.append(p)
    return Plan(path, keys, points, settings)


def _point(preset, sources, settings, listed) -> Point:
    """One point: its configuration validated as `--config` files are, or the error."""
    raw = copy.deepcopy(PRESETS[preset])
    for _, keys in sources:
        raw.update(copy.deepcopy(keys))
    try:
        cfg, error = from_sources(preset, sources), None
    except ConfigError as err:
        cfg, error = None, str(err)
    files = [f for f, _ in listed["files"]] or None
    return Point(raw, cfg, error, point_hash(cfg if cfg is not None else raw, settings), listed["label"], files)


def _listed(p: dict, i: int, path: str, grid: dict) -> dict:
    where = f"{path}: [[points]] #{i}"
    keys = {k: v for k, v in p.items() if k not in ("label", "files")}
    _known(keys, where)
    if "label" in p and not isinstance(p["label"], str):
        raise ConfigError(f"{where}: label {p['label']!r} is not a string")
    both = sorted(set(keys) & set(grid))
    if both:
        raise ConfigError(f"{where}: key {both[0]!r} is also in [grid]")
    return {"keys": keys, "files": _files(p.get("files", []), path, f"[[points]] #{i}"),
            "label": p.get("label"), "where": where}


def _files(names, path: str, where: str) -> list[tuple[str, dict]]:
    """Configuration files (as `--config` takes them), relative to the sweep file."""
    if isinstance(names, str):
        names = [names]
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise ConfigError(f"{path}: {where} files: expected a list of file names, got {names!r}")
    out = []
    for name in names:
        f = Path(path).parent / name
        try:
            data = parse_toml(f)
            _known(data, str(f))
        except MomdpError as err:  # missing, not a file, too large, not TOML
            raise ConfigError(f"{path}: {where} files: {err}") from None
        out.append((str(f), data))
    return out


def _one_line(err) -> str:
    """Dask's messages run over several lines; a record's error and ours are one."""
    text = " ".join(str(err).split())
    return text if len(text) <= 300 else text[:297] + "..."


def _known(table: dict, where: str):
    for key in table:
        if key not in KEYS:
            raise ConfigError(f"{where}: unknown key {key!r} (known: {', '.join(KEYS)})")


# -- results on disk ------------------------------------------------------------------

def points_dir(out) -> Path:
    return Path(out) / "points"


def read_records(out, plan: Plan) -> dict[str, dict]:
    """The plan's points already recorded in RESULTS_DIR (a record that cannot be read
    counts as missing: it is computed again)."""
    got = {}
    for p in plan.points:
        f = points_dir(out) / f"{p.hash}.json"
        try:
            got[p.hash] = json.loads(f.read_text())
        except (OSError, ValueError):
            continue
    return got


def write_record(out, rec: dict) -> None:
    write_text(points_dir(out) / f"{rec['hash']}.json", json.dumps(rec, indent=1, sort_keys=True) + "\n")


def tables(plan: Plan, records: dict):
    """results.csv's frame (one row per point, in the plan's order) and the per-type frame."""
    import pandas as pd
    rows, types = [], []
    for p in plan.points:
        rec = records.get(p.hash, {"status": "pending"})
        row = plan.row(p)
        row.update({c: rec.get(c) for c in COLUMNS})
        row["hash"] = p.hash
        rows.append(row)
        for t in rec.get("types") or []:
            types.append({**plan.row(p), "hash": p.hash, **t})
    keys = list(plan.row(plan.points[0]))
    goals = list(dict.fromkeys(k for t in types for k in t if k.startswith("p_")))  # each task's goals
    per_type = keys + ["hash", "alpha", "compliance"] + goals + ["steps", "verbal", "return"]
    return pd.DataFrame(rows, columns=keys + list(COLUMNS)), pd.DataFrame(types, columns=per_type)


def write_tables(out, plan: Plan, records: dict) -> list[Path]:
    """results.csv and types.csv (and results.parquet when pyarrow is present), all of
    them or none (the outputs' one rule)."""
    df, types = tables(plan, records)
    out = Path(out)
    written = [out / "results.csv", out / "types.csv"]
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        pyarrow = None
    with all_or_none() as files:
        files.write_text(written[0], df.to_csv(index=False))
        files.write_text(written[1], types.to_csv(index=False))
        if pyarrow is not None:
            written.append(out / "results.parquet")
            df.to_parquet(files.path(written[2]), index=False)
    return written


def check_output(out, inputs=()) -> Path:
    """RESULTS_DIR is a folder (made if missing); the tables in it follow the output rules."""
    from ..runtime import outputs
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise MomdpError(f"{out}: exists and is not a folder (RESULTS_DIR is a folder)")
    outputs.check([out / "results.csv", out / "types.csv", out / "results.parquet"], inputs)
    try:
        points_dir(out).mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise MomdpError(f"{out}: cannot make the folder: {e.strerror}") from None
    return out


# -- running ----------------------------------------------------------------------------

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
                self.client = Client(self.scheduler, timeout="10s")
            except (OSError, TimeoutError, ValueError) as err:
                raise MomdpError(f"--scheduler {self.scheduler}: cannot connect ({_one_line(err)})") from None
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
            raise MomdpError(f"--scheduler {self.scheduler}: the cluster cannot be asked ({_one_line(err)})") from None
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
        on_start=None, on_point=None) -> dict[str, dict]:
    """Run the points not yet recorded in `out`; return every record of the plan.
    `on_start(progress, where)` (where is None when no point needs a worker) and
    `on_point(progress, record)` report progress."""
    out = check_output(out, [plan.path])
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
        return {"status": "error", "error": f"{type(err).__name__}: {_one_line(err)}"}, True
