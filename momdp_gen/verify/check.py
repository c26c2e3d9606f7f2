"""Properties checked on the closed loop, per human type or over the prior: each value is
Storm's at the type's initial states (weighted by the prior's x given y), a bound is
compared with it, and where a bound fails the most probable path to the violation is
found (`paths`)."""
from __future__ import annotations

import math
from dataclasses import dataclass

from . import paths, storm

COMPARE = {"GEQ": lambda v, t: v >= t, "GREATER": lambda v, t: v > t,
           "LEQ": lambda v, t: v <= t, "LESS": lambda v, t: v < t}


@dataclass
class Result:
    """One property at one human type (`human` None: over the prior)."""

    prop: str
    human: dict | None
    value: float | None
    holds: bool | None
    path: tuple | None = None  # (chain states, probability) to the violation, where one was found
    path_note: str = ""


def _bound(f):
    if not (f.is_probability_operator_formula or f.is_reward_operator_formula) or not f.has_bound:
        return None
    return str(f.comparison_type).rpartition(".")[2], storm.threshold(f)


def check(chain, dtmc, text: str, where: str, types: dict) -> list[Result]:
    """`types`: human type key (as `chain.starts`) -> its description (None over the prior)."""
    prop = storm.parse(text, where)
    f = prop.get_raw_formula()
    v = storm.values(dtmc, f, where, chain.labels)
    quantitative = f.is_probability_operator_formula or f.is_reward_operator_formula
    bound = _bound(f)
    out = []
    for key, human in types.items():
        starts = chain.starts[key]
        if quantitative:
            value = float(sum(w * v[s] for s, w in starts.items()))
            holds = None if bound is None else bool(COMPARE[bound[0]](value, bound[1]))
        else:  # a state formula: it holds when it holds at every initial state of the type
            value, holds = None, all(v[s] > 0.5 for s, w in starts.items() if w > 0)
        r = Result(text, human, value, holds)
        if holds is False:
            r.path, r.path_note = witness(chain, dtmc, f, v, starts, bound, where)
        out.append(r)
    return out


def witness(chain, dtmc, f, v, starts, bound, where):
    """(path, note): the most probable path to the violation of a failed bound."""
    labels = chain.labels
    if bound is None:
        return None, "a state formula: it is true or false at the start"
    low = bound[0] in ("GEQ", "GREATER")  # too little: the violation is where the value is small
    sub = f.subformula
    if f.is_probability_operator_formula:
        if sub.is_bounded_until_formula:
            if sub.has_lower_bound:
                return None, "a path formula with a lower step bound"
            left = storm.state_set(dtmc, sub.left_subformula, where, labels)
            right = storm.state_set(dtmc, sub.right_subformula, where, labels)
            k = sub.upper_bound_expression.evaluate_as_int()
            return paths.bounded(chain, starts, left, right, k, low), ""
        return paths.unbounded(chain, starts, v, low), ""
    if sub.is_eventually_formula:
        target = storm.state_set(dtmc, sub.subformula, where, labels)
        r = chain.rewards[f.reward_name if f.has_reward_model_name() else next(iter(chain.rewards))]
        if any(math.isinf(v[s]) for s in starts):  # the target is missed with positive probability
            can = paths.reachable(chain, target)
            return paths.search(chain, starts, lambda *a: None, lambda s, e: not can[s]), \
                "a path to where the target can no longer be reached (the expected reward is infinite)"
        return paths.reward(chain, starts, r, target, bound[1], not low), ""
    return None, "a cumulative or instantaneous reward"

