"""BLAS on one thread, for the processes whose products are small (simulation, a sweep's
points): set before numpy loads, OpenBLAS then starts no thread pool at all, so there is
neither its start-up nor a second thread spinning beside ours on a loaded machine."""
from __future__ import annotations

import os
import sys

ONE_THREAD = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
_pinned = False


def one_blas_thread() -> None:
    """For this process, where numpy is not loaded yet; a user's own setting stands."""
    global _pinned
    if "numpy" not in sys.modules:
        for k, v in ONE_THREAD.items():
            os.environ.setdefault(k, v)
        _pinned = all(os.environ[k] == "1" for k in ONE_THREAD)


def pinned() -> bool:
    """Whether BLAS was set to one thread before numpy loaded: then there is nothing to
    limit at run time (threadpoolctl's import and its search of the loaded libraries)."""
    return _pinned
