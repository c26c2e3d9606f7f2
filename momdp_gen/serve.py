"""JSON-lines protocol for a robot controller (`momdp-run serve`).

Requests: {"cmd": "reset"} | {"cmd": "act"} | {"cmd": "observe", "next_x": NAME or index,
"obs": NAME or index (optional)} | {"cmd": "belief"}. Every reply is one JSON object; a
malformed request gets {"error": ...} and the session goes on."""
from __future__ import annotations

import json

from .executor import Executor


class Session:
    def __init__(self, model, policy, lookahead=False):
        self.m = model
        self.ex = Executor(model, policy, lookahead)
        self.x_index = {n: i for i, n in enumerate(model.x_names)}
        self.o_index = {n: i for i, n in enumerate(model.obs_names)}

    def state(self) -> dict:
        return {"x": self.m.x_names[self.ex.x] if self.m.x_vars else None,
                "belief": {k: [float(p) for p in v] for k, v in self.m.hidden_marginals(self.ex.b).items()}}

    def _index(self, value, table, n, what):
        if isinstance(value, bool):
            raise ValueError(f"{what} must be a name or an index")
        if isinstance(value, int):
            if not 0 <= value < n:
                raise ValueError(f"{what} index {value} out of range")
            return value
        if isinstance(value, str) and value in table:
            return table[value]
        raise ValueError(f"unknown {what} {value!r}")

    def handle(self, line: str) -> dict:
        try:
            req = json.loads(line)
        except json.JSONDecodeError as e:
            return {"error": f"not JSON: {e.msg}"}
        if not isinstance(req, dict) or "cmd" not in req:
            return {"error": "a request is an object with a 'cmd'"}
        try:
            cmd = req["cmd"]
            if cmd == "reset":
                self.ex.reset()
                return {"ok": True, **self.state()}
            if cmd == "act":
                a = self.ex.act()
                return {"action": self.m.action_names[a], **self.state()}
            if cmd == "observe":
                if self.ex.last_action is None:
                    return {"error": "observe before act"}
                if "next_x" not in req and self.m.x_vars:
                    return {"error": "observe needs next_x"}
                x2 = self._index(req.get("next_x", 0), self.x_index, self.m.n_x, "next_x")
                o = self._index(req.get("obs", 0), self.o_index, self.m.n_o, "obs")
                p = self.ex.observe(x2, o)
                out = {"probability": p, **self.state()}
                if self.ex.surprise:
                    out["warning"] = "zero-probability observation: belief unchanged"
                return out
            if cmd == "belief":
                return self.state()
            return {"error": f"unknown cmd {cmd!r} (reset, act, observe, belief)"}
        except ValueError as e:
            return {"error": str(e)}
