"""The rules every command's outputs follow, checked before any work is done: an
output is absent or a regular file, never one of the command's inputs (through
links or not), in a folder that can be written; its format follows its extension,
and an extension that names no format the command writes is refused."""
from __future__ import annotations

import os
from pathlib import Path

from ..errors import MomdpError
from .atomic import check_target, is_stdout, missing_folders, resolve


def same_file(a, b) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return resolve(a) == resolve(b)


def check(outputs, inputs=(), owned=()) -> None:
    """Refuse, before any work, what the command could not write or should not replace.
    `owned`: files an input owns beside it (an SQLite database's -wal, -shm, -journal),
    refused as outputs whether or not they exist yet: the input may make them meanwhile."""
    outs = [str(o) for o in outputs if o is not None]
    ins = [str(i) for i in inputs if i is not None and not is_stdout(i) and os.path.exists(str(i))]
    owned = [str(o) for o in owned if o is not None]
    seen = []
    for out in outs:
        if not out:
            raise MomdpError("-o '': an output needs a file name (or - for standard output)")
        if is_stdout(out):
            if STDOUT_TAKEN in seen:
                raise MomdpError("-: only one output can go to standard output")
            seen.append(STDOUT_TAKEN)
            continue
        for inp in ins:
            if same_file(out, inp):
                raise MomdpError(f"{out}: is the input {inp}; an output never replaces an input")
        check_target(out)
        for own in owned:
            if same_file(out, own):
                raise MomdpError(f"{out}: is {own}, a file an input keeps beside it; an output never replaces it")
        for other in seen:
            if other is not STDOUT_TAKEN and same_file(out, other):
                raise MomdpError(f"{out}: given twice as an output (also as {other})")
        seen.append(out)
        writable(out)


STDOUT_TAKEN = object()


def writable(out: str) -> None:
    """The output's folder (or the nearest one that exists, where it will be made) takes a
    new file: tried with a real file, which catches read-only file systems too."""
    folder = resolve(out).parent
    missing = missing_folders(folder)
    base = missing[0].parent if missing else folder
    if not base.is_dir():
        raise MomdpError(f"{out}: {base} is not a folder")
    try:
        import tempfile  # here: not at every start-up
        fd, probe = tempfile.mkstemp(prefix=".momdp-probe-", dir=base)
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise MomdpError(f"{out}: cannot write in {base}: {e.strerror}") from None


def format_for(path, fmt: str | None, by_ext: dict[str, str], text: tuple[str, ...] = (),
               default: str | None = None, option: str | None = "--format") -> str:
    """The output format: --format when given (it must agree with a known extension), else
    the extension's; `-` (stdout) takes the default, and only a text format."""
    if not str(path):
        raise MomdpError("-o '': an output needs a file name (or - for standard output)")
    check_target(path)  # a device or a fifo is refused as such, whatever its name
    if is_stdout(path):
        fmt = fmt or default
        if fmt not in text:
            raise MomdpError(f"-: {fmt} cannot go to standard output (only {', '.join(text)}); give a file name")
        return fmt
    ext = Path(str(path)).suffix.lower()
    known = by_ext.get(ext)
    if fmt:
        if known and known != fmt:
            raise MomdpError(f"{path}: the extension {ext} means {known}, not --format {fmt}")
        return fmt
    if known is None:
        exts = ", ".join(sorted(by_ext))
        raise MomdpError(f"{path}: the extension {ext or '(none)'} names no format this command writes "
                         f"({exts}); give one of them" + (f" or {option}" if option else ""))
    return known
