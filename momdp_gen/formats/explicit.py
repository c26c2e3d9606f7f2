"""The state space the PRISM and DRN exports share: the model's (x, y), or for a model
whose observation depends on the action and the next state, (x, y, o) with o the last
observation (the standard augmentation: Storm's observations are the state's own), and
a first state `start` that draws the initial belief when it spreads over several
states (Storm's POMDPs start in one state). Only states reachable from the initial
belief are kept, in a fixed order, so a file is the same for the same model."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NO_OBS = -1  # o of a state no observation has led to yet (the initial states)


@dataclass
class Space:
    """Reachable states as (x, y, o) rows (o = NO_OBS, or always 0 without observations),
    `start`: whether row 0 is the extra first state (x = y = o = -1)."""

    x: np.ndarray
    y: np.ndarray
    o: np.ndarray
    start: bool

    def __len__(self) -> int:
        return len(self.x)


def branches(model, a: int):
    """(s, s2, o2, p) of every successor under action a, s = x * nY + y; o2 = 0 without
    observations."""
    t = model.transitions[a]
    s, s2 = t.x * model.n_y + t.y, t.x2 * model.n_y + t.y2
    if model.obs is None:
        return s, s2, np.zeros(len(s), dtype=np.int64), t.p
    o = model.obs[a, t.x2, t.y2]
    i, k = np.nonzero(o)
    return s[i], s2[i], k.astype(np.int64), t.p[i] * o[i, k]


def space(model) -> Space:
    """The reachable (x, y, o) from the initial belief, in (x, y, o) order after `start`."""
    n = model.n_states
    init = np.flatnonzero(model.initial.ravel() > 0)
    with_obs = model.obs is not None
    parts = [branches(model, a) for a in range(model.n_a)]
    src = np.concatenate([p[0] for p in parts])
    dst = np.concatenate([p[1] for p in parts])
    obs = np.concatenate([p[2] for p in parts])
    seen = np.zeros(n, dtype=bool)
    seen[init] = True
    while True:  # flat states reachable: the transitions never depend on o
        new = np.unique(dst[seen[src]])
        new = new[~seen[new]]
        if not len(new):
            break
        seen[new] = True
    live = seen[src]
    keys = np.unique(dst[live] * (model.n_o + 1) + (obs[live] if with_obs else 0))
    s0 = init * (model.n_o + 1) + (model.n_o if with_obs else 0)  # o = n_o stands for NO_OBS here
    keys = np.union1d(keys, s0)
    s, o = keys // (model.n_o + 1), keys % (model.n_o + 1)
    o = np.where(o == model.n_o, NO_OBS, o) if with_obs else o
    start = len(init) > 1
    x, y = s // model.n_y, s % model.n_y
    if start:
        x, y, o = (np.concatenate(([-1], v)) for v in (x, y, o))
    return Space(x.astype(np.int64), y.astype(np.int64), o.astype(np.int64), start)


def observation_classes(model, sp: Space) -> np.ndarray:
    """Per state its observation number: what the agent sees there (x, and the last o),
    numbered in order of (x, o), the start first."""
    key = (sp.x + 1) * (model.n_o + 2) + (sp.o + 1)
    _, cls = np.unique(key, return_inverse=True)
    return cls
