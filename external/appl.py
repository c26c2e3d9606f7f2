"""Adapter for APPL's `pomdpsol` (a binary the user built; never shipped here).

It runs the solver in a private temporary directory, parses its progress table as
it comes, forwards Ctrl-C as SIGINT (APPL then still writes its policy), maps exit
codes and messages to one-line errors, and moves the policy to its target only
when the run produced one, so no stale or partial policy is ever left there.
"""
from __future__ import annotations

import math
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

from momdp_gen.errors import SolverError
from momdp_gen.formats.sniff import peek_discount
from momdp_gen.runtime.atomic import install
from momdp_gen.runtime.limits import scan_value_bound

ENV = "MOMDP_POMDPSOL"
ROW = re.compile(r"^\s*([\d.eE+-]+)\s+(\d+)\s+(\d+)\s+(\S+)\s+(\S+)\s+(\S+)\s+(\d+)\s+(\d+)\s*$")
END_REASONS = ("target precision reached", "Preset timeout reached", "Memory limit reached")


def find_pomdpsol(option: str | None = None) -> str | None:
    """The option, then $MOMDP_POMDPSOL, then PATH; None when there is none."""
    for cand, where in ((option, "--pomdpsol"), (os.environ.get(ENV), ENV)):
        if cand:
            path = shutil.which(cand) or (cand if os.path.isfile(cand) else None)
            if not path or not os.access(path, os.X_OK):
                raise SolverError(f"{where}: {cand!r} is not an executable file")
            return os.path.abspath(path)
    return shutil.which("pomdpsol")


@dataclass
class Row:
    time: float
    trials: int
    backups: int
    lower: float
    upper: float
    gap: float
    alphas: int
    beliefs: int


@dataclass
class ApplRun:
    rows: list[Row] = field(default_factory=list)
    reason: str | None = None
    interrupted: bool = False
    timed_out: bool = False  # interrupted by the --timeout watchdog
    load_seconds: float | None = None
    lines: list[str] = field(default_factory=list)  # the first KEEP_LINES lines of its output
    tail: deque = field(default_factory=lambda: deque(maxlen=KEEP_LINES))  # and the last ones after them

    @property
    def lower(self):
        return self.rows[-1].lower if self.rows else None

    @property
    def upper(self):
        return self.rows[-1].upper if self.rows else None


def parse_line(run: ApplRun, line: str) -> Row | None:
    """Feed one stdout line; returns the table row it holds, if any."""
    (run.lines if len(run.lines) < KEEP_LINES else run.tail).append(line)
    m = ROW.match(line)
    if m:
        try:
            row = Row(float(m[1]), int(m[2]), int(m[3]), float(m[4]), float(m[5]), float(m[6]),
                      int(m[7]), int(m[8]))
        except ValueError:
            return None
        run.rows.append(row)
        return row
    s = line.strip()
    if s in END_REASONS:
        run.reason = s
    elif s == "Generate MDP Policy":  # a fully observable model: solved exactly, no table
        run.reason = "MDP policy (the model is fully observable)"
    elif "Received SIGINT" in s:
        run.reason, run.interrupted = "interrupted (SIGINT)", True
    elif s.startswith("loading time"):
        try:
            run.load_seconds = float(s.split(":")[1].strip().rstrip("s"))
        except (IndexError, ValueError):
            pass
    return None


def parse_output(text: str) -> ApplRun:
    run = ApplRun()
    for line in text.splitlines():
        parse_line(run, line)
    return run


def error_message(code: int, out: str, err: str, model: str) -> str:
    """One line from APPL's exit code and what it printed."""
    text = (err + "\n" + out).strip()
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    if code == 1 and any("Could not load" in ln for ln in lines):
        detail = next((ln for ln in lines if re.match(r"Line\d+", ln) or "Line" in ln), "")
        return f"{model}: APPL could not load the model (malformed XML) {detail}".strip()
    if code < 0:
        return f"{model}: pomdpsol was killed by signal {-code}; no policy was written"
    detail = appl_error(err + "\n" + out) or next((ln for ln in err.splitlines() if ln.strip()), "").strip()
    detail = detail or next((ln for ln in lines if "rror" in ln or "line" in ln.lower()), None)
    detail = detail or (lines[-1] if lines else "no output")
    return f"{model}: pomdpsol failed with exit code {code}: {detail}"


