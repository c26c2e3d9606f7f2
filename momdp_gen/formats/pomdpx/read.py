"""POMDPX reader into the shared Model, with APPL's semantics (APPL.md) and stricter
checks where APPL is silently wrong. Tables are kept sparse (specified cells
only), so large generated models read without dense blow-up."""
from __future__ import annotations

import math
import re
import warnings
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import NamedTuple

import numpy as np
from lxml import etree

from ...errors import ParseError
from ...model import Factors, Model, Transition, Var, model_digest, tables_digest, wide
from ...runtime import limits
from .. import numtext
from .. import sums as sums_
from .. import xmltext
from ..sniff import BOM

FACTOR_CELLS = 5e6  # largest dense P(v' | a[, x], v) kept for the writer
# the sections a POMDPX conversion writes back as the file had them (Model.meta["pomdpx"])
SECTIONS = ("Variable", "InitialStateBelief", "StateTransitionFunction", "ObsFunction", "RewardFunction")


class PomdpxWarning(UserWarning):
    pass


@dataclass
class _Var:
    prev: str
    curr: str
    values: tuple[str, ...]
    observed: bool
    kind: str  # state | obs | action | reward
    line: int

    @property
    def size(self):
        return len(self.values)

    @cached_property
    def index(self) -> dict:
        return {n: i for i, n in enumerate(self.values)}


class _Entry(NamedTuple):
    """One Entry of a table, parsed: where its cells are and the values they take."""

    fixed: list  # (dim, value index) of the dims its Instance names
    free: list  # the '*' and '-' dims, in order
    dash: list  # the '-' dims, which the table runs over (row-major); empty: one value for all
    eff: list  # each dim's step in the flat cell (an identity's diagonal steps over two dims)
    table: list  # its values (a list, or an array for a long row)
    count: int  # its cells
    diag: bool  # an identity: only the diagonal of the last two dims


@dataclass
class _Table:
    """Specified cells of one CondProb/Func: parent names, keys (flat over parents), var index, value."""

    var: str
    parents: list[str]
    sizes: list[int]
    keys: np.ndarray
    vals_idx: np.ndarray
    vals: np.ndarray
    line: int


