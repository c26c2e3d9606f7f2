"""Matplotlib without a screen, and figures saved whole and reproducibly."""
from __future__ import annotations


def pyplot():
    import matplotlib
    matplotlib.use("Agg")
    matplotlib.rcParams["svg.hashsalt"] = "momdp-gen"  # the same figure gives the same file
    matplotlib.rcParams["svg.fonttype"] = "none"  # labels stay text: smaller, searchable
    import matplotlib.pyplot as plt
    return plt


def save(fig, path, fmt: str = "png", dpi: int = 110, out=None) -> None:
    """Write the figure through a temporary file, without a date or version stamp; with
    `out` (an atomic.Outputs), as one of a command's outputs, renamed with the others."""
    from .atomic import atomic_path
    meta = {"Date": None} if fmt == "svg" else {"Software": None}
    try:
        if out is not None:
            fig.savefig(out.path(path), format=fmt, dpi=dpi, metadata=meta)
        else:
            with atomic_path(path) as tmp:
                fig.savefig(tmp, format=fmt, dpi=dpi, metadata=meta)
    finally:
        pyplot().close(fig)  # a figure that failed to save is not kept open either
