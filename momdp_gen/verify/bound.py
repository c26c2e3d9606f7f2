"""`verify --bound`: what any policy could reach, from Storm's belief exploration of the
model itself (no policy), beside this policy's value over the prior. For a maximum,
unfolding the belief MDP gives a lower bound (the value of a policy Storm found) and
the discretised belief MDP an upper bound; for a minimum the other way round. Only
unbounded reachability probabilities and expected rewards to a target apply, over the
model's state labels (`formats.labels`), not the action labels of the closed loop."""
from __future__ import annotations

import tempfile
from pathlib import Path

from . import storm

EXPLORED = 100_000  # beliefs unfolded at most
SECONDS = 60  # time for the unfolding
RESOLUTION = 3  # Freudenthal resolution of the discretisation


def pomdp(model):
    """The model as Storm's POMDP, through the DRN export."""
    sp = storm.stormpy()
    from ..formats import drn
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "model.drn"
        drn.write(model, path)
        opts = sp.io.DirectEncodingParserOptions()
        opts.build_choice_labeling = True
        return sp.build_model_from_drn(str(path), options=opts)


def bounds(model, chain, props, results) -> list[dict]:
    """Per property that applies: its direction, Storm's [lower, upper] over all policies,
    and this policy's value over the prior (from `results`)."""
    sp = storm.stormpy()
    import stormpy.pomdp as sp_pomdp
    m = None
    out = []
    prior = {r.prop: r.value for r in results if r.human is None}
    for text, where in props:
        f = storm.parse(text, where).get_raw_formula().clone()
        row = {"property": text, "policy": prior.get(text)}
        kind = f.is_probability_operator_formula or f.is_reward_operator_formula
        if not kind or not (f.subformula.is_eventually_formula or f.subformula.is_until_formula):
            out.append({**row, "note": "no bound: only P or R of an unbounded F or U has one"})
            continue
        if f.has_bound:
            f.remove_bound()
        if not f.has_optimality_type:
            f.set_optimality_type(sp.logic.OptimizationDirection.MAXIMIZE)
        maximum = "MAXIMIZE" in str(f.optimality_type)
        if m is None:
            m = pomdp(model)
        try:
            unf = sp_pomdp.verify_with_belief_unfolding(m, f, max_exploration_size=EXPLORED,
                                                        max_exploration_time=SECONDS)
            disc = sp_pomdp.verify_with_belief_discretization(m, f, RESOLUTION)
        except RuntimeError as e:  # a property Storm's belief exploration does not take: said, not fatal
            out.append({**row, "note": f"no bound: Storm: {storm.message(e)}"})
            continue
        lo, hi = (unf.value, disc.value) if maximum else (disc.value, unf.value)
        out.append({**row, "direction": "max" if maximum else "min", "lower": float(lo), "upper": float(hi),
                    "unfolding_complete": bool(unf.completed_exploration)})
    return out


def to_text(rows) -> str:
    lines = ["best any policy could do (Storm's belief exploration of the model, over the prior):"]
    for r in rows:
        here = "-" if r["policy"] is None else f"{r['policy']:.6g}"
        if "note" in r:
            lines.append(f"  {r['property']}: {r['note']}")
            continue
        lines.append(f"  {r['property']}: {r['direction']} over all policies in [{r['lower']:.6g}, {r['upper']:.6g}]"
                     f"; this policy {here}")
    return "\n".join(lines)
