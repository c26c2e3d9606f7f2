"""Every file format another tool defines, read into the one `Model` and written from it
(as networkx's readwrite/: functions per format, no registry). Formats never import
tasks: restoring a task from a generated file's Description is `load.py`'s, above.

- `sniff`: a file's format from its content (never its name); what APPL makes of it;
- `pomdpx/`: APPL's factored XML: `read` (XML, variables, tables -> Model), `write`;
- `cassandra/`: the `.pomdp` of pomdp-solve, ZMDP, POMDPs.jl and R: `read`, `write`;
- `policy/`: solved policies: APPL's `.policy`, pomdp-solve's `.alpha` and `.pg`,
  ZMDP's, and APPL polgraph's DOT;
- `prism`, `drn`: written only, for PRISM and Storm (a POMDP over `explicit`'s
  reachable states, with `labels`' labels and rewards);
- `sums`: the row-sum check both model readers apply; `numtext`: numbers as text, the
  writers' shortest form and the one strict syntax (C's, as APPL and pomdp-solve read
  numbers) every reader takes.

Here: `read_model` (a model file by content) and `write_model` (by --format or the
extension).
"""
from __future__ import annotations

from typing import TYPE_CHECKING

from ..errors import MomdpError
from .sniff import detect_format

if TYPE_CHECKING:  # the model (and numpy) load with the first model, not with `--help`
    from ..model import Model

FORMATS = ("pomdpx", "pomdp", "prism", "drn")  # the last two written only, for PRISM and Storm
MODEL_EXTENSIONS = {".pomdpx": "pomdpx", ".xml": "pomdpx", ".pomdp": "pomdp", ".prism": "prism", ".pm": "prism",
                    ".drn": "drn"}


def read_model(path) -> Model:
    """A POMDPX or a Cassandra .pomdp, under any name: the format is read from the content."""
    from ..runtime.limits import check_input
    from ..runtime.progress import working
    check_input(path)  # a regular file within the size cap: never a device, a fifo or a folder
    try:
        fmt = detect_format(path)
    except OSError as e:
        raise MomdpError(f"{path}: cannot read: {e.strerror}") from None
    if fmt == "pomdp":
        from .cassandra import read as reader
    elif fmt == "pomdpx":
        from .pomdpx import read as reader
    else:
        raise MomdpError(f"{path}: unknown model format (neither POMDPX, an XML document whose root is "
                         "<pomdpx>, nor a Cassandra .pomdp starting with its preamble such as 'discount:')")
    with working(f"reading {path}"):
        return reader.read(path)


def format_for(path, fmt: str | None) -> str:
    """The model format to write: --format, else the extension (`-`: POMDPX on stdout)."""
    from ..runtime.outputs import format_for as choose
    return choose(path, fmt, MODEL_EXTENSIONS, text=FORMATS, default="pomdpx")


def write_model(model: Model, path, fmt: str | None = None, for_tool: str | None = None) -> str:
    """Write `model` as POMDPX, .pomdp, a PRISM POMDP or Storm's DRN (whole or not at all);
    returns the format written. `for_tool="despot"`: a POMDPX with an observation
    reporting x (a .pomdp's has it anyway)."""
    fmt = format_for(path, fmt)
    if fmt in ("pomdp", "prism", "drn"):
        if fmt == "pomdp":
            from .cassandra import write as writer
        elif fmt == "prism":
            from . import prism as writer
        else:
            from . import drn as writer
        writer.write(model, path)
        return fmt
    from .pomdpx import write as writer
    writer.write(model, path, observe_x=for_tool == "despot")
    return fmt
