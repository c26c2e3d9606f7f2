"""One-line, user-facing errors: every error the library means a user to see is a
MomdpError, so the CLI prints `error: {err}` and exits with `exit_code`, never a traceback."""
from __future__ import annotations


def one_line(text, limit: int = 2000) -> str:
    """A message as one line of at most `limit` characters: an error that quotes a bad
    input (a 9 MB cell), or another library's (Dask's run over lines), says where it is,
    not the whole of it again."""
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[:limit - 3] + "..."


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


class InputError(MomdpError, ValueError):
    """A value given to the library is out of range or malformed (an index past the model,
    a belief that is not a distribution, a level not on the grid). Also a ValueError, so
    callers that caught ValueError before still do."""


class SolverError(MomdpError):
    """A solver failed or was not found."""


class PolicyError(MomdpError, ValueError):
    """A policy cannot act where it was asked (no vector, no applicable plane)."""
