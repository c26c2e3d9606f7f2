"""How long each file reader takes on large inputs (the numbers they parse are checked
against APPL's and pomdp-solve's syntax, issue 24): printed, never asserted.
`make bench-readers` runs this; each figure is the best of three reads in this process,
in CPU seconds (the machine is often shared: wall time says more about the others)."""
from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"


def best(fn, repeat=3) -> float:
    times = []
    for _ in range(repeat):
        t = time.process_time()
        fn()
        times.append(time.process_time() - t)
    return min(times)


def matrix_pomdp(path: Path, n_s=700, n_a=3, seed=0):
    """A flat .pomdp with T and O in matrix form: S x S numbers a statement, the
    reader's token-by-token path (n_a * S * S + n_a * S * 2 numbers)."""
    rng = np.random.default_rng(seed)
    out = [f"discount: 0.95\nvalues: reward\nstates: {n_s}\nactions: {n_a}\nobservations: 2\n"]
    for a in range(n_a):
        t = rng.random((n_s, n_s))
        t /= t.sum(axis=1, keepdims=True)
        out.append(f"T: {a}\n" + "\n".join(" ".join(repr(float(v)) for v in row) for row in t) + "\n")
        out.append(f"O: {a}\n" + "\n".join("0.25 0.75" for _ in range(n_s)) + "\n")
    out.append("R: * : * : * : * -1\n")
    path.write_text("".join(out))


def alpha_file(path: Path, n_vec=400, n_s=2000, seed=0):
    rng = np.random.default_rng(seed)
    path.write_text("".join(f"{k % 3}\n" + " ".join(repr(float(v)) for v in rng.normal(size=n_s)) + "\n\n"
                            for k in range(n_vec)))


def main():
    sys.path.insert(0, str(ROOT))
    from momdp_gen import load_model, write_model
    from momdp_gen.formats.policy import appl, imported
    print(f"== readers (load {os.getloadavg()[0]:.2f})")
    rs78 = SHARED / "appl/models/RockSample_7_8.pomdpx"
    policy = SHARED / "appl/outputs/rocksample_7_8.eval10000.policy"
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        cases = []
        if rs78.is_file():
            flat = tmp / "rs78.pomdp"
            write_model(load_model(rs78), flat)
            flatx = tmp / "rs78_flat.pomdpx"
            write_model(load_model(flat), flatx)
            cases += [("RockSample_7_8.pomdpx", rs78, load_model),
                      ("RockSample_7_8 flat .pomdp", flat, load_model),
                      ("RockSample_7_8 flat .pomdpx", flatx, load_model)]
        mat = tmp / "matrix.pomdp"
        matrix_pomdp(mat)
        cases.append(("matrix-form .pomdp", mat, load_model))
        if policy.is_file():
            cases.append(("APPL .policy 3124 x 256", policy, appl.read))
        alpha = tmp / "big.alpha"
        alpha_file(alpha)
        cases.append(("pomdp-solve .alpha 400 x 2000", alpha, lambda p: imported.read_alpha(p, 2000, 3)))
        for label, path, fn in cases:
            secs = best(lambda: fn(path))
            print(f"  {label:<30} {path.stat().st_size / 1e6:7.1f} MB  read {secs:6.2f} s CPU")
        if not rs78.is_file():
            print(f"  (no {rs78}: the RockSample figures left out)")


if __name__ == "__main__":
    main()
