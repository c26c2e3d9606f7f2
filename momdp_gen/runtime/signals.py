"""SIGTERM is Ctrl-C: what `timeout`, batch schedulers and service managers send must
not lose more than Ctrl-C does. Outside a solve both raise KeyboardInterrupt (the
command stops, its outputs are not written); inside one they ask the solver to stop
at its next safe point (after the trial under way, or at once during set-up) so that
the policy so far is still written; a second signal aborts."""
from __future__ import annotations

import signal
from contextlib import contextmanager

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)  # SIGHUP: the terminal closed


def _taken(sig) -> bool:
    """Whether this process may take the signal over: not one its caller ignores (nohup)."""
    return signal.getsignal(sig) is not signal.SIG_IGN


def terminate_as_interrupt() -> None:
    """From now on SIGTERM (and SIGHUP, unless ignored as under nohup) raise
    KeyboardInterrupt, as SIGINT does (main thread only)."""
    try:
        for sig in STOP_SIGNALS[1:]:
            if _taken(sig):
                signal.signal(sig, signal.default_int_handler)
    except ValueError:  # not the main thread: the embedding program owns its signals
        pass


class StopRequest:
    """Falsy until SIGINT or SIGTERM arrives; then `name` says which."""

    def __init__(self):
        self.signum = None

    def __bool__(self) -> bool:
        return self.signum is not None

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name if self.signum else ""


@contextmanager
def stop_requests():
    """Yield a StopRequest set by the first SIGINT, SIGTERM or SIGHUP; the second raises
    KeyboardInterrupt. Deferring the signal keeps it from landing half-way through
    an update of the solver's bounds. Outside the main thread, signals are left alone."""
    stop = StopRequest()

    def handler(signum, frame):
        if stop:
            raise KeyboardInterrupt
        stop.signum = signum
    previous = {}
    try:
        for s in STOP_SIGNALS:
            if _taken(s):
                previous[s] = signal.signal(s, handler)
    except ValueError:  # not the main thread: Ctrl-C belongs to the caller
        pass
    try:
        yield stop
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
