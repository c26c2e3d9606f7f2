"""JSON as a server reads a request: the standard library's parser, made strict
where it is lenient. `json.loads` keeps the last of a repeated key and reads NaN
and Infinity; a request with `"move": "cw", "move": "ccw"` means two things, and a
number that is not finite is none the protocols allow, so both servers (the study's
API and `momdp-run serve`) refuse them. One parser and one exception here; each
caller words the refusal for its own clients."""
from __future__ import annotations

import json
from collections import Counter


class Refused(ValueError):
    """Text the standard library would read, refused: `key` is the repeated key (the
    first key of the object that is repeated), or `constant` the NaN, Infinity or
    -Infinity given; the other is None."""

    def __init__(self, message: str, key: str | None = None, constant: str | None = None):
        super().__init__(message)
        self.key, self.constant = key, constant


def loads(text: str | bytes):
    """`json.loads` with repeated keys and non-finite constants refused (Refused); other
    errors as `json.loads` raises them (JSONDecodeError, RecursionError, ValueError)."""
    return json.loads(text, object_pairs_hook=_unique_keys, parse_constant=_no_constant)


def _unique_keys(pairs: list) -> dict:
    obj = dict(pairs)
    if len(obj) != len(pairs):
        counts = Counter(k for k, _ in pairs)  # linear, even for an object of many keys
        key = next(k for k, _ in pairs if counts[k] > 1)
        raise Refused("a key is given twice in a JSON object", key=key)
    return obj


def _no_constant(name: str):
    raise Refused(f"{name} is not a JSON number", constant=name)
