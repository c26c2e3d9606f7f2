"""Load a model from any of the forms the tools accept, and write it in either format."""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from .config import build_config
from .errors import MomdpError

if TYPE_CHECKING:  # the model (and numpy) load with the first model, not with `--help`
    from .model import Model

FORMATS = ("pomdpx", "pomdp")


def load_model(path, overrides=(), variant=None) -> Model:
    """A POMDPX, a Cassandra .pomdp, a TOML configuration, or `paper` (the preset)."""
    p = Path(str(path))
    if str(path) == "paper" or p.suffix == ".toml":
        from .table import build_model
        files = () if str(path) == "paper" else (p,)
        return build_model(build_config("paper", files, overrides, variant))
    if overrides or variant:
        raise MomdpError(f"{path}: --set and --variant apply to configurations, not to model files")
    from .limits import check_input
    check_input(p)  # a regular file within the size cap: never a device or a fifo
    from .progress import working
    if p.suffix == ".pomdp":
        from . import pomdp_read
        with working(f"reading {path}"):
            return pomdp_read.read(p)
    if p.suffix == ".pomdpx" or _head(p, 5) == b"<?xml":
        from . import pomdpx_read
        with working(f"reading {path}"):
            return pomdpx_read.read(p)
    raise MomdpError(f"{path}: unknown model format (expected .pomdpx, .pomdp or .toml)")


MODEL_EXTENSIONS = {".pomdpx": "pomdpx", ".xml": "pomdpx", ".pomdp": "pomdp"}


def _head(path, n: int) -> bytes:
    with open(path, "rb") as fh:
        return fh.read(n)


def format_for(path, fmt: str | None) -> str:
    """The model format to write: --format, else the extension (`-`: POMDPX on stdout)."""
    from .outputs import format_for as choose
    return choose(path, fmt, MODEL_EXTENSIONS, text=FORMATS, default="pomdpx")


def write_model(model: Model, path, fmt: str | None = None) -> str:
    fmt = format_for(path, fmt)
    if fmt == "pomdp":
        from . import pomdp_write as writer
    else:
        from . import pomdpx_write as writer
    writer.write(model, path)
    return fmt
