"""POMDPX writer with APPL's conventions (APPL.md): XML declaration on line one,
`fullyObs="true"` on the observable part, value names as tokens, probabilities in
shortest round-trip form, and rows compressed with `*` and `-` where they repeat.

A model read from a POMDPX and unchanged since (`Model.meta["pomdpx"]`, checked by its
digest) is written with the file's own sections, factored and sparse as they were. A
model that carries factors (`Model.factors`: P(x'|a,x,y) as COO and, per hidden
variable, P(v'|a,[x,]v)) is written one CondProb per variable, keeping its names.
Otherwise the hidden part is written as one variable from the joint transition.

The file is written in pieces, never held whole: lxml lays out the skeleton (the
variables, each table's head) with a placeholder per <Parameter>, whose entries are
spelled here as its pretty printing spells them, the ones a table has per non-zero
(a flat model's transitions and observations) a block at a time from the model's
arrays; a file's own sections go back one section's tree at a time. The bytes are the
same as one tree's; the size is known before a byte is written, and refused past the
output cap or the disk's free space.
"""
from __future__ import annotations

import re
import warnings
from collections import defaultdict

import numpy as np
from lxml import etree

from ...errors import ModelError
from ...model import Model, SparseObs, Var, index_dtype, joint_names, model_digest, tables_digest, wide
from ...runtime.atomic import write_chunks
from ...runtime.limits import check_output
from .. import sums
from ..numtext import fmt
from ..xmltext import NOT_XML
from .read import SECTIONS


APPL_ZERO = 1e-6  # APPL's POMDPX reader drops every table entry of magnitude up to this


def appl_kept(values) -> np.ndarray:
    """The numbers as APPL's POMDPX reader keeps them. It drops every entry of magnitude
    1e-6 or less (SparseEntry::hasOnlyZeroUI), where its Cassandra reader drops only those
    below 1e-10: a row of a six-decimal .pomdp with a 0.000001 then sums to 0.999999 there.
    A value of exactly 1e-6 is written one unit in the last place further from 0, which
    APPL keeps (a change of 2e-22)."""
    arr = np.asarray(values, dtype=np.float64)
    edge = np.abs(arr) == APPL_ZERO
    return np.where(edge, np.nextafter(arr, np.copysign(np.inf, arr)), arr) if edge.any() else arr


def _num(v: float) -> str:
    return fmt(float(appl_kept(v)))


def _join(values) -> str:
    """Numbers as `fmt` prints them, space-separated. A long row is formatted once per
    distinct value (a flat model's observation table has millions of entries, nearly all
    0 or 1): 16.7M numbers of the flat RockSample in 2 s instead of 60 s."""
    arr = np.asarray(values, dtype=np.float64).ravel()
    if len(arr) < 256:
        return " ".join(fmt(v) for v in appl_kept(arr))
    return " ".join(_words(arr).tolist())  # _words keeps them as APPL does (one pass, not two)


def _words(arr: np.ndarray) -> np.ndarray:
    """`fmt` of each number, as an object array, computed once per distinct value (the
    zeros, most of a sparse row, without sorting them)."""
    arr = appl_kept(arr)
    out = np.full(len(arr), "0", dtype=object)
    nz = np.flatnonzero(arr)
    if len(nz):
        uniq, inv = np.unique(arr[nz], return_inverse=True)
        out[nz] = np.array([fmt(u) for u in uniq], dtype=object)[inv.ravel()]
    return out


# A <Parameter>'s entries are at depth 4: each as lxml's pretty printing lays it out there
_HEAD, _TAIL = "        <Entry>\n          <Instance>", "</{kind}>\n        </Entry>\n"
_MARK = "momdp-gen-entries"  # the placeholder element a <Parameter> holds until its entries are written
_PLACEHOLDER = f"        <{_MARK}/>\n".encode()
CHUNK = 1 << 12  # entries spelled at once from a block: under 1 MB of text whatever the model's size
_PLAIN = re.compile(r"[!-%'-;=?-~]*")  # printable ASCII that XML text holds as it is (not &, <, >)


