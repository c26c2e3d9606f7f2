"""The study's web server (Flask): consent, instructions, the rounds, the
questionnaire and a completion code; a JSON API with the same rules; admin views
behind a secret. The robot acts through the Executor's belief update; each step
is committed before the answer, and a round is replayed from the database after
a restart or a reload."""
from __future__ import annotations

import contextlib
import hashlib
import hmac
import json
import math
import re
import threading
import time
import unicodedata
from collections import OrderedDict

from flask import Flask, Response, abort, jsonify, make_response, redirect, render_template, request, url_for
from werkzeug.exceptions import HTTPException

from ..tasks.table import UTTERANCES
from . import export
from .conditions import Study
from .db import AlreadyStarted, Store
from .robots import Robot

COOKIE = "momdp_token"
MAX_BODY = 16 * 1024
TOKEN = re.compile(r"^[A-Za-z0-9_-]{20,64}$")
EXTERNAL = re.compile(r"^[A-Za-z0-9_.:-]{1,64}$")
PLATFORM_KEYS = ("PROLIFIC_PID", "workerId", "participant")
MOVES = ("cw", "ccw")
GOALS = ("goal1", "goal2")
DIRECTION = {"cw": "clockwise", "ccw": "counter-clockwise"}


class Bad(Exception):
    """A request the participant's client got wrong: status and a message safe to show."""

    def __init__(self, status: int, message: str):
        super().__init__(message)
        self.status, self.message = status, message


