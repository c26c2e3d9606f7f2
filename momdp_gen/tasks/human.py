"""MODEL.md's human model as pure functions, over n modes (TASKS.md): the majority of a
history, the move distribution P(mode | h, r, B) for each alpha and compliance, a
draw from it, and the hidden levels' names. `base.Task` applies them to its states."""
from __future__ import annotations

from collections import Counter

import numpy as np

from .spec import NONE


def majority(seq) -> str | None:
    """Most frequent non-`none` mode; a tie goes to the most recent tied entry."""
    entries = [m for m in seq if m != NONE]
    if not entries:
        return None
    counts = Counter(entries)
    top = max(counts.values())
    return next(m for m in reversed(entries) if counts[m] == top)


def level_name(prefix: str, level: float) -> str:
    """`a0_25` for alpha = 0.25: a token valid in POMDPX and Cassandra files."""
    return prefix + f"{level:g}".replace(".", "_").replace("-", "m")


def human_model(h, r, b: int, modes, p_start, alpha, c, noise: float) -> np.ndarray:
    """MODEL.md's human model, over n modes (TASKS.md): P(mode | h, r, B) for each alpha
    and c (arrays of one shape), as (n_modes, *shape).
    1. first step (h all `none`): p_start;
    2. B = 1: the commanded mode (r's newest entry) with probability c, else maj(h);
    3. maj(r) undefined or equal to maj(h): maj(h);
    4. else maj(r) with probability alpha, maj(h) with 1 - alpha;
    5. noise mixes the result with the uniform distribution."""
    n = len(modes)
    alpha = np.asarray(alpha, dtype=float)
    p = np.zeros((n,) + alpha.shape)
    if all(m == NONE for m in h):
        p[:] = np.reshape(p_start, (n,) + (1,) * alpha.ndim)
    else:
        m_h = majority(h)
        if b == 1:
            m_o, weight = r[-1], np.asarray(c, dtype=float)
        else:
            m_o, weight = majority(r), alpha
        i_h = modes.index(m_h)
        if m_o is None or m_o == m_h:
            p[i_h] = 1.0
        else:  # P(play m_o) = weight, P(play m_h) = 1 - weight
            p[modes.index(m_o)] = weight
            p[i_h] = 1.0 - weight
    return (1.0 - noise) * p + noise / n


def draw(p, u: float) -> int:
    """The mode a uniform draw u picks from the distribution p over the modes: the last
    mode when u falls below its probability, the one before below the next sum, and so on
    (for two modes: ccw iff u < P(ccw)). A loop: n is small, and numpy's call costs more."""
    if len(p) == 2:
        return 1 if u < p[1] else 0
    acc = 0.0
    for m in range(len(p) - 1, 0, -1):
        acc += p[m]
        if u < acc:
            return m
    return 0