def _text(token: str) -> str:
    """A token as lxml writes it in an ISO-8859-1 file's text: `&`, `<`, `>` and `\\r`
    escaped, a character beyond Latin-1 as a character reference (the file's bytes are
    the Latin-1 encoding of what this returns)."""
    if _PLAIN.fullmatch(token):
        return token
    e = etree.Element("t")
    e.text = token
    return etree.tostring(e, encoding="ISO-8859-1", xml_declaration=False)[3:-4].decode("latin-1")


def _texts(values) -> np.ndarray:
    """`_text` of each of a variable's values, as an object array to index."""
    return np.array([_text(v) for v in values], dtype=object)


def _entry(instance: str, table: str, kind: str = "ProbTable") -> str:
    return f"{_HEAD}{instance}</Instance>\n          <{kind}>{table}{_TAIL.format(kind=kind)}"


class _Block:
    """Entries, one per non-zero of a table, spelled a CHUNK at a time: `columns` are the
    instance's tokens, each a constant or (texts, index per entry); `tables` the table of
    each entry (object array)."""

    def __init__(self, columns, tables: np.ndarray, kind: str = "ProbTable"):
        self.columns, self.tables, self.kind = columns, tables, kind
        self.n = len(tables)
        self._size = None

    def size(self) -> int:
        if self._size is None:
            self._size = self._count()
        return self._size

    def _count(self) -> int:
        n = self.n
        fixed = len(_entry("", "", self.kind)) + len(self.columns) - 1
        total = n * fixed + int(np.fromiter(map(len, self.tables), dtype=np.int64, count=n).sum())
        for c in self.columns:
            if isinstance(c, str):
                total += n * len(c)
            else:
                texts, idx = c
                lengths = np.fromiter(map(len, texts), dtype=np.int64, count=len(texts))
                total += int(lengths[idx].sum())
        return total

    def chunks(self):
        head, mid = _HEAD, f"</Instance>\n          <{self.kind}>"
        tail = _TAIL.format(kind=self.kind)
        for lo in range(0, self.n, CHUNK):
            hi = min(lo + CHUNK, self.n)
            text = None
            for c in self.columns:
                col = c if isinstance(c, str) else c[0][c[1][lo:hi]]
                text = (head + col) if text is None else (text + " " + col)
            text = text + mid + self.tables[lo:hi] + tail
            yield "".join(text.tolist()).encode("latin-1")


class _Entries:
    """What one <Parameter> holds, in order: entries spelled at once (their text, as
    small as the file's) and blocks spelled when written."""

    def __init__(self):
        self.parts: list = []
        self.text: list[str] = []

    def add(self, instance, table: str, kind: str = "ProbTable") -> None:
        self.text.append(_entry(" ".join(_text(t) for t in instance), table, kind))

    def block(self, block: _Block) -> None:
        self.flush()
        if block.n:
            self.parts.append(block)

    def flush(self) -> None:
        if self.text:
            self.parts.append("".join(self.text).encode("latin-1"))
            self.text = []

    def size(self) -> int:
        self.flush()
        return sum(len(p) if isinstance(p, bytes) else p.size() for p in self.parts)


class _Tree:
    """Entries made as elements of `param` (among a file's own sections, laid out as they are)."""

    def __init__(self, param):
        self.param = param

    def add(self, instance, table: str, kind: str = "ProbTable") -> None:
        _Writer.entry(self.param, instance, table, kind)


