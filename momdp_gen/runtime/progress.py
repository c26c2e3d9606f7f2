"""Progress on stderr for steps that can take more than a few seconds (tqdm): shown only
on a terminal, after a second's delay (short steps print nothing), never with --quiet,
and never on stdout, which keeps the results."""
from __future__ import annotations

import sys
import threading
from contextlib import contextmanager

_state = {"quiet": False}


def set_quiet(quiet: bool = True) -> None:
    _state["quiet"] = quiet


def enabled() -> bool:
    return not _state["quiet"] and sys.stderr.isatty()


class _Off:
    """What `bar` gives when progress is not shown: the iterable as it is, and the calls a
    bar takes, doing nothing (so a command off a terminal does not import tqdm)."""

    def __init__(self, iterable=None):
        self.iterable = iterable

    def __iter__(self):
        return iter(self.iterable)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def update(self, n=1):
        pass

    def close(self):
        pass


def bar(iterable=None, total=None, desc: str = "", unit: str = "it"):
    """A tqdm bar (a counter when the total is unknown), removed when done."""
    if not enabled():
        return _Off(iterable)
    import shutil

    from tqdm import tqdm
    width = shutil.get_terminal_size().columns  # a terminal that reports no size gets 80 columns
    return tqdm(iterable, total=total, desc=desc, unit=unit, disable=not enabled(), leave=False,
                file=sys.stderr, delay=1.0, mininterval=0.25, ncols=min(width, 100))


@contextmanager
def working(desc: str):
    """Elapsed time of one long call that reports nothing itself (parsing a large file,
    a linear solve): the line is redrawn by a background thread until the call returns."""
    if not enabled():
        yield
        return
    done = threading.Event()
    with bar(total=None, desc=desc, unit="s") as b:
        b.bar_format = "{desc}: {elapsed}"

        def tick():
            while not done.wait(0.5):
                if b.format_dict["elapsed"] >= 1.0:  # as the bars: nothing for a short call
                    b.refresh()
        t = threading.Thread(target=tick, daemon=True)
        t.start()
        try:
            yield
        finally:
            done.set()
            t.join()
