"""Caps that keep memory bounded whatever a file declares. One setting raises them
all: MOMDP_MAX_STATES (MAX_STATES, 8,000,000 by default), the cap `generate` applies,
which here also caps a model file's declared states, the memory its tables may need
(MEMORY_PER_STATE bytes per allowed state: 7.63 GiB by default) and the size of an
input file (INPUT_PER_STATE bytes per allowed state: 512 MB by default). A reader
estimates what a declaration needs before it allocates, and refuses in one line
with the numbers.

The default cap follows from what a state costs: generating and solving a model peaks
at 0.7-1.0 kB a state (STATE_BYTES: 1 kB; `make bench-scale` measures it), so
8,000,000 states need about 8 GB, a third of a 24 GB machine. `machine_states()` says
what the memory of the machine at hand would hold."""
from __future__ import annotations

import os
import stat
from pathlib import Path

from ..errors import ConfigError, MomdpError, ParseError

STATE_BYTES = 1000  # peak bytes a state of a generated model costs to generate and solve (measured 0.7-1.0 kB)
MAX_STATES = 8_000_000  # the default cap: 8 GB at STATE_BYTES
MEMORY_PER_STATE = 1024  # bytes of a read model's tables allowed per state of the cap
INPUT_PER_STATE = 64  # bytes of input file allowed per state of the cap
CELL_BYTES = 64  # what one expanded table cell costs while a reader builds the model
POMDP_PARSE_BYTES = 12  # memory per byte of a .pomdp while it is parsed (measured)
XML_NODE_BYTES = 240  # what lxml's tree costs per element or attribute, its text included (measured 116-231)


def max_states() -> int:
    """The size cap: MAX_STATES, or the MOMDP_MAX_STATES environment variable."""
    text = os.environ.get("MOMDP_MAX_STATES")
    if text is None:
        return MAX_STATES
    try:
        n = int(text)
    except ValueError:
        raise ConfigError(f"MOMDP_MAX_STATES: {text!r} is not a whole number of states") from None
    if n < 1:
        raise ConfigError(f"MOMDP_MAX_STATES: {text!r} must be a positive number of states")
    return n


def machine_memory() -> int | None:
    """The machine's physical memory in bytes (None where the system does not say)."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):
        return None


def machine_states() -> int | None:
    """The states whose generation and solve this machine's memory holds, at STATE_BYTES
    each and three quarters of the memory (the rest for the system and other work)."""
    mem = machine_memory()
    return None if mem is None else mem * 3 // 4 // STATE_BYTES


def too_many_states(cap: int) -> str:
    """What a configuration past the cap would need, and what this machine allows: the
    end of the generator's refusal."""
    most = machine_states()
    here = "" if most is None else (f"; this machine's {size(machine_memory())} would hold about "
                                    f"{most // 100_000 * 100_000:,}")
    return f"over {size(cap * STATE_BYTES)} to generate and solve{here}"


def memory_cap() -> int:
    return max_states() * MEMORY_PER_STATE


def input_cap() -> int:
    return max_states() * INPUT_PER_STATE


def size(n: float) -> str:
    """Bytes for people: 7.28 TiB, 310 MB."""
    for unit, k in (("TiB", 2 ** 40), ("GiB", 2 ** 30), ("MB", 10 ** 6), ("kB", 10 ** 3)):
        if n >= k:
            return f"{n / k:.3g} {unit}"
    return f"{int(n)} bytes"


def _raise_hint() -> str:
    return f"MOMDP_MAX_STATES={max_states():,}; raise it to allow more"


