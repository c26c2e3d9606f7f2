"""The solve loop: sample; back up; prune, until the gap at the initial belief is below
the precision, at the timeout, or on Ctrl-C; progress as records."""
from __future__ import annotations

import math
import random
import time
from dataclasses import dataclass

import numpy as np

from ..model import Model
from ..policy import Policy
from ..runtime.signals import StopRequest, stop_requests
from .backup import backup, backup_path, backup_roots
from .bins import Bins
from .bounds import initial_bounds
from .params import Params
from .prune import SlotsByX, prune
from .sample import root_bounds, sample
from .tree import Tree

REACHED, TIMEOUT = "target precision reached", "Preset timeout reached"  # and "interrupted (SIGTERM)", ...


@dataclass(frozen=True)
class Progress:
    """One progress record: what APPL prints as a row of its table, as numbers."""

    time: float  # CPU seconds since the solve began
    trials: int
    backups: int
    lower: float  # the bounds at the initial belief
    upper: float
    alphas: int  # vectors in the lower bound
    beliefs: int  # nodes of the belief tree
    final: bool = False  # the record after the last prune

    @property
    def gap(self) -> float:
        return self.upper - self.lower


@dataclass
class Result:
    policy: Policy
    lower: float
    upper: float
    reason: str
    seconds: float
    trials: int
    backups: int


