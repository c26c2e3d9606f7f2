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
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from momdp_gen.atomic import install
from momdp_gen.errors import SolverError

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
    load_seconds: float | None = None
    lines: list[str] = field(default_factory=list)

    @property
    def lower(self):
        return self.rows[-1].lower if self.rows else None

    @property
    def upper(self):
        return self.rows[-1].upper if self.rows else None


def parse_line(run: ApplRun, line: str) -> Row | None:
    """Feed one stdout line; returns the table row it holds, if any."""
    run.lines.append(line)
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
    interesting = [ln for ln in lines if "rror" in ln or "line" in ln.lower()]
    detail = interesting[0] if interesting else (lines[-1] if lines else "no output")
    return f"{model}: pomdpsol failed with exit code {code}: {detail}"


def solve(binary: str, model_path, out_path, precision=None, timeout=None, memory=None,
          extra=(), on_row=None) -> ApplRun:
    """Run pomdpsol on model_path; the policy lands at out_path only if one was written."""
    model_path = Path(model_path).resolve()
    out_path = Path(out_path)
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
        try:
            proc = subprocess.Popen(cmd, cwd=tmp, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                    text=True, errors="replace", start_new_session=True)
        except OSError as e:
            raise SolverError(f"cannot run {binary}: {e.strerror}") from None
        try:
            for line in proc.stdout:
                row = parse_line(run, line.rstrip("\n"))
                if row is not None and on_row is not None:
                    on_row(row)
            err = proc.stderr.read()
            code = proc.wait()
        except KeyboardInterrupt:
            proc.send_signal(signal.SIGINT)  # APPL writes its policy on SIGINT
            for line in proc.stdout:
                parse_line(run, line.rstrip("\n"))
            err = proc.stderr.read()
            code = proc.wait()
            run.interrupted = True
        if code != 0:
            raise SolverError(error_message(code, "\n".join(run.lines), err, str(model_path)))
        if not policy.exists():
            raise SolverError(f"{model_path}: pomdpsol exited 0 but wrote no policy")
        if run.rows and not all(math.isfinite(v) for v in (run.lower, run.upper)):
            raise SolverError(f"{model_path}: pomdpsol's bounds are not finite ({run.lower}, {run.upper}): "
                              "the rewards overflow; no policy was written")
        install(policy, out_path)
    return run
