"""APPL's `.policy` file (its POMDPX-like XML of alpha vectors, one per observable
value): read into the one `Policy` type and written from it, as pomdpsol writes it."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ...errors import ParseError
from ...policy import Policy
from ...runtime.atomic import write_text
from .. import numtext
from ..numtext import fmt
from .. import xmltext
from ..xmltext import attribute


def to_text(p: Policy) -> str:
    lines = ['<?xml version="1.0" encoding="ISO-8859-1"?>',
             f'<Policy version="0.1" type="value" model={attribute(p.model_name)} '
             'xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="policyx.xsd">',
             f'<AlphaVector vectorLength="{p.n_y}" numObsValue="{p.n_x}" numVectors="{len(p.actions)}">']
    for vec, a, x in zip(p.vectors, p.actions, p.obs_values):
        lines.append(f'<Vector action="{a}" obsValue="{x}">' + "".join(fmt(v) + " " for v in vec) + "</Vector>")
    lines.append("</AlphaVector> </Policy>")
    return "\n".join(lines) + "\n"


def write(p: Policy, path) -> None:
    write_text(path, to_text(p))


PANDAS_FROM = 16 << 20  # characters of vectors from which pandas' parser (2.3x numpy's) pays for its import (0.3-0.5 s)


def _parse_rows(texts: list[str], n: int) -> np.ndarray | None:
    """All vectors in one pass of a C float parser (numpy's, or pandas' for the largest);
    None when any row is off, or holds anything but C's syntax (numpy reads `1_0`, pandas
    `"1"`: the slow path names it)."""
    text = "\n".join(texts)
    if not texts or any(not t for t in texts) or not numtext.plain(text):
        return None
    if len(text) < PANDAS_FROM:
        try:
            rows = np.fromstring(text, sep=" ")  # any whitespace between; a text it cannot read to its end raises
        except ValueError:
            return None
        if len(rows) != len(texts) * n or any(len(t.split()) != n for t in texts):
            return None
        return rows
    import io

    import pandas as pd
    try:
        df = pd.read_csv(io.StringIO(text), sep=" ", header=None, dtype=float, engine="c")
    except (ValueError, pd.errors.ParserError):
        return None
    if df.shape != (len(texts), n) or df.isna().any().any():
        return None
    return df.to_numpy().ravel()


def read(path) -> Policy:
    """Read `Vector` and `SparseVector` entries; errors name the file and line."""
    from ...runtime import limits
    path = Path(path)
    budget = limits.Budget(path)
    budget.take(limits.check_input(path), "reading the file")
    try:
        raw = path.read_bytes()
    except OSError:
        raise ParseError(path, None, "cannot read the file") from None
    root = xmltext.parse(path, raw, budget)
    del raw
    av = root.find("AlphaVector")
    if av is None:
        raise ParseError(path, root.sourceline, "no <AlphaVector> element: not an APPL policy")
    try:
        n_y = numtext.c_int(av.get("vectorLength"))
        n_x = numtext.c_int(av.get("numObsValue", "1"))
    except (TypeError, ValueError):
        raise ParseError(path, av.sourceline, "vectorLength and numObsValue must be integers") from None
    if n_y < 1 or n_x < 1:
        raise ParseError(path, av.sourceline, "vectorLength and numObsValue must be positive")
    limits.check_states(path, n_x * n_y, av.sourceline, f"numObsValue {n_x:,} x vectorLength {n_y:,}: ")
    budget.take(16 * n_y * sum(1 for e in av if isinstance(e.tag, str)),
                f"the vectors of length {n_y:,}", av.sourceline)
    dense, acts, xs, sparse, elements = [], [], [], {}, []
    for e in av:
        if not isinstance(e.tag, str):
            continue
        try:
            a, x = numtext.c_int(e.get("action")), numtext.c_int(e.get("obsValue", "0"))
        except (TypeError, ValueError):
            raise ParseError(path, e.sourceline, "action and obsValue must be integers") from None
        if not 0 <= x < n_x:
            raise ParseError(path, e.sourceline, f"obsValue {x} out of range (numObsValue is {n_x})")
        if a < 0:
            raise ParseError(path, e.sourceline, f"action {a} is negative")
        if e.tag == "Vector":
            dense.append((len(acts), e))
        elif e.tag == "SparseVector":
            v, seen = np.zeros(n_y), {}  # index -> the line that gave it: once each
            for ent in e.iter("Entry"):
                numtext.check(ent.text, path, ent.sourceline)  # C's syntax, ASCII spaces only
                parts = (ent.text or "").split()
                if len(parts) != 2 or (i := numtext.index(parts[0], n_y)) is None:
                    raise ParseError(path, ent.sourceline, "an Entry must be 'index value' with index < vectorLength")
                if i in seen:
                    raise ParseError(path, ent.sourceline, f"index {i} is given twice in this SparseVector "
                                                           f"(first at line {seen[i]})")
                v[i], seen[i] = numtext.number(parts[1], path, ent.sourceline), ent.sourceline
            sparse[len(acts)] = v
        else:
            raise ParseError(path, e.sourceline, f"unexpected element <{e.tag}>")
        acts.append(a); xs.append(x); elements.append(e)
    vectors = np.zeros((len(acts), n_y))
    if dense:
        # one parse of all dense vectors; on any mismatch, find the culprit vector
        flat = _parse_rows([(e.text or "").strip() for _, e in dense], n_y)
        if flat is None:  # irregular spacing or a bad row: one vector at a time, naming the line
            rows = []
            for _, e in dense:
                v = numtext.floats(e.text, path, e.sourceline)
                if len(v) != n_y:
                    raise ParseError(path, e.sourceline, f"vector has {len(v)} entries, vectorLength is {n_y}")
                rows.append(v)
            flat = np.concatenate(rows)
        vectors[[k for k, _ in dense]] = flat.reshape(len(dense), n_y)
    for k, v in sparse.items():
        vectors[k] = v
    bad = np.flatnonzero(~np.isfinite(vectors).all(axis=1))
    if len(bad):
        raise ParseError(path, elements[bad[0]].sourceline, "a vector entry is not a finite number")
    vecs = vectors
    declared = av.get("numVectors")
    if declared is not None and numtext.integer(declared, path, av.sourceline, "numVectors") != len(vecs):
        raise ParseError(path, av.sourceline, f"numVectors is {declared} but {len(vecs)} vectors follow")
    return Policy(vectors, np.array(acts), np.array(xs), n_x, root.get("model", "model"))