class Sarsop:
    """The solver's state: the belief tree and the two bounds, and the counts. `progress`
    is called with a Progress record at the start, every Params.progress_every backups
    and at the end."""

    def __init__(self, model: Model, precision: float = 1e-3, timeout: float | None = None,
                 progress=None, seed: int = 0, max_depth: int = Params.max_depth, params: Params | None = None,
                 notes=None):
        model.check_solvable("the embedded SARSOP solver")
        self.m = model
        self.params = params or Params(precision=precision, timeout=timeout, seed=seed, max_depth=max_depth)
        self.progress = progress
        self.notes = notes  # notes(what, seconds): set-up's steps as they end, before the first record
        self.rng = random.Random(self.params.seed)  # Python's: numpy.random costs 10 ms of start-up
        self.tree: Tree | None = None
        self.lower = self.upper = None
        self.trials = self.backups = 0
        self.stop = StopRequest()  # set by SIGINT / SIGTERM while solve() runs
        self.t0 = time.process_time()

    def start(self) -> None:
        """The initial bounds and the roots of the tree."""
        self.lower, self.upper = initial_bounds(self.m, self.params, self.halted, self.note)
        self.tree = Tree(self.m)
        self.by_x = SlotsByX(self.tree)
        self.bins = Bins([ps.corner for ps in self.upper.at])

    def note(self, what: str) -> None:
        if self.notes is not None:
            self.notes(what, time.process_time() - self.t0)

    def bounds(self) -> tuple[float, float]:
        """The lower and upper bound at the initial belief."""
        return root_bounds(self.tree, self.lower, self.upper)

    def trial(self) -> None:
        """One SARSOP trial: a sample path from the initial belief, backed up. A signal or
        the timeout cuts the descent and the backups short (each backup is valid alone):
        a trial on a slow model can take seconds."""
        p = self.params
        self.tree.forget_recent()
        path = sample(self.tree, self.lower, self.upper, self.bins, p.trial_improvement, p.max_depth, self.rng,
                      self.trials, self.halted, self.arrive)
        self.backups += backup_path(self.tree, self.lower, self.upper, path,
                                    self.halted, self.prune)
        self.backups += backup_roots(self.tree, self.lower, self.upper, path[0], self.halted)
        self.prune()
        self.trials += 1

    def prune(self, final: bool = False) -> None:
        """Prune the sets at x that have grown enough since their last prune (prune.py):
        checked after every backup, it costs nothing until one has."""
        if final or self.lower.due or self.upper.due:
            prune(self.tree, self.lower, self.upper, self.params, final, self.by_x)

    def arrive(self, n) -> None:
        """A trial's descent came back to n: back it up first (sample.py)."""
        backup(self.tree, self.lower, self.upper, n)
        self.backups += 1
        self.prune()

    def halted(self) -> str | None:
        """Why to stop now, if at all: a signal, or the timeout (which covers set-up)."""
        if self.stop:
            return f"interrupted ({self.stop.name})"
        if self.params.timeout is not None and time.process_time() - self.t0 >= self.params.timeout:
            return TIMEOUT
        return None

    def stalled(self, lb: float, ub: float, best_gap: float, since: int) -> str | None:
        """Why to stop at floating point's limit, if the gap is there (Params.stall_*)."""
        p = self.params
        scale = max(abs(lb), abs(ub))
        if self.trials - since < p.stall_trials or best_gap > p.stall_relative * scale:
            return None
        return (f"the gap stopped at {ub - lb:.3g}: floating point cannot narrow it further at values of "
                f"{scale:.3g} (the precision {p.precision:g} is below what they allow; ask for {ub - lb:.2g} or more)")

    def solve(self) -> Result:
        """SIGINT or SIGTERM ends the solve within a step of the trial under way (during
        set-up, at the next iteration of the bounds), as APPL does on Ctrl-C, and the policy so far
        is still returned; a second signal aborts (signals.py)."""
        from threadpoolctl import threadpool_limits

        # one BLAS thread: the products here are small, and a second thread spinning on
        # them doubled the CPU time (which the timeout counts, as APPL's does)
        with stop_requests() as self.stop, threadpool_limits(1, "blas"):
            return self._solve()

    def _solve(self) -> Result:
        self.t0 = t0 = time.process_time()
        p = self.params
        self.start()
        lb, ub = self.bounds()
        self.report(t0, lb, ub)
        last_report = 0
        reason = REACHED
        best_gap, since = ub - lb, 0
        while ub - lb > p.precision:
            halt = self.halted() or self.stalled(lb, ub, best_gap, since)
            if halt:
                reason = halt
                break
            if ub - lb < best_gap:
                best_gap, since = ub - lb, self.trials
            self.trial()
            lb, ub = self.bounds()
            if self.backups - last_report >= p.progress_every:
                last_report = self.backups
                self.report(t0, lb, ub)
        self.prune(final=True)
        lb, ub = self.bounds()
        elapsed = time.process_time() - t0
        self.report(t0, lb, ub, final=True)
        return Result(self.policy(), lb, ub, reason, elapsed, self.trials, self.backups)

    def report(self, t0: float, lb: float, ub: float, final: bool = False) -> None:
        if self.progress is not None:
            self.progress(Progress(time.process_time() - t0, self.trials, self.backups, lb, ub,
                                   self.lower.count(), len(self.tree.nodes), final))

    def policy(self) -> Policy:
        """The lower bound's vectors as a policy (APPL's format: per vector its action and x)."""
        sets = self.lower.at
        vecs = np.vstack([vs.vectors for vs in sets])
        acts = np.concatenate([vs.actions for vs in sets])
        xs = np.concatenate([np.full(len(vs.vectors), x) for x, vs in enumerate(sets)])
        return Policy(vecs, acts, xs, self.m.n_x, self.m.name)


def solve(model: Model, precision: float = 1e-3, timeout: float | None = None,
          progress=None, seed: int = 0, params: Params | None = None, notes=None) -> Result:
    """Solve a model: `progress` receives Progress records, `notes(what, seconds)` the
    steps of set-up; `params` overrides the others. A model whose value bound overflows
    is refused; a result that is not finite is an error, never a policy."""
    from ..errors import SolverError
    from ..runtime.limits import check_value_bound
    check_value_bound(model.meta.get("source", model.name), model.reward, model.discount)
    res = Sarsop(model, precision, timeout, progress, seed, params=params, notes=notes).solve()
    if not (math.isfinite(res.lower) and math.isfinite(res.upper) and np.isfinite(res.policy.vectors).all()):
        raise SolverError(f"{model.name}: the solver's bounds are not finite ({res.lower}, {res.upper})")
    return res
