"""What XML 1.0 text can carry, for the writers that build XML by hand (a policy) and
the one that builds it with lxml (POMDPX): neither may write a character that no
reader can take back. And `parse`, the one way both readers (POMDPX, APPL's policy)
make a file's tree."""
from __future__ import annotations

import re

from ..errors import ParseError
from ..runtime import limits

# characters XML 1.0 cannot carry at all (a character reference does not help either)
NOT_XML = re.compile("[\x00-\x08\x0b\x0c\x0e-\x1f\ud800-\udfff\ufffe\uffff]")


ESCAPES = {"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "\n": "&#10;", "\r": "&#13;", "\t": "&#9;"}
SPECIAL = re.compile('[&<>"\n\r\t]')


def attribute(text: str) -> str:
    """`text` as a double-quoted XML attribute in an ISO-8859-1 file: what is not ASCII
    as a character reference, and what XML cannot carry as U+FFFD (for names that only
    say where a file came from). Not xml.sax.saxutils: it imports urllib (80 ms)."""
    text = SPECIAL.sub(lambda m: ESCAPES[m.group()], NOT_XML.sub("\ufffd", text))
    return '"' + text.encode("ascii", "xmlcharrefreplace").decode("ascii") + '"'


def parse(path, raw: bytes, budget: limits.Budget):
    """The tree of a file's bytes, what it costs taken from the reader's budget first
    (`limits.xml_tree_bytes`); a file that is not well-formed is one ParseError at its line."""
    from lxml import etree  # (here: writing a policy needs no XML library)
    budget.take(limits.xml_tree_bytes(raw), "parsing the XML")
    try:
        return etree.fromstring(raw, etree.XMLParser(huge_tree=True, remove_comments=True))
    except etree.XMLSyntaxError as e:
        raise ParseError(path, e.lineno, f"not well-formed XML: {e.msg}") from None
