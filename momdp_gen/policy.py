"""A solved policy as alpha vectors grouped by observable state (APPL's form), the type
both solvers return and the executor and the graph tools use. Its file, APPL's
`.policy`, is `formats.policy.appl`'s."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import InputError, ParseError, PolicyError


@dataclass
class Policy:
    """Alpha vectors: `vectors` (N, nY), `actions` (N,), `obs_values` (N,) = the x index.
    `support` (N, nY), for ZMDP's planes: a vector is a candidate only at beliefs whose
    support lies within its entries (None: every vector everywhere, as APPL's).
    `controller`, for pomdp-solve's `.pg`: the actions come from it (an `fsc.Controller`),
    the vectors bound its value."""

    vectors: np.ndarray
    actions: np.ndarray
    obs_values: np.ndarray
    n_x: int
    model_name: str = "model"
    support: np.ndarray | None = None
    controller: object | None = None

    def __post_init__(self):
        order = np.argsort(self.obs_values, kind="stable")
        if self.support is not None:
            self.support = np.asarray(self.support, dtype=bool)[order]
        self.vectors = np.ascontiguousarray(self.vectors[order], dtype=np.float64)
        self.actions = np.asarray(self.actions, dtype=np.int64)[order]
        self.obs_values = np.asarray(self.obs_values, dtype=np.int64)[order]
        self._bounds = np.searchsorted(self.obs_values, np.arange(self.n_x + 1))

    @property
    def n_y(self) -> int:
        return self.vectors.shape[1]

    def pool(self, x: int) -> slice:
        return slice(int(self._bounds[x]), int(self._bounds[x + 1]))

    def best(self, x: int, belief) -> tuple[int, float]:
        """(vector index, value) of the best vector at x; first strict maximum wins."""
        sl = self.pool(x)
        if sl.start == sl.stop:
            raise InputError(f"the policy has no vector for observable state {x}")
        belief = np.asarray(belief)
        vals = self.vectors[sl] @ belief
        if self.support is not None:
            outside = (self.support[sl] == 0) & (belief > 0)
            vals = np.where(outside.any(axis=1), -np.inf, vals)
            if not np.isfinite(vals).any():
                raise PolicyError(f"{self.model_name}: no plane of the policy applies at a belief it reaches "
                                  f"(observable state {x}): its planes cover no belief with this support")
        k = int(np.argmax(vals))
        return sl.start + k, float(vals[k])

    def best_many(self, x: int, beliefs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`best` for each row of beliefs (k, nY) at x, in one product: (vector indices, values)."""
        sl = self.pool(x)
        if sl.start == sl.stop:
            raise InputError(f"the policy has no vector for observable state {x}")
        vals = beliefs @ self.vectors[sl].T
        if self.support is not None:
            outside = (beliefs > 0).astype(np.float64) @ (~self.support[sl]).T.astype(np.float64) > 0
            vals = np.where(outside, -np.inf, vals)
            if not np.isfinite(vals).any(axis=1).all():
                raise PolicyError(f"{self.model_name}: no plane of the policy applies at a belief it reaches "
                                  f"(observable state {x}): its planes cover no belief with this support")
        k = np.argmax(vals, axis=1)
        return sl.start + k, vals[np.arange(len(k)), k]

    def action(self, x: int, belief) -> int:
        return int(self.actions[self.best(x, belief)[0]])

    def value(self, x: int, belief) -> float:
        return self.best(x, belief)[1]

    def check_against(self, model, path="policy") -> None:
        """Raise ParseError when the policy cannot belong to the model."""
        if self.n_y != model.n_y:
            raise ParseError(path, None, f"vectorLength {self.n_y} but the model has {model.n_y} hidden states")
        if self.n_x != model.n_x:
            raise ParseError(path, None, f"numObsValue {self.n_x} but the model has {model.n_x} observable states")
        if len(self.actions) and (self.actions.max() >= model.n_a or self.actions.min() < 0):
            raise ParseError(path, None, f"action {int(self.actions.max())} out of range (the model has {model.n_a})")
