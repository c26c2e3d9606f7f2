"""A sweep file read into a plan: its points (a hash each) and solve settings.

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
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

from ..errors import ConfigError, MomdpError
from ..solve import MAX_TIMEOUT, SOLVERS
from ..tasks.config import KEYS, PRESETS, from_sources, parse_toml

SETTINGS = {"solver": "auto", "precision": 1e-3, "timeout": None, "seed": 0, "memory": 2048.0, "pomdpsol": None}
HASHED = ("solver", "precision", "timeout", "seed")  # what changes a result (memory and paths do not)
MAX_POINTS = 100_000
# beyond these a point's kill timer or its address-space limit overflows
LARGEST = {"timeout": MAX_TIMEOUT, "memory": 1e9}
UNITS = {"timeout": "seconds", "memory": "MB"}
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

    @cached_property
    def columns(self) -> tuple[bool, bool]:
        """Whether the table has a label and a files column: looked at once, not per row
        (per row made a 100,000-point dry run quadratic)."""
        return any(q.label is not None for q in self.points), any(q.files for q in self.points)

    def row(self, p: Point) -> dict:
        labels, files = self.columns
        out = {"label": p.label} if labels else {}
        if files:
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
        if key in LARGEST and v > LARGEST[key]:
            raise ConfigError(f"{named}: more than {LARGEST[key]:g} ({UNITS[key]})")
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
        out.append((os.path.normpath(f), data))  # shown as sweep/../x.toml reads: x.toml
    return out


def _known(table: dict, where: str):
    for key in table:
        if key not in KEYS:
            raise ConfigError(f"{where}: unknown key {key!r} (known: {', '.join(KEYS)})")
