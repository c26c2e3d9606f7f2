"""Cassandra `.pomdp` reader (the grammar of APPL.md: preamble, `start:` forms,
T/O/R in entry, row and matrix forms, `*` wildcards, `values: cost`). The model
is flat: one hidden state variable, one observation variable, no observable x."""
from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from ...errors import ParseError
from ...model import Model, SparseObs, Transition, Var, wide
from ...runtime import limits
from .. import numtext, sums

TOL = sums.CASSANDRA
TOKEN = re.compile(r":|[^\s:]+", re.ASCII)  # no Unicode space separates tokens, as in pomdp-solve
KEYWORDS = {"discount", "values", "states", "actions", "observations", "start", "T", "O", "R"}
NAME = re.compile(r"[A-Za-z][A-Za-z0-9_\-]*")  # fullmatch only
# A whole one-cell statement on one line (`T: a : s : s' p`, `O: a : s' : o p`,
# `R: a : s : s' : o r`), the bulk of large files: read in runs, without tokens.
_SLOT = r"[ \t]*([A-Za-z0-9_\-]+)[ \t]*"
ONE_LINE = re.compile(r"[ \t]*([TOR])[ \t]*:" + _SLOT + ":" + _SLOT + ":" + _SLOT + "(?::" + _SLOT + ")?"
                      r"[ \t](" + numtext.NUMBER + r")[ \t]*$")
DENSE_OBS = 1 << 22  # observation cells held dense up to this many (32 MB); beyond, at the non-zeros
RUN = "\x00run"  # the token that stands for a run of such lines
SLOTS = {"T": ["action", "state", "state"], "O": ["action", "state", "observation"],
         "R": ["action", "state", "state", "observation"]}  # what each slot of a statement names


def _is_number(tok: str) -> bool:
    """Meant as a number: it starts like one, or float() reads it (`numtext.number` then
    takes only C's syntax, and names what it refuses)."""
    if tok[:1] in "0123456789+-.":
        return True
    try:
        float(tok)
        return True
    except ValueError:
        return False


