"""Solving with either solver, written once: which one runs (`auto` takes APPL's
pomdpsol when it is found, else the embedded one), the checks on the options, the
model file APPL is given, and one summary of the outcome whichever ran.
`solve` takes a model file or configuration and writes the policy (the CLI's `solve`
is this, plus printing); `solve_model` solves a Model in memory (what a sweep's
point calls). Both choose through `pick`."""
from __future__ import annotations

import os
import tempfile
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from . import formats
from .errors import InputError, SolverError
from .formats import sniff
from .load import is_config, load_model

if TYPE_CHECKING:
    from .model import Model
    from .policy import Policy

SOLVERS = ("auto", "native", "appl")
MAX_TIMEOUT = 1e8  # seconds (three years): beyond, the clocks and timers that enforce it overflow


@dataclass
class Outcome:
    solver: str  # "appl" or "native"
    reason: str
    lower: float | None  # the bounds at the initial belief (None: APPL printed none)
    upper: float | None
    vectors: int | None = None
    seconds: float | None = None
    binary: str | None = None  # APPL's pomdpsol, when it ran
    policy: Policy | None = None  # solve_model's, in memory


@dataclass(frozen=True)
class SolveSettings:
    """How to solve, whichever solver runs (the CLI's options, a sweep's [solve] table)."""

    solver: str = "auto"  # auto | native | appl
    pomdpsol: str | None = None  # APPL's binary; else $MOMDP_POMDPSOL, then PATH
    precision: float = 1e-3  # the gap at the initial belief to stop at
    timeout: float | None = None  # CPU seconds
    seed: int = 0  # the embedded solver's
    memory: float | None = None  # MB, APPL's --memory


def check_options(precision: float, timeout: float | None) -> None:
    if not precision > 0:
        raise InputError(f"--precision {precision}: must be a positive number")
    if timeout is not None and not 0 < timeout <= MAX_TIMEOUT:
        raise InputError(f"--timeout {timeout:g}: must be a positive number of seconds, at most {MAX_TIMEOUT:g}")


def pick(solver: str, pomdpsol: str | None = None) -> str | None:
    """The pomdpsol binary to run, or None for the embedded solver."""
    if solver not in SOLVERS:
        raise InputError(f"solver {solver!r}: one of {', '.join(SOLVERS)}")
    if solver == "native":
        return None
    from momdp_gen.external import appl  # (after: the native solver's start-up skips its 10-20 ms)
    binary = appl.find_pomdpsol(pomdpsol)
    if binary is None and solver == "appl":
        raise SolverError(f"pomdpsol not found (give --pomdpsol PATH or a sweep's [solve] pomdpsol, "
                          f"set {appl.ENV}, or put it on PATH)")
    return binary


@contextmanager
def appl_model_path(model, variant=None, overrides=()):
    """A model path APPL can read: the file itself, or a temporary POMDPX of a
    configuration (removed afterwards)."""
    p = Path(str(model))
    if not is_config(model) and not (variant or overrides):
        if not p.is_file():
            raise InputError(f"{p}: no such file")
        if sniff.appl_reads_as_is(p):
            yield str(p)
            return
        # a BOM, CRLF or no XML declaration: APPL gets a copy it reads as what it is
    m = load_model(model, overrides, variant)
    fd, tmp = tempfile.mkstemp(suffix=".pomdpx")
    os.close(fd)
    try:
        formats.write_model(m, tmp, "pomdpx")
        yield tmp
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def solve(model, output, settings: SolveSettings = SolveSettings(), variant=None, overrides=(), progress=None,
          on_start=None, on_setup=None, notes=None) -> Outcome:
    """Solve `model` (a model file, a .toml configuration or `paper`) and write the policy
    to `output`, as `momdp-gen solve` does. APPL is given the user's file itself when it
    reads it as what it is. `progress` gets records with time, lower, upper, gap and
    alphas from either solver; `on_start(solver, binary)` is called once the solver is
    chosen, `on_setup(model, seconds)` once the native solver has loaded the model (from
    then on a stop signal still writes a policy), `notes(step, seconds)` as the native
    solver's set-up steps finish."""
    if not isinstance(model, (str, os.PathLike)):
        raise InputError(f"solve takes a model file, a .toml configuration or 'paper', not a "
                         f"{type(model).__name__}; a Model in memory is solve_model's")
    check_options(settings.precision, settings.timeout)
    if str(model) != "paper":  # a missing or unreadable file is said before a solver is named
        from .runtime.limits import check_input
        check_input(model)
    binary = pick(settings.solver, settings.pomdpsol)
    if binary:
        if on_start:
            on_start("appl", binary)
        with appl_model_path(model, variant, overrides) as path:
            return _appl(binary, path, output, settings, progress, str(model))
    from .formats.policy import appl as appl_policy
    if on_start:
        on_start("native", None)
    t0 = time.process_time()
    m = load_model(model, overrides, variant)
    if on_setup:
        on_setup(m, time.process_time() - t0)
    out = _native(m, settings, progress, notes)
    appl_policy.write(out.policy, output)
    return out


def solve_model(model: Model, settings: SolveSettings = SolveSettings(), progress=None) -> Outcome:
    """Solve a Model in memory with the solver `settings` choose; the outcome's `policy`
    is checked against the model whichever solver made it.

    Args:
        model: the model (a task's `build_model`, or `load_model` of a file).
        settings: the solver and its options.
        progress: called with the solvers' progress records, as for `solve`.

    Returns:
        An `Outcome` with `policy`, the bounds at the initial belief and the stop reason.
    """
    check_options(settings.precision, settings.timeout)
    binary = pick(settings.solver, settings.pomdpsol)
    if binary is None:
        return _native(model, settings, progress)
    from .formats.policy import appl as appl_policy
    with tempfile.TemporaryDirectory(prefix="momdp-solve-") as tmp:
        path, out = Path(tmp) / "model.pomdpx", Path(tmp) / "model.policy"
        formats.write_model(model, path, "pomdpx")
        res = _appl(binary, path, out, settings, progress, model.name)
        res.policy = appl_policy.read(out)
    res.policy.check_against(model, "pomdpsol's policy")
    if res.lower is None:
        raise SolverError("pomdpsol printed no bounds")
    res.vectors = len(res.policy.actions)
    return res


def _native(model: Model, settings: SolveSettings, progress=None, notes=None) -> Outcome:
    from . import sarsop
    res = sarsop.solve(model, settings.precision, settings.timeout, progress=progress, seed=settings.seed,
                       notes=notes)
    return Outcome("native", res.reason, res.lower, res.upper, len(res.policy.actions), res.seconds,
                   policy=res.policy)


def _appl(binary, path, output, settings: SolveSettings, progress, label: str) -> Outcome:
    from momdp_gen.external import appl
    run = appl.solve(binary, path, output, settings.precision, settings.timeout, memory=settings.memory,
                     on_row=progress, label=label)
    return Outcome("appl", run.reason or "finished", run.lower, run.upper, binary=binary)
