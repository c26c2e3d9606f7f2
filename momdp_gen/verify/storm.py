"""Storm, through stormpy (the optional extra `verify`): the chain as Storm's sparse DTMC,
properties parsed by Storm's own parser, and their values at every state."""
from __future__ import annotations

from fractions import Fraction

import numpy as np

from ..errors import MomdpError

HINT = "verify needs Storm's Python bindings: pip install 'momdp-gen[verify]' (the stormpy wheel)"


def stormpy():
    """The stormpy module, its C++ log silenced (errors reach the user as one line)."""
    try:
        import stormpy as sp
        import stormpy.developer as dev
    except ImportError:
        raise MomdpError(HINT) from None
    dev.set_log_level(dev.LogLevel.OFF)
    return sp


def message(err: Exception) -> str:
    """Storm's message, one line: its exception's name, repeated, cut away."""
    text = str(err).strip()
    first = text.splitlines()[0] if text else type(err).__name__
    name, sep, rest = first.partition(": ")
    while sep and rest.startswith(name + ": "):
        rest = rest[len(name) + 2:]
    more = [ln.strip() for ln in text.splitlines()[1:3] if ln.strip() and not ln.startswith("Note that")]
    return (rest if sep else first) + (f" ({' '.join(more)})" if more else "")


def dtmc(chain):
    """The chain as a stormpy SparseDtmc, with the chain's labels and state rewards."""
    stormpy()
    from stormpy import datastructures as ds, models
    b = ds.SparseMatrixBuilder(rows=chain.n, columns=chain.n, entries=len(chain.p), force_dimensions=True,
                               has_custom_row_grouping=False)
    for i, j, p in zip(chain.src.tolist(), chain.dst.tolist(), chain.p.tolist()):
        b.add_next_value(i, j, p)
    lab = models.StateLabeling(chain.n)
    for name, on in chain.labels.items():
        lab.add_label(name)
        for i in np.flatnonzero(on).tolist():
            lab.add_label_to_state(name, i)
    rewards = {name: models.SparseRewardModel(optional_state_reward_vector=r.tolist())
               for name, r in chain.rewards.items()}
    comp = models.SparseModelComponents(transition_matrix=b.build(), state_labeling=lab, reward_models=rewards)
    return models.SparseDtmc(comp)


def parse(text: str, where: str):
    """Storm's parse of one property; a property that does not parse is one line with
    Storm's message."""
    sp = stormpy()
    try:
        props = sp.parse_properties(text)
    except RuntimeError as e:
        raise MomdpError(f"{where}: {text!r} does not parse: {message(e)}") from None
    if len(props) != 1:
        raise MomdpError(f"{where}: {text!r}: one property per line ({len(props)} here)")
    return props[0]


def threshold(formula) -> float:
    """A bound's threshold as the float nearest to what was written (Storm keeps 9/10)."""
    return float(Fraction(str(formula.threshold)))


def values(model, formula, where: str, labels) -> np.ndarray:
    """The formula's value at every state: a number for P and R (their bound removed),
    1.0 / 0.0 for a state formula."""
    sp = stormpy()
    f = formula.clone()
    quantitative = f.is_probability_operator_formula or f.is_reward_operator_formula
    if quantitative and f.has_bound:
        f.remove_bound()
    try:
        res = sp.model_checking(model, f, only_initial_states=False)
    except RuntimeError as e:
        text = message(e)
        if "unknown label" in text:
            text += f" (labels: {', '.join(sorted(set(labels) - {'init'}))}; see the README's 'Verifying a policy')"
        raise MomdpError(f"{where}: {text}") from None
    if res.is_quantitative():
        return np.array(res.get_value_vector(), dtype=float)
    return truth(res, model.nr_states).astype(float)


def truth(res, n: int) -> np.ndarray:
    out = np.zeros(n, dtype=bool)
    out[list(res.get_truth_values_vector())] = True
    return out


def state_set(model, formula, where: str, labels) -> np.ndarray:
    """Where a state formula holds (bool per state)."""
    return values(model, formula, where, labels) > 0.5
