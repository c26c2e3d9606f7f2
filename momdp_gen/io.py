"""Load a model from any of the forms the tools accept, and write it in either format.

A model file's format is read from its content, never from its name: POMDPX is an
XML document (root `pomdpx`), a Cassandra `.pomdp` starts with its preamble. A
UTF-8 byte-order mark and CRLF line ends are fine in both."""
from __future__ import annotations

import re
from pathlib import Path
from typing import TYPE_CHECKING

from .tasks.config import build_config
from .errors import MomdpError

if TYPE_CHECKING:  # the model (and numpy) load with the first model, not with `--help`
    from .model import Model

FORMATS = ("pomdpx", "pomdp")
BOM = b"\xef\xbb\xbf"
SNIFF = 1 << 16  # bytes looked at to tell the format
# the first statement of a Cassandra file: a preamble keyword and its colon (`start include:` too)
CASSANDRA = re.compile(rb"(discount|values|states|actions|observations|start)\s*(:|include|exclude)")


def _head(path) -> bytes:
    with open(path, "rb") as f:
        return f.read(SNIFF)


def detect_format(path) -> str | None:
    """'pomdpx', 'pomdp', or None when the content is neither (comments and blank lines
    before the first statement are skipped, a BOM is ignored)."""
    head = _head(path)
    if head.startswith(BOM):
        head = head[len(BOM):]
    text = head.lstrip()
    if text.startswith(b"<"):
        return "pomdpx"  # XML: the POMDPX reader names a root that is not <pomdpx>
    for line in text.splitlines():
        line = line.split(b"#", 1)[0].strip()
        if line:
            return "pomdp" if CASSANDRA.match(line) else None
    return None


def appl_reads_as_is(path) -> bool:
    """Whether APPL's pomdpsol reads this file as what it is: it takes a file as POMDPX
    only when the first line starts with `<?xml`, and it knows no byte-order mark."""
    head = _head(path)
    fmt = detect_format(path)
    if head.startswith(BOM) or b"\r" in head:
        return False
    return fmt == "pomdp" or (fmt == "pomdpx" and head.startswith(b"<?xml"))


def peek_discount(path) -> float | None:
    """The discount a model file declares, read from its head without loading it (for
    the APPL adapter, which must refuse a discount of 1 before pomdpsol aborts on it)."""
    head = _head(path) if detect_format(path) else b""
    m = (re.search(rb"<Discount>\s*([^<\s]+)\s*</Discount>", head) if detect_format(path) == "pomdpx"
         else re.search(rb"(?m)^[ \t]*discount[ \t]*:[ \t]*(\S+)", head))
    try:
        return float(m.group(1)) if m else None
    except ValueError:
        return None


def is_config(path) -> bool:
    return str(path) == "paper" or Path(str(path)).suffix.lower() == ".toml"


def load_model(path, overrides=(), variant=None) -> Model:
    """A POMDPX, a Cassandra .pomdp (either under any name), a TOML configuration, or
    `paper` (the preset)."""
    p = Path(str(path))
    if is_config(path):
        from .tasks.base import build_model
        files = () if str(path) == "paper" else (p,)
        return build_model(build_config("paper", files, overrides, variant))
    if overrides or variant:
        raise MomdpError(f"{path}: --set and --variant apply to configurations, not to model files")
    from .runtime.limits import check_input
    check_input(p)  # a regular file within the size cap: never a device, a fifo or a folder
    try:
        fmt = detect_format(p)
    except OSError as e:
        raise MomdpError(f"{path}: cannot read: {e.strerror}") from None
    from .runtime.progress import working
    if fmt == "pomdp":
        from .formats.cassandra import read as pomdp_read
        with working(f"reading {path}"):
            return pomdp_read.read(p)
    if fmt == "pomdpx":
        from .formats.pomdpx import read as pomdpx_read
        with working(f"reading {path}"):
            return pomdpx_read.read(p)
    raise MomdpError(f"{path}: unknown model format (neither POMDPX, an XML document whose root is "
                     "<pomdpx>, nor a Cassandra .pomdp starting with its preamble such as 'discount:')")


MODEL_EXTENSIONS = {".pomdpx": "pomdpx", ".xml": "pomdpx", ".pomdp": "pomdp"}


def format_for(path, fmt: str | None) -> str:
    """The model format to write: --format, else the extension (`-`: POMDPX on stdout)."""
    from .runtime.outputs import format_for as choose
    return choose(path, fmt, MODEL_EXTENSIONS, text=FORMATS, default="pomdpx")


def write_model(model: Model, path, fmt: str | None = None) -> str:
    fmt = format_for(path, fmt)
    if fmt == "pomdp":
        from .formats.cassandra import write as writer
    else:
        from .formats.pomdpx import write as writer
    writer.write(model, path)
    return fmt
