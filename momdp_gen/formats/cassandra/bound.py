"""The fewest bytes in which any `.pomdp` can hold a model's flat tables: why a factored
model's export stays far above its POMDPX (issue 28 asked for at most 10x), and how far
the writer is from the format's limit (benchmarks/pomdp_export.py prints both).

A statement that names no state (`*` in the state slot, a whole matrix, `uniform`)
writes the same value into every state's row at a column, and `identity` only the
diagonal's 1s. So a non-zero entry (a, s, j) = v is written by a statement that names s,
unless every action holding v at (s, j) gets it from such a wildcard. Counted here:

- pairs: the distinct (s, j, v), v != 0, over all actions (one `T:*:s:j v` or
  `O:*:s:j v` may write a pair for every action at once), T's and O's, leaving out T's
  diagonal 1s (`identity`);
- each at its shortest statement, `T:*:s:j v`: 6 bytes, the shorter of s's name and
  number, j's, and v's shortest text (`num`); nothing after it (the next statement may
  follow at once), a one-character action;
- less what wildcards can spare: per (action, column) a wildcard gives one value, so
  it spares at most the pairs of one value for which that action is the first holding
  it (a pair is spared only if its first action, too, takes it from a wildcard);
- no statement writing many entries of a row at once is cheaper per pair than the
  least of: a row of numbers (`T:*:s` and 2 bytes a column, one value per column, for
  at most k pairs, k the most columns any state's rows hold non-zeros in), a constant
  row (`T:*:s:* v`, `uniform`: every other column of the row written again, 9 bytes at
  least each), a whole matrix (`T:*` and 2 bytes a cell, one value per cell, for at
  most the cells some action holds a non-zero in), `T:*:s reset` (10 bytes and the
  state, for at most k pairs, those that are the start's). Each pair is counted at that
  least, where it is below its own statement.

Rewards are left out (a bound without them is a bound). The names (`states:`,
`actions:`, `observations:`) are counted apart: a file that keeps them needs them."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...model import Model
from .write import flat_obs_names, flat_state_names, num, obs_entries


@dataclass(frozen=True)
class Bound:
    pairs: int  # distinct (state, column, value) that some statement naming the state must write
    statements: int  # the least bytes of the T and O statements
    names: int  # the bytes of the states:, actions: and observations: lines

    @property
    def total(self) -> int:
        return self.statements + self.names


def _token_lengths(names: list[str]) -> np.ndarray:
    """A statement may call each one by its name or its number: the shorter."""
    return np.array([min(len(n), len(str(i))) for i, n in enumerate(names)], dtype=np.int64)


def _text_lengths(values: np.ndarray) -> np.ndarray:
    uniq, inv = np.unique(values, return_inverse=True)
    return np.array([len(num(u)) for u in uniq], dtype=np.int64)[inv.ravel()]


def lower_bound(m: Model) -> Bound:
    states, obs = flat_state_names(m), flat_obs_names(m)
    S, n_o = len(states), len(obs)
    slen, olen = _token_lengths(states), _token_lengths(obs)
    start = m.initial.ravel()
    parts = []  # (kind, action, row, column, value) of the entries to write
    for a, t in enumerate(m.transitions):
        s, s2, p = t.x * m.n_y + t.y, t.x2 * m.n_y + t.y2, t.p
        keep = (p != 0) & ~((s == s2) & (p == 1.0))
        parts.append((0, a, s[keep], s2[keep], p[keep]))
    a, s2, o, p = obs_entries(m)
    parts.append((1, a, s2[p != 0], o[p != 0], p[p != 0]))
    n = [len(part[2]) for part in parts]
    kind, act = (np.concatenate([np.broadcast_to(part[k], (ln,)) for part, ln in zip(parts, n)]).astype(np.int64)
                 for k in (0, 1))
    row, col = (np.concatenate([part[k] for part in parts]).astype(np.int64) for k in (2, 3))
    val = np.concatenate([part[4] for part in parts]).astype(np.float64)
    cost = (6 + slen[row] + np.where(kind == 0, slen[np.minimum(col, S - 1)], olen[np.minimum(col, n_o - 1)])
            + _text_lengths(val)).astype(np.float64)
    cost = np.minimum(cost, _cap(m, kind, act, row, col, val, slen, start, S, n_o))
    # the distinct pairs over the actions, each with its first action
    width = max(S, n_o)
    key = (kind * S + row) * width + col
    bits = val.view(np.uint64)
    order = np.lexsort((act, bits, key))
    key, bits, act, cost, kind, col = (x[order] for x in (key, bits, act, cost, kind, col))
    first = np.r_[True, (key[1:] != key[:-1]) | (bits[1:] != bits[:-1])] if len(key) else np.zeros(0, bool)
    key, bits, act, cost, kind, col = (x[first] for x in (key, bits, act, cost, kind, col))
    names = sum(len(w) + sum(map(len, ns)) + len(ns) for w, ns in
                (("states:", states), ("actions:", m.action_names), ("observations:", obs)))
    return Bound(pairs=int(len(key)), names=names,
                 statements=int(np.ceil(cost.sum() - _spared(kind * m.n_a + act, col, bits, cost, width))))


def _spared(who, col, bits, cost, width) -> float:
    """The most that wildcards over the states can spare: per (kind, first action, column)
    one value, the pairs of that value for which that action is the first."""
    if not len(who):
        return 0.0
    k = who * width + col
    order = np.lexsort((bits, k))
    k, bits, cost = k[order], bits[order], cost[order]
    start = np.flatnonzero(np.r_[True, (k[1:] != k[:-1]) | (bits[1:] != bits[:-1])])
    per_value, k = np.add.reduceat(cost, start), k[start]
    return float(np.maximum.reduceat(per_value, np.flatnonzero(np.r_[True, k[1:] != k[:-1]])).sum())


def _cap(m: Model, kind, act, row, col, val, slen, start, S, n_o) -> np.ndarray:
    """Per entry, the least that a statement writing many entries of a row at once can
    cost per entry it writes (see the module's docstring)."""
    out = np.empty(len(kind))
    for k, cols in ((0, S), (1, n_o)):
        sel = kind == k
        if not sel.any():
            continue
        cells = np.unique(row[sel] * cols + col[sel])  # (state, column) with a non-zero in some action
        kmax = int(np.bincount(cells // cols, minlength=S).max())
        head = 4 + slen[row[sel]]  # T:*:s
        row_form = head + 2 * cols  # a row of numbers
        constant = head + 4 + 9 * (cols - kmax)  # :* v, then every other column again
        out[sel] = np.minimum(np.minimum(row_form, constant) / kmax, (3 + 2 * S * cols) / len(cells))  # or T:*
        if k == 0:  # a `reset` writes the start's entries into a row: those the row shares with it
            shared = sel & (val == start[np.minimum(col, S - 1)])
            out[shared] = np.minimum(out[shared], (10 + slen[row[shared]]) / kmax)
    return out