class _Writer:
    def __init__(self, model: Model, observe_x: bool = False):
        self.m = model
        factors = model.factors
        self.factored = factors is not None
        if self.factored:
            self.fx = factors.x_of(model)
            self.y_vars = model.y_vars
            self.y_mats = factors.y
        else:
            self.fx = model.x_factor() if model.x_vars else None
            self.y_vars = (_merged(model.y_vars, "y"),) if model.y_vars else ()
        self.x_var = _merged(model.x_vars, "x") if model.x_vars else None
        self.a_var = _merged(model.action_vars, "action")
        self.o_var = _merged(model.obs_vars, "obs") if model.obs_vars else None
        # a POMDPX's own observation and reward sections, written back while the model's arrays
        # are still the ones they gave (the variables are then declared as the file did)
        self.sections = (factors.sections if self.factored and factors.sections and len(model.x_vars) <= 1
                         and len(model.action_vars) == 1
                         and factors.digest == tables_digest(model.obs, model.reward) else None)
        # the whole file's sections, while the model is still the one they gave
        own = model.meta.get("pomdpx")
        self.whole = own["sections"] if own and own["digest"] == model_digest(model) else None
        # an observation that reports x, for planners that take observations only from <ObsVar>
        # (not twice: a file written so already has one over x's values); over each observable
        # variable when the file's own are kept
        shown = (model.x_vars if self.whole else [self.x_var] if self.x_var else []) if observe_x else []
        self.x_seen = [(_free_name(model, "x_seen" if len(shown) == 1 else f"{v.name}_seen"), v) for v in shown
                       if not any(o.values == v.values for o in model.obs_vars)]
        self.streams: list = []  # each <Parameter>'s entries and its placeholder, in the file's order

    # names ---------------------------------------------------------------
    @staticmethod
    def prev(v: Var) -> str:
        return v.prev or f"{v.name}_0"

    @staticmethod
    def curr(v: Var) -> str:
        return v.curr or f"{v.name}_1"

    def pieces(self) -> list:
        """The file in order: bytes, and blocks that spell theirs when written."""
        if self.whole:
            return self.whole_pieces()
        root = self.build()
        streams = []
        for ent, mark in self.streams:
            if ent.size():
                streams.append(ent)
            else:  # a <Parameter> with no entries, as lxml writes one
                mark.getparent().remove(mark)
        data = etree.tostring(root, xml_declaration=True, encoding="ISO-8859-1", pretty_print=True)
        between = data.split(_PLACEHOLDER)
        assert len(between) == len(streams) + 1, "a placeholder is not where the writer put it"
        out = [between[0]]
        for ent, after in zip(streams, between[1:]):
            out += ent.parts
            out.append(after)
        return out

    def head(self) -> etree._Element:
        """The root with our Description and Discount."""
        m = self.m
        self.warn_dropped()
        name = NOT_XML.sub("\ufffd", m.name)  # a name only says whence: what XML cannot carry is U+FFFD
        root = etree.Element("pomdpx", version="0.1", id=name)
        etree.SubElement(root, "Description").text = (
            m.task.description() if m.task is not None else m.description if self.whole and m.description
            else f"{name}: written by momdp-gen")
        etree.SubElement(root, "Discount").text = fmt(m.discount)
        return root

    def build(self) -> etree._Element:
        m = self.m
        root = self.head()
        var = etree.SubElement(root, "Variable")
        state_vars = ([(self.x_var, True)] if self.x_var else []) + [(v, False) for v in self.y_vars]
        for v, obs in state_vars:
            e = etree.SubElement(var, "StateVar", vnamePrev=self.prev(v), vnameCurr=self.curr(v),
                                 fullyObs="true" if obs else "false")
            etree.SubElement(e, "ValueEnum").text = " ".join(v.values)
        for o in (m.obs_vars if self.sections else [self.o_var] if self.o_var else []):
            e = etree.SubElement(var, "ObsVar", vname=o.name)
            etree.SubElement(e, "ValueEnum").text = " ".join(o.values)
        self.seen_vars(var)
        e = etree.SubElement(var, "ActionVar", vname=self.a_var.name)
        etree.SubElement(e, "ValueEnum").text = " ".join(self.a_var.values)
        for name in (m.reward_names if self.sections else m.reward_names[:1]):
            etree.SubElement(var, "RewardVar", vname=name)
        if self.sections and any(_MARK.encode() in b for secs in self.sections.values() for b in secs):
            raise ModelError(f"the file's own sections hold an element named {_MARK}")  # (only a file made to)
        self.initial(etree.SubElement(root, "InitialStateBelief"))
        trans = etree.SubElement(root, "StateTransitionFunction")
        if self.x_var:
            self.x_transition(trans)
        if self.factored:
            for v, mat in zip(self.y_vars, self.y_mats):
                self.y_factor(trans, v, mat)
        elif self.y_vars:
            self.y_joint(trans)
        kept = {tag: [etree.fromstring(b) for b in self.sections[tag]] for tag in self.sections} if self.sections else {}
        if self.o_var or self.x_seen:
            obs = (kept.get("ObsFunction") or [None])[0]
            if obs is not None:
                root.extend(kept["ObsFunction"])
            else:
                obs = etree.SubElement(root, "ObsFunction")
                if self.o_var:
                    self.observations(obs)
            self.seen_tables(obs, own=bool(kept.get("ObsFunction")))
        if kept.get("RewardFunction"):
            root.extend(kept["RewardFunction"])
        else:
            self.rewards(etree.SubElement(root, "RewardFunction"))
        return root

    def whole_pieces(self) -> list:
        """The file's own sections after our Description and Discount (and the observations
        of x that `observe_x` asks for), laid out as they were: one section's tree at a time.
        In one tree, the root's text would turn lxml's layout off below it (the bytes of
        each section as it is), so each is the same bytes alone."""
        secs = []
        for tag in SECTIONS:
            for k, b in enumerate(self.whole[tag] or ([None] if tag == "ObsFunction" and self.x_seen else [])):
                sec = etree.Element(tag) if b is None else etree.fromstring(b)
                if k == 0 and tag == "Variable":
                    self.seen_vars(sec)
                elif k == 0 and tag == "ObsFunction":
                    self.seen_tables(sec, own=True)
                etree.cleanup_namespaces(sec)  # the file root's xmlns:xsi, which each section carried
                sec.tail = "\n  "
                secs.append(etree.tostring(sec, encoding="ISO-8859-1", xml_declaration=False))
        root = self.head()
        mark = etree.SubElement(root, _MARK)  # where the sections go
        root.text = "\n  "
        for e in root:
            e.tail = "\n  "
        mark.tail = "\n"
        before, after = etree.tostring(root, xml_declaration=True, encoding="ISO-8859-1",
                                       pretty_print=True).split(f"<{_MARK}/>\n".encode())
        if not secs:
            return [before[:-2] + after]  # (no section: the Discount's tail is the last)
        secs[-1] = secs[-1][:-2]  # the last section's tail is "\n"
        return [before, *secs, after]

    def seen_vars(self, var) -> None:
        for name, v in self.x_seen:
            e = etree.SubElement(var, "ObsVar", vname=name)
            etree.SubElement(e, "ValueEnum").text = " ".join(v.values)
            _laid_out(e, self.whole)

    def seen_tables(self, obs, own: bool) -> None:
        """P(seen | x') = 1 where they agree (APPL takes `identity` for states only); as
        elements in a file's own section (`own`: its layout, not lxml's)."""
        for name, v in self.x_seen:
            param = self.cond(obs, "CondProb", name, [self.curr(v)])
            ent = _Tree(param) if own else self.stream(param)
            for value in v.values:
                ent.add([value, value], "1")
            _laid_out(param.getparent(), self.whole)

    # helpers ---------------------------------------------------------------
    @staticmethod
    def cond(parent, tag, var, parents):
        cp = etree.SubElement(parent, tag)
        etree.SubElement(cp, "Var").text = var
        etree.SubElement(cp, "Parent").text = " ".join(parents) if parents else "null"
        return etree.SubElement(cp, "Parameter", type="TBL")

    def stream(self, param) -> _Entries:
        """The entries of `param`, written in its place: the tree holds a placeholder."""
        self.streams.append((_Entries(), etree.SubElement(param, _MARK)))
        return self.streams[-1][0]

    @staticmethod
    def entry(param, instance, table, kind="ProbTable"):
        e = etree.SubElement(param, "Entry")
        etree.SubElement(e, "Instance").text = " ".join(instance)
        etree.SubElement(e, kind).text = table

    def compress_y(self, vec):
        """A vector over joint Y -> (`*`/`-` tokens per hidden variable, the table)."""
        shape = tuple(v.size for v in self.y_vars)
        arr = np.asarray(vec).reshape(shape)
        tokens = []
        for k in range(len(shape)):
            first = arr.take([0], axis=k)
            if np.all(arr == first):
                arr = first
                tokens.append("*")
            else:
                tokens.append("-")
        return tokens, _join(arr.ravel())

    def warn_dropped(self):
        """Numbers below APPL_ZERO (not 0) are read by APPL's Cassandra reader and dropped by
        its POMDPX reader, which then solves another model: say so (ours reads them)."""
        m = self.m
        obs = m.obs.p if isinstance(m.obs, SparseObs) else m.obs
        parts = [t.p for t in m.transitions] + [m.reward.ravel(), m.initial.ravel()]
        parts += [np.ravel(obs)] if obs is not None else []
        tiny = sum(int(np.count_nonzero((np.abs(p) < APPL_ZERO) & (p != 0))) for p in parts)
        if tiny:
            warnings.warn(sums.SumWarning(
                f"{m.meta.get('source', m.name)}: {tiny} numbers of magnitude below {APPL_ZERO:g}: APPL's POMDPX "
                "reader drops them (its Cassandra reader keeps them), so APPL solves a slightly different "
                "model from this file; written as read"), stacklevel=6)  # (the caller of write or to_bytes)

    # sections --------------------------------------------------------------
    def initial(self, parent):
        """As written when it sums to 1 within APPL's POMDPX tolerance (1e-6); otherwise
        (a .pomdp start off by up to 1e-5) divided by its sum, the smallest change APPL
        accepts, which moves values at the start belief by the same relative amount."""
        m = self.m
        init, total = m.initial, float(m.initial.sum())
        if abs(total - 1) > sums.POMDPX_INITIAL:
            init = init / total
            warnings.warn(sums.SumWarning(
                f"{m.meta.get('source', m.name)}: the start belief sums to {total:.9g}, and APPL's POMDPX "
                f"reader refuses an initial belief off 1 by more than {sums.POMDPX_INITIAL:g}: written "
                f"divided by its sum (values at the start belief change by {abs(1 - 1 / total):.1g} "
                "relative); every other number is written as read"), stacklevel=6)
        # the marginals whose product is the joint. A known x is written as 1, and y as it
        # is; otherwise x's sums to the total and y's to 1 (two sums that each carried the
        # total would scale the start by it at every round trip)
        px = init.sum(axis=1)
        py = init.sum(axis=0)
        if np.count_nonzero(px) > 1 and py.sum() != 1.0:
            py = py / py.sum()
        if self.x_var and not np.allclose(init, np.outer(px, py), atol=1e-12):
            raise ModelError("the initial belief is not a product over x and y: POMDPX cannot hold it")
        if self.x_var:
            ent = self.stream(self.cond(parent, "CondProb", self.prev(self.x_var), None))
            nz = np.flatnonzero(px)
            if len(nz) == 1:
                ent.add([self.x_var.values[nz[0]]], "1")
            else:
                ent.add(["-"], _join(px))
        marginals = ([m.hidden_marginals(py)[v.name] for v in m.y_vars] if self.factored
                     else [py] if self.y_vars else [])
        for v, marg in zip(self.y_vars, marginals):
            self.stream(self.cond(parent, "CondProb", self.prev(v), None)).add(["-"], _join(marg))

    def x_transition(self, parent):
        m, fx = self.m, self.fx
        parents = [self.a_var.name, self.prev(self.x_var)] + [self.prev(v) for v in self.y_vars]
        ent = self.stream(self.cond(parent, "CondProb", self.curr(self.x_var), parents))
        n_x, n_y = m.n_x, m.n_y
        key = (wide(fx["a"]) * n_x + fx["x"]) * n_x + fx["x2"]
        order = np.lexsort((fx["y"], key))
        key, ys, ps = key[order], fx["y"][order], fx["p"][order]
        bounds = np.flatnonzero(np.diff(key)) + 1
        groups = defaultdict(list)  # (x, x2) -> [(a, vec)]
        for lo, hi in zip(np.r_[0, bounds], np.r_[bounds, len(key)]):
            k = int(key[lo])
            a, rest = divmod(k, n_x * n_x)
            x, x2 = divmod(rest, n_x)
            vec = np.zeros(n_y)
            vec[ys[lo:hi]] = ps[lo:hi]
            groups[(x, x2)].append((a, vec))
        names = self.x_var.values
        actions = self.a_var.values
        for (x, x2), items in sorted(groups.items()):
            same = len(items) == m.n_a and all(np.array_equal(items[0][1], v) for _, v in items)
            for a, vec in (items[:1] if same else items):
                tokens, table = self.compress_y(vec) if self.y_vars else ([], _num(vec[0]))
                ent.add(["*" if same else actions[a], names[x], *tokens, names[x2]], table)

    def y_factor(self, parent, v: Var, mat: np.ndarray):
        """P(v' | a, v), shape (nA, n, n), or P(v' | a, x, v), shape (nA, nX, n, n)."""
        by_x = mat.ndim == 4
        parents = [self.a_var.name] + ([self.prev(self.x_var)] if by_x else []) + [self.prev(v)]
        ent = self.stream(self.cond(parent, "CondProb", self.curr(v), parents))
        eye = np.eye(v.size)
        mats = mat if by_x else mat[:, None]
        xtok = ["*"] if by_x else []
        ent.add(["*"] + xtok + ["-", "-"], "identity")
        for a, name in enumerate(self.a_var.values):
            for xi in range(mats.shape[1]):
                if not np.array_equal(mats[a, xi], eye):
                    inst = [name] + ([self.x_var.values[xi]] if by_x else []) + ["-", "-"]
                    ent.add(inst, _join(mats[a, xi].ravel()))

    def y_joint(self, parent):
        """The hidden part as one variable: P(y' | a, x, x', y) = T / P(x' | a, x, y).
        With an observed part, an identity default covers the (x, y, x') that cannot
        happen, as APPL needs an entry for every parent combination."""
        m = self.m
        v = self.y_vars[0]
        xs = [self.prev(self.x_var), self.curr(self.x_var)] if self.x_var else []
        parents = [self.a_var.name] + xs + [self.prev(v)]
        ent = self.stream(self.cond(parent, "CondProb", self.curr(v), parents))
        actions, ynames = self.a_var.values, v.values
        xnames = self.x_var.values if self.x_var else None
        if xnames:
            ent.add(["*", "*", "*", "-", "-"], "identity")
        ytext = _texts(ynames)
        xtext = _texts(xnames) if xnames else None
        for a, t in enumerate(m.transitions):
            if xnames:  # P(x' | a, x, y) at each non-zero: its (x, y, x') group's sum
                _, group = np.unique((wide(t.x) * m.n_y + t.y) * m.n_x + t.x2, return_inverse=True)
                group = group.ravel()
                cond = t.p / np.bincount(group, weights=t.p)[group]
            else:  # a flat model: its rows exactly as read (not renormalised)
                cond = t.p
            # one Entry per non-zero, spelled a block at a time when written
            xs = [(xtext, t.x), (xtext, t.x2)] if xnames else []
            ent.block(_Block([_text(actions[a])] + xs + [(ytext, t.y), (ytext, t.y2)], _words(cond)))
            same = t.y == t.y2
            diagonal = set(zip(t.x[same].tolist(), t.x2[same].tolist(), t.y[same].tolist()))
            if xnames:  # clear the default's 1 where the row has no mass on y' = y
                for x, x2, y in sorted(set(zip(t.x.tolist(), t.x2.tolist(), t.y.tolist())) - diagonal):
                    ent.add([actions[a], xnames[x], xnames[x2], ynames[y], ynames[y]], "0")

    def observations(self, parent):
        m = self.m
        xc = [self.curr(self.x_var)] if self.x_var else []
        yc = [self.curr(v) for v in self.y_vars]
        ent = self.stream(self.cond(parent, "CondProb", self.o_var.name, [self.a_var.name] + xc + yc))
        actions = self.a_var.values
        if isinstance(m.obs, SparseObs):
            return self.sparse_observations(ent)
        xs = range(m.n_x) if self.x_var else [0]
        for x in xs:
            tables = [m.obs[a, x] for a in range(m.n_a)]  # (nY, nO)
            same = all(np.array_equal(tables[0], t) for t in tables)
            for a in ([0] if same else range(m.n_a)):
                t = tables[a]
                head = ["*" if same else actions[a]] + ([self.x_var.values[x]] if self.x_var else [])
                if np.all(t == t[:1]):
                    ent.add(head + ["*"] * len(yc) + ["-"], _join(t[0]))
                else:
                    ent.add(head + ["-"] * len(yc) + ["-"], _join(t.ravel()))

    def sparse_observations(self, ent: _Entries):
        """A table kept at its non-zeros (a flat model read from a large .pomdp): one Entry per
        non-zero, for all actions (`*`) at the next states where every action's row is the same."""
        m = self.m
        n_a, n_x, n_y, n_o = m.obs.shape
        n_s = n_x * n_y
        small = index_dtype(max(n_a * n_s, n_o) + 1)  # (int32: the block keeps these till it is written)
        row, o = (u.astype(small) for u in np.divmod(m.obs.key, n_o))
        a, s2 = np.divmod(row, n_s)
        del row
        # next states where some (s', o, value) is not in every action's row: sorted, then grouped
        bits = m.obs.p.view(np.int64)
        order = np.lexsort((bits, o, s2))
        ss, oo, bb = s2[order], o[order], bits[order]
        first = np.ones(len(order), dtype=bool)
        first[1:] = (ss[1:] != ss[:-1]) | (oo[1:] != oo[:-1]) | (bb[1:] != bb[:-1])
        del ss, oo, bb
        group = np.cumsum(first) - 1
        short = np.flatnonzero(np.bincount(group) != n_a)
        del first
        apart = order[np.isin(group, short)]
        del order, group
        alike = np.bincount(s2[apart], minlength=n_s) == 0
        alike &= np.bincount(s2, minlength=n_s) == n_a * np.bincount(s2[a == 0], minlength=n_s)
        keep = ~alike[s2] | (a == 0)
        acts = np.where(alike[s2[keep]], self.a_var.size, a[keep]).astype(small)  # `*`: the one past the actions
        x2, y2 = np.divmod(s2[keep], n_y)
        columns = [(np.append(_texts(self.a_var.values), "*"), acts)]
        if self.x_var:
            columns.append((_texts(self.x_var.values), x2))
        if self.y_vars:
            columns.append((_texts(self.y_vars[0].values), y2))
        columns.append((_texts(self.o_var.values), o[keep]))
        ent.block(_Block(columns, _words(m.obs.p[keep])))

    def rewards(self, parent):
        m = self.m
        r = m.reward  # (nA, nX, nY)
        y_dep = bool(self.y_vars) and not np.all(r == r[:, :, :1])
        xp = [self.prev(self.x_var)] if self.x_var else []
        yp = [self.prev(v) for v in self.y_vars] if y_dep else []
        cp = etree.SubElement(parent, "Func")
        etree.SubElement(cp, "Var").text = m.reward_names[0]
        etree.SubElement(cp, "Parent").text = " ".join([self.a_var.name] + xp + yp)
        ent = self.stream(etree.SubElement(cp, "Parameter", type="TBL"))
        actions = self.a_var.values
        ystar = ["*"] * len(yp)
        xstar = ["*"] if xp else []
        default = []
        for a in range(m.n_a):
            const = r[a][np.all(r[a] == r[a][:, :1], axis=1), 0]
            if len(const):
                vals, counts = np.unique(const, return_counts=True)
                default.append(float(vals[np.argmax(counts)]))
            else:
                default.append(0.0)
        if len(set(default)) == 1:
            if default[0] != 0:
                ent.add(["*"] + xstar + ystar, _num(default[0]), "ValueTable")
        else:
            for a in range(m.n_a):
                if default[a] != 0:
                    ent.add([actions[a]] + xstar + ystar, _num(default[a]), "ValueTable")
        for x in range(m.n_x):
            block = r[:, x, :]
            if all(np.all(block[a] == default[a]) for a in range(m.n_a)):
                continue
            xname = [self.x_var.values[x]] if self.x_var else []
            if np.all(block == block[0, 0]):
                ent.add(["*"] + xname + ystar, _num(block[0, 0]), "ValueTable")
                continue
            for a in range(m.n_a):
                if np.all(block[a] == default[a]):
                    continue
                if np.all(block[a] == block[a, 0]):
                    ent.add([actions[a]] + xname + ystar, _num(block[a, 0]), "ValueTable")
                else:
                    ent.add([actions[a]] + xname + ["-"] * len(yp), _join(block[a]), "ValueTable")
        if not ent.size():  # rewards all 0: one entry says so (a Parameter with none is refused)
            ent.add(["*"] + xstar + ystar, "0", "ValueTable")


