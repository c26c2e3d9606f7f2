"""Cassandra `.pomdp` writer. A MOMDP is exported flat: states are (x, y) pairs
named `x__y`, and the observation is the next x (paired with the model's own
observation, `x__o`, when it has one).

The file holds the non-zeros only, in the format's sparse forms, so that its size
follows them rather than states x states or states x observations: `T: a identity`
where most of an action's rows stay put (the other rows then written over it),
`T: a : s reset` for a row that the source wrote so, one `O: * : s' ...` row shared
by the actions that agree on it (the others written over it), and a reward per
action, then the states that differ. Beyond NAMED states the statements name
actions, states and observations by number and leave out the blanks around `:`, as the
format allows (APPL's, pomdp-solve's and ZMDP's parsers, Cassandra's lexer all, read
`T:0:12:268 1` as `T: amn : <state 12> : <state 268> 1`): the names, 40 characters in a flat
RockSample, are in the `states:` line once. Numbers are the shortest text that reads
back as the same double (`num`).

The text is written as it is made, a CHUNK of lines at a time (`chunks`): a large
export is never held whole, and its memory stays near the model's arrays."""
from __future__ import annotations

from decimal import Decimal

import numpy as np

from ...errors import ModelError
from ...model import Model, SparseObs
from ...runtime.atomic import write_chunks
from ..numtext import fmt
from .read import NAME

SEP = "__"
NAMED = 256  # up to this many states, the statements name states and observations
CHUNK = 1 << 13  # lines joined at once: under 1 MB of text whatever the model's size


def flat_state_names(m: Model) -> list[str]:
    if not m.x_vars:
        return list(m.y_names)
    if not m.y_vars:
        return list(m.x_names)
    return [f"{x}{SEP}{y}" for x in m.x_names for y in m.y_names]


def flat_obs_names(m: Model) -> list[str]:
    if m.x_vars and m.obs_vars:
        return [f"{x}{SEP}{o}" for x in m.x_names for o in m.obs_names]
    if m.x_vars:
        return list(m.x_names)
    if m.obs_vars:
        return list(m.obs_names)
    return ["none"]


def _checked(kind: str, names: list[str]) -> list[str]:
    """Names as a .pomdp can hold them, or a one-line refusal: a POMDPX may name a value `*`
    or `1`, which a .pomdp would read back as a wildcard or an index."""
    for n in names:
        if not NAME.fullmatch(n):  # a name the .pomdp readers take (ours, pomdp-solve's)
            raise ModelError(f"the {kind} name {n[:40]!r} cannot be written in a .pomdp (its names are a letter, "
                             "then letters, digits, _ or -); write POMDPX instead")
    seen = set()
    for n in names:
        if n in seen:
            raise ModelError(f"two {kind}s would both be named {n!r} in the .pomdp (x{SEP}y joins the names); "
                             "write POMDPX instead")
        seen.add(n)
    return names


class _Spelling:
    """How the statements spell what they name: names and ` : ` up to NAMED states (a file
    to read), numbers and a bare `:` beyond (a file for programs, where they are most of
    its bytes)."""

    def __init__(self, states: list[str], actions: list[str], obs: list[str]):
        numbered = len(states) > NAMED
        self.st, self.at, self.ot = (_tokens(n, numbered) for n in (states, actions, obs))
        self.k = ":" if numbered else ": "  # after T, O, R
        self.c = ":" if numbered else " : "  # between two slots


def _tokens(names: list[str], numbered: bool) -> np.ndarray:
    """What the statements call each state (action, observation): its name, or its number."""
    return np.array([str(i) for i in range(len(names))] if numbered else names, dtype=object)