class _Rows:
    """Partial joint rows while CondProbs are multiplied in: each row is a cell of a grid
    of variables (mixed radix, last fastest) with the values of the variables joined so
    far and its probability. Until a join expands or drops a row, the rows are the grid
    itself, and the joined columns and the probabilities stay arrays broadcast over the
    grid's axes: a variable that depends on a few others costs a table of their size, not
    one of the grid's (RockSample_11_11: 4M rows, 11 rocks of 3,904 cells each). The first
    expansion or drop makes every column flat, one value per row."""

    def __init__(self, grid: list[tuple[str, int]], budget=None):
        self.budget = budget  # limits.Budget: expansions are refused before they are made
        self.names = [name for name, _ in grid]
        self.shape = tuple(size for _, size in grid)
        self.axis = {name: i for i, name in enumerate(self.names)}
        self.strides, stride = {}, 1
        for name, size in reversed(grid):
            self.strides[name] = stride
            stride *= size
        self.n = stride
        self.grid = True  # the grid form: row k is grid cell k
        self._base = None  # the flat form: each row's grid cell (non-decreasing)
        self._prob = None  # None: all ones (grid form only)
        self.extra: dict[str, np.ndarray] = {}  # the joined columns, in the current form

    def _full(self, a) -> np.ndarray:
        """A grid-form array as one value per row."""
        return np.broadcast_to(a, self.shape).reshape(-1)

    def _nd(self, name) -> np.ndarray:
        if name in self.extra:
            return self.extra[name]
        i = self.axis[name]
        return np.arange(self.shape[i], dtype=np.int64).reshape([-1 if k == i else 1 for k in range(len(self.shape))])

    def _flatten(self):
        if self.grid:
            self._base = np.arange(self.n, dtype=np.int64)
            self._prob = np.ones(self.n) if self._prob is None else self._full(self._prob)
            self.extra = {k: self._full(v) for k, v in self.extra.items()}
            self.grid = False

    def _index(self, pairs) -> np.ndarray:
        """Mixed-radix index over (column, size) pairs, in the current form."""
        out = None
        for name, size in pairs:
            c = self._nd(name) if self.grid else self.col(name)
            if out is None:
                out = np.array(c, dtype=np.int64)  # 0 * size + c, a copy to work in
            elif out.shape != np.broadcast_shapes(out.shape, c.shape):
                out = out * size + c  # the grid form: the index spans more axes
            else:
                out *= size
                out += c
        if out is None:
            out = np.zeros((1,) * len(self.shape) if self.grid else len(self._base), dtype=np.int64)
        return out

    @property
    def base(self) -> np.ndarray:
        return np.arange(self.n, dtype=np.int64) if self.grid else self._base

    @property
    def prob(self) -> np.ndarray:
        if self.grid:
            return np.ones(self.n) if self._prob is None else self._full(self._prob)
        return self._prob

    def col(self, name) -> np.ndarray:
        if self.grid:
            return self._full(self._nd(name))
        if name in self.extra:
            return self.extra[name]
        return (self._base // self.strides[name]) % self.shape[self.axis[name]]

    def index(self, pairs) -> np.ndarray:
        """Each row's mixed-radix index over (column, size) pairs."""
        out = self._index(pairs)
        return self._full(out) if self.grid else out

    def grid_key(self, t: "_Table") -> np.ndarray:
        """t's flat index over its parents, broadcast over the grid's axes (before any join)."""
        return self._index(zip(t.parents, t.sizes))

    def merge(self, variables) -> np.ndarray:
        """Each row's joint index over variables (by their previous-slice names)."""
        return self.index((v.prev, v.size) for v in variables)

    def join(self, t: "_Table", name: str):
        """Extend every row by the values of `name` that t gives it (a sparse join)."""
        nz = t.vals != 0  # zero cells (an identity's off-diagonal, say) add no rows
        tk, tv, tp = t.keys[nz], t.vals_idx[nz], t.vals[nz]  # sorted by key (see _Reader.table)
        n_keys = math.prod(t.sizes)
        if self.grid and list(t.parents) == self.names:  # the key of row k is k
            self._join_whole(t, name, tk, tv, tp)
        else:
            key = self._index(zip(t.parents, t.sizes))
            if n_keys <= 4 * key.size + 1024:  # a lookup table of where each key's cells start
                counts = np.bincount(tk, minlength=n_keys)
                lo, cnt = (np.cumsum(counts) - counts)[key], counts[key]
            else:
                lo = np.searchsorted(tk, key, "left")
                cnt = np.searchsorted(tk, key, "right") - lo
            if np.all(cnt == 1):  # one value per row: no expansion needed
                self.extra[name] = tv[lo]
                self._prob = tp[lo] if self._prob is None else self._prob * tp[lo]
            else:
                if self.grid:
                    lo, cnt = self._full(lo), self._full(cnt)
                if self.budget is not None:
                    self.budget.cells(int(cnt.sum()) * (2 + len(self.extra)), f"the joint rows through {name}", t.line)
                self._flatten()
                rows = np.repeat(np.arange(len(self._base)), cnt)
                cell = np.repeat(lo - (np.cumsum(cnt) - cnt), cnt) + np.arange(len(rows))
                self._expand(rows, name, tv[cell], tp[cell])
        self._drop_zeros()

    def _join_whole(self, t, name, tk, tv, tp):
        """A join whose parents are the grid: each key's cells, in order, are its rows."""
        if len(tk) == self.n and np.all(np.bincount(tk, minlength=self.n) == 1):
            self.extra[name] = tv.reshape(self.shape)
            self._prob = tp.reshape(self.shape) if self._prob is None else self._prob * tp.reshape(self.shape)
            return
        if self.budget is not None:
            self.budget.cells(len(tk) * (2 + len(self.extra)), f"the joint rows through {name}", t.line)
        if self._prob is None and not self.extra:  # the first join: the rows are the cells themselves
            self._base, self._prob, self.extra[name], self.grid = tk, tp, tv, False
            return
        self._flatten()
        self._expand(tk, name, tv, tp)

    def _expand(self, rows, name, values, p):
        self._base = self._base[rows]
        self.extra = {k: v[rows] for k, v in self.extra.items()}
        self.extra[name] = values
        self._prob = self._prob[rows] * p

    def _drop_zeros(self):
        if self._prob.all():
            return
        self._flatten()
        nz = self._prob != 0
        self._base, self._prob = self._base[nz], self._prob[nz]
        self.extra = {k: v[nz] for k, v in self.extra.items()}


class _Reader:
    def __init__(self, path):
        self.path = Path(path)

    def err(self, line, what):
        return ParseError(self.path, line, what)

    def read(self) -> Model:
        self.budget = limits.Budget(self.path)
        self.budget.take(limits.check_input(self.path), "reading the file")
        try:
            raw = self.path.read_bytes()
        except OSError as e:
            raise ParseError(self.path, None, f"cannot read: {e.strerror}") from None
        root = xmltext.parse(self.path, self.appl_caveats(raw), self.budget)
        if root.tag != "pomdpx":
            raise self.err(root.sourceline, f"root element is <{root.tag}>, expected <pomdpx>")
        disc = root.find("Discount")
        if disc is None:
            raise self.err(root.sourceline, "no <Discount>")
        discount = numtext.floats(disc.text, self.path, disc.sourceline)
        if len(discount) != 1:
            raise self.err(disc.sourceline, f"discount {(disc.text or '')[:40]!r} is not a number")
        discount = float(discount[0])
        if not 0 <= discount <= 1:
            raise self.err(disc.sourceline, f"discount {discount:g} must be in [0, 1] (1 is a finite-horizon "
                                            "problem; SARSOP, APPL's and ours, needs less than 1)")
        self.read_variables(root)
        self.size_check(root)
        init = self.section(root, "InitialStateBelief", "CondProb", required=True)
        trans = self.section(root, "StateTransitionFunction", "CondProb", required=True)
        obsf = self.section(root, "ObsFunction", "CondProb", required=bool(self.obs))
        rewf = self.section(root, "RewardFunction", "Func", required=False)
        return self.build(root, discount, init, trans, obsf, rewf)

    def appl_caveats(self, raw: bytes) -> bytes:
        """A byte-order mark, or no XML declaration at the very start, is fine here but
        not in APPL, which reads such a file as a Cassandra .pomdp: say so, and hand
        lxml the document with the line numbers kept."""
        if raw.startswith(BOM):
            raw = raw[len(BOM):]
            warnings.warn(PomdpxWarning(
                f"{self.path}:1: a UTF-8 byte-order mark: APPL's pomdpsol would not read this file as "
                "POMDPX (`momdp-gen convert` writes one it reads)"), stacklevel=3)
        if not raw.startswith(b"<?xml"):
            decl = re.search(rb"<\?xml[^>]*\?>", raw[:4096])
            if decl and not raw[:decl.start()].strip():  # blanks first: blank the declaration out
                raw = raw[:decl.start()] + b" " * (decl.end() - decl.start()) + raw[decl.end():]
            warnings.warn(PomdpxWarning(
                f"{self.path}:1: the first line is not the XML declaration '<?xml ...?>': APPL's pomdpsol "
                "would read this file as a Cassandra .pomdp (`momdp-gen convert` writes one it reads)"),
                stacklevel=3)
        return raw

    # --- variables ------------------------------------------------------------
    def read_variables(self, root):
        var = root.find("Variable")
        if var is None:
            raise self.err(root.sourceline, "no <Variable> section")
        self.vars: dict[str, _Var] = {}
        self.states, self.obs, self.actions, self.rewards = [], [], [], []
        for e in var:
            if not isinstance(e.tag, str):
                continue
            if e.tag == "StateVar":
                prev, curr = e.get("vnamePrev"), e.get("vnameCurr")
                if not prev or not curr:
                    raise self.err(e.sourceline, "StateVar needs vnamePrev and vnameCurr")
                fo = e.get("fullyObs", "false")
                if fo not in ("true", "false"):
                    warnings.warn(PomdpxWarning(
                        f"{self.path}:{e.sourceline}: fullyObs={fo!r} is not 'true': APPL treats "
                        f"{curr} as hidden, and so does this reader"), stacklevel=2)
                v = _Var(prev, curr, self.values(e, "s"), fo == "true", "state", e.sourceline)
                self.states.append(v)
                self.add_name(prev, v, e); self.add_name(curr, v, e)
            elif e.tag in ("ObsVar", "ActionVar"):
                name = e.get("vname")
                if not name:
                    raise self.err(e.sourceline, f"{e.tag} needs vname")
                kind = "obs" if e.tag == "ObsVar" else "action"
                v = _Var(name, name, self.values(e, "o" if kind == "obs" else "a"), True, kind, e.sourceline)
                (self.obs if kind == "obs" else self.actions).append(v)
                self.add_name(name, v, e)
            elif e.tag == "RewardVar":
                name = e.get("vname")
                if not name:
                    raise self.err(e.sourceline, "RewardVar needs vname")
                v = _Var(name, name, (), True, "reward", e.sourceline)
                self.rewards.append(v)
                self.add_name(name, v, e)
            else:
                raise self.err(e.sourceline, f"unexpected <{e.tag}> in <Variable>")
        if not self.states:
            raise self.err(var.sourceline, "no StateVar")
        if not self.actions:
            raise self.err(var.sourceline, "no ActionVar")

    def size_check(self, root):
        """What the declared variables need, before any table is read or made."""
        n_s = n_a = n_o = 1
        for v in self.states:
            n_s *= v.size
        for v in self.actions:
            n_a *= v.size
        for v in self.obs:
            n_o *= v.size
        line = root.find("Variable").sourceline
        limits.check_states(self.path, n_s, line, "the state variables give ")
        rows = n_a * n_s
        self.budget.take(8 * (rows * (3 + len(self.states)) + 3 * rows + (2 * rows * n_o if self.obs else 0)),
                         f"{n_s:,} states x {n_a:,} actions x {n_o:,} observations", line)

    def add_name(self, name, v, e):
        if name in self.vars:
            raise self.err(e.sourceline, f"variable name {name!r} declared twice")
        self.vars[name] = v

    def values(self, e, prefix) -> tuple[str, ...]:
        enum, num = e.find("ValueEnum"), e.find("NumValues")
        if enum is not None:
            vals = tuple((enum.text or "").split())
            if not vals:
                raise self.err(enum.sourceline, "empty ValueEnum")
            if len(set(vals)) != len(vals):
                raise self.err(enum.sourceline, "a value name appears twice in ValueEnum")
            for v in vals:
                if v in ("*", "-"):  # an instance could not tell the value from the wildcard
                    raise self.err(enum.sourceline, f"a value named {v!r}, which is POMDPX's own word in "
                                                    "an Instance (* any value, - each value)")
            return vals
        if num is not None:
            n = numtext.integer((num.text or "").strip(" \t\n\r"), self.path, num.sourceline, "NumValues")
            if n < 1:
                raise self.err(num.sourceline, "NumValues must be positive")
            limits.check_states(self.path, n, num.sourceline, "NumValues: ", unit="values")
            return tuple(f"{prefix}{i}" for i in range(n))
        raise self.err(e.sourceline, "a variable needs <ValueEnum> or <NumValues>")

    # --- tables ---------------------------------------------------------------
    def section(self, root, tag, child, required):
        secs = root.findall(tag)
        if not secs:
            if required:
                raise self.err(root.sourceline, f"no <{tag}>")
            return []
        out = []
        for sec in secs:
            for e in sec:
                if not isinstance(e.tag, str):
                    continue
                if e.tag not in ("CondProb", "Func"):  # APPL takes either, its section saying which it is
                    raise self.err(e.sourceline, f"unexpected <{e.tag}> in <{tag}>")
                out.append(self.table(e, child == "Func"))
        return out

    def table(self, e, is_func) -> _Table:
        var_e, par_e, param = e.find("Var"), e.find("Parent"), e.find("Parameter")
        if var_e is None or par_e is None or param is None:
            raise self.err(e.sourceline, f"<{e.tag}> needs <Var>, <Parent> and <Parameter>")
        # the whole text is the name, its blanks condensed as APPL's XML parser gives it (a
        # RewardVar or ObsVar may be vname="reward rover": such names are never parents)
        vname = " ".join((var_e.text or "").split())
        if not vname:
            raise self.err(var_e.sourceline, "<Var> must name a variable")
        if vname not in self.vars:
            raise self.err(var_e.sourceline, f"unknown variable {vname!r}")
        ptxt = (par_e.text or "").split()
        parents = [] if ptxt == ["null"] else ptxt
        for p in parents:
            if p not in self.vars or self.vars[p].kind == "reward":
                raise self.err(par_e.sourceline, f"unknown parent variable {p!r}")
        ptype = param.get("type", "TBL")
        if ptype != "TBL":
            raise self.err(param.sourceline, f"Parameter type {ptype!r}: only TBL is supported (APPL rejects DD)")
        target = self.vars[vname]
        dims = [self.vars[p] for p in parents] + ([] if is_func else [target])
        sizes = [d.size for d in dims]
        strides = [int(np.prod(sizes[i + 1:])) for i in range(len(sizes))]
        got = self.bulk_cells(param, dims, sizes, strides, is_func, vname)
        if got is not None:
            cell, vals = got
        else:
            cell, vals = self.entry_cells(param, dims, sizes, strides, is_func, vname, parents)
        vsize = 1 if is_func else target.size
        keys, idx_v = np.divmod(cell, vsize)
        return _Table(vname, parents, [self.vars[p].size for p in parents], keys, idx_v, vals, e.sourceline)

    def entry_cells(self, param, dims, sizes, strides, is_func, vname, parents):
        """(cells, values) of a table read entry by entry: the cells sorted, a later entry
        overriding; every error names its line."""
        entries: list[_Entry] = []
        bad = None  # the first entry with a value that is not finite (or, a probability, negative)
        for ent in param:
            if not isinstance(ent.tag, str):
                continue
            if ent.tag != "Entry":
                raise self.err(ent.sourceline, f"unexpected <{ent.tag}> in <Parameter>")
            inst = ent.find("Instance")
            tab = ent.find("ValueTable" if is_func else "ProbTable")
            if inst is None or tab is None:
                want = "ValueTable" if is_func else "ProbTable"
                raise self.err(ent.sourceline, f"an Entry needs <Instance> and <{want}>")
            toks = (inst.text or "").split()
            if len(toks) != len(dims):
                raise self.err(inst.sourceline, f"Instance has {len(toks)} tokens, expected {len(dims)} "
                                                f"({' '.join(parents + ([] if is_func else [vname]))})")
            fixed, free, dash, eff, diag = [], [], [], list(strides), False  # eff: each free dim's step in the cell
            for i, (tok, d) in enumerate(zip(toks, dims)):
                if tok == "*" or tok == "-":
                    free.append(i)
                    if tok == "-":
                        dash.append(i)
                else:
                    k = d.index.get(tok)
                    if k is None:
                        raise self.err(inst.sourceline, f"{tok!r} is not a value of {(parents + [vname])[i]}")
                    fixed.append((i, k))
            n_dash = 1
            for i in dash:
                n_dash *= sizes[i]
            text = (tab.text or "").split()
            if text == ["identity"]:
                if is_func or len(dash) != 2 or dash != [len(dims) - 2, len(dims) - 1] or sizes[-1] != sizes[-2]:
                    raise self.err(tab.sourceline, "'identity' needs exactly two '-', the last parent and "
                                                   "the Var, of equal sizes (as APPL does)")
                # only the diagonal: the last '-' follows the one before it, never n x n cells
                free, dash, table, diag = free[:-1], dash[:-1], [1.0], True
                eff[-2] = strides[-2] + strides[-1]
            elif text == ["uniform"]:
                if is_func:
                    raise self.err(tab.sourceline, "'uniform' is not a reward value")
                table = [1.0 / sizes[-1]]  # one value for every cell
            else:
                numtext.check(tab.text, self.path, tab.sourceline)  # C's syntax only, as APPL reads numbers
                try:  # a long row in numpy's parser: 16.7M numbers of a flat RockSample in 3 s, not 14
                    table = [float(t) for t in text] if len(text) < 4096 else np.array(text, dtype=np.float64)
                except ValueError:  # plain characters, not a number (`1e5e3`): named
                    raise numtext.bad_token(tab.text, self.path, tab.sourceline) from None
                if len(table) != n_dash and not (len(table) == 1 and not dash):
                    raise self.err(tab.sourceline, f"table has {len(table)} numbers, expected {n_dash}")
            if len(table) == 1:
                dash = []  # one value for all the cells
            if bad is None:  # every value of the table is in some cell: the first bad one names the entry
                bad = _bad_value(table, is_func, tab)
            count = 1
            for i in free:
                count *= sizes[i]
            self.budget.cells(count, f"this Entry of {vname}", ent.sourceline)  # before it is expanded
            entries.append(_Entry(fixed, free, dash, eff, table, count, diag))
        if not entries:
            raise self.err(param.sourceline, f"no Entry for {vname}")
        if bad is not None:
            raise self.err(bad[0].sourceline, bad[1])
        total = math.prod(sizes)
        if total <= 2 * sum(en.count for en in entries):  # mostly specified: dense (9 bytes a cell, within budget)
            return _dense_cells(entries, sizes)
        return _sparse_cells(entries, sizes, strides)

    def bulk_cells(self, param, dims, sizes, strides, is_func, vname):
        """A table of many small entries at once, as arrays: (cells, values) as `_sparse_cells`
        gives them, or None when an entry is anything but plain (no `identity` nor `uniform`,
        every token known, every number readable, every length right) or the entries are few
        and large: the entry-by-entry reading then does it, and names what is wrong."""
        kids = list(param)
        if not kids or len(dims) > 30 or math.prod(sizes) >= 2 ** 62:
            return None
        want = "ValueTable" if is_func else "ProbTable"
        if any(k.tag != "Entry" for k in kids):
            return None
        inst = [k.findtext("Instance") for k in kids]
        tabs = [k.findtext(want) for k in kids]
        if None in inst or None in tabs:
            return None
        toks = [s.split() for s in inst]
        if any(len(t) != len(dims) for t in toks):
            return None
        codes = np.empty((len(kids), len(dims)), dtype=np.int64)
        for i, d in enumerate(dims):
            known = {**d.index, "*": -1, "-": -2}
            codes[:, i] = [known.get(t[i], -3) for t in toks]
        if (codes == -3).any():
            return None
        size = np.array(sizes, dtype=np.int64)
        free, dash = codes < 0, codes == -2
        counts = np.where(free, size, 1).prod(axis=1)
        if counts.sum() > 64 * len(kids):
            return None  # few large entries: one by one, each through numpy, costs no more
        if not numtext.plain(" ".join(tabs)):
            return None  # a keyword, or not a number in C's syntax: named entry by entry
        texts = [s.split() for s in tabs]
        if any(len(t) >= 4096 for t in texts):
            return None  # a long row: numpy's parser reads it, entry by entry
        try:
            nums = np.array([float(x) for t in texts for x in t], dtype=np.float64)
        except ValueError:  # a keyword (identity, uniform) or not a number
            return None
        lens = np.array([len(t) for t in texts], dtype=np.int64)
        n_dash = np.where(dash, size, 1).prod(axis=1)
        if not np.all((lens == n_dash) | ((lens == 1) & ~dash.any(axis=1))):
            return None
        dash[lens == 1] = False  # one value for all the cells
        self.budget.cells_each(counts, f"this Entry of {vname}", lambda k: kids[k].sourceline)
        bad = ~np.isfinite(nums) if is_func else ~(np.isfinite(nums) & (nums >= 0))
        if bad.any():
            j = int(np.argmax(bad))
            k = int(np.searchsorted(np.cumsum(lens), j, "right"))
            what = "a table entry is not finite" if not np.isfinite(nums[j]) else "a probability is negative"
            raise self.err(kids[k].find(want).sourceline, what)
        # the cells in entry order, each entry's row-major over its free dims (as _sparse_cells lists them)
        base = (np.where(free, 0, codes) * np.array(strides, dtype=np.int64)).sum(axis=1)
        starts, tstarts = np.cumsum(counts) - counts, np.cumsum(lens) - lens
        cell, vals = np.empty(int(counts.sum()), dtype=np.int64), np.empty(int(counts.sum()))
        bit = 1 << np.arange(len(dims), dtype=np.int64)
        _, pattern = np.unique((free * bit).sum(axis=1) + ((dash * bit).sum(axis=1) << 31), return_inverse=True)
        by_pattern = np.argsort(pattern, kind="stable")
        for group in np.split(by_pattern, np.flatnonzero(np.diff(pattern[by_pattern])) + 1):
            k0 = group[0]  # the entries of one pattern of '*' and '-' expand alike
            off, pos = np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.int64)
            for i in np.flatnonzero(free[k0]):
                r = np.arange(sizes[i], dtype=np.int64)
                off = (off[:, None] + r[None, :] * strides[i]).ravel()
                pos = (pos[:, None] * sizes[i] + r[None, :]).ravel() if dash[k0, i] else np.repeat(pos, sizes[i])
            at = starts[group][:, None] + np.arange(len(off))
            cell[at] = base[group][:, None] + off
            vals[at] = nums[tstarts[group][:, None] + pos] if dash[k0].any() else nums[tstarts[group]][:, None]
        return _last_of_each(cell, vals)

    def check_rows(self, t: _Table, what: str):
        total = math.prod(t.sizes)
        self.budget.take(24 * total, f"the rows of {t.var} over its parents ({total:,})", t.line)
        sums = np.bincount(t.keys, weights=t.vals, minlength=total)
        present = np.bincount(t.keys, minlength=total) > 0
        missing = np.flatnonzero(~present)
        if len(missing):
            raise self.err(t.line, f"{what} of {t.var}: missing entries for parents "
                                   f"({self.describe(t, int(missing[0]))})")
        if what == "initial belief":  # APPL refuses an initial belief further off
            tol, note = sums_.POMDPX_INITIAL, ""
        else:
            tol = sums_.POMDPX_ROWS
            dev = np.abs(sums - 1.0)
            note = (" (APPL warns about rows off by more than 1e-6 and solves them as written)"
                    if np.any((dev > 1e-6) & (dev <= tol)) else "")
        sums_.check(self.path, sums, tol, lambda k: t.line, lambda k: f"row ({self.describe(t, k)})",
                    f"{what} of {t.var}", note)

    def describe(self, t: _Table, key: int) -> str:
        parts = []
        for p, s in zip(reversed(t.parents), reversed(t.sizes)):
            key, i = divmod(key, s)
            parts.append(f"{p}={self.vars[p].values[i]}")
        return ", ".join(reversed(parts)) or "no parents"

    # --- assembly ---------------------------------------------------------------
    def build(self, root, discount, init, trans, obsf, rewf) -> Model:
        xs = [v for v in self.states if v.observed]
        ys = [v for v in self.states if not v.observed]
        order = xs + ys  # APPL: observed variables first, declaration order kept
        n_x = int(np.prod([v.size for v in xs])) if xs else 1
        n_y = int(np.prod([v.size for v in ys])) if ys else 1
        n_a = int(np.prod([v.size for v in self.actions]))
        by_var = {}
        for t, what in [(t, "initial belief") for t in init] + [(t, "transition") for t in trans]:
            self.check_rows(t, what)
        for t in init:
            v = self.vars[t.var]
            if v.kind != "state" or t.var != v.prev:
                raise self.err(t.line, f"initial belief must be over a previous-slice state variable, not {t.var}")
            if t.parents:
                raise self.err(t.line, "an initial belief must have Parent null")
            if ("init", t.var) in by_var:
                raise self.err(t.line, f"two initial beliefs for {t.var}")
            by_var[("init", t.var)] = t
        for t in trans:
            v = self.vars[t.var]
            if v.kind != "state" or t.var != v.curr:
                raise self.err(t.line, f"a transition must be over a current-slice state variable, not {t.var}")
            if ("trans", t.var) in by_var:
                raise self.err(t.line, f"two transitions for {t.var}")
            by_var[("trans", t.var)] = t
        for v in order:
            if ("init", v.prev) not in by_var:
                raise self.err(v.line, f"no initial belief for {v.prev}")
            if ("trans", v.curr) not in by_var:
                raise self.err(v.line, f"no transition for {v.curr}")

        # joint rows: (a, prev state vars..., curr state vars so far...)
        rows = _Rows([(v.prev, v.size) for v in self.actions + order], self.budget)
        done = set()
        for v in order:
            t = by_var[("trans", v.curr)]
            for p in t.parents:
                pv = self.vars[p]
                if pv.kind == "obs":
                    raise self.err(t.line, f"{v.curr} depends on the observation {p}")
                if pv.kind == "state" and p == pv.curr and v.observed:
                    raise self.err(t.line, f"{v.curr} is fully observable, so it cannot depend on {p} "
                                           "of the same time slice (APPL rejects this)")
                if pv.kind == "state" and p == pv.curr and p not in done:
                    raise self.err(t.line, f"{v.curr} depends on {p} of the current slice, "
                                           f"which is not determined before it")
            rows.join(t, v.curr)
            done.add(v.curr)
        prob, base, n_s = rows.prob, rows.base, n_x * n_y
        s2 = rows.index([(v.curr, v.size) for v in order])
        del rows
        # the rows are sorted by grid cell, so by action: each action's rows are one slice
        bounds = np.searchsorted(base, np.arange(n_a + 1) * n_s)
        transitions = []
        for a in range(n_a):
            sel = slice(bounds[a], bounds[a + 1])
            x, y = np.divmod(base[sel] - a * n_s, n_y)
            x2, y2 = np.divmod(s2[sel], n_y)
            transitions.append(Transition.from_arrays(x, y, x2, y2, prob[sel], n_y, n_x))
        del prob, base, s2, x, y, x2, y2  # the joint rows: freed before the observations are built

        initial = np.ones(1)
        for v in order:
            t = by_var[("init", v.prev)]
            dist = np.zeros(v.size)
            dist[t.vals_idx] = t.vals
            initial = np.kron(initial, dist)
        initial = initial.reshape(n_x, n_y)

        obs = None
        if self.obs:
            obs = self.observations(obsf, order, n_x, n_y, n_a)
        reward = self.reward(rewf, order, n_x, n_y, n_a, transitions)
        limits.check_value_bound(self.path, reward, discount, rewf[-1].line if rewf else None)

        def mk(v):
            return Var(_stem(v.prev, v.curr), v.values, v.prev, v.curr)
        model = Model(
            x_vars=tuple(mk(v) for v in xs), y_vars=tuple(mk(v) for v in ys),
            action_vars=tuple(Var(v.prev, v.values) for v in self.actions),
            obs_vars=tuple(Var(v.prev, v.values) for v in self.obs),
            discount=discount, initial=initial, transitions=transitions, reward=reward, obs=obs,
            name=root.get("id") or self.path.stem,
            reward_names=tuple(v.prev for v in self.rewards) or ("reward",),
            meta={"source": str(self.path)})
        desc = root.find("Description")
        model.description = desc.text if desc is not None else None  # load.py restores a task from it
        model.factors = self.factors(by_var, xs, ys, model)
        # the file's own sections: a conversion writes them back, factored and sparse as they
        # are, while the model is the one they gave (the writer's joint tables of auvNavigation,
        # a 2 MB file, took 85 MB, and APPL 17 GB to read them)
        sections = {tag: [etree.tostring(sec) for sec in root.findall(tag)] for tag in SECTIONS}
        model.meta["pomdpx"] = {"sections": sections, "digest": model_digest(model)}
        if model.factors is not None and len(xs) <= 1:  # the writer then declares every variable as here
            model.factors.sections = {tag: sections[tag] for tag in ("ObsFunction", "RewardFunction")}
            model.factors.digest = tables_digest(obs, reward)
        return model

    def observations(self, obsf, order, n_x, n_y, n_a):
        tables = {}
        for t in obsf:
            v = self.vars[t.var]
            if v.kind != "obs":
                raise self.err(t.line, f"ObsFunction is over {t.var}, which is not an ObsVar")
            for p in t.parents:
                pv = self.vars[p]
                if pv.kind == "state" and p != pv.curr:
                    raise self.err(t.line, f"observation {t.var} depends on {p} of the previous slice")
                if pv.kind == "obs":
                    raise self.err(t.line, f"observation {t.var} depends on another observation {p}")
            self.check_rows(t, "observation function")
            tables[t.var] = t
        for v in self.obs:
            if v.prev not in tables:
                raise self.err(v.line, f"no observation function for {v.prev}")
        rows = _Rows([(v.prev, v.size) for v in self.actions] + [(v.curr, v.size) for v in order], self.budget)
        for v in self.obs:
            rows.join(tables[v.prev], v.prev)
        n_o = int(np.prod([v.size for v in self.obs]))
        obsf.clear()  # the tables' cells are in the rows now: freed before the observation array is made
        tables.clear()
        t = None
        cell = rows.base * n_o
        cell += rows.merge(self.obs)
        # each (row, o) once: a bincount (in row order, from 0.0) is what adding them up in place gives
        out = np.bincount(cell, weights=rows.prob, minlength=n_a * n_x * n_y * n_o)
        return out.reshape(n_a, n_x, n_y, n_o)

    def reward(self, rewf, order, n_x, n_y, n_a, transitions):
        """R(a, x, y), summed over the reward variables. A table with current-slice parents,
        R(s, a, s'), is taken in expectation over the next state, as APPL does:
        R(a, x, y) = sum over (x', y') of T(x', y' | x, y, a) R(s, a, s')."""
        rows = _Rows([(v.prev, v.size) for v in self.actions + order])
        total = np.zeros(n_a * n_x * n_y)
        seen = set()
        for t in rewf:
            v = self.vars[t.var]
            if v.kind != "reward":
                raise self.err(t.line, f"RewardFunction is over {t.var}, which is not a RewardVar")
            for p in t.parents:
                if self.vars[p].kind == "obs":
                    raise self.err(t.line, f"reward depends on the observation {p}: not supported "
                                           "(APPL rejects it too)")
            self.budget.take(8 * math.prod(t.sizes), f"the reward {t.var} over its parents", t.line)
            full = np.zeros(math.prod(t.sizes))
            full[t.keys] = t.vals
            if any(self.vars[p].kind == "state" and p == self.vars[p].curr for p in t.parents):
                total += self.expected_reward(t, full, order, n_x, n_y, n_a, transitions)
            else:
                total.reshape(rows.shape)[...] += full[rows.grid_key(t)]  # broadcast: no per-row key
            seen.add(t.var)
        for v in self.rewards:
            if v.prev not in seen:
                raise self.err(v.line, f"no reward function for {v.prev}")
        return total.reshape(n_a, n_x, n_y)

    def expected_reward(self, t, full, order, n_x, n_y, n_a, transitions):
        """sum over the successors of T * R(parents) for a table with current-slice parents."""
        out = np.zeros(n_a * n_x * n_y)
        xs, ys = [v for v in order if v.observed], [v for v in order if not v.observed]
        for a, tr in enumerate(transitions):
            cols = {}
            rest = a
            for v in reversed(self.actions):
                rest, cols[v.prev] = divmod(rest, v.size)
            for slice_, (xi, yi) in (("prev", (tr.x, tr.y)), ("curr", (tr.x2, tr.y2))):
                for group, idx in ((xs, xi), (ys, yi)):
                    rest = idx
                    for v in reversed(group):
                        rest, cols[getattr(v, slice_)] = np.divmod(rest, v.size)
            key = np.zeros(len(tr.p), dtype=np.int64)
            for p, size in zip(t.parents, t.sizes):
                key = key * size + cols[p]
            np.add.at(out, (a * n_x + wide(tr.x)) * n_y + tr.y, tr.p * full[key])
        return out

    def factors(self, by_var, xs, ys, model):
        """Per hidden variable P(v'|a[,x],v) when its parents allow it (for the writer)."""
        if len(self.actions) != 1:
            return None
        aname = self.actions[0].prev
        xprev = {v.prev for v in xs}
        mats = []
        for v in ys:
            t = by_var[("trans", v.curr)]
            extra = [p for p in t.parents if p not in (aname, v.prev)]
            if v.prev not in t.parents or any(p not in xprev for p in extra) or len(t.parents) != len(set(t.parents)):
                return None
            n_a, n_x = self.actions[0].size, model.n_x
            if n_a * (n_x if extra else 1) * v.size ** 2 > FACTOR_CELLS:
                return None  # too large to keep dense: the writer uses the joint form
            rows = _Rows([(aname, n_a)] + [(u.prev, u.size) for u in xs] + [(v.prev, v.size)])
            rows.join(t, v.curr)
            x2 = rows.merge(xs) if xs else np.zeros(len(rows.prob), dtype=np.int64)
            mat = np.zeros((n_a, n_x, v.size, v.size))
            np.add.at(mat, (rows.col(aname), x2, rows.col(v.prev), rows.col(v.curr)), rows.prob)
            if not extra:
                mat = mat[:, 0]
            mats.append(mat)
        return Factors(x=model.x_factor() if xs else None, y=mats)