def _laid_out(e, among_own) -> None:
    """A new element indented, where it joins a file's own section (whose layout keeps
    lxml's pretty printing from laying it out)."""
    if among_own:
        etree.indent(e, level=1)
        prev = e.getprevious()
        if prev is not None:
            prev.tail = "\n  "
        e.tail = "\n"


def _merged(variables, name) -> Var:
    """One variable standing for several (joint names); a single one is kept as it is."""
    if len(variables) == 1:
        return variables[0]
    return Var(name, tuple(joint_names(tuple(variables))))


KEYWORDS = {"*", "-", "null"}  # instance wildcards, and a Parent list's "no parent"


def _token(kind: str, name: str, spaced: bool = False) -> str:
    """A name as POMDPX holds it, or a one-line refusal: value lists and instances are
    split at white space (any Unicode space: our reader splits there too), `*`, `-` and `null`
    are the format's own words, and XML has no way to write a control character. `spaced`:
    a name only ever written whole in a <Var> (the observation and reward variables) may
    hold single spaces, as APPL reads it (its blanks condensed)."""
    back = "a POMDPX would read it back as something else"
    blank = name != " ".join(name.split()) if spaced else any(c.isspace() for c in name)
    why = (f"is empty: {back}" if not name else f"holds white space: {back}" if blank
           else f"is one of POMDPX's words (*, -, null): {back}" if name in KEYWORDS
           else "holds a character that XML cannot carry" if NOT_XML.search(name) else None)
    if why:
        raise ModelError(f"the {kind} name {name[:40]!r} {why}")
    return name