def num(p: float) -> str:
    """The shortest text that reads back as the same double, in C's syntax with a digit
    first (as pomdp-solve's lexer wants): `fmt`'s digits, with the point where it makes
    the text shortest (`1e-5`, not `1e-05` or `0.00001`; `15e-8`, not `1.5e-07`; `0.25`;
    `12e4`, not `120000`)."""
    if p == 0:
        return "0"
    sign, digits, exp = Decimal(fmt(p)).as_tuple()
    written = "".join(map(str, digits))
    digits = written.rstrip("0")
    exp += len(written) - len(digits)  # the value is digits x 10^exp
    n = len(digits)
    if exp >= 0:
        fixed = digits + "0" * exp
    elif -exp < n:
        fixed = digits[:exp] + "." + digits[exp:]
    else:
        fixed = "0." + "0" * (-exp - n) + digits
    texts = [fixed] + [digits[:k] + ("." + digits[k:] if k < n else "") + f"e{exp + n - k}" for k in range(1, n + 1)]
    return ("-" if sign else "") + min(texts, key=len)  # the first of the shortest: fixed on a tie


def _words(values: np.ndarray) -> np.ndarray:
    """`num` of each number, computed once per distinct value."""
    if not len(values):
        return np.zeros(0, dtype=object)
    uniq, inv = np.unique(values, return_inverse=True)
    return np.array([num(u) for u in uniq], dtype=object)[inv.ravel()]


def _lines(*columns):
    """Lines joined from columns of text (object arrays, or one string for all), a
    CHUNK at a time."""
    n = next(len(c) for c in columns if not isinstance(c, str))
    for lo in range(0, n, CHUNK):
        out = None
        for c in columns:
            c = c if isinstance(c, str) else c[lo:lo + CHUNK]
            out = c if out is None else out + c
        yield "\n".join(out.tolist()) + "\n"


def _start(m: Model, st: np.ndarray) -> str:
    b = m.initial.ravel()
    nz = np.flatnonzero(b)
    if len(nz) < len(b) and np.all(b[nz] == 1.0 / len(nz)):  # uniform over a few states: read back exactly
        return "start include: " + " ".join(st[nz].tolist())
    return "start:\n" + " ".join(_words(b).tolist())


def start_rows(s, s2, p, b) -> np.ndarray:
    """The rows s of a transition table (entries s, s2, p sorted by (s, s2)) that are the
    start distribution b, which `T: a : s reset` writes."""
    support = np.flatnonzero(b)
    rows, first, length = np.unique(s, return_index=True, return_counts=True)
    cand = rows[length == len(support)]
    if not len(cand):
        return cand
    at = first[length == len(support)][:, None] + np.arange(len(support))[None, :]
    return cand[np.all((s2[at] == support[None, :]) & (p[at] == b[support][None, :]), axis=1)]


def _transitions(m: Model, sp: _Spelling):
    n_y = m.n_y
    b = m.initial.ravel()
    st, k, c = sp.st, sp.k, sp.c
    for a, t in enumerate(m.transitions):
        s, s2, p = t.x * n_y + t.y, t.x2 * n_y + t.y2, t.p  # sorted by (s, s2), as a Transition is
        head = f"T{k}{sp.at[a]}{c}"
        keep = np.ones(len(s), dtype=bool)
        reset = np.zeros(0, dtype=np.int64)
        if m.meta.get("reset"):  # rows the source wrote as `reset`: kept so
            reset = start_rows(s, s2, p, b)
            keep &= ~np.isin(s, reset)
        stay = keep & (s == s2) & (p == 1.0)  # rows that `identity` covers
        moved = np.unique(s[keep & ~stay])
        no_diag = np.setdiff1d(moved, s[keep & (s == s2)])
        identity = stay.sum() > 1 + len(no_diag)
        if identity:  # first: every later statement writes over it (a reset row too, zeros and all)
            yield f"T{k}{sp.at[a]} identity\n"
            keep &= ~stay
        yield from _lines(np.full(len(reset), head, dtype=object), st[reset], " reset")
        if identity:
            yield from _lines(np.full(len(no_diag), head, dtype=object), st[no_diag], c, st[no_diag], " 0")
        yield from _lines(np.full(int(keep.sum()), head, dtype=object), st[s[keep]], c, st[s2[keep]], " ",
                          _words(p[keep]))


