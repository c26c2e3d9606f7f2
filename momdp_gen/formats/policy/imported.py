"""Policies other solvers write, read with the model they were solved for:
APPL's `.policy`, pomdp-solve's `.alpha` (alpha vectors) and `.pg` (a policy graph,
i.e. a finite-state controller), and ZMDP's policy text (lower-bound planes, each
defined only where the belief's support lies within its entries). The format is
read from the content, as for models.

pomdp-solve and ZMDP solve the flat POMDP: a vector has one entry per state, a
`.pg` one successor per observation. With a MOMDP (a POMDPX, a configuration)
the flat states are the (x, y) pairs in the order `momdp-gen convert` writes them
(x major), and the flat observation is (next x, observation): each flat vector
becomes one vector per x, so the rest of the tools (graph, audit, the executor)
use it as they use APPL's."""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...errors import ParseError
from ...fsc import Controller, evaluate, start_node
from ...policy import Policy
from .. import numtext
from . import appl as appl_policy

MAX_BYTES = 1 << 30  # a policy file is read whole; beyond this it is refused


@dataclass
class Imported:
    policy: Policy  # vectors, used by argmax (for a .pg: its .alpha, or its evaluated values)
    kind: str  # appl | pomdp-solve .alpha | pomdp-solve .pg | zmdp
    path: Path
    controller: Controller | None = None
    vectors_from: str | None = None  # where a .pg's vectors came from
    solver_bounds: tuple[float, float] | None = None  # ZMDP's own, from its log
    bounds_from: str | None = None
    flat_vectors: np.ndarray | None = None  # (N, nX*nY) as the file gives them
    flat_actions: np.ndarray | None = None
    flat_mask: np.ndarray | None = None  # ZMDP: the entries each plane defines

    def for_appl(self, model) -> Policy:
        """The policy in APPL's `.policy` form for this model (see `fill_for_appl`)."""
        if self.flat_vectors is None:
            return self.policy
        vecs = fill_for_appl(model, self.flat_vectors, self.flat_mask)
        return to_policy(model, vecs, self.flat_actions, name=self.policy.model_name)


def detect(path) -> str:
    """'appl', 'zmdp', 'alpha' or 'pg' from the content; a one-line error otherwise."""
    with open(path, "rb") as f:
        head = f.read(1 << 16).decode("utf-8", "replace").lstrip("\ufeff")
    if head.lstrip().startswith("<"):
        return "appl"
    if "MaxPlanesLowerBound" in head or re.search(r"policyType\s*=>", head):
        return "zmdp"
    for ln, line in enumerate(head.splitlines(), 1):
        toks = line.split()
        if toks:
            if not numtext.is_integer(toks[0]):
                raise ParseError(path, ln, "not a policy file (APPL's .policy, pomdp-solve's .alpha or .pg, "
                                           "or ZMDP's policy)")
            return "alpha" if len(toks) == 1 else "pg"
    raise ParseError(path, None, "empty file: not a policy")


def _text(path) -> str:
    p = Path(path)
    try:
        if p.stat().st_size > MAX_BYTES:
            raise ParseError(p, None, f"{p.stat().st_size} bytes: larger than a policy file can be here "
                                      f"({MAX_BYTES} bytes)")
        return p.read_bytes().decode("utf-8", "replace").lstrip("\ufeff")
    except OSError as e:
        raise ParseError(p, None, f"cannot read: {e.strerror}") from None


_int = numtext.integer  # ASCII digits only, at most 18 of them


def _lines(path):
    """(line number, text) of a pomdp-solve file, whose every character is a digit, a
    sign, a point, an exponent or an ASCII space (or `-`, no successor, in a .pg): the
    first that is not is refused at its line. Lines end at `\\n` only."""
    text = _text(path)
    numtext.check(text, path, 1)
    return list(enumerate(text.split("\n"), 1))


