"""The study's web server (Flask): consent, instructions, the rounds, the
questionnaire and a completion code; a JSON API with the same rules; admin views
behind a secret. The robot acts through the Executor's belief update; each step
is committed before the answer, and a round is replayed from the database after
a restart or a reload. This module assembles the app: the shared state, the
security headers on every reply, the error replies, and the three blueprints."""
from __future__ import annotations

import json
from urllib.parse import urlsplit

from flask import Flask, Response, current_app, request
from werkzeug.exceptions import HTTPException

from ..errors import ConfigError
from . import admin, api, pages
from .conditions import Study, column_clash
from .context import SessionLimit, State, error_response
from .db import AlreadyStarted, Store
from .robots import Robot
from .rounds import Bad, Live

MAX_BODY = 16 * 1024
CSP = ("default-src 'self'; img-src 'self' data:; style-src 'self'; script-src 'self'; "
       "frame-ancestors 'none'; form-action 'self'; base-uri 'none'")


SESSIONS_PER_CLIENT = 30  # new sessions per client address and hour (a lab behind one NAT: raise it)


def create_app(study: Study, store: Store, admin_secret: str, secure_cookies: bool = False,
               robots: dict | None = None, sessions_per_client: int = SESSIONS_PER_CLIENT) -> Flask:
    app = Flask(__name__)
    app.config.update(MAX_CONTENT_LENGTH=MAX_BODY, MAX_FORM_MEMORY_SIZE=MAX_BODY, MAX_FORM_PARTS=50,
                      JSON_SORT_KEYS=False, TEMPLATES_AUTO_RELOAD=False)
    robots = robots or {c.name: Robot(c, study.max_steps) for c in study.conditions}
    app.extensions["momdp"] = State(Live(store, study, robots), admin_secret, secure_cookies,
                                    SessionLimit(sessions_per_client))
    describe_study(store, study)
    app.before_request(same_origin)
    app.before_request(one_value_each)
    app.after_request(headers)
    for kind, handler in ((Bad, bad), (AlreadyStarted, twice), (HTTPException, http_error), (Exception, crash)):
        app.register_error_handler(kind, handler)
    for blueprint in (pages.bp, api.bp, admin.bp):
        app.register_blueprint(blueprint)
    return app


def describe_study(store: Store, study: Study) -> None:
    """The study as the exports and the report read it later, without the study file. A
    question an earlier study file had and this one no longer has (renamed, say) is kept,
    marked retired, so the answers stored under it stay in every export."""
    questions = [q.__dict__ | {"choices": list(q.choices)} for q in study.questions]
    ids = {q["id"] for q in questions}
    before = json.loads(store.meta("study") or "{}").get("questions", [])
    retired = [q | {"retired": True} for q in before if q.get("id") not in ids]
    was = {q.get("id"): q.get("after") for q in before}
    for i, q in enumerate(study.questions):  # a new id whose columns are an old one's: their answers would mix
        why = column_clash(q.id, q.after, retired)
        if why:
            raise ConfigError(f"{study.path}: key 'question[{i}].id': {why} (a question of an earlier study file, "
                              f"whose answers {store.shown} keeps); choose another id")
        if was.get(q.id, q.after) != q.after and store.answered(q.id):  # its answers' columns would change
            raise ConfigError(f"{study.path}: key 'question[{i}].after': {q.id!r} was asked "
                              f"{'after each round' if was[q.id] == 'round' else 'at the end'} by an earlier study "
                              f"file, and {store.shown} holds answers to it; keep its `after` or choose another id")
    questions += retired
    store.set_meta("study", json.dumps({"title": study.title, "rounds": study.rounds,
                                        "conditions": {c.name: c.log for c in study.conditions},
                                        "questions": questions}))


def same_origin() -> None:
    """A POST (any method that changes something) comes from the study's own pages: its
    Origin, or without one its Referer, names this host (the Host header, as
    request.host has it). A browser sends Origin on every cross-site POST, so a request
    with neither is not a forged one from a foreign page (curl, an API client) and
    passes; `Origin: null` (a sandboxed frame, a data: page) does not."""
    if request.method in ("GET", "HEAD", "OPTIONS"):
        return None
    origin = request.headers.get("Origin")
    source = origin if origin is not None else request.headers.get("Referer")
    if source is None:
        return None
    try:
        parts = urlsplit(source.strip())
        ok = parts.scheme in ("http", "https") and _host(parts.netloc) == _host(request.host)
    except ValueError:
        ok = False
    if not ok:
        raise Bad(403, "this form was sent from another site; open the study's own page and try again")
    return None


def one_value_each() -> None:
    """A key given twice in a link's query or in a form is a 400, as a repeated key is in
    the JSON API's body: which value a handler saw would be chance (the first, in Werkzeug)."""
    sources = (("link", request.args), ("form", request.form if request.method == "POST" else None))
    for where, values in sources:
        for key, given in (values.lists() if values else ()):
            if len(given) > 1:
                raise Bad(400, f"the {where} gives the field {key[:40]!r} {len(given)} times; send it once")
    return None


def _host(netloc: str) -> str:
    netloc = netloc.lower()
    for default in (":80", ":443"):
        if netloc.endswith(default):
            return netloc[:-len(default)]
    return netloc


def headers(resp: Response) -> Response:
    resp.headers["Content-Security-Policy"] = CSP
    resp.headers["X-Content-Type-Options"] = "nosniff"
    resp.headers["X-Frame-Options"] = "DENY"
    # same-origin, not no-referrer: under no-referrer a browser sends `Origin: null` with the
    # study's own forms, and same_origin could not tell them from a foreign page's
    resp.headers["Referrer-Policy"] = "same-origin"
    if not request.path.startswith("/static/"):
        resp.headers["Cache-Control"] = "no-store"
    return resp


def bad(err: Bad):
    return error_response(err.status, err.message)


def twice(err: AlreadyStarted):
    return error_response(409, "this worker id has already taken part in the study; if you started it "
                               "here, go on in the browser you used")


def http_error(err: HTTPException):
    msg = {413: "the request is too large", 404: "no such page", 405: "method not allowed"}.get(
        err.code, err.name.lower())
    return error_response(err.code or 400, msg)


def crash(err: Exception):
    current_app.logger.exception("internal error on %s %s", request.method, request.path)
    return error_response(500, "something went wrong on our side; please try again")