def obs_entries(m: Model):
    """Every non-zero of the flat observation table: (a, s', flat o, p), sorted."""
    n_y, n_o = m.n_y, m.n_o
    if m.obs is None:
        a, s2 = np.divmod(np.arange(m.n_a * m.n_states), m.n_states)
        return a, s2, s2 // n_y, np.ones(len(a))
    if isinstance(m.obs, SparseObs):
        key, p = m.obs.key, m.obs.p
    else:
        flat = m.obs.ravel()
        key = np.flatnonzero(flat)
        p = flat[key]
    row, o = np.divmod(key, n_o)
    a, s2 = np.divmod(row, m.n_states)
    return a, s2, (s2 // n_y) * n_o + o, p


def _observations(m: Model, sp: _Spelling):
    """Per next state, the row most actions share written once for all (`*`), and each
    other action's row over it (with a 0 where the shared row has mass and it has none),
    when that is shorter than every action's row; one `O: * : * ...` row when all agree."""
    A, S = m.n_a, m.n_states
    st, ot, k, c = sp.st, sp.ot, sp.k, sp.c
    a, s2, o, p = obs_entries(m)
    row = a * S + s2
    length = np.bincount(row, minlength=A * S)
    if len(o) and np.all(length == length[0]):  # every row alike? then one row for all
        L = int(length[0])
        if np.all(o.reshape(-1, L) == o[:L]) and np.all(p.reshape(-1, L) == p[:L]):
            yield from _lines(np.full(L, f"O{k}*{c}*{c}", dtype=object), ot[o[:L]], " ", _words(p[:L]))
            return
    length = length.reshape(A, S)
    # a row's signature (two independent sums of its entries' hashes, and its length), to find equal rows
    pk = p.view(np.uint64)
    h1 = (o.astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15)) ^ (pk * np.uint64(0xC2B2AE3D27D4EB4F))
    h2 = (o.astype(np.uint64) + np.uint64(0x165667B19E3779F9)) * (pk | np.uint64(1))
    sig = np.stack([length.ravel().astype(np.uint64)]
                   + [_sum_u64(row, h, A * S) for h in (h1, h2)]).reshape(3, A, S)
    del pk, h1, h2, row  # (their memory, a model's non-zeros' worth each, for what follows)
    shares = np.stack([np.all(sig == sig[:, b:b + 1], axis=0).sum(axis=0) for b in range(A)])  # (A, S)
    default = np.argmax(shares, axis=0)  # the action whose row most actions share, per s'
    agree = np.all(sig == sig[:, default, np.arange(S)][:, None, :], axis=0)  # (A, S)
    start = np.concatenate(([0], np.cumsum(length.ravel())))
    for b in range(A):  # the signatures' verdicts checked entry by entry
        rows_b = np.flatnonzero(agree[b] & (default != b))
        if not len(rows_b):
            continue
        n = length[b, rows_b]
        at_b = np.repeat(start[b * S + rows_b], n) + _ranges(n)
        at_d = np.repeat(start[default[rows_b] * S + rows_b], n) + _ranges(n)
        bad = (o[at_b] != o[at_d]) | (p[at_b] != p[at_d])
        agree[b, np.unique(np.repeat(rows_b, n)[bad])] = False
    n_flat = int(o.max()) + 1 if len(o) else 1
    za, zs, zo = _zeros(a, s2, o, default, agree, S, n_flat)
    differ = np.where(agree, 0, length).sum(axis=0) + np.bincount(zs, minlength=S)
    shared = (length[default, np.arange(S)] + differ < length.sum(axis=0)) if A > 1 else np.zeros(S, dtype=bool)
    wild = shared[s2] & (a == default[s2])  # the shared rows, written for all actions
    yield from _lines(np.full(int(wild.sum()), f"O{k}*{c}", dtype=object), st[s2[wild]], c, ot[o[wild]], " ",
                      _words(p[wild]))
    mine = ~shared[s2] | ~agree[a, s2]
    zkeep = shared[zs]
    la, ls, lo = (np.concatenate([u[mine], z[zkeep]]) for u, z in ((a, za), (s2, zs), (o, zo)))
    lw = np.concatenate([_words(p[mine]), np.full(int(zkeep.sum()), "0", dtype=object)])
    order = np.lexsort((lo, ls, la))
    names = np.array([f"O{k}{n}{c}" for n in sp.at], dtype=object)
    yield from _lines(names[la[order]], st[ls[order]], c, ot[lo[order]], " ", lw[order])


