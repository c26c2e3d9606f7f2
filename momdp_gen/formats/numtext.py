"""Numbers as text, both ways, for every format. Writers print the shortest text that
reads back as the same float. Readers take only the syntax that APPL and pomdp-solve
read numbers in: ASCII digits, an optional sign, an optional decimal point, an optional
exponent (C's decimal `strtod` form: `-1`, `.5`, `2.`, `1e-3`). Anything else is refused
at its file and line, because Python's float() and int() read more than C does and give
it a meaning those tools would not: `1_0` is 10 in Python but 1 to C's `atof`, `١` (an
Arabic-Indic digit) is 1 in Python and an error for pomdp-solve. `inf`, `nan` and numbers
beyond a double (`1e400`) are refused as "not a finite number": every number in a model
or policy file is finite.

Speed: the readers parse millions of numbers in bulk (numpy, pandas), and those take
Python's syntax, so a chunk of text is first checked in one pass for any character a
number cannot hold (`plain`); only a chunk that fails is split and its tokens matched
one by one to name the first bad one. Kept apart from the XML code so that writing a
policy or a .pomdp does not load lxml, and numpy loads only for `floats` (`sniff` reads
a discount here before any model is loaded)."""
from __future__ import annotations

import math
import re

from ..errors import ParseError

NUMBER = r"[-+]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?"  # for a reader's own patterns
_NUMBER = re.compile(NUMBER)
_INT = re.compile(r"[-+]?[0-9]+")
_SPACE = " \t\n\r\f\v"  # C's isspace in the "C" locale: no Unicode space separates numbers
_PLAIN = ("0123456789+-.eE" + _SPACE).encode()
_TOKEN = re.compile(r"[^ \t\n\r\f\v]+")
_NON_FINITE = re.compile(r"[-+]?(?:inf(?:inity)?|nan)", re.I)
MAX_DIGITS = 18  # an index or count beyond any a file can mean (and than an int64 holds)


def fmt(p: float) -> str:
    """Shortest text that reads back as the same float (so rows sum to 1 within 1e-12)."""
    s = repr(float(p))
    if s.endswith(".0"):
        s = s[:-2]
    return "0" if s == "-0" else s


def is_number(tok: str) -> bool:
    """Whether a token is a number as APPL and pomdp-solve read one (finite or not)."""
    return _NUMBER.fullmatch(tok) is not None


def is_integer(tok: str) -> bool:
    """ASCII digits only (str.isdigit also takes `²` and `٣`)."""
    return tok.isascii() and tok.isdigit()


def c_float(tok: str) -> float:
    """float() for C's syntax only: a ValueError for `1_0`, `١`, ` 1`, `inf` (a number past
    a double, `1e400`, is inf here: the caller refuses it as not finite)."""
    if _NUMBER.fullmatch(tok) is None:
        raise ValueError(f"not a number in C's syntax: {tok[:30]!r}")
    return float(tok)


def c_int(tok: str) -> int:
    """int() for C's syntax only (a sign, ASCII digits, at most MAX_DIGITS of them)."""
    if _INT.fullmatch(tok or "") is None or len(tok.lstrip("+-")) > MAX_DIGITS:
        raise ValueError(f"not an integer in C's syntax: {str(tok)[:30]!r}")
    return int(tok)


def index(tok: str, n: int) -> int | None:
    """The index a token gives among `n` (ASCII digits, below n), else None."""
    return int(tok) if is_integer(tok) and len(tok) <= MAX_DIGITS and int(tok) < n else None


def plain(text: str) -> bool:
    """True when the text holds only what numbers and ASCII spaces are made of: one pass
    in C, about 5 ns a character (deleting those characters leaves nothing)."""
    return text.isascii() and not text.encode("ascii").translate(None, _PLAIN)


def _why(tok: str) -> str:
    if _NON_FINITE.fullmatch(tok):
        return f"{tok!r} is not a finite number"
    shown = repr(tok[:30]) + ("..." if len(tok) > 30 else "")
    try:
        float(tok)
    except ValueError:
        return f"{shown} is not a number"
    return (f"{shown} is not a number as APPL and pomdp-solve read one "
            "(ASCII digits, a sign, a decimal point, an exponent)")


def number(tok: str, path, line, what: str = "") -> float:
    """One token as a finite float, or a ParseError at `path:line` (`what: ` before it)."""
    try:  # the fast test, a token at a time (the regex costs twice float()): what float()
        v = float(tok)  # reads, in ASCII, with no `_` and no space around it, is C's syntax
        if v - v == 0 and tok.isascii() and "_" not in tok and not tok[0].isspace() and not tok[-1].isspace():
            return v  # (v - v is 0 only for a finite v)
    except ValueError:
        pass
    if _NUMBER.fullmatch(tok):
        raise ParseError(path, line, f"{what}{tok!r} is not a finite number")
    raise ParseError(path, line, what + _why(tok))


def integer(tok: str, path, line, what: str) -> int:
    """One token as a non-negative integer (an index, a count), or a ParseError."""
    if not is_integer(tok):
        raise ParseError(path, line, f"{what} {tok[:30]!r} is not a non-negative integer")
    if len(tok) > MAX_DIGITS:
        raise ParseError(path, line, f"{what} {tok[:20]}... is out of range ({len(tok)} digits)")
    return int(tok)


def bad_token(text: str, path, line) -> ParseError:
    """The error for the first token of `text` that is not a finite number, at its own line
    (`line` is the line `text` starts on)."""
    for m in _TOKEN.finditer(text):
        tok = m.group()
        syntax = _NUMBER.fullmatch(tok) is not None
        if not syntax or not math.isfinite(float(tok)):
            return ParseError(path, line + text.count("\n", 0, m.start()),
                              f"{tok!r} is not a finite number" if syntax else _why(tok))
    # every token is a number: the characters between them are not ASCII spaces
    return ParseError(path, line, "numbers separated by something other than spaces")


def check(text: str | None, path, line) -> None:
    """Refuse, at its line, the first token of `text` that is not in C's syntax; a text
    of plain characters passes in one pass (what float() then refuses, it names itself)."""
    if text and not plain(text):
        raise bad_token(text, path, line)


def floats(text: str | None, path, line):
    """All the numbers of a chunk of text (e.g. an element's, or a line), finite and in
    C's syntax, as one array; else a ParseError at the line of the first bad one."""
    import numpy as np
    text = text or ""
    if plain(text):
        try:
            out = np.array(text.split(), dtype=np.float64)
        except ValueError:  # a token like `1e5e3` or `+-1`
            raise bad_token(text, path, line) from None
        if np.isfinite(out).all():
            return out
    raise bad_token(text, path, line)
