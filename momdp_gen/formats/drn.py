"""Storm's explicit format (DRN) for a model: a POMDP over the reachable states of
`explicit.space` (the observable x, and the last observation where the model has
one, as Storm's state observations), the labels and rewards of `labels`, each choice
named by its action. `stormpy.build_model_from_drn` reads it back."""
from __future__ import annotations

import numpy as np

from . import explicit, labels as lb
from .numtext import fmt as _num


def lines(model):
    """The file, line by line (a large model is never one string twice)."""
    sp = explicit.space(model)
    cls = explicit.observation_classes(model, sp)
    names = lb.action_names(model)
    rw = lb.rewards(model)
    rnames = list(rw)
    xl = lb.state_labels(model)
    index = {}
    key = sp.x * model.n_y + sp.y
    for i in range(len(sp)):
        index[(int(key[i]), int(sp.o[i]))] = i
    parts = [explicit.branches(model, a) for a in range(model.n_a)]
    starts = [np.searchsorted(p[0], np.arange(model.n_states + 1)) for p in parts]
    with_obs = model.obs is not None
    n_choices = (1 if sp.start else 0) + model.n_a * (len(sp) - (1 if sp.start else 0))
    yield f"// {model.name}: exported by momdp-gen as a Storm POMDP"
    yield "@type: POMDP"
    yield "@value_type: double"
    yield "@parameters"
    yield ""
    yield "@reward_models"
    yield " ".join(rnames)
    yield "@nr_states"
    yield str(len(sp))
    yield "@nr_choices"
    yield str(n_choices)
    yield "@model"
    zero = "[" + ", ".join("0" for _ in rnames) + "]"
    for i in range(len(sp)):
        x, y = int(sp.x[i]), int(sp.y[i])
        first = (i == 0) if sp.start else (model.initial[x, y] > 0 and (not with_obs or sp.o[i] == explicit.NO_OBS))
        tags = ["init"] if first else []
        if x >= 0:
            tags += [name for name, on in xl.items() if on[x]]
        yield f"state {i} {{{int(cls[i])}}} {zero}" + "".join(f" {t}" for t in tags)
        if x < 0:  # the start: the initial belief
            yield f"\taction start {zero}"
            b0 = model.initial.ravel()
            for s in np.flatnonzero(b0 > 0):
                yield f"\t\t{index[(int(s), explicit.NO_OBS if with_obs else 0)]} : {_num(b0[s])}"
            continue
        s = x * model.n_y + y
        for a in range(model.n_a):
            r = "[" + ", ".join(_num(rw[k][a, x, y]) for k in rnames) + "]"
            yield f"\taction {names[a]} {r}"
            lo, hi = starts[a][s], starts[a][s + 1]
            src, dst, o2, p = parts[a]
            succ = {}
            for j in range(lo, hi):
                t = index[(int(dst[j]), int(o2[j]))]
                succ[t] = succ.get(t, 0.0) + float(p[j])
            for t in sorted(succ):
                yield f"\t\t{t} : {_num(succ[t])}"


def write(model, path) -> None:
    """Write the file whole or not at all (streamed: never held as one string)."""
    from ..runtime.atomic import write_lines
    write_lines(path, lines(model))
