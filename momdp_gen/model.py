"""The one internal model type: a factored MOMDP shared by every format, the solver,
the executor and the graph tools.

State s = (x, y): x is the joint fully observable part, y the joint hidden part.
Joint indices are mixed radix over variables in declaration order, last fastest
(APPL's convention), so a policy written by `pomdpsol` indexes the same way.
Transitions are sparse (COO per action) so that models of 10^6 states fit.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from .errors import ModelError

if TYPE_CHECKING:  # the task module builds models: imported for the annotation only
    from .tasks.base import Task


@dataclass(frozen=True)
class Var:
    """A discrete variable; `prev`/`curr` keep POMDPX's two slice names."""

    name: str
    values: tuple[str, ...]
    prev: str | None = None
    curr: str | None = None

    @property
    def size(self) -> int:
        return len(self.values)


def index_dtype(n: int):
    """The integer type of indices below n: int32 (half of int64's memory; a model past
    2^31 states would not fit in memory anyway), int64 beyond. Keys that combine two
    indices (a state and a next state) can pass 2^31: build them from int64 (`wide`)."""
    return np.int32 if n < 2 ** 31 else np.int64


def wide(a: np.ndarray) -> np.ndarray:
    """a as int64, for keys that combine indices (a copy only when a is narrower)."""
    return a.astype(np.int64, copy=False)


