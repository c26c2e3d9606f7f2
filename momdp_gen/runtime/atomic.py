"""Write files whole or not at all, and never replace what an output name points at.

Each output goes to a temporary file in the folder of the file it names, and is
renamed over it only when every output of the command is ready. An output that
exists and is not a regular file (a link, a device, a fifo, a folder) is refused:
a link is refused because writing through it replaces a file the user may not know
it points at (folders on the way may be links); `-` is standard output. Errors name
the path the user gave, never the temporary file.
"""
from __future__ import annotations

import os
import stat
import sys
from contextlib import contextmanager
from pathlib import Path

from ..errors import MomdpError

STDOUT = "-"


def is_stdout(path) -> bool:
    return str(path) == STDOUT


def kind_of(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a folder"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISFIFO, "a fifo or pipe"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def check_target(path) -> None:
    """Refuse an output that is a link (even a dangling one), or that exists and is not
    a regular file."""
    if is_stdout(path):
        return
    try:
        st = os.stat(path)
    except FileNotFoundError:
        st = None  # absent, or a dangling link
    except OSError as e:
        raise MomdpError(f"{path}: cannot write: {e.strerror}") from None
    if st is not None and not stat.S_ISREG(st.st_mode):
        hint = " (use - for standard output)" if not stat.S_ISDIR(st.st_mode) else ""
        raise MomdpError(f"{path}: exists and is {kind_of(st.st_mode)}; an output replaces only "
                         f"a regular file{hint}")
    if os.path.islink(path):
        raise MomdpError(f"{path}: is a link to {os.readlink(path)}; an output never replaces a link "
                         f"(give {resolve(path)} itself to write there)")


def resolve(path) -> Path:
    """The file a write to `path` lands in: a symlink's final target, even a dangling one."""
    return Path(os.path.realpath(path))


def missing_folders(folder: Path) -> list[Path]:
    """The folders above a path that do not exist yet, outermost first."""
    out = []
    while not folder.exists() and folder != folder.parent:
        out.append(folder)
        folder = folder.parent
    return out[::-1]


class Outputs:
    """A command's outputs, all or none: `path()` gives a temporary file per output,
    `commit()` renames them all over their targets, `abort()` removes them (and the
    folders made for them)."""

    def __init__(self):
        self.pending: list[tuple[Path, Path | None, str]] = []  # (tmp, target or None for stdout, user's name)
        self.made: list[Path] = []

    def path(self, target) -> Path:
        user = str(target)
        check_target(user)
        if is_stdout(user):
            import tempfile  # here, not at start-up: it loads random, shutil and the compressors
            fd, tmp = tempfile.mkstemp(prefix="momdp-stdout-")
            os.close(fd)
            self.pending.append((Path(tmp), None, user))
            return Path(tmp)
        real = resolve(user)
        try:
            for d in missing_folders(real.parent):
                d.mkdir()
                self.made.append(d)
            import tempfile
            fd, tmp = tempfile.mkstemp(prefix=f".{real.name}.", suffix=".tmp", dir=real.parent)
            os.close(fd)
            try:
                mode = stat.S_IMODE(os.stat(real).st_mode)  # replacing a file keeps its mode
            except FileNotFoundError:
                umask = os.umask(0)
                os.umask(umask)
                mode = 0o666 & ~umask  # as an ordinary new file, not mkstemp's 0600
            os.chmod(tmp, mode)
        except OSError as e:
            raise MomdpError(f"{user}: cannot write: {e.strerror}") from None
        self.pending.append((Path(tmp), real, user))
        return Path(tmp)

    def write_bytes(self, target, data: bytes) -> None:
        tmp = self.path(target)
        try:
            tmp.write_bytes(data)
        except OSError as e:
            raise MomdpError(f"{target}: cannot write: {e.strerror}") from None

    def write_text(self, target, text: str) -> None:
        self.write_bytes(target, text.encode("utf-8"))

    def commit(self) -> None:
        for tmp, real, user in self.pending:
            try:
                if real is None:
                    with open(tmp, "rb") as fh:
                        sys.stdout.flush()
                        import shutil
                        shutil.copyfileobj(fh, sys.stdout.buffer)
                        sys.stdout.buffer.flush()
                    os.unlink(tmp)
                else:
                    os.replace(tmp, real)
            except OSError as e:
                if e.errno == 32:  # EPIPE: the reader went away
                    raise BrokenPipeError from None
                raise MomdpError(f"{user}: cannot write: {e.strerror}") from None
        self.pending.clear()

    def abort(self) -> None:
        for tmp, _, _ in self.pending:
            try:
                os.unlink(tmp)
            except OSError:
                pass
        self.pending.clear()
        for d in reversed(self.made):
            try:
                d.rmdir()
            except OSError:
                pass


@contextmanager
def outputs():
    """`with outputs() as out: out.write_text(a, ...); out.write_text(b, ...)`: both or neither."""
    out = Outputs()
    try:
        yield out
        out.commit()
    except BaseException:
        out.abort()
        raise


@contextmanager
def atomic_path(target):
    """Yield a temporary path; it replaces the target (or goes to stdout for `-`) on success."""
    with outputs() as out:
        yield out.path(target)


def write_bytes(target, data: bytes) -> None:
    with outputs() as out:
        out.write_bytes(target, data)


def write_text(target, text: str) -> None:
    write_bytes(target, text.encode("utf-8"))


def write_lines(target, lines) -> None:
    """Lines (an iterable of str, each without its newline) written whole or not at all,
    streamed: a large export is never held as one string."""
    write_chunks(target, ((line + "\n").encode("utf-8") for line in lines))


def write_chunks(target, chunks) -> None:
    """Bytes (an iterable of pieces) written whole or not at all, streamed: the file is
    never held whole."""
    with atomic_path(target) as tmp:
        try:
            with open(tmp, "wb") as fh:
                for chunk in chunks:
                    fh.write(chunk)
        except OSError as e:
            raise MomdpError(f"{target}: cannot write: {e.strerror}") from None


def install(source, target) -> None:
    """Copy a finished file (a solver's output) to the target, atomically."""
    with atomic_path(target) as tmp:
        try:
            import shutil
            shutil.copyfile(source, tmp)
        except OSError as e:
            raise MomdpError(f"{target}: cannot write: {e.strerror}") from None