class Live:
    """The rounds in play, one lock per participant; the database is the truth."""

    def __init__(self, store: Store, study: Study, robots: dict, cache: int = 20000):
        self.store, self.study, self.robots, self.cache = store, study, robots, cache
        self.rounds: OrderedDict = OrderedDict()
        self.guard = threading.Lock()
        self.locks: dict = {}

    def lock(self, pid: int) -> threading.Lock:
        with self.guard:
            return self.locks.setdefault(pid, threading.Lock())

    def round(self, p: dict):
        """The participant's current round, replayed from its committed steps when not cached."""
        key = (p["id"], p["round"])
        with self.guard:
            r = self.rounds.get(key)
            if r is not None:
                self.rounds.move_to_end(key)
                return r
        prev = self.store.outcomes(p["id"]).get(p["round"] - 1)
        r = self.robots[p["condition"]].new_round(p["round"], prev)
        for st in self.store.steps(p["id"], p["round"]):
            r.play(st["human"], st["action"])
            r.last = st | {"agreed": None}
        with self.guard:
            self.rounds[key] = r
            while len(self.rounds) > self.cache:
                self.rounds.popitem(last=False)
        return r

    def forget(self, p: dict):
        with self.guard:
            self.rounds.pop((p["id"], p["round"]), None)

    # --- the rules, shared by the pages and the API -----------------------------
    def after_round(self, rnd: int) -> dict:
        if self.study.questions_after("round"):
            return {"phase": "questions"}
        return self.after_questions(rnd)

    def after_questions(self, rnd: int) -> dict:
        if rnd < self.study.rounds:
            return {"phase": "play", "round": rnd + 1}
        if self.study.questions_after("end"):
            return {"phase": "final"}
        return {"phase": "done", "finished_at": time.time()}

    def goal(self, p: dict, goal) -> None:
        need_phase(p, "instructions")
        if goal not in GOALS:
            raise Bad(400, "choose goal1 or goal2")
        self.store.set_participant(p["id"], goal_pref=goal, phase="play")

    def step(self, p: dict, rnd, step, move) -> dict:
        for name, v in (("round", rnd), ("step", step)):
            if isinstance(v, bool) or not isinstance(v, int):
                raise Bad(400, f"{name} must be a whole number")
        if move not in MOVES:
            raise Bad(400, "move must be cw or ccw")
        with self.lock(p["id"]):
            p = self.store.participant_by_id(p["id"])
            if p["phase"] != "play" or rnd != p["round"]:
                raise Bad(409, "that round is not being played")
            r = self.round(p)
            if step <= r.steps:  # a retried or repeated request: what was recorded stands
                raise Bad(409, f"step {step} was already played")
            if step != r.steps + 1:
                raise Bad(409, f"the next step is {r.steps + 1}")
            try:
                rec = r.play(move)
                after = self.after_round(rnd) if rec["outcome"] else None
                stored = self.store.add_step(p["id"], rnd, rec, after)
            except BaseException:
                self.forget(p)  # the round in memory moved on; the database did not
                raise
            if not stored:
                self.forget(p)
                raise Bad(409, f"step {step} was already played")
            r.last = rec
            if rec["outcome"]:
                self.forget(p)
        return rec

    def answer(self, p: dict, rnd, values) -> None:
        if isinstance(rnd, bool) or not isinstance(rnd, int):
            raise Bad(400, "round must be a whole number")
        if p["phase"] not in ("questions", "final"):
            raise Bad(409, "no questions are open")
        want = p["round"] if p["phase"] == "questions" else 0
        if rnd != want:
            raise Bad(409, "those questions are not open")
        if not isinstance(values, dict):
            raise Bad(400, "answers must be an object of item: value")
        items = self.study.questions_after("round" if p["phase"] == "questions" else "end")
        known = {q.id for q in items}
        extra = sorted(set(values) - known)
        if extra:
            raise Bad(400, f"unknown question {str(extra[0])[:40]!r}")
        clean = {}
        for q in items:
            v = values.get(q.id)
            if v is None or v == "":
                if q.required:
                    raise Bad(400, f"please answer: {q.text}")
                continue
            clean[q.id] = check_answer(q, v)
        fields = (self.after_questions(p["round"]) if p["phase"] == "questions"
                  else {"phase": "done", "finished_at": time.time()})
        with self.lock(p["id"]):
            cur = self.store.participant_by_id(p["id"])
            if (cur["phase"], cur["round"]) != (p["phase"], p["round"]):
                raise Bad(409, "those questions were already answered")
            self.store.add_answers(p["id"], want, clean, fields)

    def view(self, p: dict) -> dict:
        """Everything a page or the API shows a participant about their own session."""
        out = {"phase": p["phase"], "round": p["round"], "rounds": self.study.rounds}
        if p["phase"] == "play":
            r = self.round(p)
            out.update(step=r.steps, next_step=r.steps + 1, angle=r.angle, max_steps=self.study.max_steps)
            last = getattr(r, "last", None)
            out["last"] = describe(last) if last else None
            if r.steps == 0 and r.opening == "say_state":
                out["bubble"] = UTTERANCES["say_state"]
            elif last and last["action"].startswith("say"):
                out["bubble"] = UTTERANCES[last["action"]]
            if r.steps == 0 and p["round"] > 1:
                out["previous"] = self.store.outcomes(p["id"]).get(p["round"] - 1)
        elif p["phase"] in ("questions", "final"):
            if p["phase"] == "questions":
                out["outcome"] = self.store.outcomes(p["id"]).get(p["round"])
            out["questions"] = [q.__dict__ for q in self.study.questions_after(
                "round" if p["phase"] == "questions" else "end")]
        elif p["phase"] == "done":
            out["completion_code"] = p["completion_code"]
        return out


def need_phase(p, phase):
    if p["phase"] != phase:
        raise Bad(409, f"this session is at {p['phase']}, not {phase}")


def describe(rec: dict) -> dict:
    """The last step in words, as the paper's interface told it."""
    a, h = rec["action"], rec["human"]
    if a.startswith("rotate_"):
        mode = a[len("rotate_"):]
        if mode == h:
            text = f"You and the robot rotated the table {DIRECTION[h]}."
        else:
            text = (f"You tried to rotate the table {DIRECTION[h]}, the robot {DIRECTION[mode]}: "
                    "you pushed in different directions, and the table did not move.")
        robot = f"The robot rotated {DIRECTION[mode]}."
    else:
        text = f"You rotated {DIRECTION[h]}; the robot spoke instead, and the table did not move."
        robot = f'The robot said: "{UTTERANCES[a]}"'
    return {"action": a, "human": h, "text": text, "robot": robot, "step": rec["step"]}


