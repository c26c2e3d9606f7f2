"""A sweep's results on disk: RESULTS_DIR/points/HASH.json per point, written as each
comes back (so a rerun skips what is done), and the tables made from them,
results.csv and types.csv (and results.parquet with pyarrow), all or none."""
from __future__ import annotations

import json
import os
from contextlib import contextmanager
from pathlib import Path

from ..errors import MomdpError
from ..runtime import csvsafe
from ..runtime.atomic import outputs as all_or_none, write_text
from .plan import COLUMNS, Plan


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
        files.write_text(written[0], csvsafe.to_csv(df, index=False))  # no cell a spreadsheet runs
        files.write_text(written[1], csvsafe.to_csv(types, index=False))
        if pyarrow is not None:
            written.append(out / "results.parquet")
            df.to_parquet(files.path(written[2]), index=False)
    return written


@contextmanager
def locked(out):
    """One sweep at a time in a RESULTS_DIR: two would overwrite each other's tables. The
    lock (flock on RESULTS_DIR/.sweep.lock) follows the folder however it is named and
    goes with the process, however that ends."""
    import fcntl
    fd = os.open(Path(out) / ".sweep.lock", os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise MomdpError(f"{out}: another sweep is running in this folder; wait for it to end, "
                             "or give another RESULTS_DIR") from None
        yield
    finally:
        os.close(fd)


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
