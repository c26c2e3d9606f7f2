"""JSON-lines protocol for a robot controller (`momdp-run serve`).

Requests, one JSON object per line:
  {"cmd": "reset"}  (optionally "x": NAME or index, "belief": [P(y) per joint hidden value])
  {"cmd": "act"}
  {"cmd": "observe", "next_x": NAME or index, "obs": NAME or index}
      (next_x is required when the model has observable states, obs when it has
      more than one observation; an observe needs an act before it)
  {"cmd": "belief"}
Every line gets exactly one reply, one JSON object on one line (ASCII): the state
(`x`, `belief`, `done`) with `action` or `probability`, or {"error": ...} for a bad
line, and the session goes on. Lines longer than MAX_LINE bytes are refused
without being held in memory. `done` is true at a terminal state (a goal, an
absorbing exit); `act` there is an error until the next `reset`.
"""
from __future__ import annotations

import json

from ..runtime import strictjson
from .executor import Executor

MAX_LINE = 1 << 20  # bytes per request line, newline excluded
KEYS = {"reset": {"x", "belief"}, "act": set(), "observe": {"next_x", "obs"}, "belief": set()}


class BadRequest(ValueError):
    pass


def _show(value) -> str:
    """A short, printable rendering of what the client sent, for an error message."""
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def parse(line: bytes | str) -> dict:
    """One request line into a dict; BadRequest with a one-line reason otherwise."""
    if isinstance(line, bytes):
        try:
            line = line.decode("utf-8")
        except UnicodeDecodeError as e:
            raise BadRequest(f"not UTF-8 (byte {e.start})") from None
    if not line.strip():
        raise BadRequest("empty line: a request is a JSON object with a 'cmd'")
    try:
        req = strictjson.loads(line)
    except strictjson.Refused as e:
        raise BadRequest(f"key {_show(e.key)} given twice" if e.key is not None else str(e)) from None
    except RecursionError:
        raise BadRequest("not JSON: nested too deeply") from None
    except json.JSONDecodeError as e:
        raise BadRequest(f"not JSON: {e.msg} at column {e.colno}") from None
    except ValueError as e:  # e.g. an integer of thousands of digits
        raise BadRequest(f"not JSON: {str(e).splitlines()[0]}") from None
    if not isinstance(req, dict) or "cmd" not in req:
        raise BadRequest("a request is a JSON object with a 'cmd'")
    cmd = req["cmd"]
    if not isinstance(cmd, str) or cmd not in KEYS:
        raise BadRequest(f"unknown cmd {_show(cmd)} (reset, act, observe, belief)")
    extra = sorted(set(req) - KEYS[cmd] - {"cmd"})
    if extra:
        allowed = ", ".join(sorted(KEYS[cmd])) or "none"
        raise BadRequest(f"{cmd}: unknown key {_show(extra[0])} (allowed: {allowed})")
    return req


class Session:
    def __init__(self, model, policy, lookahead=False):
        self.m = model
        self.ex = Executor(model, policy, lookahead)
        self.x_index = {n: i for i, n in enumerate(model.x_names)}
        self.o_index = {n: i for i, n in enumerate(model.obs_names)}
        self.terminal = model.terminal_states()
        self.pending = None  # the action of the last act, until its observe

    @property
    def done(self) -> bool:
        return self.ex.x in self.terminal

    def state(self) -> dict:
        return {"x": self.m.x_names[self.ex.x] if self.m.x_vars else None,
                "belief": {k: [float(p) for p in v] for k, v in self.m.hidden_marginals(self.ex.b).items()},
                "done": self.done}

    def _index(self, value, table, n, what):
        if isinstance(value, bool) or not isinstance(value, (int, str)):
            raise BadRequest(f"{what} must be a name or an index, not {_show(value)}")
        if isinstance(value, int):
            if not 0 <= value < n:
                raise BadRequest(f"{what} index {_show(value)} out of range (0 to {n - 1})")
            return value
        if value in table:
            return table[value]
        raise BadRequest(f"unknown {what} {_show(value)}")

    def handle(self, line: bytes | str) -> dict:
        """The one reply to one request line."""
        try:
            return self._handle(parse(line))
        except ValueError as e:  # BadRequest, or the executor refusing a value
            return {"error": str(e)}

    def _handle(self, req: dict) -> dict:
        cmd = req["cmd"]
        if cmd == "reset":
            x = self._index(req["x"], self.x_index, self.m.n_x, "x") if "x" in req else None
            belief = req.get("belief")
            if belief is not None and not (isinstance(belief, list) and
                                           all(isinstance(p, (int, float)) and not isinstance(p, bool)
                                               for p in belief)):
                raise BadRequest(f"belief must be a list of {self.m.n_y} numbers")
            self.ex.reset(x, belief)
            self.pending = None
            return {"ok": True, **self.state()}
        if cmd == "act":
            if self.done:
                return {"error": f"the episode is over at {self.m.x_names[self.ex.x]}: send reset",
                        "done": True}
            self.pending = self.ex.act()
            return {"action": self.m.action_names[self.pending], **self.state()}
        if cmd == "observe":
            if self.pending is None:
                return {"error": "observe needs an act before it (one observe per act)", "done": self.done}
            if "next_x" not in req and self.m.x_vars:
                raise BadRequest("observe needs next_x")
            if "obs" not in req and self.m.n_o > 1:
                raise BadRequest("observe needs obs")
            x2 = self._index(req.get("next_x", 0), self.x_index, self.m.n_x, "next_x")
            o = self._index(req.get("obs", 0), self.o_index, self.m.n_o, "obs")
            p = self.ex.observe(x2, o, self.pending)
            self.pending = None
            out = {"probability": p, **self.state()}
            if self.ex.surprise:
                out["warning"] = "zero-probability observation: belief unchanged"
            return out
        return self.state()  # belief


def lines(stream, cap: int = MAX_LINE):
    """Request lines from a binary stream, without their newline; a line longer than
    `cap` yields None (its rest is read and dropped in pieces, never held whole)."""
    while True:
        line = stream.readline(cap + 1)
        if not line:
            return
        if line.endswith(b"\n"):
            yield line[:-1].rstrip(b"\r")
            continue
        if len(line) <= cap:  # the last line, without a newline
            yield line.rstrip(b"\r")
            return
        while line and not line.endswith(b"\n"):  # over the cap: skip to its end
            line = stream.readline(cap + 1)
        yield None


def run(session: Session, stdin, stdout, cap: int = MAX_LINE) -> None:
    """The serve loop: one reply, flushed, per line of the binary stdin."""
    for line in lines(stdin, cap):
        reply = {"error": f"line longer than {cap} bytes: refused"} if line is None else session.handle(line)
        stdout.write(json.dumps(reply) + "\n")
        stdout.flush()