# --- pomdp-solve -------------------------------------------------------------
def read_alpha(path, n_states: int, n_actions: int):
    """Per vector: a line with the action, then a line with one value per state (blank
    lines between), as pomdp-solve writes them."""
    path = Path(path)
    lines = [(ln, line) for ln, line in _lines(path) if line.strip()]
    if not lines:
        raise ParseError(path, None, "no vectors")
    actions, vectors = [], []
    for i in range(0, len(lines), 2):
        ln, toks = lines[i][0], lines[i][1].split()
        if len(toks) != 1:
            raise ParseError(path, ln, f"expected a line with the vector's action, found {len(toks)} numbers")
        a = _int(toks[0], path, ln, "action")
        if a >= n_actions:
            raise ParseError(path, ln, f"action {a} out of range: the model has {n_actions} actions")
        if i + 1 >= len(lines):
            raise ParseError(path, ln, "an action with no vector after it")
        vl, vals = lines[i + 1][0], numtext.floats(lines[i + 1][1], path, lines[i + 1][0])
        if len(vals) != n_states:
            raise ParseError(path, vl, f"vector has {len(vals)} values, the model has {n_states} states")
        vectors.append(vals)
        actions.append(a)
    return np.array(vectors, dtype=float), np.array(actions, dtype=np.int64)


def read_pg(path, n_obs: int, n_actions: int) -> Controller:
    """Per line: node, action, then one successor node per observation (`-`: none)."""
    path = Path(path)
    rows = []
    for ln, line in _lines(path):
        toks = line.split()
        if not toks:
            continue
        if len(toks) != 2 + n_obs:
            raise ParseError(path, ln, f"{len(toks) - 2} successors, the model has {n_obs} observations")
        node = _int(toks[0], path, ln, "node")
        if node != len(rows):
            raise ParseError(path, ln, f"node {node} out of order (expected {len(rows)})")
        a = _int(toks[1], path, ln, "action")
        if a >= n_actions:
            raise ParseError(path, ln, f"action {a} out of range: the model has {n_actions} actions")
        rows.append((a, [-1 if t == "-" else _int(t, path, ln, "successor") for t in toks[2:]], ln))
    if not rows:
        raise ParseError(path, None, "no controller nodes")
    succ = np.array([r[1] for r in rows], dtype=np.int64)
    bad = np.argwhere(succ >= len(rows))
    if len(bad):
        k = int(bad[0][0])
        raise ParseError(path, rows[k][2], f"successor {int(succ[k, bad[0][1]])} is not a node "
                                           f"(the file has {len(rows)})")
    return Controller(np.array([r[0] for r in rows], dtype=np.int64), succ, 0)


# --- ZMDP --------------------------------------------------------------------
ZMDP_DEPTH = 32  # ZMDP writes 4 levels ({planes => [{entries => [...]}]}); deeper is not a policy
# a number is all up to the next space or delimiter, read by numtext (`1_0` is one token it
# refuses, not 1 and a name `_0`); spaces between tokens are ASCII ones, as ZMDP's C++ reads
_ZTOK = re.compile(r'\s*(?:(=>)|([{}\[\],])|"([^"]*)"|([A-Za-z_][A-Za-z0-9_]*)|([-+0-9.][^\s,\[\]{}"=]*))',
                   re.ASCII)