def _bad_value(table, is_func, tab):
    """(tab, what) when a value of an Entry's table is not finite (or a probability is negative)."""
    if isinstance(table, list) and (all(-math.inf < v < math.inf for v in table) if is_func
                                    else all(0.0 <= v < math.inf for v in table)):  # NaN fails both
        return None  # most entries: a few numbers, checked in plain Python
    arr = np.asarray(table, dtype=np.float64)
    bad = ~np.isfinite(arr) if is_func else ~(np.isfinite(arr) & (arr >= 0))
    if not bad.any():
        return None
    first = arr[int(np.argmax(bad))]
    return tab, "a table entry is not finite" if not np.isfinite(first) else "a probability is negative"


def _dense_cells(entries, sizes):
    """The specified cells of a mostly specified table, sorted, with their values (a later
    entry overrides), each entry written into a dense array through a view of its cells."""
    total = math.prod(sizes)
    value, given = np.zeros(total), np.zeros(total, dtype=bool)
    for fixed, free, dash, _, table, _, diag in entries:
        v, g = value.reshape(sizes), given.reshape(sizes)
        if diag:  # identity: a view of the diagonal of the last two dims
            v, g = (np.lib.stride_tricks.as_strided(a, a.shape[:-1], a.strides[:-2] + (a.strides[-2] + a.strides[-1],),
                                                    writeable=True) for a in (v, g))
        at = dict(fixed)
        idx = tuple(at.get(i, slice(None)) for i in range(v.ndim))
        if len(table) == 1:
            v[idx] = table[0]
        else:  # the table runs over the '-' dims, row-major, and repeats over the '*' ones
            v[idx] = np.asarray(table, dtype=np.float64).reshape([sizes[i] if i in dash else 1 for i in free])
        g[idx] = True
    cell = np.flatnonzero(given)
    return cell, value[cell]


