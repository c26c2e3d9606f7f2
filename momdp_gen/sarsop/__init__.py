"""The embedded SARSOP solver (Kurniawati, Hsu and Lee 2008) on the MOMDP structure.

Beliefs are over Y only, at a known x (as APPL does). One module per concern:
- `tree`: the belief tree (slots of cached bounds per distinct belief, nodes where trials went);
- `bounds`: the lower bound (alpha vectors per x, started from blind policies) and the
  upper bound (the sawtooth over belief points per x, started from the fast informed
  bound), each cached per node and brought up to date incrementally;
- `sample`: a trial's descent toward optimally reachable beliefs (upper-bound action,
  largest weighted excess gap) with SARSOP's targets;
- `backup`: point-based backups of both bounds along the trial's path;
- `prune`: vectors best at no tree belief, points the others imply;
- `params`: the tuning constants, each with its reason;
- `solver`: the loop, sample; back up; prune, with progress records and Ctrl-C.
"""
from .params import Params
from .solver import Progress, Result, Sarsop, solve

__all__ = ["Params", "Progress", "Result", "Sarsop", "solve"]
