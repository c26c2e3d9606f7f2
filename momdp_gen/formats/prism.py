"""A model as a PRISM POMDP (the language PRISM and Storm read). Variables `x` (the
observable state; one value more for `start`, the state that draws the initial belief
when it spreads over several states), `y` (the joint hidden value) and, for a model
whose observation depends on the action and the next state, `o` (the last
observation: the standard augmentation, Storm's observations being the state's own).
`x` and `o` are the `observables`. One command per (action, x), its probabilities
written as functions of y (`(y=0 ? p : y=1 ? q : 0)`): Storm's builder tries every
command at every state, so commands per (action, x, y) would cost it n_y times as much.
An update keeps y (`y'=y`) where the hidden value stays. Labels and rewards are
`labels`' (the verbal and command labels of actions become action names only).
Comments name the values."""
from __future__ import annotations

import numpy as np

from . import explicit, labels as lb
from .numtext import fmt as _num


def _of_y(ps: dict, ny: int) -> str:
    """A number per y (0 where absent) as one PRISM expression: a constant when it is one."""
    vals = set(ps.values())
    if len(ps) == ny and len(vals) == 1:
        return _num(vals.pop())
    return "(" + " : ".join(f"y={y} ? {_num(p)}" for y, p in sorted(ps.items())) + " : 0)"


def _commands(model, a: int, name: str):
    """One command per x of action a: its updates (x', y' or `y'=y`, o') with their
    probabilities as functions of y."""
    nx, ny = model.n_x, model.n_y
    src, dst, o2, p = explicit.branches(model, a)
    x, y, x2, y2 = src // ny, src % ny, dst // ny, dst % ny
    cut = np.flatnonzero(np.diff(x)) + 1
    for lo, hi in zip(np.concatenate(([0], cut)), np.concatenate((cut, [len(src)]))):
        ups: dict = {}
        for j in range(lo, hi):
            same = y2[j] == y[j]
            key = (int(x2[j]), None if same else int(y2[j]), int(o2[j]))
            ups.setdefault(key, {})[int(y[j])] = float(p[j])
        parts = []
        for (tx, ty, to), ps in ups.items():
            upd = f"(x'={tx})" + ("" if ty is None else f"&(y'={ty})") + \
                (f"&(o'={to})" if model.obs is not None else "")
            parts.append(f"{_of_y(ps, ny)}:{upd}")
        yield f"  [{name}] x={int(x[lo])} -> " + " + ".join(parts) + ";"


def _set(var: str, values) -> str:
    vs = [int(v) for v in values]
    return " | ".join(f"{var}={v}" for v in vs) if vs else "false"


def lines(model):
    nx, ny, no = model.n_x, model.n_y, model.n_o
    with_obs = model.obs is not None
    names = lb.action_names(model)
    b0 = model.initial.ravel()
    init = np.flatnonzero(b0 > 0)
    start = len(init) > 1
    x0, y0 = (nx, 0) if start else (int(init[0]) // ny, int(init[0]) % ny)
    yield f"// {model.name}: exported by momdp-gen as a PRISM POMDP"
    yield f"// x: observable states 0..{nx - 1}" + (
        f"; {nx} is the start, which draws the initial belief" if start else "")
    for k, n in enumerate(model.x_names):
        yield f"//   x={k}: {n}"
    for k, n in enumerate(model.y_names):
        yield f"//   y={k}: {n}"
    if with_obs:
        yield f"// o: the last observation; {no} before any"
        for k, n in enumerate(model.obs_names):
            yield f"//   o={k}: {n}"
    yield "pomdp"
    yield ""
    yield "observables"
    yield "  x" + (", o" if with_obs else "")
    yield "endobservables"
    yield ""
    yield "module m"
    yield f"  x : [0..{nx if start else nx - 1}] init {x0};"
    yield f"  y : [0..{ny - 1}] init {y0};"
    if with_obs:
        yield f"  o : [0..{no}] init {no};"
    if start:
        upd = " + ".join(f"{_num(b0[s])}:(x'={s // ny})&(y'={s % ny})" for s in init)
        yield f"  [start] x={nx} -> {upd};"
    for a in range(model.n_a):
        yield from _commands(model, a, names[a])
    yield "endmodule"
    yield ""
    for name, on in lb.state_labels(model).items():
        yield f'label "{name}" = {_set("x", np.flatnonzero(on))};'
    live = f"x<{nx} & !({_set('x', np.flatnonzero(lb.terminal_xs(model)))})"
    for name, r in lb.rewards(model).items():
        yield ""
        yield f'rewards "{name}"'
        if not r.any():
            yield "  false : 0;  // none in this model (PRISM wants a line)"
        elif name == "reward":
            for a in range(model.n_a):
                for x in np.flatnonzero(r[a].any(axis=1)):
                    ps = {int(y): float(r[a, x, y]) for y in np.flatnonzero(r[a, x])}
                    yield f"  [{names[a]}] x={x} : {_of_y(ps, ny)};"
        else:
            for a in np.flatnonzero(r[:, :, 0].any(axis=1)):
                yield f"  [{names[a]}] {live} : 1;"
        yield "endrewards"


def write(model, path) -> None:
    """Write the file whole or not at all (streamed: never held as one string)."""
    from ..runtime.atomic import write_lines
    write_lines(path, lines(model))