def check_input(path) -> int:
    """An input must be a regular file no larger than the input cap; returns its size."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise ParseError(path, None, "no such file") from None
    except OSError as e:
        raise ParseError(path, None, f"cannot read: {e.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        from .atomic import kind_of
        raise ParseError(path, None, f"is {kind_of(st.st_mode)}, not a regular file; only files are read")
    if st.st_size > input_cap():
        raise ParseError(path, None, f"is {size(st.st_size)}, beyond the input size cap of "
                                     f"{size(input_cap())} ({_raise_hint()})")
    return st.st_size


def check_output(path, nbytes: int, what: str) -> None:
    """Refuse, before a byte is written, an output of `nbytes` beyond the memory cap
    (the largest file a writer writes: 7.63 GiB by default) or beyond the free space of
    the disk it is written on (its temporary's folder)."""
    from .atomic import is_stdout, missing_folders, resolve
    if nbytes > memory_cap():
        raise MomdpError(f"{path}: the {what} would be {size(nbytes)}, beyond the output cap of "
                         f"{size(memory_cap())} ({_raise_hint()})")
    if is_stdout(path):
        import tempfile
        folder = Path(tempfile.gettempdir())
    else:
        folder = resolve(path).parent
        missing = missing_folders(folder)
        folder = missing[0].parent if missing else folder
    import shutil  # here, not at start-up (it loads the compressors)
    try:
        free = shutil.disk_usage(folder).free
    except OSError:
        return  # the write itself says what is wrong with the folder
    if nbytes > free:
        raise MomdpError(f"{path}: the {what} would be {size(nbytes)}, more than the {size(free)} free "
                         f"on its disk")


def graph_node_cap(n_y: int) -> int:
    """Policy-graph nodes allowed: each holds a belief (and the graph's bookkeeping, about
    2 kB), so a deep graph of a large policy stops at the memory cap, not past it."""
    return max(1000, memory_cap() // (24 * n_y + 2000))


def check_states(path, n_states: int, line=None, what="", unit="states") -> None:
    """Refuse more states (or values of any kind, counted before they are named) than the cap."""
    if n_states > max_states():
        raise ParseError(path, line, f"{what}{n_states:,} {unit}, beyond the cap of {max_states():,} "
                                     f"(raise MOMDP_MAX_STATES to allow more)")


def xml_tree_bytes(raw: bytes) -> int:
    """What lxml's tree of `raw` costs, counted before it is made: by its elements and
    attributes (each `<` and `=`; measured 116-231 bytes each, text included) and one
    copy of its text. Per byte of file alone it ranges from 1 (long number lists: a
    generated model's 100 MB file, 0.54 GB) to 47 (empty attributes), so a per-byte
    figure either refused our own files or let a flood through."""
    return XML_NODE_BYTES * (raw.count(b"<") + raw.count(b"=")) + len(raw)


class Budget:
    """The memory a reader may still allocate for one model; `take` refuses, before
    the allocation, what would go beyond the cap."""

    def __init__(self, path):
        self.path, self.cap, self.used = path, memory_cap(), 0

    def take(self, nbytes: float, what: str, line=None) -> None:
        if self.used + nbytes > self.cap:
            before = f" more, after {size(self.used)} for what came before it," if self.used > nbytes else ","
            raise ParseError(self.path, line, f"{what} needs about {size(nbytes)}{before} beyond the memory cap "
                                              f"of {size(self.cap)} ({_raise_hint()})")
        self.used += nbytes

    def cells(self, n: float, what: str, line=None) -> None:
        """n table cells, each costing CELL_BYTES while the model is built."""
        self.take(n * CELL_BYTES, f"{what} ({int(n):,} cells)", line)

    def cells_each(self, counts, what: str, line_of) -> None:
        """`cells` for each of many counts (an integer array) in turn: the first beyond the
        cap is refused, with `line_of(its position)`."""
        used = self.used
        for k, n in enumerate(counts.tolist()):
            if used + n * CELL_BYTES > self.cap:
                self.used = used
                self.cells(n, what, line_of(k))
            used += n * CELL_BYTES
        self.used = used


def scan_value_bound(path, discount: float) -> None:
    """check_value_bound for a file handed to another solver unread (APPL): only a number
    written with an exponent of 290 or more, or with 290 digits or more, can come near
    the bound, so a scan for those bounds |R|max from above (the file's probabilities
    and counts are far smaller) without parsing the model."""
    import re
    check_input(path)
    big = re.compile(rb"[-+]?(?:\d+\.?\d*|\.\d+)[eE][-+]?(?:29\d|[3-9]\d\d|\d{4,})\b|[-+]?\d{290,}(?:\.\d*)?")
    with open(path, "rb") as fh:
        found = [abs(float(m.group(0))) for m in big.finditer(fh.read())]
    if found:
        check_value_bound(path, [max(found)], discount)


def check_value_bound(where, reward, discount: float, line=None) -> None:
    """Refuse a model whose value bound |R|max / (1 - discount) does not fit in floating
    point with room to spare (the solvers add and subtract such values): every bound, vector
    and value they print or write then stays finite."""
    import numpy as np
    rmax = float(np.max(np.abs(reward))) if np.size(reward) else 0.0
    # discount 1 (a finite horizon, pomdp-solve's) is readable: only the rewards themselves count
    bound = rmax / (1.0 - discount) if discount < 1 else rmax
    if not (bound * 16 < float("inf")):
        by = f"{bound:.3g}" if bound < float("inf") else "more than 1.8e308"
        raise ParseError(where, line, f"rewards up to {rmax:.3g} with discount {discount:g} bound the value by "
                                      f"{by}, too close to the largest floating-point number "
                                      f"(1.8e308) for a solver; rescale the rewards")


CHAIN_STATE_BYTES = 1000  # a closed-loop state, estimated: its Python keys and lists, the arrays, Storm's rows


def chain_state_cap() -> int:
    """States a closed loop (policy x model, for `verify`) may have within the memory cap."""
    return max(1000, memory_cap() // CHAIN_STATE_BYTES)
