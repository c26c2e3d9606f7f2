"""Load test of `momdp-run web` over loopback: N simulated participants at once play
whole sessions through the JSON API (bounded in time; it stops by itself), then
every acknowledged step is checked in the database: none lost, none duplicated.
Prints p50/p99 step latency (target p99 < 50 ms on a 2-core machine) and requests/s.

    python benchmarks/web_load.py [--participants 200] [--think 0.5] [--seconds 60] [--db URL]
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from momdp_gen.web import loadtest  # noqa: E402
from momdp_gen.web.db import Store  # noqa: E402


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process (Linux /proc), for the cost of a request."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--participants", type=int, default=200)
    ap.add_argument("--think", type=float, default=0.5, help="mean seconds a participant takes per click")
    ap.add_argument("--seconds", type=float, default=60.0, help="time bound of the run")
    ap.add_argument("--db", help="database URL (default: a temporary SQLite file)")
    ap.add_argument("--conditions", default=str(ROOT / "examples" / "study.toml"))
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        url = args.db or f"sqlite:///{os.path.join(tmp, 'load.db')}"
        proc, port = loadtest.start_server(args.conditions, url, "--threads", os.environ.get("WEB_THREADS", "8"))
        try:
            res = loadtest.run("127.0.0.1", port, args.participants, args.think, args.seconds)
            cpu = cpu_seconds(proc.pid)
        finally:
            proc.terminate()
            proc.wait(timeout=30)
        store = Store(url, create=False)
        problems = loadtest.check_against_db(store, res)
        store.close()
    lat = res.step_latency
    print(f"web load: {res.participants} participants at once ({res.finished} finished), think {args.think:g} s, "
          f"{len(lat)} steps, {res.requests} requests in {res.elapsed:.1f} s")
    print(f"  step latency p50 {1000 * loadtest.percentile(lat, 50):.1f} ms, "
          f"p99 {1000 * loadtest.percentile(lat, 99):.1f} ms (target < 50 ms); "
          f"{res.requests / res.elapsed:.0f} requests/s")
    print(f"  server CPU {1000 * cpu / max(res.requests, 1):.2f} ms per request "
          f"({cpu:.1f} s in all; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")
    print(f"  database check: {'every acknowledged step once' if not problems else '; '.join(problems[:5])}; "
          f"{len(res.errors)} request errors{': ' + res.errors[0] if res.errors else ''}")
    return 1 if problems or res.errors else 0


if __name__ == "__main__":
    sys.exit(main())