def check_answer(q, v):
    if q.kind == "likert":
        if isinstance(v, str) and v.isdigit():
            v = int(v)
        if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= q.scale:
            raise Bad(400, f"{q.id}: a rating from 1 to {q.scale}")
        return str(v)
    if q.kind == "choice":
        if v not in q.choices:
            raise Bad(400, f"{q.id}: not one of the choices")
        return v
    if not isinstance(v, str):
        raise Bad(400, f"{q.id}: text expected")
    v = unicodedata.normalize("NFC", v)
    v = "".join(ch for ch in v if ch in "\n\t" or unicodedata.category(ch)[0] != "C").strip()
    if len(v) > q.max_length:
        raise Bad(400, f"{q.id}: at most {q.max_length} characters")
    return v


def geometry(angle_deg: float) -> dict:
    """The table seen from above: positive angles turn it counter-clockwise; at -90 the
    robot's end is at the door (top), at +90 the participant's."""
    t = math.radians(-angle_deg)  # the screen's y axis points down
    c, s = math.cos(t), math.sin(t)

    def at(dx, dy):
        return (round(150 + dx * c - dy * s, 1), round(150 + dx * s + dy * c, 1))

    corners = [at(dx, dy) for dx, dy in ((-95, -20), (95, -20), (95, 20), (-95, 20))]
    return {"table": " ".join(f"{x},{y}" for x, y in corners), "robot": at(-105, 0), "human": at(105, 0)}


GOAL_TEXT = {"goal1": "Goal 1 (the robot faces the door)", "goal2": "Goal 2 (you face the door)",
             "none": "the step limit, before either goal"}


def csrf_of(token: str) -> str:
    return hashlib.sha256(b"csrf:" + token.encode()).hexdigest()[:32]


