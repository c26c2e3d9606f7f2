import signal

import pytest

from tests.helpers import SHARED, VARIANTS

# Run from a background job (`make test &`, nohup, cron), the suite inherits SIGINT
# ignored, and so would every solver it starts: the Ctrl-C tests would then wait for a
# signal that cannot arrive. Python's own handler is put back, and children get the default.
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


def pytest_collection_modifyitems(config, items):
    """The tests marked `long` (10 s and more) first: on the cores pytest-xdist gives,
    the wheel's 60-80 s run beside the rest instead of at the end. A clone of the
    repository alone, without ../shared: the tests marked `shared` skip with the reason
    (that reason first, also where another skip applies), the rest run."""
    def seconds(item):  # `long(75)`: about so many seconds; `long`: 10
        mark = item.get_closest_marker("long")
        return 0 if mark is None else mark.args[0] if mark.args else 10
    items.sort(key=lambda item: -seconds(item))  # stable: the rest in their order
    if SHARED.is_dir():
        return
    skip = pytest.mark.skipif(True, reason=f"needs the shared data folder {SHARED} "
                                           "(not in a clone of the repository alone)")
    for item in items:
        if item.get_closest_marker("shared"):
            item.add_marker(skip, append=False)


@pytest.fixture(scope="session")
def paper_models():
    from momdp_gen.tasks import build_model
    from momdp_gen.tasks.config import build_config
    return {v: build_model(build_config(variant=v)) for v in VARIANTS}


@pytest.fixture(scope="session")
def paper_policies(paper_models):
    from momdp_gen import sarsop
    return {v: sarsop.solve(m) for v, m in paper_models.items()}