@dataclass
class Transition:
    """P(x2, y2 | x, y, a) for one action as sorted COO arrays: indices as `index_dtype`
    (int32 on any model that fits in memory: 24 bytes a non-zero, not 40), p float64."""

    x: np.ndarray
    y: np.ndarray
    x2: np.ndarray
    y2: np.ndarray
    p: np.ndarray

    @classmethod
    def from_arrays(cls, x, y, x2, y2, p, n_y: int, n_x: int) -> "Transition":
        """Sort by (x, y, x2, y2), sum duplicates and drop zeros."""
        p = np.asarray(p, dtype=np.float64)
        key = np.array(x, dtype=np.int64)  # ((x nY + y) nX + x2) nY + y2, in place: one int64 array
        for v, n in ((y, n_y), (x2, n_x), (y2, n_y)):
            key *= n
            v = np.asarray(v)
            key += v if v.dtype.kind == "i" else v.astype(np.int64)
        uniq, inv = unique_inverse(key)
        del key
        ps = np.bincount(inv, weights=p, minlength=len(uniq))
        keep = ps != 0.0
        uniq, ps = uniq[keep], ps[keep]
        dt = index_dtype(max(n_x, n_y))
        y2 = (uniq % n_y).astype(dt)
        rest = uniq // n_y
        del uniq
        x2 = (rest % n_x).astype(dt)
        rest //= n_x
        y = (rest % n_y).astype(dt)
        x = (rest // n_y).astype(dt)
        return cls(x, y, x2, y2, ps)


def unique_inverse(key: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """np.unique(key, return_inverse=True), without its sort when key is in order already
    (a reader's usual order, and a Transition's own)."""
    if len(key) and np.all(key[1:] >= key[:-1]):
        new = np.concatenate(([True], key[1:] != key[:-1]))
        return key[new], np.cumsum(new) - 1
    return np.unique(key, return_inverse=True)


def distinct(a: np.ndarray) -> np.ndarray:
    """np.unique(a) of a 1-D array, without loading numpy.ma as np.unique does (10 ms of
    a start-up)."""
    a = np.sort(a)
    return a[np.concatenate(([True], a[1:] != a[:-1]))] if len(a) else a


class SparseObs:
    """P(o | a, x', y') kept at its non-zeros: sorted keys ((a nX + x') nY + y') nO + o and
    their values, for a flat model whose states x observations table would not fit dense
    (a MOMDP exported flat has one observation per next x per observation, nearly all 0).
    Indexed as the dense (nA, nX, nY, nO) array is: `obs[a, x2, y2, o]` (arrays) gives the
    probabilities, `obs[a, x2, y2]` the rows (n, nO)."""

    def __init__(self, shape, key, p):
        self.shape = tuple(int(n) for n in shape)
        order = np.argsort(key, kind="stable")
        self.key, self.p = np.asarray(key, dtype=np.int64)[order], np.asarray(p, dtype=np.float64)[order]
        self.ndim = 4

    @property
    def nnz(self) -> int:
        return len(self.key)

    def rows(self) -> np.ndarray:
        """Each non-zero's row index (a nX + x') nY + y'."""
        return self.key // self.shape[3]

    def __getitem__(self, idx):
        n_a, n_x, n_y, n_o = self.shape
        a, x2, y2, *o = idx
        row = (np.asarray(a, dtype=np.int64) * n_x + x2) * n_y + y2
        if not o:  # whole rows, dense over the observations
            row = np.atleast_1d(row)
            out = np.zeros((len(row), n_o))
            lo, hi = np.searchsorted(self.key, row * n_o), np.searchsorted(self.key, (row + 1) * n_o)
            for k in np.flatnonzero(hi > lo):
                out[k, self.key[lo[k]:hi[k]] % n_o] = self.p[lo[k]:hi[k]]
            return out if np.ndim(idx[0]) or np.ndim(x2) or np.ndim(y2) else out[0]
        want = row * n_o + o[0]
        pos = np.minimum(np.searchsorted(self.key, want), max(len(self.key) - 1, 0))
        hit = self.key[pos] == want if len(self.key) else np.zeros(np.shape(want), dtype=bool)
        return np.where(hit, self.p[pos] if len(self.key) else 0.0, 0.0)

    def expand(self, a: int, x2: np.ndarray, y2: np.ndarray):
        """(i, o, q) for entries that reach (x2[i], y2[i]) under action a: each entry i with
        each observation o of positive probability q there, in entry order and o ascending
        within one. The non-zeros of T x O, in time and memory: never entries x observations
        (a flat model's 13,824 observations one by one took 49 s of its set-up)."""
        n_a, n_x, n_y, n_o = self.shape
        row = (a * n_x + np.asarray(x2, dtype=np.int64)) * n_y + np.asarray(y2, dtype=np.int64)
        lo = np.searchsorted(self.key, row * n_o)
        cnt = np.searchsorted(self.key, (row + 1) * n_o) - lo
        i = np.repeat(np.arange(len(row)), cnt)
        pos = np.arange(len(i)) + np.repeat(lo - (np.cumsum(cnt) - cnt), cnt)
        return i, self.key[pos] % n_o, self.p[pos]

    def dense(self) -> np.ndarray:
        out = np.zeros(int(np.prod(self.shape)))
        out[self.key] = self.p
        return out.reshape(self.shape)


OBSERVED_CHUNK = 1 << 22  # (entry, observation) cells at once when a dense table's rows are looked at
OBSERVED_COLUMNS = 64  # up to this many observations, a dense table is looked at column by column


def observed(obs, a: int, x2: np.ndarray, y2: np.ndarray):
    """(i, o, q) for entries that reach (x2[i], y2[i]) under action a: each entry i with each
    observation o of positive probability q there, grouped by o (ascending) and in entry
    order within one, from a dense table or a SparseObs, in bounded memory: the non-zeros
    of T x O, never entries x observations."""
    n_o = obs.shape[3]
    x2, y2 = np.asarray(x2, dtype=np.int64), np.asarray(y2, dtype=np.int64)
    if isinstance(obs, SparseObs) or n_o > OBSERVED_COLUMNS:
        if isinstance(obs, SparseObs):
            i, o, q = obs.expand(a, x2, y2)
        else:
            step = max(1, OBSERVED_CHUNK // n_o)
            parts = []
            for lo in range(0, len(x2), step):
                rows = obs[a, x2[lo:lo + step], y2[lo:lo + step]]  # (entries, nO)
                i, o = np.nonzero(rows)
                parts.append((i + lo, o, rows[i, o]))
            i, o, q = (np.concatenate(c) for c in zip(*parts)) if parts else (np.zeros(0, np.int64),) * 2 + (np.zeros(0),)
        order = np.argsort(o.astype(np.uint16) if n_o <= 1 << 16 else o, kind="stable")  # radix, for 16 bits
        return i[order], o[order], q[order]
    flat = obs[a].reshape(-1, n_o)
    row = x2 * obs.shape[2] + y2
    parts = []
    for o in range(n_o):  # column by column
        col = flat[row, o]
        i = np.flatnonzero(col)
        parts.append((i, np.full(len(i), o, dtype=np.int64), col[i]))
    return tuple(np.concatenate(c) for c in zip(*parts))


@dataclass
class Factors:
    """The transition kept factored, as a generated model has it, so the POMDPX writer can
    write one CondProb per variable: `x` is P(x' | a, x, y) as COO arrays (keys a, x, y,
    x2, p); `y` per hidden variable P(v' | a, v) as (nA, n, n) or P(v' | a, x, v) as
    (nA, nX, n, n). A POMDPX conversion keeps the file's observation and reward sections
    (`sections`), whose wildcards no table of ours holds. A generated model holds no `x`
    (None): its task makes it again when a writer asks (`x_of`), so a solve does not
    carry it (a quarter of the model's memory)."""

    x: dict[str, np.ndarray] | None
    y: list[np.ndarray]
    # a POMDPX's own <ObsFunction> and <RewardFunction> (bytes, each section), with a digest of
    # the obs and reward arrays they gave: written back as they were while the arrays still match
    sections: dict[str, list[bytes]] | None = None
    digest: bytes | None = None

    def x_of(self, model: "Model") -> dict[str, np.ndarray] | None:
        """`x`, or the one the model's task makes (the same arrays build_model had)."""
        if self.x is None and model.task is not None and model.x_vars:
            return model.task.x_factor()
        return self.x


def _digest(parts) -> bytes:
    import hashlib
    h = hashlib.blake2b(digest_size=16)
    for part in parts:
        h.update(part if isinstance(part, bytes) else np.ascontiguousarray(part).data)  # (a view: no copy)
    return h.digest()


def _obs_parts(obs) -> list:
    return [] if obs is None else [obs.key, obs.p] if isinstance(obs, SparseObs) else [obs]


def tables_digest(obs, reward) -> bytes:
    """What the POMDPX writer compares before it writes a file's own sections back."""
    return _digest([reward, *_obs_parts(obs)])


def model_digest(m: "Model") -> bytes:
    """Every name and table of a model: what the POMDPX writer compares before it writes a
    POMDPX's own sections back whole (`Model.meta["pomdpx"]`)."""
    shapes = [m.initial.shape, m.reward.shape, getattr(m.obs, "shape", None), [len(t.p) for t in m.transitions]]
    parts = [repr((m.x_vars, m.y_vars, m.action_vars, m.obs_vars, m.reward_names, shapes)).encode(),
             m.initial, m.reward, *_obs_parts(m.obs)]
    for t in m.transitions:
        parts += [t.x, t.y, t.x2, t.y2, t.p]
    return _digest(parts)


def joint_names(variables: tuple[Var, ...]) -> list[str]:
    """Names of joint values; a single variable keeps its own value names."""
    if not variables:
        return ["-"]
    names = [""]
    for k, v in enumerate(variables):
        sep = "" if k == 0 else "_"
        names = [n + sep + val for n in names for val in v.values]
    return names


@dataclass
class Model:
    """A factored MOMDP. Arrays:

    - initial (nX, nY): joint initial distribution over (x, y);
    - transitions[a]: Transition;
    - reward (nA, nX, nY): expected immediate reward R(x, y, a);
    - obs (nA, nX, nY, nO) or None: P(o | a, x', y'); None means no ObsVar; a SparseObs
      (indexed the same way) where a file's table is too large to hold dense.

    `task` is the task behind a generated model (the generator sets it, and so does
    `load_model` for a file momdp-gen wrote), else None; `description` a POMDPX file's
    <Description> text as read (None for other sources); `factors` the factored
    transition when the source had one. `meta` holds provenance only (`source`;
    `reset` when a .pomdp wrote rows as `T: a : s reset`, which its writer then keeps;
    `pomdpx`, a POMDPX's own sections with the `model_digest` they gave, which the POMDPX
    writer writes back whole while the model still matches).
    """

    x_vars: tuple[Var, ...]
    y_vars: tuple[Var, ...]
    action_vars: tuple[Var, ...]
    obs_vars: tuple[Var, ...]
    discount: float
    initial: np.ndarray
    transitions: list[Transition]
    reward: np.ndarray
    obs: np.ndarray | None = None
    name: str = "model"
    reward_names: tuple[str, ...] = ("reward",)
    task: Task | None = None
    description: str | None = None
    factors: Factors | None = None
    meta: dict = field(default_factory=dict)

    # --- sizes -----------------------------------------------------------
    @cached_property
    def n_x(self) -> int:
        return int(np.prod([v.size for v in self.x_vars])) if self.x_vars else 1

    @cached_property
    def n_y(self) -> int:
        return int(np.prod([v.size for v in self.y_vars])) if self.y_vars else 1

    @cached_property
    def n_a(self) -> int:
        return int(np.prod([v.size for v in self.action_vars]))

    @cached_property
    def n_o(self) -> int:
        return int(np.prod([v.size for v in self.obs_vars])) if self.obs_vars else 1

    @cached_property
    def x_names(self) -> list[str]:
        return joint_names(self.x_vars)

    @cached_property
    def y_names(self) -> list[str]:
        return joint_names(self.y_vars)

    @cached_property
    def action_names(self) -> list[str]:
        return joint_names(self.action_vars)

    @cached_property
    def obs_names(self) -> list[str]:
        return joint_names(self.obs_vars)

    @property
    def n_states(self) -> int:
        return self.n_x * self.n_y

    def x_factor(self) -> dict:
        """P(x' | a, x, y) summed out of the joint transition, as COO arrays (a, x, y, x2, p):
        the factored x transition that the POMDPX writer and reader keep."""
        parts = {k: [] for k in ("a", "x", "y", "x2", "p")}
        for a, t in enumerate(self.transitions):
            key = (wide(t.x) * self.n_y + t.y) * self.n_x + t.x2
            uniq, inv = unique_inverse(key)  # sorted already, as a Transition is
            p = np.bincount(inv, weights=t.p)
            parts["a"].append(np.full(len(uniq), a))
            parts["x2"].append(uniq % self.n_x)
            parts["y"].append((uniq // self.n_x) % self.n_y)
            parts["x"].append(uniq // self.n_x // self.n_y)
            parts["p"].append(p)
        return {k: np.concatenate(parts.pop(k)) for k in list(parts)}  # each part freed once joined

    def terminal_states(self) -> set[int]:
        """Observable states where an episode is over, the one definition the executor's
        users share: the task's (the table's goals and `done`) when the model has one;
        else an x that every action keeps, whatever y (an absorbing exit); none in a
        model without observable states."""
        if self.task is not None:
            return {x for x in range(self.n_x) if self.task.is_terminal(x)}
        if not self.x_vars:
            return set()
        stay = None
        for t in self.transitions:
            leaves = np.unique(t.x[(t.x2 != t.x) & (t.p > 0)])
            here = set(range(self.n_x)) - set(leaves.tolist())
            stay = here if stay is None else stay & here
        return stay or set()

    def has_absorbing_state(self) -> bool:
        """Whether some state (x, y) stays put under every action: a goal, an exit. Without
        one (Tiger, say) no policy-graph node can reach a terminal state, and the audit's
        check of that says nothing."""
        if self.task is not None:
            return True
        stay = None
        for t in self.transitions:
            here = (t.x == t.x2) & (t.y == t.y2) & (t.p > 1 - 1e-9)
            keys = np.unique(t.x[here] * self.n_y + t.y[here])
            stay = keys if stay is None else np.intersect1d(stay, keys)
        return stay is not None and len(stay) > 0

    def hidden_marginals(self, belief: np.ndarray) -> dict[str, np.ndarray]:
        """Belief over joint Y -> one marginal per hidden variable."""
        shape = tuple(v.size for v in self.y_vars) or (1,)
        b = np.asarray(belief).reshape(shape)
        out = {}
        for k, v in enumerate(self.y_vars):
            axes = tuple(i for i in range(len(shape)) if i != k)
            out[v.name] = b.sum(axis=axes)
        return out

    # --- checks ----------------------------------------------------------
    def check(self, tol: float = 1e-5) -> None:
        """Raise ModelError when a distribution does not sum to 1 within tol (the readers
        have checked a file's rows with its format's tolerance, naming lines). Discount 1
        is a valid model (a finite horizon); the solvers refuse it (`check_solvable`)."""
        where = self.meta.get("source", self.name)  # the readers name lines; this names the file
        if not 0.0 <= self.discount <= 1.0:
            raise ModelError(f"{where}: discount {self.discount} must be in [0, 1]")
        if abs(self.initial.sum() - 1.0) > tol:
            raise ModelError(f"{where}: initial belief sums to {self.initial.sum():.9g}, not 1")
        for a, t in enumerate(self.transitions):
            if np.any(t.p < 0):
                raise ModelError(f"{where}: action {self.action_names[a]}: negative transition probability")
            rows = np.zeros(self.n_states)
            np.add.at(rows, t.x * self.n_y + t.y, t.p)
            bad = np.flatnonzero(np.abs(rows - 1.0) > tol)
            if len(bad):
                s = int(bad[0])
                raise ModelError(
                    f"{where}: action {self.action_names[a]}, state "
                    f"({self.x_names[s // self.n_y]}, {self.y_names[s % self.n_y]}): "
                    f"transition row sums to {rows[s]:.9g}, not 1")
        if isinstance(self.obs, SparseObs):
            if np.any(self.obs.p < 0):
                raise ModelError(f"{where}: negative observation probability")
            sums = np.bincount(self.obs.rows(), weights=self.obs.p,
                               minlength=int(np.prod(self.obs.shape[:3]))).reshape(self.obs.shape[:3])
        elif self.obs is not None:
            if np.any(self.obs < 0):
                raise ModelError(f"{where}: negative observation probability")
            sums = self.obs.sum(axis=3)
        if self.obs is not None:
            bad = np.argwhere(np.abs(sums - 1.0) > tol)
            if len(bad):
                a, x, y = (int(v) for v in bad[0])
                raise ModelError(
                    f"{where}: action {self.action_names[a]}, state ({self.x_names[x]}, {self.y_names[y]}): "
                    f"observation row sums to {sums[a, x, y]:.9g}, not 1")

    def check_solvable(self, solver: str) -> None:
        """SARSOP (APPL's and ours) needs a discount below 1: refuse before any work."""
        if not self.discount < 1.0:
            raise ModelError(f"{self.meta.get('source', self.name)}: discount {self.discount:g}: {solver} "
                             "needs a discount below 1 (a discount of 1 is a finite-horizon problem, "
                             "which pomdp-solve solves with -horizon N)")