def check_names(w: "_Writer") -> None:
    """Every name the file will hold is a token, and no two mean the same: a variable's
    values (joint names of merged variables too), and the variable names with their
    `_0`/`_1` slices, the observation, action and reward names."""
    m = w.m
    state = ([w.x_var] if w.x_var else []) + list(w.y_vars)
    named = [("variable", n, False) for v in state for n in (w.prev(v), w.curr(v))]
    named += [("variable", w.o_var.name, True)] if w.o_var else []
    named += [("variable", w.a_var.name, False), ("variable", m.reward_names[0], True)]
    seen = set()
    for kind, n, spaced in named:
        if _token(kind, n, spaced) in seen:
            raise ModelError(f"two variables would both be named {n!r} in the POMDPX")
        seen.add(n)
    for v in state + ([w.o_var] if w.o_var else []) + [w.a_var]:
        for n in v.values:
            _token(f"{v.name!r} value", n)
        if len(set(v.values)) != len(v.values):
            twice = next(n for n in v.values if v.values.count(n) > 1)
            raise ModelError(f"two values of {v.name!r} would both be named {twice!r} in the POMDPX "
                             "(joint names join a value of each variable with _)")


def _free_name(m: Model, name: str) -> str:
    """`name`, or `name` with a number, that no variable of the model has."""
    taken = {n for v in m.x_vars + m.y_vars + m.action_vars + m.obs_vars for n in (v.name, v.prev, v.curr)}
    taken |= set(m.reward_names) | {"x", "x_0", "x_1", "obs", "action"}
    k, out = 1, name
    while out in taken:
        k, out = k + 1, f"{name}{k}"
    return out


