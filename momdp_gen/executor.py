"""Online policy execution: hold (x, belief over Y), choose the action, update the
belief by the MOMDP update b'(y') = eta * sum_y T(x, y, a, x', y') O(a, x', y', o) b(y)
(the paper's equations with adaptability, compliance and the state-conveying
transition are this formula on the table-carrying model)."""
from __future__ import annotations

import numpy as np

from .model import Model
from .policy import Policy
from .sarsop import Dynamics


class Executor:
    def __init__(self, model: Model, policy: Policy, lookahead: bool = False, dyn: Dynamics | None = None):
        """`dyn`: the model's successor branches, when the caller already has them."""
        policy.check_against(model)
        self.m, self.policy, self.lookahead = model, policy, lookahead
        self.ctrl = policy.controller  # a finite-state controller (a .pg) chooses by its node
        self.dyn = dyn or Dynamics(model)
        self.reset()

    def reset(self, x: int | None = None, belief=None):
        """Start from the model's initial belief (its most likely x), or from the given pair."""
        px = self.m.initial.sum(axis=1)
        self.x = int(np.argmax(px)) if x is None else int(x)
        if not 0 <= self.x < self.m.n_x:
            raise ValueError(f"x {x} out of range (the model has {self.m.n_x} observable states)")
        if belief is None:
            row = self.m.initial[self.x]
            belief = row / row.sum() if row.sum() > 0 else np.full(self.m.n_y, 1.0 / self.m.n_y)
        b = np.asarray(belief, dtype=float)
        if b.shape != (self.m.n_y,) or not np.isfinite(b).all() or (b < 0).any() or abs(b.sum() - 1) > 1e-6:
            raise ValueError(f"belief must be {self.m.n_y} non-negative numbers that sum to 1")
        self.b = b.copy()
        self.last_action = None
        self.surprise = False
        if self.ctrl is not None:
            self.node = self.ctrl.start if x is None and belief is None else self.ctrl.reenter(self.m, self.x, self.b)
        else:
            self.node = None
        self.reentered = 0  # times a controller had no successor for what was seen

    def act(self) -> int:
        if self.lookahead:
            a = self._lookahead()
        elif self.node is not None:
            a = int(self.ctrl.actions[self.node])
        else:
            a = self.policy.action(self.x, self.b)
        self.last_action = a
        return a

    def _lookahead(self) -> int:
        """One-step lookahead on the policy's value, as APPL's simulator does."""
        best, best_a = -np.inf, 0
        for a in range(self.m.n_a):
            q = float(self.m.reward[a, self.x] @ self.b)
            for br in self.dyn.branches(a, self.x):
                bu = br.forward(self.b)
                p = bu.sum()
                if p > 0:
                    q += self.m.discount * p * self.policy.value(br.x2, bu / p)
            if q > best + 1e-12:
                best, best_a = q, a
        return best_a

    def observe(self, next_x: int, obs: int = 0, action: int | None = None) -> float:
        """Update with the next x (and observation); returns its probability.

        A zero-probability observation leaves the belief unchanged, sets
        `surprise`, and moves x so that execution can go on."""
        a = self.last_action if action is None else action
        if a is None:
            raise ValueError("observe() before act(): no action to update with")
        if not 0 <= next_x < self.m.n_x:
            raise ValueError(f"next_x {next_x} out of range (the model has {self.m.n_x} observable states)")
        if not 0 <= obs < self.m.n_o:
            raise ValueError(f"obs {obs} out of range (the model has {self.m.n_o} observations)")
        bu = None
        for br in self.dyn.branches(a, self.x):
            if br.x2 == next_x and br.o == obs:
                bu = br.forward(self.b)
                break
        p = 0.0 if bu is None else float(bu.sum())
        self.surprise = p <= 0
        if not self.surprise:
            self.b = bu / p
        self.node = self.next_node(self.node, int(next_x), obs, self.b)
        self.x = int(next_x)
        return p

    def next_node(self, node, next_x: int, obs: int, belief):
        """A controller's node after (next x, observation); None without a controller."""
        if node is None:
            return None
        nxt = int(self.ctrl.succ[node, next_x * self.m.n_o + obs])
        if nxt < 0:
            self.reentered += 1
            nxt = self.ctrl.reenter(self.m, next_x, belief)
        return nxt
