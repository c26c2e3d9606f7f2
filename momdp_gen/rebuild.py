"""Rebuild `policies/`: per paper variant the POMDPX, the embedded solver's policy,
its graph (DOT, JSON) and its audit report. `make policies` runs this; a test
checks that the committed files are not stale."""
from __future__ import annotations

import sys
from pathlib import Path

from . import sarsop
from .formats.policy import appl as appl_policy
from .formats.pomdpx import write as pomdpx_write
from .policygraph import audit as au, export, graph as gr, view
from .runtime.atomic import outputs as all_or_none
from .tasks import build_model
from .tasks.config import VARIANTS, build_config

SVG_DEPTH = 8  # the picture shows the first steps; the DOT and JSON hold the whole graph


def build_variant(variant: str) -> dict[str, bytes]:
    import tempfile
    m = build_model(build_config(variant=variant))
    res = sarsop.solve(m, 1e-3)
    g = gr.build(m, res.policy)
    with tempfile.TemporaryDirectory() as tmp:
        svg = Path(tmp) / "g.svg"
        view.render(m, gr.build(m, res.policy, max_depth=SVG_DEPTH), svg, "svg")
        svg_bytes = svg.read_bytes()
    return {f"{variant}.svg": svg_bytes, f"{variant}.pomdpx": pomdpx_write.to_bytes(m),
            f"{variant}.policy": appl_policy.to_text(res.policy).encode(),
            f"{variant}.dot": export.to_dot(m, g).encode(),
            f"{variant}.graph.json": export.to_json(m, g).encode(),
            f"{variant}.audit.txt": au.to_text(m, au.audit(m, res.policy)).encode()}


def main(folder="policies"):
    out = Path(folder)
    written = []
    with all_or_none() as files:  # the whole folder rebuilt, or none of it
        for v in VARIANTS:
            for name, data in build_variant(v).items():
                files.write_bytes(out / name, data)
                written.append(out / name)
    print("\n".join(map(str, written)))


if __name__ == "__main__":
    main(*sys.argv[1:])