def _sum_u64(row, h, n) -> np.ndarray:
    """Sum of uint64 hashes per row, wrapping (np.add.at keeps the integer type)."""
    out = np.zeros(n, dtype=np.uint64)
    np.add.at(out, row, h)
    return out


def _ranges(n: np.ndarray) -> np.ndarray:
    """0..n_k-1 for each k, concatenated."""
    if not len(n):
        return np.zeros(0, dtype=np.int64)
    ends = np.cumsum(n)
    return np.arange(ends[-1]) - np.repeat(ends - n, n)


def _zeros(a, s2, o, default, agree, S, n_flat):
    """(a, s', o) of the 0 entries each action's own row needs over the shared row: the
    shared row's observations that its row does not have."""
    keys = (a * S + s2) * n_flat + o
    dsel = a == default[s2]
    ds, do = s2[dsel], o[dsel]
    za, zs, zo = [], [], []
    for b in range(agree.shape[0]):
        sel = ~agree[b, ds]
        want = (b * S + ds[sel]) * n_flat + do[sel]
        missing = ~np.isin(want, keys)
        za.append(np.full(int(missing.sum()), b, dtype=np.int64))
        zs.append(ds[sel][missing])
        zo.append(do[sel][missing])
    return np.concatenate(za), np.concatenate(zs), np.concatenate(zo)


def _rewards(m: Model, sp: _Spelling):
    """A reward per action (its most common), or one for all; then the states that differ,
    for all actions at once where they agree."""
    r = m.reward.reshape(m.n_a, -1)
    st, k, c = sp.st, sp.k, sp.c
    base = np.array([_mode(row) for row in r])
    if np.all(base == base[0]):
        if base[0] != 0:
            yield f"R{k}*{c}*{c}*{c}* {num(base[0])}\n"
    else:
        yield from (f"R{k}{sp.at[i]}{c}*{c}*{c}* {num(v)}\n" for i, v in enumerate(base) if v != 0)
    differ = r != base[:, None]
    cols = np.flatnonzero(differ.any(axis=0))
    same = np.all(r[:, cols] == r[:1, cols], axis=0) & differ[:, cols].all(axis=0)
    js = cols[same]
    yield from _lines(np.full(len(js), f"R{k}*{c}", dtype=object), st[js], f"{c}*{c}* ", _words(r[0, js]))
    a, j = np.nonzero(differ & ~np.isin(np.arange(r.shape[1]), js)[None, :])
    names = np.array([f"R{k}{n}{c}" for n in sp.at], dtype=object)
    yield from _lines(names[a], st[j], f"{c}*{c}* ", _words(r[a, j]))


def _mode(row: np.ndarray) -> float:
    vals, counts = np.unique(row, return_counts=True)
    return float(vals[np.argmax(counts)])


def chunks(m: Model):
    """The file's text in pieces, after its names are checked (a refusal comes before any)."""
    states, obs = _checked("state", flat_state_names(m)), _checked("observation", flat_obs_names(m))
    actions = _checked("action", m.action_names)
    sp = _Spelling(states, actions, obs)
    name = "".join(c if c.isprintable() else "?" for c in m.name)  # a comment stays one line
    head = (f"# {name}: written by momdp-gen (flat export of a MOMDP)\n"
            f"discount: {num(m.discount)}\nvalues: reward\n"
            "states: " + " ".join(states) + "\nactions: " + " ".join(actions) + "\n"
            "observations: " + " ".join(obs) + "\n" + _start(m, sp.st) + "\n\n")

    def text():
        yield head
        yield from _transitions(m, sp)
        yield "\n"
        yield from _observations(m, sp)
        yield "\n"
        yield from _rewards(m, sp)
    return text()


def to_text(m: Model) -> str:
    return "".join(chunks(m))


def write(m: Model, path) -> None:
    try:
        text = chunks(m)
    except ModelError as err:
        raise ModelError(f"{path}: {err}") from None
    write_chunks(path, (t.encode("utf-8") for t in text))