def read_zmdp(path, n_states: int, n_actions: int):
    """ZMDP's `MaxPlanesLowerBound` text: planes of (action, sparse entries). Returns
    dense vectors and the mask of the entries each plane defines."""
    path = Path(path)
    toks = []
    for ln, line in enumerate(_text(path).splitlines(), 1):
        line = line.split("#", 1)[0]
        pos = 0
        while pos < len(line):
            m = _ZTOK.match(line, pos)
            if not m or m.end() == pos:
                if not line[pos:].strip():
                    break
                raise ParseError(path, ln, f"unexpected {line[pos:].strip()[:20]!r}")
            pos = m.end()
            toks.append((next(g for g in m.groups() if g is not None), ln))
    it = iter(toks + [(None, toks[-1][1] if toks else 1)])
    cur = [next(it)]

    def take(want=None):
        tok, ln = cur[0]
        if want is not None and tok != want:
            raise ParseError(path, ln, f"expected {want!r}, found {tok!r}" if tok is not None
                             else f"expected {want!r}, found the end of the file")
        cur[0] = next(it, (None, ln))
        return tok, ln

    def value(depth=0):
        tok, ln = cur[0]
        if depth > ZMDP_DEPTH:
            raise ParseError(path, ln, f"nested more than {ZMDP_DEPTH} levels deep: not a ZMDP policy")
        if tok == "{":
            take("{")
            out = {}
            while cur[0][0] != "}":
                key, kl = take()
                if key is None or not re.fullmatch(r"[A-Za-z_]\w*", key):
                    raise ParseError(path, kl, f"expected a key, found {key!r}")
                take("=>")
                out[key] = value(depth + 1)
                if cur[0][0] == ",":
                    take(",")
            take("}")
            return out, ln
        if tok == "[":
            take("[")
            out = []
            while cur[0][0] != "]":
                out.append(value(depth + 1))
                if cur[0][0] == ",":
                    take(",")
            take("]")
            return out, ln
        if tok is None or tok in "{}[],=>":
            raise ParseError(path, ln, "expected a value, found " + ("the end of the file" if tok is None
                                                                    else repr(tok)))
        take()
        return tok, ln

    doc, ln = value()
    if not isinstance(doc, dict):
        raise ParseError(path, ln, "expected '{': not a ZMDP policy")
    kind = doc.get("policyType", (None, ln))
    if kind[0] != "MaxPlanesLowerBound":
        raise ParseError(path, kind[1], f"policyType {kind[0]!r}: only MaxPlanesLowerBound is known")
    planes, pl = doc.get("planes", (None, ln))
    if not isinstance(planes, list):
        raise ParseError(path, pl, "no list of planes")
    declared = doc.get("numPlanes")
    if declared is not None and _int(declared[0], path, declared[1], "numPlanes") != len(planes):
        raise ParseError(path, declared[1], f"numPlanes is {declared[0]} but {len(planes)} planes follow")
    vectors = np.zeros((len(planes), n_states))
    mask = np.zeros((len(planes), n_states), dtype=bool)
    actions = []
    for k, (plane, ln) in enumerate(planes):
        if not isinstance(plane, dict) or "action" not in plane or "entries" not in plane:
            raise ParseError(path, ln, "a plane needs 'action' and 'entries'")
        a = _int(plane["action"][0], path, plane["action"][1], "action")
        if a >= n_actions:
            raise ParseError(path, plane["action"][1], f"action {a} out of range: the model has {n_actions} actions")
        entries, el = plane["entries"]
        if not isinstance(entries, list) or len(entries) % 2:
            raise ParseError(path, el, "entries must be pairs 'state, value'")
        if "numEntries" in plane:
            n, nl = plane["numEntries"]
            if _int(n, path, nl, "numEntries") != len(entries) // 2:
                raise ParseError(path, nl, f"numEntries is {n} but {len(entries) // 2} entries follow")
        seen = {}  # state -> the line that gave it: a plane lists a state once
        for (si, sl), (v, vl) in zip(entries[::2], entries[1::2]):
            s = _int(si, path, sl, "state")
            if s >= n_states:
                raise ParseError(path, sl, f"state {s} out of range: the model has {n_states} states")
            if s in seen:
                raise ParseError(path, sl, f"state {s} is listed twice in this plane (first at line {seen[s]})")
            seen[s] = sl
            vectors[k, s] = numtext.number(v, path, vl)
            mask[k, s] = True
        actions.append(a)
    if not actions:
        raise ParseError(path, pl, "no planes")
    return vectors, np.array(actions, dtype=np.int64), mask


def zmdp_log_bounds(policy_path):
    """ZMDP's last `bounds [lo .. hi]` from the log beside the policy (X.log for X.policy)."""
    p = Path(policy_path)
    log = p.with_suffix(".log")
    if log == p or not log.is_file():
        return None, None
    num = rf"({numtext.NUMBER}|-?inf)"  # only what float() reads as C does
    found = re.findall(rf"bounds \[\s*{num}\s*\.\.\s*{num}\s*\]",
                       log.read_text(errors="replace"))
    if not found:
        return None, None
    return (float(found[-1][0]), float(found[-1][1])), str(log)


def _line_of(path, pattern):
    with open(path, "rb") as f:
        for ln, line in enumerate(f, 1):
            if re.search(pattern.encode(), line):
                return ln
    return None


# --- onto the model ------------------------------------------------------------
def flat_sizes(model):
    return model.n_x * model.n_y, model.n_x * model.n_o