def appl_error(text: str) -> str | None:
    """APPL's own ERROR line, not what it dumps after it (a belief's entries, the solver's
    table): the first `ERROR` that names a line of the file (the Cassandra parser's
    `(Parser<...>) ERROR:   line N: ...`), else the first one; a bare `ERROR` (the POMDPX
    parser's) with the indented lines that follow it. A failed assertion (exit 134) is its
    own line; without either, a bare `WARNING` block (APPL stops on some of them)."""
    raw = text.splitlines()
    found = [k for k, ln in enumerate(raw) if "ERROR" in ln or "Assertion" in ln]
    found = found or [k for k, ln in enumerate(raw) if ln.strip() == "WARNING"]
    if not found:
        return None
    k = next((k for k in found if re.search(r"\bline \d+", raw[k], re.I)), found[0])
    if raw[k].strip() not in ("ERROR", "WARNING"):
        return raw[k].strip()
    block = []
    for ln in raw[k + 1:k + 8]:
        if ln.strip() and not ln[:1].isspace():
            break
        block.append(ln.strip())
    return " ".join(b for b in block if b) or raw[k].strip()


GRACE = 5.0  # seconds pomdpsol gets to write its policy after SIGINT before it is killed
PR_SET_PDEATHSIG = 1


def die_with(parent: int, sig=signal.SIGKILL):
    """A preexec_fn: the child gets SIGKILL when its parent dies, even by SIGKILL (Linux
    prctl(PR_SET_PDEATHSIG)); if the parent is already gone, it exits at once. The one
    guard of the project's children: pomdpsol here, a sweep's point process too."""
    import ctypes
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        prctl = libc.prctl
    except (OSError, AttributeError):  # not Linux: SIGINT/SIGTERM are still forwarded
        return None

    def preexec():
        prctl(PR_SET_PDEATHSIG, sig, 0, 0, 0)
        if os.getppid() != parent:
            os._exit(1)
    return preexec


