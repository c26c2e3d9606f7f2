"""Cassandra `.pomdp` writer. A MOMDP is exported flat: states are (x, y) pairs
named `x__y`, and the observation is the next x (paired with the model's own
observation, `x__o`, when it has one)."""
from __future__ import annotations

import re

import numpy as np

from ...errors import ModelError
from ...model import Model
from ...runtime.atomic import write_text
from ..numtext import fmt

SEP = "__"
NAME = re.compile(r"[A-Za-z][A-Za-z0-9_\-]*\Z")  # a name the .pomdp readers take (ours, pomdp-solve's)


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
        if not NAME.match(n):
            raise ModelError(f"the {kind} name {n[:40]!r} cannot be written in a .pomdp (its names are a letter, "
                             "then letters, digits, _ or -); write POMDPX instead")
    seen = set()
    for n in names:
        if n in seen:
            raise ModelError(f"two {kind}s would both be named {n!r} in the .pomdp (x{SEP}y joins the names); "
                             "write POMDPX instead")
        seen.add(n)
    return names


def to_text(m: Model) -> str:
    states, obs = _checked("state", flat_state_names(m)), _checked("observation", flat_obs_names(m))
    actions = _checked("action", m.action_names)
    n_y, n_o = m.n_y, m.n_o
    name = "".join(c if c.isprintable() else "?" for c in m.name)  # a comment stays one line
    out = [f"# {name}: written by momdp-gen (flat export of a MOMDP)",
           f"discount: {fmt(m.discount)}", "values: reward",
           "states: " + " ".join(states), "actions: " + " ".join(actions),
           "observations: " + " ".join(obs), "start:", " ".join(fmt(p) for p in m.initial.ravel()), ""]
    for a, t in enumerate(m.transitions):
        s, s2 = t.x * n_y + t.y, t.x2 * n_y + t.y2
        out.extend(f"T: {actions[a]} : {states[i]} : {states[j]} {fmt(p)}" for i, j, p in zip(s, s2, t.p))
    out.append("")
    if m.obs is None:
        if m.x_vars:
            out.extend(f"O: * : {states[j]} : {obs[j // n_y]} 1" for j in range(len(states)))
        else:
            out.append("O: * : * : none 1")
    else:
        for j in range(len(states)):
            x2, y2 = divmod(j, n_y)
            rows = m.obs[:, x2, y2, :]
            same = bool(np.all(rows == rows[:1]))
            for a in ([0] if same else range(m.n_a)):
                name = "*" if same else actions[a]
                for o in np.flatnonzero(rows[a]):
                    out.append(f"O: {name} : {states[j]} : {obs[x2 * n_o + o]} {fmt(rows[a, o])}")
    out.append("")
    r = m.reward.reshape(m.n_a, -1)
    for j in range(r.shape[1]):
        col = r[:, j]
        if np.all(col == col[0]):
            if col[0] != 0:
                out.append(f"R: * : {states[j]} : * : * {fmt(col[0])}")
            continue
        out.extend(f"R: {actions[a]} : {states[j]} : * : * {fmt(col[a])}"
                   for a in np.flatnonzero(col))
    return "\n".join(out) + "\n"


def write(m: Model, path) -> None:
    try:
        text = to_text(m)
    except ModelError as err:
        raise ModelError(f"{path}: {err}") from None
    write_text(path, text)
