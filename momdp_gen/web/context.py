"""What every page, API call and admin view reaches for during a request: the
study's state that `create_app` hangs on the app, the participant a request's
token names, the form token that goes with it, and the error reply (JSON for the
API and the exports, a page for a browser)."""
from __future__ import annotations

import hashlib
import re
import threading
import time
from collections import OrderedDict, deque
from dataclasses import dataclass, field

from flask import current_app, jsonify, render_template, request

from .rounds import Bad, Live

COOKIE = "momdp_token"
TOKEN = re.compile(r"[A-Za-z0-9_-]{20,64}")  # always fullmatch: `$` matches before a final "\n"
EXTERNAL = re.compile(r"[A-Za-z0-9_.:-]{1,64}")


class SessionLimit:
    """At most `n` new sessions per client address in any `window` seconds (n 0: no
    bound), so one client cannot fill the database and the server's memory with
    sessions. Its own memory is bounded: the `clients` addresses seen last."""

    def __init__(self, n: int, window: float = 3600.0, clients: int = 100_000, clock=time.monotonic):
        self.n, self.window, self.clients, self.clock = n, window, clients, clock
        self.seen: OrderedDict = OrderedDict()
        self.guard = threading.Lock()

    def take(self, client: str) -> bool:
        """True, and one new session counted, when `client` is under its bound."""
        if not self.n:
            return True
        now = self.clock()
        with self.guard:
            times = self.seen.pop(client, None) or deque()
            while times and times[0] <= now - self.window:
                times.popleft()
            ok = len(times) < self.n
            if ok:
                times.append(now)
            self.seen[client] = times
            while len(self.seen) > self.clients:
                self.seen.popitem(last=False)
        return ok


@dataclass(frozen=True)
class State:
    """One study's server state, built once by `create_app`: the rounds in play (which
    hold the study, the database and the robots) and the two start-up settings."""

    live: Live
    admin_secret: str
    secure_cookies: bool
    limit: SessionLimit = field(default_factory=lambda: SessionLimit(0))

    @property
    def study(self):
        return self.live.study

    @property
    def store(self):
        return self.live.store


def state() -> State:
    """The state of the app serving this request (a process may hold several apps: the tests)."""
    return current_app.extensions["momdp"]


def csrf_of(token: str) -> str:
    return hashlib.sha256(b"csrf:" + token.encode()).hexdigest()[:32]


def only(fields, *keys) -> None:
    """A JSON body's or a form's fields are the request's own: anything else is a 400
    (never taken for a stale form)."""
    extra = sorted(set(fields) - set(keys))
    if extra:
        raise Bad(400, f"unknown field {str(extra[0])[:40]!r}")


def token_from_request(api: bool) -> str | None:
    auth = request.headers.get("Authorization", "")
    if api and auth.startswith("Bearer "):
        return auth[7:].strip()
    given = request.cookies.getlist(COOKIE)
    if len(given) > 1:  # the server sets one; another is a sibling site's (a parent domain's): which is yours?
        raise Bad(400, "your browser sends two study cookies: clear this site's cookies and open the link again")
    return given[0] if given else None


def participant(api: bool = False) -> dict | None:
    """The participant the request's token names (the cookie; with `api`, a bearer token
    first), or None; a condition the study no longer runs is a 410."""
    tok = token_from_request(api)
    if not tok or not TOKEN.fullmatch(tok):
        return None
    s = state()
    p = s.store.participant(tok)
    if p is not None:
        p["token"] = tok
        if p["condition"] not in s.live.robots:
            raise Bad(410, "this study no longer runs your condition; thank you for taking part")
    return p


def new_participant(external_id: str | None) -> tuple[str, dict]:
    """A new participant, assigned to a condition, as the consent page and the API make
    one; a client over its bound of new sessions is a 429."""
    if not state().limit.take(request.remote_addr or "unknown"):
        raise Bad(429, "too many new sessions from your network in the last hour; please try again later")
    study = state().study
    return state().store.create_participant({c.name: c.log for c in study.conditions}, external_id,
                                            study.completion_code)


def error_response(status: int, message: str):
    """The API and the exports answer in JSON; a browser gets the error page."""
    if request.path.startswith("/api/") or request.path.startswith("/admin/export"):
        return jsonify(error=message), status
    return render_template("error.html", study=state().study, status=status, message=message), status
