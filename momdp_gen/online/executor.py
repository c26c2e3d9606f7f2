"""Online policy execution: hold (x, belief over Y), choose the action, update the
belief by the MOMDP update of `belief` (the paper's equations with adaptability,
compliance and the state-conveying transition are that formula on the
table-carrying model)."""
from __future__ import annotations

import numpy as np

from ..belief import Dynamics, roots
from ..errors import InputError
from ..model import Model
from ..policy import Policy


class Executor:
    """The robot's side of an episode: (x, belief over the hidden values), the action the
    policy takes there, and the belief update after each observed next x (and o).

    Args:
        model: the model the policy was solved for.
        policy: the solved policy (any solver's, see `read_policy`); a pomdp-solve `.pg`
            is followed node by node through its controller.
        lookahead: choose by a one-step lookahead on the vectors instead of the argmax.
        dyn: the model's belief dynamics, when the caller already has them.

    `act()` returns the action's index, `observe(next_x, obs)` the probability of what was
    seen; `x`, `b` (the belief), `surprise` and `reset(x, belief)` are the state.
    """

    def __init__(self, model: Model, policy: Policy, lookahead: bool = False, dyn: Dynamics | None = None):
        policy.check_against(model)
        self.m, self.policy, self.lookahead = model, policy, lookahead
        self.controller = policy.controller  # a finite-state controller (a .pg) chooses by its node
        self.dyn = dyn or Dynamics(model)
        self.starts = roots(model)
        self.reset()

    def reset(self, x: int | None = None, belief=None):
        """Start from the model's initial belief at its most likely x (the first of equals),
        or at the given x (its belief there; uniform where the initial belief has none),
        or from the given pair."""
        starts = self.starts
        if x is None:
            x = max(starts, key=lambda r: r[0])[1]  # max keeps the first of equals
        if not 0 <= int(x) < self.m.n_x:
            raise InputError(f"x {x} out of range (the model has {self.m.n_x} observable states)")
        self.x = int(x)
        if belief is None:
            belief = next((b for _, x0, b in starts if x0 == self.x), np.full(self.m.n_y, 1.0 / self.m.n_y))
        b = np.asarray(belief, dtype=float)
        if b.shape != (self.m.n_y,) or not np.isfinite(b).all() or (b < 0).any() or abs(b.sum() - 1) > 1e-6:
            raise InputError(f"belief must be {self.m.n_y} non-negative numbers that sum to 1")
        self.b = b.copy()
        self.last_action = None
        self.surprise = False
        if self.controller is not None:
            self.node = self.controller.start if x is None and belief is None else self.controller.reenter(self.m, self.x, self.b)
        else:
            self.node = None
        self.reentered = 0  # times a controller had no successor for what was seen

    def act(self) -> int:
        a = self.choose(self.x, self.b, self.node)
        self.last_action = a
        return a

    def choose(self, x: int, b: np.ndarray, node=None) -> int:
        """The policy's action at (x, b), without changing the executor's state; a
        controller's node (a .pg's), when given, chooses instead of the vectors."""
        if self.lookahead:
            return self._lookahead(x, b)
        if node is not None:
            return int(self.controller.actions[node])
        return self.policy.action(x, b)

    def _lookahead(self, x: int, b: np.ndarray) -> int:
        """One-step lookahead on the policy's value, as APPL's simulator does."""
        best, best_a = -np.inf, 0
        for a in range(self.m.n_a):
            q = float(self.m.reward[a, x] @ b)
            for s in self.dyn.successors(x, b, a):
                q += self.m.discount * s.p * self.policy.value(s.x2, s.b)
            if q > best + 1e-12:
                best, best_a = q, a
        return best_a

    def observe(self, next_x: int, obs: int = 0, action: int | None = None) -> float:
        """Update with the next x (and observation); returns its probability.

        A zero-probability observation leaves the belief unchanged, sets
        `surprise`, and moves x so that execution can go on."""
        a = self.last_action if action is None else action
        if a is None:
            raise InputError("observe() before act(): no action to update with")
        if not 0 <= next_x < self.m.n_x:
            raise InputError(f"next_x {next_x} out of range (the model has {self.m.n_x} observable states)")
        if not 0 <= obs < self.m.n_o:
            raise InputError(f"obs {obs} out of range (the model has {self.m.n_o} observations)")
        p, b2 = self.dyn.update(self.x, self.b, a, next_x, obs)
        self.surprise = b2 is None
        if not self.surprise:
            self.b = b2
        self.node = self.next_node(self.node, int(next_x), obs, self.b)
        self.x = int(next_x)
        return p

    def next_node(self, node, next_x: int, obs: int, belief):
        """A controller's node after (next x, observation); None without a controller."""
        if node is None:
            return None
        nxt = int(self.controller.succ[node, next_x * self.m.n_o + obs])
        if nxt < 0:
            self.reentered += 1
            nxt = self.controller.reenter(self.m, next_x, belief)
        return nxt
