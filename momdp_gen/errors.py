"""One-line, user-facing errors. The CLI prints `str(err)` and exits non-zero."""
from __future__ import annotations


class MomdpError(Exception):
    """Base class: the message is a complete one-line sentence for the user."""

    exit_code = 2


class ConfigError(MomdpError):
    """A configuration key has a bad value; the message names the key."""


class ModelError(MomdpError):
    """A model is not a valid MOMDP (rows not summing to 1, sizes that disagree)."""


class ParseError(MomdpError):
    """A file cannot be read; the message names the file and line."""

    def __init__(self, path, line, what):
        where = f"{path}:{line}" if line else f"{path}"
        super().__init__(f"{where}: {what}")
        self.path, self.line, self.what = path, line, what


class SolverError(MomdpError):
    """A solver failed or was not found."""


class PolicyError(MomdpError, ValueError):
    """A policy cannot act where it was asked (no vector, no applicable plane)."""