def _signal_group(proc, sig) -> None:
    """`sig` to pomdpsol's whole process group (it leads one of its own): a wrapper script
    (module and env wrappers look like this) and everything it started get it too."""
    try:
        os.killpg(proc.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def _run(cmd, cwd, errfile, run: ApplRun, on_row, binary, timeout) -> int:
    """Run pomdpsol so that neither it nor anything it starts outlives momdp-gen: Ctrl-C
    and SIGTERM (as KeyboardInterrupt, see momdp_gen.runtime.signals) are forwarded to
    its process group as SIGINT, on which APPL writes its policy, with GRACE seconds to
    do so; a second one, any error here, or the death of momdp-gen (a parent-death signal
    to a guard that then kills the group) kills the group. With a timeout, a watchdog
    interrupts it at timeout + 1 s of wall time, so that loading, which APPL's own
    timeout does not bound, is covered too. The output is read by a thread: a grandchild
    that holds the pipe open cannot keep this waiting once pomdpsol has ended."""
    import threading
    try:
        proc = subprocess.Popen([sys.executable, "-c", GUARD, *cmd], cwd=cwd, stdout=subprocess.PIPE,
                                stderr=errfile, text=True, errors="replace", start_new_session=True,
                                preexec_fn=die_with(os.getpid(), signal.SIGTERM))
    except OSError as e:
        raise SolverError(f"cannot run {binary}: {e.strerror}") from None
    timers = []

    def interrupt(by_timeout=False):
        if proc.poll() is None:
            run.timed_out = by_timeout
            _signal_group(proc, signal.SIGINT)
            run.interrupted = True
            kill = threading.Timer(GRACE, _signal_group, (proc, signal.SIGKILL))
            kill.daemon = True
            kill.start()
            timers.append(kill)

    def read():
        while line := proc.stdout.readline(MAX_LINE):
            if not line.endswith("\n"):  # a line of MAX_LINE characters and more: the rest is skipped
                while (more := proc.stdout.readline(MAX_LINE)) and not more.endswith("\n"):
                    pass
            row = parse_line(run, line.rstrip("\n"))
            if row is not None and on_row is not None and not run.interrupted:
                on_row(row)
    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        if timeout is not None:
            watchdog = threading.Timer(float(timeout) + 1.0, interrupt, kwargs={"by_timeout": True})
            watchdog.daemon = True
            watchdog.start()
            timers.append(watchdog)
        try:
            code = proc.wait()
        except KeyboardInterrupt:
            interrupt()  # APPL writes its policy on SIGINT; a second Ctrl-C ends up in `finally`
            code = proc.wait()
            run.interrupted = True
        reader.join(READ_AFTER_EXIT)
        return code
    finally:
        for t in timers:
            t.cancel()
        _signal_group(proc, signal.SIGKILL)  # what is left of the group: nothing outlives the run
        if proc.poll() is None:
            proc.wait()


READ_AFTER_EXIT = 2.0  # seconds the last output may take to arrive once pomdpsol has ended
MAX_LINE = 4096  # characters of an output line kept (pomdpsol's are under 200; a wrapper's may never end)
KEEP_LINES = 2000  # output lines kept from the start, and as many from the end, for error messages
MAX_STDERR = 1 << 20  # bytes of stderr read back for an error message: its end
# The process between momdp-gen and pomdpsol: it gets SIGTERM when momdp-gen dies (even
# by SIGKILL) and then kills the group, which a parent-death signal on pomdpsol alone
# would not (a wrapper's children do not inherit it). It passes SIGINT on, as a shell
# would, and exits with pomdpsol's status.
GUARD = """
import os, signal, subprocess, sys
try:
    child = subprocess.Popen(sys.argv[1:])
except OSError as e:
    sys.exit(f"cannot run {sys.argv[1]}: {e.strerror}")
signal.signal(signal.SIGTERM, lambda s, f: os.killpg(0, signal.SIGKILL))
signal.signal(signal.SIGINT, lambda s, f: None)  # the group's SIGINT reaches pomdpsol itself
rc = child.wait()
if rc < 0:  # die as pomdpsol died, so the status reads the same
    if -rc not in (signal.SIGKILL, signal.SIGSTOP):
        signal.signal(-rc, signal.SIG_DFL)
    os.kill(os.getpid(), -rc)
sys.exit(rc)
"""


def solve(binary: str, model_path, out_path, precision=None, timeout=None, memory=None,
          extra=(), on_row=None, label=None) -> ApplRun:
    """Run pomdpsol on model_path; the policy lands at out_path only if one was written.
    `label` names the model in messages (the user's file, when model_path is a copy)."""
    model_path = Path(model_path).resolve()
    label = label or str(model_path)
    out_path = Path(out_path)
    discount = peek_discount(model_path)
    if discount is not None and not discount < 1:  # pomdpsol aborts on an assertion
        raise SolverError(f"{label}: discount {discount:g}: APPL's pomdpsol needs a discount below 1 "
                          "(a discount of 1 is a finite-horizon problem, which pomdp-solve solves with -horizon N)")
    scan_value_bound(model_path, 0.0 if discount is None else discount)  # pomdpsol crashes on overflow
    with tempfile.TemporaryDirectory(prefix="momdp-appl-") as tmp:
        policy = Path(tmp) / "out.policy"
        cmd = [binary, str(model_path), "-o", str(policy)]
        if precision is not None:
            cmd += ["--precision", repr(float(precision))]
        if timeout is not None:
            cmd += ["--timeout", repr(float(timeout))]
        if memory is not None:
            cmd += ["--memory", repr(float(memory))]
        cmd += list(extra)
        run = ApplRun()
        with open(Path(tmp) / "stderr.txt", "w+", errors="replace") as errfile:
            code = _run(cmd, tmp, errfile, run, on_row, binary, timeout)
            errfile.seek(max(0, errfile.seek(0, os.SEEK_END) - MAX_STDERR))
            err = errfile.read()
        if run.timed_out and not policy.exists():
            raise SolverError(f"{label}: --timeout {timeout:g} reached before pomdpsol had a policy "
                              "(still loading or setting up); no policy was written")
        if run.timed_out:
            run.reason = "Preset timeout reached (loading included)"
        if run.interrupted and not policy.exists():
            raise KeyboardInterrupt  # stopped before pomdpsol had a policy: nothing to write
        if code != 0:
            raise SolverError(error_message(code, "\n".join([*run.lines, *run.tail]), err, label))
        if not policy.exists():
            raise SolverError(f"{label}: pomdpsol exited 0 but wrote no policy")
        if run.rows and not all(math.isfinite(v) for v in (run.lower, run.upper)):
            raise SolverError(f"{label}: pomdpsol's bounds are not finite ({run.lower}, {run.upper}): "
                              "the rewards overflow; no policy was written")
        install(policy, out_path)
    return run