def _pieces(model: Model, observe_x: bool) -> list:
    w = _Writer(model, observe_x)
    if not w.whole:  # (the file's own names were read whole by our reader)
        check_names(w)
    return w.pieces()


def _size(pieces) -> int:
    return sum(len(p) if isinstance(p, bytes) else p.size() for p in pieces)


def _chunks(pieces):
    for p in pieces:
        if isinstance(p, bytes):
            yield p
        else:
            yield from p.chunks()


def size(model: Model, observe_x: bool = False) -> int:
    """The bytes of the POMDPX `write` writes, without spelling its entries."""
    return _size(_pieces(model, observe_x))


def to_bytes(model: Model, observe_x: bool = False) -> bytes:
    """`observe_x`: also an <ObsVar> that reports the next x (`--for despot`): DESPOT and
    other planners read observations only from <ObsVar> and ignore fullyObs."""
    return b"".join(_chunks(_pieces(model, observe_x)))


def write(model: Model, path, observe_x: bool = False) -> None:
    """The file streamed to its temporary, a block of entries at a time, after its size
    is checked against the output cap and the disk's free space."""
    try:
        pieces = _pieces(model, observe_x)
    except ModelError as err:
        raise ModelError(f"{path}: {err}") from None
    check_output(path, _size(pieces), "POMDPX")
    write_chunks(path, _chunks(pieces))