def _sparse_cells(entries, sizes, strides):
    """The specified cells of a table, sorted, with their values (a later entry overrides):
    each entry's cells listed, then the last occurrence of each cell kept."""
    cells, vals = [], []  # flat cell over (parents..., var) and its value, in entry order
    small_c, small_v = [], []

    def flush():  # move the plain-Python run into the arrays, keeping entry order
        if small_c:
            cells.append(np.array(small_c, dtype=np.int64))
            vals.append(np.array(small_v, dtype=float))
            small_c.clear()
            small_v.clear()
    for fixed, free, dash, eff, table, count, _ in entries:
        base = sum(k * strides[i] for i, k in fixed)
        if count <= 512:  # small products in plain Python: most entries are like this
            cs, ps = [base], [0]
            for i in free:
                st, n = eff[i], sizes[i]
                cs = [c + k * st for c in cs for k in range(n)]
                ps = [q * n + k for q in ps for k in range(n)] if i in dash else [q for q in ps for _ in range(n)]
            small_c.extend(cs)
            small_v.extend([table[0]] * len(cs) if len(table) == 1 else [table[q] for q in ps])
            continue
        # a large product: numpy; the table runs over the '-' dims, row-major
        flush()
        cell = np.array([base], dtype=np.int64)
        pos = np.zeros(1, dtype=np.int64)
        for i in free:
            r = np.arange(sizes[i], dtype=np.int64)
            cell = (cell[:, None] + r[None, :] * eff[i]).ravel()
            pos = (pos[:, None] * sizes[i] + r[None, :]).ravel() if i in dash else np.repeat(pos, sizes[i])
        cells.append(cell)
        vals.append(np.full(len(cell), table[0]) if len(table) == 1 else np.asarray(table)[pos])
    flush()
    return _last_of_each(np.concatenate(cells).astype(np.int64), np.concatenate(vals).astype(float))


def _last_of_each(cell, vals):
    """Cells listed in entry order -> each cell once, sorted, with the value of its last listing."""
    if len(cell) > 1 and not np.all(cell[1:] > cell[:-1]):  # not already sorted and distinct
        _, first = np.unique(cell[::-1], return_index=True)
        keep = len(cell) - 1 - first
        cell, vals = cell[keep], vals[keep]
    return cell, vals


def _stem(prev: str, curr: str) -> str:
    """`alpha` from `alpha_0`/`alpha_1`; otherwise the previous-slice name."""
    for a, b in (("_0", "_1"), ("0", "1"), ("_prev", "_curr")):
        if prev.endswith(a) and curr.endswith(b) and prev[: -len(a)] == curr[: -len(b)]:
            return prev[: -len(a)]
    return prev


def read(path) -> Model:
    return _Reader(path).read()
