"""Sweeps: many configurations generated, solved and evaluated, on local worker
processes or a dask.distributed cluster.

- `plan`: the sweep file read into points (a hash each) and solve settings;
- `records`: RESULTS_DIR: a record per point as it comes back, the results tables;
- `run`: the Dask run (local workers or a scheduler), retries, progress;
- `point`: one point in a process of its own (memory bound, killed past its time),
  solved through `solve.solve_model`, the CLI's path;
- `plot`: a figure of results.csv.

Here: the names a caller uses, `load_plan`, `run`, `read_records`, `write_tables`.
"""
from .plan import DONE, SETTINGS, Plan, Point, load_plan
from .records import read_records, write_tables
from .run import run

__all__ = ["DONE", "SETTINGS", "Plan", "Point", "load_plan", "read_records", "run", "write_tables"]
