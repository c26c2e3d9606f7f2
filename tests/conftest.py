import signal
from pathlib import Path

import pytest

from tests.helpers import SHARED, VARIANTS

# Run from a background job (`make test &`, nohup, cron), the suite inherits SIGINT
# ignored, and so would every solver it starts: the Ctrl-C tests would then wait for a
# signal that cannot arrive. Python's own handler is put back, and children get the default.
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

SHARED_NAMES = ("SHARED", "APPL_MODELS", "APPL_OUT", "schema()", "shared_bytes(")


def pytest_collection_modifyitems(config, items):
    """A clone of the repository alone, without ../shared: the tests that read shared data
    (they name SHARED, APPL_MODELS or APPL_OUT, or take a path under it as a parameter)
    are skipped with the reason, and the rest run."""
    if SHARED.is_dir():
        return
    import inspect
    skip = pytest.mark.skip(reason=f"needs the shared data folder {SHARED} (not in a clone of the repository alone)")

    def source(fn):
        try:
            return inspect.getsource(inspect.unwrap(fn))
        except (OSError, TypeError):
            return ""
    helpers = {}  # per test module: its helper functions that read shared data
    for item in items:
        mod = item.module
        if mod not in helpers:  # and its constants that are shared paths (CORPUS = SHARED / ...)
            consts = tuple(name for name, v in vars(mod).items()
                           if isinstance(v, (str, Path)) and str(v).startswith(str(SHARED)))
            helpers[mod] = consts + tuple(f"{name}(" for name, fn in vars(mod).items()
                                 if callable(fn) and not name.startswith("test_")
                                 and getattr(fn, "__module__", None) == mod.__name__
                                 and any(n in source(inspect.unwrap(fn)) for n in SHARED_NAMES))
        src = source(item.function)
        for defs in getattr(getattr(item, "_fixtureinfo", None), "name2fixturedefs", {}).values():
            src += source(defs[-1].func)  # the fixtures it uses, which may read shared data
        params = getattr(getattr(item, "callspec", None), "params", {}).values()
        if any(n in src for n in SHARED_NAMES + helpers[mod]) or any(str(v).startswith(str(SHARED)) for v in params):
            item.add_marker(skip)


@pytest.fixture(scope="session")
def paper_models():
    from momdp_gen.tasks.config import build_config
    from momdp_gen.tasks import build_model
    return {v: build_model(build_config(variant=v)) for v in VARIANTS}


@pytest.fixture(scope="session")
def paper_policies(paper_models):
    from momdp_gen import sarsop
    return {v: sarsop.solve(m) for v, m in paper_models.items()}