def to_policy(model, vectors, actions, mask=None, name="imported") -> Policy:
    """Flat vectors (N, nX*nY) -> APPL's form: one vector per x (obsValue x) over Y;
    a vector whose mask leaves out all of x's states is not a candidate there."""
    n_x, n_y = model.n_x, model.n_y
    v = vectors.reshape(len(actions), n_x, n_y)
    m = None if mask is None else mask.reshape(len(actions), n_x, n_y)
    keep = np.ones((len(actions), n_x), dtype=bool) if m is None else m.any(axis=2)
    for xi in range(n_x):  # a repeat of an earlier (vector, action) at x never wins: left out
        rows = np.flatnonzero(keep[:, xi])
        key = np.column_stack([v[rows, xi], actions[rows]] + ([] if m is None else [m[rows, xi]]))
        _, first = np.unique(key, axis=0, return_index=True)
        keep[np.setdiff1d(rows, rows[first]), xi] = False
    k, x = np.nonzero(keep.T)[::-1]
    return Policy(v[k, x], actions[k], x, n_x, name, support=None if m is None else m[k, x])


def fill_for_appl(model, vectors, mask):
    """APPL's format has no 'applicable only within the entries': fill a ZMDP plane's
    missing entries with the worst value any policy can get (min R / (1 - discount)),
    so each plane stays a lower bound everywhere and keeps its value where ZMDP applies it."""
    if mask is None or mask.all():
        return vectors
    worst = float(model.reward.min())
    low = worst / (1 - model.discount) if model.discount < 1 and worst < 0 else min(worst, 0.0) * 1e6
    return np.where(mask, vectors, low)


def load(path, model) -> Imported:
    """Read any of the four formats for this model; errors name the file and line."""
    from ...runtime.limits import check_input
    path = Path(path)
    check_input(path)  # a regular file within the size cap: never a device, a fifo or a folder
    kind = detect(path)
    if kind == "appl":
        p = appl_policy.read(path)
        try:
            p.check_against(model, path)
        except ParseError as e:  # name the line: the AlphaVector's, or the first bad action's
            bad = np.flatnonzero(p.actions >= model.n_a)
            pattern = (rf'action="{int(p.actions[bad[0]])}"' if len(bad) and "action" in e.what
                       else "<AlphaVector")
            raise ParseError(path, _line_of(path, pattern), e.what) from None
        return Imported(p, "appl", path)
    n_s, n_o = flat_sizes(model)
    if kind == "alpha":
        vecs, acts = read_alpha(path, n_s, model.n_a)
        return Imported(to_policy(model, vecs, acts, name=path.stem), "pomdp-solve .alpha", path,
                        flat_vectors=vecs, flat_actions=acts)
    if kind == "zmdp":
        vecs, acts, mask = read_zmdp(path, n_s, model.n_a)
        mask = None if mask.all() else mask
        bounds, log = zmdp_log_bounds(path)
        return Imported(to_policy(model, vecs, acts, mask, path.stem), "zmdp", path, solver_bounds=bounds,
                        bounds_from=log, flat_vectors=vecs, flat_actions=acts, flat_mask=mask)
    ctrl = read_pg(path, n_o, model.n_a)
    alpha = path.with_suffix(".alpha")
    if alpha.is_file():
        vecs, acts = read_alpha(alpha, n_s, model.n_a)
        if len(acts) != len(ctrl.actions) or not np.array_equal(acts, ctrl.actions):
            raise ParseError(alpha, None, f"does not match {path.name}: {len(acts)} vectors for "
                                          f"{len(ctrl.actions)} nodes, or other actions")
        source = str(alpha)
    else:
        vecs, acts, source = None, ctrl.actions, None
    if vecs is None:  # no .alpha: each node's own value is its vector (a conditional plan's)
        vecs, _ = evaluate(model, ctrl)
        if vecs is None:
            raise ParseError(path, None, f"no {alpha.name} beside it, and the controller's value has "
                                         "no finite limit (discount 1): give its .alpha")
    ctrl.start = start_node(model, vecs)
    ctrl.flat_vectors = vecs
    ctrl.vectors_from = source or "policy evaluation of the controller"
    policy = to_policy(model, vecs, acts, name=path.stem)
    policy.controller = ctrl
    return Imported(policy, "pomdp-solve .pg", path,
                    controller=ctrl, vectors_from=source or "policy evaluation of the controller",
                    flat_vectors=vecs, flat_actions=acts)
