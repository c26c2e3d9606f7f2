"""CSV cells that no spreadsheet runs (CSV injection, issue 24): every CSV the project
writes goes through `to_csv`. A text cell is escaped with a `'` when it starts (after
spaces or a quote) with a formula character (`= + - @`; a tab or carriage return at
the very start too), and each piece of it that a
spreadsheet splitting on another separator (`;`, `,`, tab, `|`, a line end) would see
as a cell of its own and run is escaped the same way (`a;=cmd()` is written
`a;'=cmd()`). Numbers, and text that reads as a plain number (`-0.25`), are kept.
`unescape` undoes it, for the files the project reads back (`learn` reads its own logs)."""
from __future__ import annotations

import re

FORMULA_START = ("=", "+", "-", "@", "\t", "\r")
# a piece after a separator (and spaces or a quote) that starts with a formula character
_PIECE = re.compile(r"([;,\t|\r\n][ \"]*)([=+\-@][^;,\t|\r\n]*)")
_NUMBER = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?\Z")
_ESCAPED = re.compile(r"(\A[ \"]*|[;,\t|\r\n][ \"]*)'(?=[=+\-@\t\r])")


def cell(v):
    """`v` as a spreadsheet shows it, never as a formula (non-text values unchanged)."""
    if not isinstance(v, str) or not v or _NUMBER.match(v):
        return v
    if v.startswith(("\t", "\r")):
        v = "'" + v
    # the text's start is a piece too (after spaces or a quote): read as if after a line end
    return _PIECE.sub(lambda m: m.group(0) if _NUMBER.match(m.group(2)) else m.group(1) + "'" + m.group(2),
                      "\n" + v)[1:]


def unescape(v):
    """The text `cell` was given (`unescape(cell(v)) == v` for any text that does not
    itself hold a `'` before a formula character at a cell's start)."""
    if not isinstance(v, str) or "'" not in v:
        return v
    return _ESCAPED.sub(lambda m: m.group(1), v)


def frame(df):
    """A copy of the DataFrame with every text cell (and column name) escaped."""
    out = df.copy()
    for c in out.columns:
        if out[c].dtype == object or str(out[c].dtype) in ("string", "str"):
            out[c] = out[c].map(cell)
    out.columns = [cell(c) if isinstance(c, str) else c for c in out.columns]
    return out


def to_csv(df, **kwargs) -> str:
    """`df.to_csv(**kwargs)` with every text cell escaped (`frame`)."""
    return frame(df).to_csv(**kwargs)
