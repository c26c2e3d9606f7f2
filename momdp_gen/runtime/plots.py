"""Matplotlib without a screen, and figures saved whole and reproducibly. Text is drawn
as written: names and utterances come from other people's models and task files, so no
`$...$` is read as mathtext (`text.parse_math` off), and a line longer than `MAX_DRAWN`
characters, or a text of more than `MAX_LINES` lines, is cut with an ellipsis (a 9 KB
utterance once made a 929 MB picture)."""
from __future__ import annotations

MAX_DRAWN = 120  # characters of one drawn line
MAX_LINES = 40  # lines of one drawn text
ELLIPSIS = "\u2026"


def clip(text: str, n: int = MAX_DRAWN) -> str:
    """`text` cut to at most `n` characters, the last an ellipsis when it was cut."""
    text = str(text)
    return text if len(text) <= n else text[:n - 1] + ELLIPSIS


def clip_lines(text: str) -> str:
    """Each line clipped (`clip`), and at most `MAX_LINES` lines (the last an ellipsis)."""
    lines = str(text).split("\n")
    if len(lines) > MAX_LINES:
        lines = lines[:MAX_LINES - 1] + [ELLIPSIS]
    return "\n".join(clip(ln) for ln in lines)


def pyplot():
    import matplotlib
    matplotlib.use("Agg")
    matplotlib.rcParams["svg.hashsalt"] = "momdp-gen"  # the same figure gives the same file
    matplotlib.rcParams["svg.fonttype"] = "none"  # labels stay text: smaller, searchable
    matplotlib.rcParams["text.parse_math"] = False  # "$x^2$" in a name is drawn as written
    import matplotlib.pyplot as plt
    return plt


def save(fig, path, fmt: str = "png", dpi: int = 110, out=None) -> None:
    """Write the figure through a temporary file, without a date or version stamp; with
    `out` (an atomic.Outputs), as one of a command's outputs, renamed with the others."""
    from matplotlib.text import Text

    from .atomic import atomic_path
    for t in fig.findobj(Text):  # the last guard on what is drawn: bounded lines
        text = t.get_text()
        clipped = clip_lines(text)
        if clipped != text:
            t.set_text(clipped)
    meta = {"Date": None} if fmt == "svg" else {"Software": None}
    try:
        if out is not None:
            fig.savefig(out.path(path), format=fmt, dpi=dpi, metadata=meta)
        else:
            with atomic_path(path) as tmp:
                fig.savefig(tmp, format=fmt, dpi=dpi, metadata=meta)
    finally:
        pyplot().close(fig)  # a figure that failed to save is not kept open either