def create_app(study: Study, store: Store, admin_secret: str, secure_cookies: bool = False,
               robots: dict | None = None) -> Flask:
    app = Flask(__name__)
    app.config.update(MAX_CONTENT_LENGTH=MAX_BODY, MAX_FORM_MEMORY_SIZE=MAX_BODY, MAX_FORM_PARTS=50,
                      JSON_SORT_KEYS=False, TEMPLATES_AUTO_RELOAD=False)
    robots = robots or {c.name: Robot(c, study.max_steps) for c in study.conditions}
    live = Live(store, study, robots)
    store.set_meta("study", json.dumps({"title": study.title, "rounds": study.rounds,
                                        "conditions": {c.name: c.log for c in study.conditions},
                                        "questions": [q.__dict__ | {"choices": list(q.choices)}
                                                      for q in study.questions]}))
    app.extensions["momdp"] = live
    app.jinja_env.globals.update(geo=geometry, goal_text=lambda g: GOAL_TEXT.get(g, "no goal"))

    def token_from_request(api: bool) -> str | None:
        auth = request.headers.get("Authorization", "")
        if api and auth.startswith("Bearer "):
            return auth[7:].strip()
        return request.cookies.get(COOKIE)

    def participant(api: bool = False) -> dict | None:
        tok = token_from_request(api)
        if not tok or not TOKEN.match(tok):
            return None
        p = store.participant(tok)
        if p is not None:
            p["token"] = tok
            if p["condition"] not in robots:
                raise Bad(410, "this study no longer runs your condition; thank you for taking part")
        return p

    def form_participant() -> dict:
        p = participant()
        if p is None:
            raise Bad(403, "your session was not found: start again from the first page")
        if not hmac.compare_digest(request.form.get("csrf", ""), csrf_of(p["token"])):
            raise Bad(403, "this form is out of date: reload the page")
        return p

    def page_for(p) -> str:
        return url_for({"instructions": "instructions", "play": "play", "questions": "questions",
                        "final": "questions", "done": "done"}[p["phase"]])

    def render(name, p=None, **kw):
        view = live.view(p) if p else {}
        resp = make_response(render_template(name, study=study, view=view,
                                             csrf=csrf_of(p["token"]) if p else "", **kw))
        return resp

    @contextlib.contextmanager
    def stale_form_goes_on(p):
        """A form from an older page (a second tab, a double click, the back button) is
        not an error for a participant: nothing is recorded and they see where they are."""
        try:
            yield
        except Bad as err:
            if err.status != 409:
                raise
            abort(redirect(page_for(store.participant_by_id(p["id"])), 303))

    def at_phase(*phases):
        p = participant()
        if p is None:
            return None, redirect(url_for("consent"), 303)
        if p["phase"] not in phases:
            return None, redirect(page_for(p), 303)
        return p, None

    @app.after_request
    def headers(resp: Response):
        resp.headers["Content-Security-Policy"] = ("default-src 'self'; img-src 'self' data:; "
                                                   "style-src 'self'; script-src 'self'; frame-ancestors 'none'; "
                                                   "form-action 'self'; base-uri 'none'")
        resp.headers["X-Content-Type-Options"] = "nosniff"
        resp.headers["X-Frame-Options"] = "DENY"
        resp.headers["Referrer-Policy"] = "no-referrer"
        if not request.path.startswith("/static/"):
            resp.headers["Cache-Control"] = "no-store"
        return resp

    @app.errorhandler(Bad)
    def bad(err: Bad):
        return error_response(err.status, err.message)

    @app.errorhandler(AlreadyStarted)
    def twice(err):
        return error_response(409, "this worker id has already taken part in the study; if you started it "
                                   "here, go on in the browser you used")

    @app.errorhandler(HTTPException)
    def http_error(err: HTTPException):
        msg = {413: "the request is too large", 404: "no such page", 405: "method not allowed"}.get(
            err.code, err.name.lower())
        return error_response(err.code or 400, msg)

    @app.errorhandler(Exception)
    def crash(err: Exception):
        app.logger.exception("internal error on %s %s", request.method, request.path)
        return error_response(500, "something went wrong on our side; please try again")

    def error_response(status, message):
        if request.path.startswith("/api/") or request.path.startswith("/admin/export"):
            return jsonify(error=message), status
        return render_template("error.html", study=study, status=status, message=message), status

    # --- pages ----------------------------------------------------------------
    @app.get("/")
    def consent():
        p = participant()
        if p is not None:
            return redirect(page_for(p), 303)
        ext = next((request.args[k] for k in PLATFORM_KEYS if k in request.args), "")
        if ext and not EXTERNAL.match(ext):
            raise Bad(400, "the worker id in the link is not valid")
        return render("consent.html", external_id=ext)

    @app.post("/consent")
    def give_consent():
        if request.form.get("agree") != "yes":
            raise Bad(400, "please tick the box to agree before you start")
        ext = request.form.get("external_id", "") or None
        if ext is not None and not EXTERNAL.match(ext):
            raise Bad(400, "the worker id is not valid")
        p = participant()
        if p is None:
            tok, p = store.create_participant({c.name: c.log for c in study.conditions}, ext, study.completion_code)
        else:
            tok = p["token"]
        resp = redirect(url_for("instructions"), 303)
        resp.set_cookie(COOKIE, tok, max_age=14 * 24 * 3600, httponly=True, samesite="Strict",
                        secure=secure_cookies, path="/")
        return resp

    @app.route("/instructions", methods=["GET", "POST"])
    def instructions():
        if request.method == "POST":
            p = form_participant()
            with stale_form_goes_on(p):
                live.goal(p, request.form.get("goal"))
            return redirect(url_for("play"), 303)
        p, go = at_phase("instructions")
        return go or render("instructions.html", p)

    @app.route("/play", methods=["GET", "POST"])
    def play():
        if request.method == "POST":
            p = form_participant()
            with stale_form_goes_on(p):
                live.step(p, _int(request.form.get("round")), _int(request.form.get("step")),
                          request.form.get("move"))
            return redirect(url_for("play"), 303)
        p, go = at_phase("play")
        return go or render("play.html", p)

    @app.route("/questions", methods=["GET", "POST"])
    def questions():
        if request.method == "POST":
            p = form_participant()
            items = live.study.questions_after("round" if p["phase"] == "questions" else "end")
            values = {q.id: request.form.get(q.id) for q in items if request.form.get(q.id) not in (None, "")}
            extra = set(request.form) - {q.id for q in items} - {"csrf", "round"}
            if extra:
                raise Bad(400, "unknown field in the form")
            with stale_form_goes_on(p):
                live.answer(p, _int(request.form.get("round")), values)
            return redirect(url_for("consent"), 303)
        p, go = at_phase("questions", "final")
        return go or render("questions.html", p)

    @app.get("/done")
    def done():
        p, go = at_phase("done")
        return go or render("done.html", p)

    # --- the JSON API (the same rules; a bearer token) ---------------------------
    def body() -> dict:
        if not request.is_json:
            raise Bad(415, "send JSON (Content-Type: application/json)")
        try:  # bounded by MAX_CONTENT_LENGTH; deep nesting, NaN and repeated keys refused
            data = json.loads(request.get_data(cache=False), object_pairs_hook=_unique_keys,
                              parse_constant=_no_constant)
        except (ValueError, RecursionError) as err:
            raise Bad(400, str(err) if isinstance(err, _BadJSON) else "the body is not valid JSON") from None
        if not isinstance(data, dict):
            raise Bad(400, "the body is not a JSON object")
        return data

    def api_participant() -> dict:
        p = participant(api=True)
        if p is None:
            raise Bad(401, "unknown or missing token")
        return p

    def only(data: dict, *keys):
        extra = sorted(set(data) - set(keys))
        if extra:
            raise Bad(400, f"unknown field {str(extra[0])[:40]!r}")

    @app.post("/api/v1/session")
    def api_start():
        data = body()
        only(data, "consent", "external_id")
        if data.get("consent") is not True:
            raise Bad(400, "consent must be true")
        ext = data.get("external_id")
        if ext is not None and (not isinstance(ext, str) or not EXTERNAL.match(ext)):
            raise Bad(400, "external_id: 1 to 64 letters, digits or _.:-")
        tok, p = store.create_participant({c.name: c.log for c in study.conditions}, ext, study.completion_code)
        return jsonify(token=tok, **live.view(p)), 201

    @app.get("/api/v1/session")
    def api_view():
        return jsonify(live.view(api_participant()))

    @app.post("/api/v1/goal")
    def api_goal():
        data, p = body(), api_participant()
        only(data, "goal")
        live.goal(p, data.get("goal"))
        return jsonify(live.view(store.participant_by_id(p["id"])))

    @app.post("/api/v1/step")
    def api_step():
        data, p = body(), api_participant()
        only(data, "round", "step", "move")
        rec = live.step(p, data.get("round"), data.get("step"), data.get("move"))
        cur = store.participant_by_id(p["id"])
        return jsonify(played=describe(rec), ended=rec["outcome"], **live.view(cur))

    @app.post("/api/v1/answers")
    def api_answers():
        data, p = body(), api_participant()
        only(data, "round", "answers")
        live.answer(p, data.get("round"), data.get("answers"))
        return jsonify(live.view(store.participant_by_id(p["id"])))

    @app.get("/healthz")
    def health():
        return jsonify(ok=True)

    # --- admin (HTTP basic auth with the start-up secret) --------------------------
    def admin_only():
        auth = request.authorization
        given = (auth.password or "") if auth else ""
        if not auth or not hmac.compare_digest(given.encode(), admin_secret.encode()):
            resp = error_response(401, "the admin views need the secret set at start-up")
            resp = make_response(resp)
            resp.headers["WWW-Authenticate"] = 'Basic realm="momdp-web admin"'
            abort(resp)

    @app.get("/admin")
    def admin():
        admin_only()
        return render_template("admin.html", study=study, counts=store.counts(), view={},
                               texts=store.recent_texts([q.id for q in study.questions if q.kind == "text"]))

    @app.get("/admin/export/logs.csv")
    def admin_logs():
        admin_only()
        return Response(export.logs_csv(store), mimetype="text/csv",
                        headers={"Content-Disposition": "attachment; filename=logs.csv"})

    @app.get("/admin/export/participants.csv")
    def admin_participants():
        admin_only()
        return Response(export.participants_csv(store), mimetype="text/csv",
                        headers={"Content-Disposition": "attachment; filename=participants.csv"})

    return app


class _BadJSON(ValueError):
    pass


def _unique_keys(pairs):
    keys = [k for k, _ in pairs]
    if len(set(keys)) != len(keys):
        raise _BadJSON("a key is given twice in the JSON object")
    return dict(pairs)


def _no_constant(name):
    raise _BadJSON(f"{name} is not a JSON number")


def _int(text):
    if text is None or not re.fullmatch(r"\d{1,6}", text):
        raise Bad(400, "a whole number is expected")
    return int(text)
