"""The solver's parameters, each with why it has the value it has."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Params:
    precision: float = 1e-3
    """Stop when the gap at the initial belief is below this (APPL's `--precision`)."""
    timeout: float | None = None
    """Seconds of CPU time (process time, as APPL counts it), or None for no limit."""
    seed: int = 0
    """Breaks ties between children of equal excess gap, so a run is reproducible."""
    max_depth: int = 100_000
    """The deepest a trial goes, a guard only (APPL has none): a node the trial comes back
    to is backed up as it arrives, so on a cycle the gap closes and the target, which
    grows as discount^-depth, is met. On aloha-10max (discount 0.999) trials are about 700 deep,
    as APPL's are (1,400 backups each), most of them round one belief that is its own
    successor: those repeated backups are value iteration there, what raises the bounds."""
    trial_improvement: float = 0.5
    """A trial's target is this fraction of the current gap at its root, not the final
    precision (APPL's default): deep trials toward a tiny target waste backups early."""
    vectors_regrow_add: int = 10
    vectors_regrow_factor: float = 1.5
    """After a prune at x, the next waits until the vectors at x number
    max(kept + add, kept * factor): a prune voids every cached lower bound at x, so it
    must pay for itself."""
    points_regrow_add: int = 50
    points_regrow_factor: float = 1.5
    """The same for the upper bound's points: their prune is quadratic in the points, and
    the cached upper bounds survive it, so it can wait for more."""
    init_tol_fraction: float = 0.25
    """The blind-policy and MDP iterations that start the bounds stop when an iterate moves
    by less than this fraction of precision * (1 - discount): each iterate is a valid bound,
    so stopping early only loosens it."""
    fib_budget: float = 2e8
    """The fast informed bound's iterations are capped at this many multiply-adds (every
    iterate is valid): on large flat models a full run would cost more than the search."""
    stall_trials: int = 1000
    stall_relative: float = 1e-9
    """A gap within stall_relative of the values' magnitude that has not narrowed in
    stall_trials trials is floating point's limit, not the search's: with rewards of 1e10
    to 1e12 the gap stalled one step above a precision of 1e-3 and, without --timeout,
    the solve never ended. It stops there, saying so. (At the paper's values, 10, that
    gap is 1e-8, far below any precision asked.)"""
    progress_every: int = 50
    """Backups between two progress records (APPL prints a row about as often)."""
