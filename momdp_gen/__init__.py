"""momdp-gen: the table-carrying MOMDP of "Planning with Verbal Communication for
Human-Robot Collaboration", generated, solved, audited and executed.

The public API is the names below (loaded on first use, so `import momdp_gen` and
`--help` load no numpy). The packages, each with a map of its own in its `__init__`,
import only from the floors below them (written in pyproject.toml, checked in CI):

    cli                                   the two commands, thin over the library
    web | sweep | rebuild | verify        the online study; sweeps; `make policies`;
                                          a policy checked by Storm
    policygraph | solve                   what a policy does; either solver, one path
    sarsop | external | online | learn | load
                                          the embedded solver; APPL's pomdpsol; the
                                          executor and simulated humans; priors from
                                          logs; a model from a name, a file or a TOML
    formats | tasks                       files of other tools; the tasks and the
                                          human model (neither imports the other)
    model, belief, policy, fsc            the core types: Model, the belief update,
                                          alpha-vector policies, finite-state controllers
    runtime                               outputs, limits, signals, progress, plots
    errors                                the error hierarchy and exit codes
"""
from __future__ import annotations

import importlib

__version__ = "0.1.0"

# name -> the module that defines it
_API = {
    "load_model": "momdp_gen.load",
    "read_model": "momdp_gen.formats",
    "write_model": "momdp_gen.formats",
    "read_policy": "momdp_gen.formats.policy",
    "write_policy": "momdp_gen.formats.policy",
    "build_model": "momdp_gen.tasks",
    "solve_model": "momdp_gen.solve",
    "SolveSettings": "momdp_gen.solve",
    "Executor": "momdp_gen.online.executor",
    "Model": "momdp_gen.model",
    "Policy": "momdp_gen.policy",
    "MomdpError": "momdp_gen.errors",
}
__all__ = ["__version__", *_API]


def __getattr__(name: str):
    """PEP 562: a public name is imported when first asked for."""
    if name not in _API:
        raise AttributeError(f"module 'momdp_gen' has no attribute {name!r}")
    value = getattr(importlib.import_module(_API[name]), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_API))
