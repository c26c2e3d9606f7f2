"""Rebuild `policies/`: per paper variant the POMDPX, the embedded solver's policy,
its graph (DOT, JSON) and its audit report. `make policies` runs this; a test
checks that the committed files are not stale."""
from __future__ import annotations

import sys
from pathlib import Path

from . import audit as au, graph as gr, policy as pol, pomdpx_write, sarsop
from .atomic import write_text
from .config import VARIANTS, build_config
from .table import build_model


def build_variant(variant: str) -> dict[str, bytes]:
    m = build_model(build_config(variant=variant))
    res = sarsop.solve(m, 1e-3)
    g = gr.build(m, res.policy)
    return {f"{variant}.pomdpx": pomdpx_write.to_bytes(m),
            f"{variant}.policy": pol.to_text(res.policy).encode(),
            f"{variant}.dot": gr.to_dot(m, g).encode(),
            f"{variant}.graph.json": gr.to_json(m, g).encode(),
            f"{variant}.audit.txt": au.to_text(m, au.audit(m, res.policy)).encode()}


def main(folder="policies"):
    out = Path(folder)
    for v in VARIANTS:
        for name, data in build_variant(v).items():
            write_text(out / name, data.decode())
            print(out / name)


if __name__ == "__main__":
    main(*sys.argv[1:])
