"""`momdp-gen verify`'s library side: the properties (arguments or a property file), the
human types, the closed loop, and the results."""
from __future__ import annotations

from pathlib import Path

from ..errors import MomdpError
from . import chain as ch, check, storm


def read_properties(args) -> list[tuple[str, str]]:
    """(property, where) from the arguments; an argument naming a file is a property file:
    one per line, `#` starting a comment."""
    from ..runtime.limits import check_input
    out = []
    for k, a in enumerate(args, 1):
        p = Path(a)
        if p.is_file():
            check_input(p)
            try:
                text = p.read_text(encoding="utf-8")
            except (OSError, UnicodeDecodeError) as e:
                raise MomdpError(f"{a}: cannot read: {getattr(e, 'strerror', None) or e}") from None
            for i, line in enumerate(text.splitlines(), 1):
                line = line.split("#", 1)[0].strip()
                if line:
                    out.append((line, f"{a}:{i}"))
        elif a.strip():
            out.append((a.strip(), f"property {k}"))
    if not out:
        raise MomdpError("no property to check (give PROPERTY arguments or a property file)")
    return out


def human_types(model, humans, over_prior: bool) -> dict:
    """Human type key (a hidden index, None for the prior) -> its description: every type
    of a task model by default, the ones `--human` names, the prior with `--over-prior`
    (the only choice for a model without a task)."""
    task = model.task
    if task is None:
        if humans:
            from ..online.simulate import task_of
            task_of(model, "--human", " (human types exist only there)")
        return {None: None}
    ys = []
    for h in humans:
        if "alpha" not in h or (task.n_c > 1 and "compliance" not in h):
            raise MomdpError("--human: give alpha=A" + (",compliance=C (this model has commands)"
                                                         if task.n_c > 1 else ""))
        try:
            ys.append(task.hidden_index(h["alpha"], h.get("compliance", 1.0)))
        except MomdpError as e:
            raise MomdpError(f"--human: {e}") from None
    if not humans and not over_prior:
        ys = list(range(task.n_y))
    out = {y: describe(task, y) for y in dict.fromkeys(ys)}
    if over_prior:
        out[None] = None
    return out


def describe(task, y: int) -> dict:
    d = {"alpha": float(task.alpha_of_y[y])}
    if task.n_c > 1:
        d["compliance"] = float(task.c_of_y[y])
    return d


def closed_loop(model, policy, types, max_depth: int):
    """The chain of `policy` on `model` for the types: a `.pg`'s controller as it is, else
    the policy graph to `max_depth`."""
    if policy.controller is not None:
        return ch.from_controller(model, policy.controller, types)
    from ..policygraph import graph as gr
    return ch.from_graph(model, gr.build(model, policy, max_depth=max_depth), types)


def verify(model, policy, props, types: dict, max_depth: int = 60, with_bound: bool = False):
    """(chain, results, bounds): every property at every type, in the order given, and
    with `with_bound` what any policy could reach (`bound`; the prior is added to the types)."""
    if with_bound:
        types = {**types, None: None}  # the bound is over the prior: the policy's value there beside it
    storm.stormpy()  # before any work: without stormpy, one line saying how to get it
    for text, where in props:
        storm.parse(text, where)  # every property parses before the closed loop is built
    chain = closed_loop(model, policy, types, max_depth)
    dtmc = storm.dtmc(chain)
    if ((chain.dst == chain.cut) & (chain.src != chain.cut)).any():  # how often runs leave what the controller covers
        v = storm.values(dtmc, storm.parse('P=? [F "cut"]', "cut").get_raw_formula(), "cut", chain.labels)
        chain.cut_probability = max(sum(w * v[s] for s, w in starts.items()) for starts in chain.starts.values())
    results = []
    for text, where in props:
        results += check.check(chain, dtmc, text, where, types)
    if not with_bound:
        return chain, results, None
    from . import bound
    return chain, results, bound.bounds(model, chain, props, results)