class _Reader:
    def __init__(self, path):
        self.path = Path(path)

    def err(self, line, what):
        return ParseError(self.path, line, what)

    def tokens(self, lines):
        """(token, line) pairs; each run of consecutive one-line, one-cell statements of
        one kind is a single RUN token, its first and last lines kept in `self.runs` (the
        lines are matched again, a part at a time, when the run is read)."""
        out, self.runs, run = [], [], None
        for ln, line in enumerate(lines, 1):
            m = ONE_LINE.match(line) if line[:1] in "TOR \t" else None
            if m and (m.group(1) == "R") == (m.group(5) is not None):
                if run is None or run[0] != m.group(1):
                    run = [m.group(1), ln, ln]
                    self.runs.append(run)
                    out.append((RUN, ln))
                run[2] = ln
                continue
            run = None
            line = line.split("#", 1)[0]
            out.extend((m.group(0), ln) for m in TOKEN.finditer(line))
        return out

    RUN_PART = 1 << 16  # lines of a run matched and resolved at a time: the memory follows the cells

    def read_run(self, run):
        """Cells of a run of one-line statements, resolved together (errors name the line)."""
        kind, first, last = run
        self.budget.cells(last - first + 1, f"{last - first + 1:,} {kind} lines", first)
        parts = [self.read_part(kind, lo, min(lo + self.RUN_PART, last + 1)) for lo in
                 range(first, last + 1, self.RUN_PART)]
        cell, vals = (np.concatenate(c) for c in zip(*parts))
        return cell, vals, first + np.arange(len(cell)), "full"

    def read_part(self, kind, lo, hi):
        rows = [ONE_LINE.match(line).groups()[1:] for line in self.text_lines[lo - 1:hi - 1]]
        cell = np.zeros(len(rows), dtype=np.int64)
        for k, what in enumerate(SLOTS[kind]):
            names, lookup = self.lists[what], self.lookup[what]
            idx = [lookup.get(row[k], -1) for row in rows]
            for i in (i for i, v in enumerate(idx) if v < 0):  # numbers, or an error
                idx[i] = self.index_set(rows[i][k], names, lo + i, what)[0]
            cell = cell * len(names) + np.array(idx, dtype=np.int64)
        vals = np.array([row[-1] for row in rows], dtype=float)
        bad = np.flatnonzero(~np.isfinite(vals))
        if len(bad):
            raise self.err(lo + int(bad[0]), f"{rows[bad[0]][-1]!r} is not a finite number")
        if kind != "R" and (vals < 0).any():
            k = int(np.argmax(vals < 0))
            raise self.err(lo + k, f"{kind}: probability {rows[k][-1]} is negative")
        return cell, vals

    def read(self) -> Model:
        self.budget = limits.Budget(self.path)
        self.budget.take(limits.check_input(self.path) * limits.POMDP_PARSE_BYTES, "reading the file")
        self.sized = False
        try:
            text = self.path.read_text(encoding="utf-8-sig", errors="replace")
        except OSError as e:
            raise ParseError(self.path, None, f"cannot read: {e.strerror}") from None
        if text.lstrip().startswith("<?xml"):
            raise self.err(1, "this is an XML (POMDPX) file, not a Cassandra .pomdp file")
        self.text_lines = text.splitlines() or [""]
        del text
        self.toks = self.tokens(self.text_lines)
        self.i = 0
        self.discount = None
        self.cost = False
        self.states = self.actions = self.obs = None
        self.start = None
        self.reset_line = None  # the first `T: a : s reset`, which a later `start:` would contradict
        t_cells, o_cells, r_cells = [], [], []
        runs = iter(self.runs)
        while self.i < len(self.toks):
            tok, ln = self.toks[self.i]
            if tok == RUN:
                self.i += 1
                self.need_preamble(ln)
                run = next(runs)
                {"T": t_cells, "O": o_cells, "R": r_cells}[run[0]].append(self.read_run(run))
                continue
            if tok not in KEYWORDS:
                raise self.err(ln, f"unexpected {tok!r}: expected a keyword "
                                   "(discount, values, states, actions, observations, start, T, O, R)")
            self.i += 1
            if tok == "start":
                self.read_start(ln)
                continue
            self.expect(":", ln)
            if tok == "discount":
                self.discount, self.discount_line = self.number(ln, "discount"), ln
            elif tok == "values":
                v, _ = self.next(ln)
                if v not in ("reward", "cost"):
                    raise self.err(ln, f"values must be 'reward' or 'cost', not {v!r}")
                self.cost = v == "cost"
            elif tok in ("states", "actions", "observations"):
                setattr(self, {"states": "states", "actions": "actions", "observations": "obs"}[tok],
                        self.read_names(ln, tok))
            else:
                self.need_preamble(ln)
                {"T": t_cells, "O": o_cells, "R": r_cells}[tok].append(self.read_function(tok, ln))
        if self.discount is None:
            raise self.err(1, "no 'discount:' line")
        if not 0 <= self.discount <= 1:
            raise self.err(self.discount_line, f"discount {self.discount:g} must be in [0, 1] "
                                               "(1 is a finite-horizon problem, as pomdp-solve solves it)")
        self.need_preamble(len(self.text_lines))
        return self.build(t_cells, o_cells, r_cells)

    # --- tokens ---------------------------------------------------------------
    def next(self, ln):
        if self.i >= len(self.toks):
            raise self.err(ln, "unexpected end of file")
        tok = self.toks[self.i]
        self.i += 1
        return tok

    def expect(self, what, ln):
        tok, l2 = self.next(ln)
        if tok != what:
            raise self.err(l2, f"expected {what!r}, found {tok!r}")

    def number(self, ln, what):
        tok, l2 = self.next(ln)
        return numtext.number(tok, self.path, l2, f"{what}: ")

    def peek(self):
        return self.toks[self.i] if self.i < len(self.toks) else (None, None)

    def list_ends(self) -> bool:
        """True at the end of a list of names: end of file or the next statement's keyword."""
        tok, _ = self.peek()
        return tok is None or tok == RUN or (tok in KEYWORDS and self.i + 1 < len(self.toks)
                               and self.toks[self.i + 1][0] in (":", "include", "exclude"))

    def read_names(self, ln, what):
        names = []
        while not self.list_ends():
            tok, l2 = self.peek()
            if tok == ":":
                raise self.err(l2, f"unexpected ':' in the {what} list")
            names.append(tok)
            self.i += 1
        if len(names) == 1 and numtext.is_integer(names[0]):
            n = numtext.integer(names[0], self.path, ln, f"{what}: count")
            if n < 1:
                raise self.err(ln, f"{what}: count must be positive")
            limits.check_states(self.path, n, ln, f"{what}: ", unit=what)  # before any name is made
            return [f"{what[0]}{i}" for i in range(n)]  # s0.., a0.., o0.. as POMDPX names them
        if not names:
            raise self.err(ln, f"{what}: no names given")
        for nm in names:
            if not NAME.fullmatch(nm):
                raise self.err(ln, f"{what}: {nm!r} is not a valid name ([A-Za-z][A-Za-z0-9_-]*)")
        if len(set(names)) != len(names):
            raise self.err(ln, f"{what}: a name appears twice")
        return names

    def need_preamble(self, ln):
        for attr, what in (("states", "states"), ("actions", "actions"), ("obs", "observations")):
            if getattr(self, attr) is None:
                raise self.err(ln, f"'{what}:' must come before the first T, O or R line")
        if not self.sized:  # the sizes are known: what the dense tables need, before any is made
            self.sized = True
            S, A, O = len(self.states), len(self.actions), len(self.obs)
            limits.check_states(self.path, S, ln)
            # the dense tables (rewards, start); T and O are counted by their non-zeros as read
            self.budget.take(8 * (4 * A * S + 2 * S), f"{S:,} states x {A:,} actions", ln)

    def numbers(self, ln, probabilities=None):
        """The numbers that follow; `probabilities` (T, O, start) refuses a negative one."""
        vals = []
        while True:
            tok, l2 = self.peek()
            if tok is None or not _is_number(tok):
                break
            v = numtext.number(tok, self.path, l2)
            if v < 0 and probabilities:
                raise self.err(l2, f"{probabilities}: probability {tok} is negative")
            vals.append(v)
            self.i += 1
        return vals

    def index_set(self, tok, names, ln, what):
        """The indices a slot names: all for `*`, else one (by name or by number)."""
        if tok == "*":
            return range(len(names))
        i = self.lookup[what].get(tok)
        if i is not None:
            return (i,)
        if (k := numtext.index(tok, len(names))) is not None:
            return (k,)
        raise self.err(ln, f"{tok[:40]!r} is not a known {what}")

    @property
    def lists(self):
        return {"action": self.actions, "state": self.states, "observation": self.obs}

    @property
    def lookup(self):
        if not hasattr(self, "_lookup"):
            self._lookup = {w: {n: i for i, n in enumerate(ns)} for w, ns in
                            (("state", self.states), ("action", self.actions), ("observation", self.obs))}
        return self._lookup

    # --- start ------------------------------------------------------------------
    def read_start(self, ln):
        if self.reset_line is not None:
            raise self.err(ln, f"start: comes after the 'reset' of line {self.reset_line}, which draws from "
                               "the start distribution; give 'start:' first (APPL and pomdp-solve need it there)")
        tok, _ = self.peek()
        mode = None
        if tok in ("include", "exclude"):
            mode = tok
            self.i += 1
        self.expect(":", ln)
        self.need_preamble(ln)
        n = len(self.states)
        if mode:
            idx = []
            while not self.list_ends():
                tok, l2 = self.peek()
                idx.extend(self.index_set(tok, self.states, l2, "state"))
                self.i += 1
            mask = np.zeros(n, dtype=bool)
            mask[idx] = True
            if mode == "exclude":
                mask = ~mask
            if not mask.any():
                raise self.err(ln, "start: no state left")
            self.start = mask / mask.sum()
            return
        tok, l2 = self.peek()
        if tok == "uniform":
            self.i += 1
            self.start = np.full(n, 1.0 / n)
            return
        vals = self.numbers(ln, "start")
        if not vals:  # a state's name (a number is a probability, below)
            tok, l2 = self.next(ln)
            if tok not in self.lookup["state"]:
                raise self.err(l2, f"start: {tok!r} is not a known state")
            self.start = _one_hot(n, self.lookup["state"][tok])
            return
        if len(vals) != n:
            hint = (" (numbers are a probability vector, as APPL and pomdp-solve read them: "
                    f"for one state, 'start include: {tok}')") if len(vals) == 1 else ""
            raise self.err(ln, f"start: {len(vals)} probabilities, expected {n}{hint}")
        start = np.array(vals)
        sums.check(self.path, [start.sum()], TOL, lambda k: ln, lambda k: "the start vector", "start")
        self.start = start

    # --- T, O, R ------------------------------------------------------------------
    def read_function(self, kind, ln):
        """Cells (index arrays per slot, values) of one T/O/R statement, in order."""
        slots_names, lists = SLOTS[kind], self.lists
        sets = []
        while len(sets) < len(slots_names):
            tok, l2 = self.next(ln)
            sets.append(self.index_set(tok, lists[slots_names[len(sets)]], l2, slots_names[len(sets)]))
            nxt, _ = self.peek()
            if nxt == ":":
                self.i += 1
            else:
                break
        given = len(sets)
        if given == len(slots_names) and all(len(st) == 1 for st in sets):
            # one cell and one number (`T: a : s : s' p`), the bulk of large files: no arrays
            vals = self.numbers(ln, kind if kind != "R" else None)
            if len(vals) != 1:
                raise self.err(ln, f"{kind}: {len(vals)} numbers, expected 1")
            cell = 0
            for st, sl in zip(sets, slots_names):
                cell = cell * len(lists[sl]) + st[0]
            return cell, vals[0], ln, "one"
        sets = [np.arange(len(st)) if isinstance(st, range) else np.array(st, dtype=np.int64) for st in sets]
        full_from = next((k for k in (2, 3) if all(len(st) == len(lists[n])
                                                   for st, n in zip(sets[k:], slots_names[k:]))), None)
        if kind == "R" and given == 4 and full_from:
            # R: a : s : * : * v or R: a : s : s' : * v -- one reward for all the trailing
            # cells, kept compact over (a, s) or (a, s, s')
            vals = self.numbers(ln)
            if len(vals) != 1:
                raise self.err(ln, f"R: {len(vals)} numbers, expected 1")
            self.budget.cells(math.prod(len(st) for st in sets[:full_from]), "this R statement", ln)
            cell = np.zeros(1, dtype=np.int64)
            for st in sets[:full_from]:
                cell = (cell[:, None] * len(self.states) + st[None, :]).ravel()
            return cell, np.full(len(cell), vals[0]), ln, "as" if full_from == 2 else "ass"
        rest = slots_names[given:]
        shape = [len(lists[s]) for s in rest]
        tok, l2 = self.peek()
        cells = math.prod(len(st) for st in sets) * (len(self.states) if tok == "identity" else math.prod(shape))
        self.budget.cells(cells, f"this {kind} statement", ln)  # before anything is expanded
        if tok in ("identity", "uniform", "reset"):
            self.i += 1
            if kind == "R" or (tok == "identity" and (kind != "T" or given != 1)):
                raise self.err(ln, f"'{tok}' is not allowed in this {kind} statement")
            if tok == "reset" and (kind != "T" or given != 2):
                raise self.err(ln, f"'reset' is only allowed in a transition row, 'T: a : s reset' "
                                   "(APPL and pomdp-solve refuse it elsewhere)")
            S = len(self.states)
            if tok == "identity":  # only the diagonal: S cells per action, never S x S
                cell = (sets[0][:, None] * (S * S) + (np.arange(S) * (S + 1))[None, :]).ravel()
                return cell, np.ones(len(cell)), ln, "full"
            if tok == "reset":  # the next state drawn from the start distribution, as written so far
                self.reset_line = self.reset_line or ln
                table = self.start if self.start is not None else np.full(S, 1.0 / S)
            else:
                table = np.full(1, 1.0 / shape[-1])  # uniform: one value for every cell
        else:
            vals = self.numbers(ln, kind if kind != "R" else None)
            need = int(np.prod(shape)) if shape else 1
            if len(vals) != need:
                raise self.err(ln, f"{kind}: {len(vals)} numbers, expected {need}")
            table = np.array(vals)
        for s in rest:
            sets.append(np.arange(len(lists[s])))
        n_rest = len(rest)
        # cartesian product of the given sets times the full trailing table
        cell = np.zeros(1, dtype=np.int64)
        pos = np.zeros(1, dtype=np.int64)
        for k, (st, sl) in enumerate(zip(sets, slots_names)):
            size = len(lists[sl])
            cell = (cell[:, None] * size + st[None, :]).ravel()
            trailing = k >= len(slots_names) - n_rest
            pos = (pos[:, None] * (size if trailing else 1) + (st if trailing else 0 * st)[None, :]).ravel()
        return cell, (table[pos] if len(table) > 1 else np.full(len(cell), table[0])), ln, "full"

    def build(self, t_cells, o_cells, r_cells) -> Model:
        S, A, O = len(self.states), len(self.actions), len(self.obs)
        T = self.last_wins(t_cells)
        if T is None:
            raise self.err(len(self.text_lines), "no T: statement")
        cell, p, lines = T
        a, rest = np.divmod(cell, S * S)
        s, s2 = np.divmod(rest, S)
        self.check_rows("T", a * S + s, p, lines, A * S, t_cells,
                        lambda k: f"row for action {self.actions[k // S]}, state {self.states[k % S]}")
        transitions = []
        for ai in range(A):
            sel = (a == ai) & (p != 0)
            z = np.zeros(sel.sum(), dtype=np.int64)
            transitions.append(Transition.from_arrays(z, s[sel], z, s2[sel], p[sel], S, 1))
        Ocells = self.last_wins(o_cells)
        if Ocells is None:
            raise self.err(len(self.text_lines), "no O: statement")
        self.check_rows("O", Ocells[0] // O, Ocells[1], Ocells[2], A * S, o_cells,
                        lambda k: f"row for action {self.actions[k // S]}, next state {self.states[k % S]}")
        nz = Ocells[1] != 0
        if A * S * O > max(DENSE_OBS, 4 * int(nz.sum())):  # kept at its non-zeros (a flat export of a MOMDP)
            obs = SparseObs((A, 1, S, O), Ocells[0][nz], Ocells[1][nz])
        else:
            self.budget.take(8 * A * S * O, f"the observation table ({A:,} x {S:,} x {O:,})")
            obs = np.zeros(A * S * O)
            obs[Ocells[0]] = Ocells[1]
            obs = obs.reshape(A, 1, S, O)
        reward = self.rewards(r_cells, transitions, obs, S, A, O)
        if self.cost:
            reward = -reward
        limits.check_value_bound(self.path, reward, self.discount, (int(np.max(r_cells[-1][2])) if r_cells else None))
        start = self.start if self.start is not None else np.full(S, 1.0 / S)
        return Model(x_vars=(), y_vars=(Var("state", tuple(self.states)),),
                     action_vars=(Var("action", tuple(self.actions)),),
                     obs_vars=(Var("obs", tuple(self.obs)),), discount=self.discount,
                     initial=start.reshape(1, S), transitions=transitions,
                     reward=reward.reshape(A, 1, S), obs=obs, name=self.path.stem,
                     meta={"source": str(self.path), **({"reset": True} if self.reset_line else {})})

    def check_rows(self, kind, row, p, lines, n_rows, cells, describe):
        """Each row's sum, refused or warned about at the line of the last statement that
        wrote into it (of the last statement of its kind, for a row nothing wrote)."""
        def line_of(k):
            mine = lines[row == k]
            return int(mine.max()) if len(mine) else int(np.max(cells[-1][2]))
        sums.check(self.path, np.bincount(row, weights=p, minlength=n_rows), TOL, line_of, describe, kind)

    @staticmethod
    def stacked(cells, with_lines=False):
        """(index, value, statement number[, line]) arrays of all cells, in statement order."""
        parts_i, parts_v, parts_k, parts_l, run_i, run_v, run_k, run_l = [], [], [], [], [], [], [], []
        for k, c in enumerate(cells):  # single cells are gathered in runs
            if c[3] == "one":
                run_i.append(c[0])
                run_v.append(c[1])
                run_k.append(k)
                run_l.append(c[2])
                continue
            parts_i.append(c[0])
            parts_v.append(np.asarray(c[1], dtype=float))
            parts_k.append(np.full(len(c[0]), k))
            parts_l.append(np.broadcast_to(np.asarray(c[2], dtype=np.int64), (len(c[0]),)))
        # the runs go after the arrays; order within each index is restored by the numbers
        parts_i.append(np.array(run_i, dtype=np.int64))
        parts_v.append(np.array(run_v, dtype=float))
        parts_k.append(np.array(run_k, dtype=np.int64))
        parts_l.append(np.array(run_l, dtype=np.int64))
        out = np.concatenate(parts_i), np.concatenate(parts_v), np.concatenate(parts_k)
        return out + (np.concatenate(parts_l),) if with_lines else out

    @staticmethod
    def last_of(idx, val, when):
        """For each index given, the value (and statement number) of its last statement."""
        if not len(idx):
            return idx, val, when
        last = np.lexsort((when, idx))
        keep = last[np.r_[idx[last][1:] != idx[last][:-1], True]]
        return idx[keep], val[keep], when[keep]

    def last_wins(self, cells):
        """(index, value, line) of each cell's last statement; None without statements."""
        if not cells:
            return None
        idx, val, when, lines = self.stacked(cells, with_lines=True)
        i, j, _ = self.last_of(idx, np.arange(len(idx)), when)
        return i, val[j], lines[j]

    def rewards(self, r_cells, transitions, obs, S, A, O):
        """Expected R(a, s) = sum over s', o of T O R(a, s, s', o), where each cell's R
        comes from the last statement that covers it. Statements over (a, s) ("as") or
        (a, s, s') ("ass", any o) are kept at that level; a later, finer statement
        replaces the coarser value where it falls, so nothing is expanded over s' or o."""
        idx, val, when = self.stacked(r_cells)
        kind = np.array([c[3] for c in r_cells], dtype=object)[when]
        v2, t2 = np.zeros(A * S), np.full(A * S, -1)  # the (a, s) level
        sel = kind == "as"
        i, v, t = self.last_of(idx[sel], val[sel], when[sel])
        v2[i], t2[i] = v, t
        out = v2.copy()
        # the (a, s, s') level, over the (a, s) value it replaces
        sel = kind == "ass"
        i3, v3, t3 = self.last_of(idx[sel], val[sel], when[sel])
        later = t3 > t2[i3 // S]
        i3, v3, t3 = i3[later], v3[later], t3[later]
        a, s, s2 = i3 // (S * S), (i3 // S) % S, i3 % S
        t_of = self.t_lookup(transitions, S)
        np.add.at(out, a * S + s, t_of(a, s, s2) * (v3 - v2[a * S + s]))
        # single cells, over whichever of the two coarser values held there
        sel = (kind != "as") & (kind != "ass")
        i4, v4, t4 = self.last_of(idx[sel], val[sel], when[sel])
        a, rest = np.divmod(i4, S * S * O)
        s, rest = np.divmod(rest, S * O)
        s2, o = np.divmod(rest, O)
        prev_v, prev_t = v2[a * S + s], t2[a * S + s]
        at3 = np.minimum(np.searchsorted(i3, (a * S + s) * S + s2), max(len(i3) - 1, 0))
        if len(i3):
            hit = i3[at3] == (a * S + s) * S + s2
            prev_v = np.where(hit, v3[at3], prev_v)
            prev_t = np.where(hit, t3[at3], prev_t)
        later = t4 > prev_t
        a, s, s2, o = a[later], s[later], s2[later], o[later]
        w = t_of(a, s, s2) * obs[a, 0, s2, o]
        np.add.at(out, a * S + s, w * (v4[later] - prev_v[later]))
        return out.reshape(A, S)

    @staticmethod
    def t_lookup(transitions, S):
        """T(a, s, s') for arrays of triples (0 where absent), from each action's COO
        sorted once."""
        tables = []
        for t in transitions:
            keys = wide(t.y) * S + t.y2
            srt = np.argsort(keys, kind="stable")
            tables.append((keys[srt], t.p[srt]))

        def t_of(a, s, s2):
            p = np.zeros(len(a))
            for ai, (keys, probs) in enumerate(tables):
                sel = np.flatnonzero(a == ai)
                if not len(sel) or not len(keys):
                    continue
                want = s[sel] * S + s2[sel]
                pos = np.minimum(np.searchsorted(keys, want), len(keys) - 1)
                hit = keys[pos] == want
                p[sel[hit]] = probs[pos[hit]]
            return p
        return t_of


def _one_hot(n: int, i: int) -> np.ndarray:
    v = np.zeros(n)
    v[i] = 1.0
    return v


def read(path) -> Model:
    return _Reader(path).read()
