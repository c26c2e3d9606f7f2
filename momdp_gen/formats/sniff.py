"""A model file's format, read from its content, never from its name: POMDPX is an
XML document (root `pomdpx`), a Cassandra `.pomdp` starts with its preamble. A
UTF-8 byte-order mark and CRLF line ends are fine in both. Also what APPL makes of a
file, read from its head without loading it (for the APPL adapter)."""
from __future__ import annotations

import re

from .numtext import c_float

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
        return c_float(m.group(1).decode("ascii")) if m else None
    except (ValueError, UnicodeDecodeError):
        return None
