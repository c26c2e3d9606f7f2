"""Solved policies in the files solvers write, read into the one `Policy` type (alpha
vectors per observable state) with the model they were solved for:

- `appl`: APPL's `.policy` (read and written: the form every tool here writes);
- `imported`: pomdp-solve's `.alpha` and `.pg` and ZMDP's policy, on a MOMDP's flat
  states, told apart from APPL's by content (`detect`, `load`);
- `polgraph`: APPL polgraph's DOT, read into our graph form.

Here: `read_policy` and `write_policy`, the public pair.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ...model import Model
    from ...policy import Policy


def read_policy(path, model: Model | None = None) -> Policy:
    """A solved policy.

    Args:
        path: the policy file.
        model: the model it was solved for. Without it, only APPL's `.policy` is read;
            with it, any solver's (APPL, pomdp-solve `.alpha`/`.pg`, ZMDP), checked
            against the model.

    Returns:
        The `Policy` (for a `.pg`, with its finite-state controller as `policy.controller`).
    """
    if model is None:
        from .appl import read
        return read(path)
    from .imported import load
    return load(path, model).policy


def write_policy(policy: Policy, path) -> None:
    """Write `policy` as APPL's `.policy` (whole or not at all)."""
    from .appl import write
    write(policy, path)
