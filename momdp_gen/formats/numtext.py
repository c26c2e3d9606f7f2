"""How every writer prints a number, kept apart from the XML writer so that writing
a policy or a .pomdp does not load lxml."""
from __future__ import annotations


def fmt(p: float) -> str:
    """Shortest text that reads back as the same float (so rows sum to 1 within 1e-12)."""
    s = repr(float(p))
    if s.endswith(".0"):
        s = s[:-2]
    return "0" if s == "-0" else s
