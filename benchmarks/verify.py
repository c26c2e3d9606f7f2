"""`momdp-gen verify` on the paper's full variant at history 1 to 4: the policy graph, the
closed loop, Storm's DTMC and the check of three properties, timed one by one (printed,
never asserted). `make bench-verify` runs this (it needs the [verify] extra)."""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

PROPS = ['P=? [F "goal1"]', 'R{"steps"}=? [F "terminal" | "cut"]', 'P>=0.95 [F<=20 "goal1"]']


def main(histories=(1, 2, 3, 4)):
    from momdp_gen import sarsop
    from momdp_gen.policygraph import graph as gr
    from momdp_gen.tasks import build_model
    from momdp_gen.tasks.config import build_config
    from momdp_gen.verify import chain as ch, check, run, storm
    storm.stormpy()
    print(f"load {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    print(f"{'history':>7} {'states':>8} {'solve s':>8} {'graph':>6} {'loop':>7} {'graph s':>8} {'loop s':>7} "
          f"{'storm s':>8} {'check s':>8}")
    for k in histories:
        m = build_model(build_config(variant="full", overrides=[f"history={k}"]))
        t = time.perf_counter()
        policy = sarsop.solve(m, 1e-3, timeout=120).policy
        solve = time.perf_counter() - t
        types = run.human_types(m, [], False)
        t = time.perf_counter()
        g = gr.build(m, policy, max_depth=60)
        t1 = time.perf_counter()
        c = ch.from_graph(m, g, types)
        t2 = time.perf_counter()
        d = storm.dtmc(c)
        t3 = time.perf_counter()
        for p in PROPS:
            check.check(c, d, p, p, {y: run.describe(m.task, y) for y in types})
        t4 = time.perf_counter()
        print(f"{k:>7} {m.n_states:>8} {solve:>8.2f} {g.number_of_nodes():>6} {c.n:>7} {t1 - t:>8.2f} "
              f"{t2 - t1:>7.2f} {t3 - t2:>8.2f} {t4 - t3:>8.2f}", flush=True)


if __name__ == "__main__":
    main(*[tuple(int(a) for a in sys.argv[1:])] if sys.argv[1:] else [])
