"""SARSOP's prediction V^ of the optimal value at a belief, learnt by binning
(Kurniawati, Hsu and Lee 2008, section 4.1): a trial goes on below a node whose bounds
already meet their targets if the prediction at the chosen child says the lower bound
there can still rise above the lower target. Such deeper trials raise the lower bound
much sooner on models like TagAvoid.

The beliefs a trial visits are put into bins by their upper bound when first visited and
their entropy, at two resolutions (5 x 5 and 10 x 10 bins per x). A bin predicts the mean
lower bound of its members; each bin also sums how far its mean was from each member's
lower bound when that last changed, and the resolution whose bin has predicted its
members better is the one used. A belief alone in its bin is predicted at its upper bound,
one not yet visited at its lower bound.
"""
from __future__ import annotations

import math

import numpy as np

LEVELS = (5, 10)  # bins per axis at each resolution


class Bins:
    def __init__(self, corners: list[np.ndarray]):
        # the upper-bound axis spans each x's corner values at the start
        self.lo = [float(c.min()) for c in corners]
        self.span = [float(c.max() - c.min()) or 1.0 for c in corners]
        n_y = len(corners[0]) if corners else 1
        self.max_entropy = math.log2(n_y) if n_y > 1 else 1.0
        self.stats: dict[tuple, list[float]] = {}  # bin -> [members, sum of lower bounds, error]
        self.members: dict[int, list] = {}  # slot -> [its bins, its lower bound, its error per bin]

    def keys(self, x: int, b: np.ndarray, u: float) -> tuple:
        nz = b[b > 0]
        entropy = float(-(nz * np.log2(nz)).sum())
        return tuple((x, size, min(size - 1, max(0, int((u - self.lo[x]) / self.span[x] * size))),
                      min(size - 1, max(0, int(entropy / self.max_entropy * size))))
                     for size in LEVELS)

    def visit(self, slot: int, x: int, b: np.ndarray, lower: float, upper: float) -> None:
        """A trial is at this belief: it joins its bins, or its lower bound is brought up to date there."""
        mem = self.members.get(slot)
        if mem is None:
            keys = self.keys(x, b, upper)
            mem = self.members[slot] = [keys, 0.0, [0.0] * len(keys)]
            for key in keys:
                self.stats.setdefault(key, [0, 0.0, 0.0])[0] += 1
        keys, old, errs = mem
        for i, key in enumerate(keys):
            st = self.stats[key]
            st[1] += lower - old
            # how far the bin's mean (the upper bound when alone) is from this member now
            guess = upper if st[0] == 1 else st[1] / st[0]
            d = guess - lower
            st[2] += d * d - errs[i]  # (d * d, not d ** 2: at values past 1e154 it is inf, not OverflowError)
            errs[i] = d * d
        mem[1] = lower

    def predict(self, slot: int, lower: float, upper: float) -> float:
        """V^ at a trial's next node, within its bounds. A belief no trial has visited is
        in no bin and is predicted at its lower bound: the trial goes there for its upper
        bound alone (APPL's bins, too, hold a belief only from its first visit). Predicting
        it by the bins its bounds would fall in sent trials on into new beliefs on the
        strength of other beliefs' lower bounds: at equal trials (the mean over trial
        improvements 0.42-0.58), TagAvoid's lower bound at the 800th was -6.061 instead
        of -6.042, RockSample_7_8's at the 160th 20.51 instead of 20.72."""
        mem = self.members.get(slot)
        if mem is None:
            return lower
        best = None
        for key in mem[0]:
            st = self.stats.get(key)
            if st is not None and st[0] > 1 and (best is None or st[2] < best[2] - 1e-10):
                best = st
        if best is None:
            return upper
        return min(upper, max(lower, best[1] / best[0]))
