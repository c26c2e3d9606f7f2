"""Probability sums, checked as APPL applies each format's tolerance (README, "Sums"):
a row further from 1 than the format allows is refused with its FILE:LINE; one that
is off by more than 1e-9 but within the tolerance is read as written, with a warning."""
from __future__ import annotations

import warnings

import numpy as np

from ..errors import ParseError

EXACT = 1e-9  # closer than this to 1 is a sum printed with enough digits
CASSANDRA = 1e-5  # pomdp-solve's and APPL's Cassandra parser
POMDPX_INITIAL = 1e-6  # APPL refuses an initial belief further off in POMDPX
POMDPX_ROWS = 1e-5  # APPL only warns beyond 1e-6 and solves what it read; past 1e-5 we refuse


class SumWarning(UserWarning):
    pass


def check(path, sums, tol, line_of, describe, what, appl_note=""):
    """`sums`: one per row. `line_of(k)`, `describe(k)`: row k's line and its name."""
    dev = np.abs(np.asarray(sums, dtype=float) - 1.0)
    bad = np.flatnonzero(~(dev <= tol))
    if len(bad):
        k = int(bad[0])
        raise ParseError(path, line_of(k), f"{what}: {describe(k)} sums to {sums[k]:.9g}, not 1 "
                                           f"(the tolerance is {tol:g})")
    off = np.flatnonzero(dev > EXACT)
    if len(off):
        k = int(off[np.argmax(dev[off])])
        many = f"{len(off)} rows sum" if len(off) > 1 else "a row sums"
        warnings.warn(SumWarning(
            f"{path}:{line_of(k)}: {what}: {many} to 1 only within {tol:g} (largest: {describe(k)}, "
            f"{sums[k]:.9g}); read as written{appl_note}"), stacklevel=3)
