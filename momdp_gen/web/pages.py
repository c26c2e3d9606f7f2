"""The participant's pages (cookies and forms): consent, instructions, the rounds,
the questionnaire and the completion code. Each page shows only the phase the
session is at and sends anyone elsewhere to theirs; a form from an older page is
not an error (nothing is recorded, the participant sees where they are)."""
from __future__ import annotations

import contextlib
import hmac
import math
import re

from flask import Blueprint, abort, current_app, make_response, redirect, render_template, request, url_for

from .context import COOKIE, EXTERNAL, csrf_of, new_participant, only, participant, state
from .rounds import TABLE, Bad

PLATFORM_KEYS = ("PROLIFIC_PID", "workerId", "participant")
PAGE_OF_PHASE = {"instructions": "pages.instructions", "play": "pages.play", "questions": "pages.questions",
                 "final": "pages.questions", "done": "pages.done"}

bp = Blueprint("pages", __name__)


@bp.app_template_global("geo")
def geometry(angle_deg: float) -> dict:
    """The table seen from above: positive angles turn it counter-clockwise; at -90 the
    robot's end is at the door (top), at +90 the participant's."""
    t = math.radians(-angle_deg)  # the screen's y axis points down
    c, s = math.cos(t), math.sin(t)

    def at(dx, dy):
        return (round(150 + dx * c - dy * s, 1), round(150 + dx * s + dy * c, 1))

    corners = [at(dx, dy) for dx, dy in ((-95, -20), (95, -20), (95, 20), (-95, 20))]
    return {"table": " ".join(f"{x},{y}" for x, y in corners), "robot": at(-105, 0), "human": at(105, 0)}


@bp.app_template_global()
def goal_text(goal) -> str:
    return TABLE.outcome_words(goal)


def form_participant() -> dict:
    """The participant posting a form: their cookie, and the form token of their pages."""
    p = participant()
    if p is None:
        raise Bad(403, "your session was not found: start again from the first page")
    given = request.form.get("csrf", "").encode("utf-8", "replace")  # compare_digest takes ASCII text only
    if not hmac.compare_digest(given, csrf_of(p["token"]).encode()):
        raise Bad(403, "this form is out of date: reload the page")
    return p


def page_for(p) -> str:
    return url_for(PAGE_OF_PHASE[p["phase"]])


def render(name, p=None, **kw):
    view = state().live.view(p) if p else {}
    if p and view["phase"] != p["phase"]:  # the round ended as it was replayed (a lowered max_steps)
        return redirect(url_for(PAGE_OF_PHASE[view["phase"]]), 303)
    return make_response(render_template(name, study=state().study, view=view,
                                         csrf=csrf_of(p["token"]) if p else "", **kw))


@contextlib.contextmanager
def stale_form_goes_on(p):
    """A form from an older page (a second tab, a double click, the back button) is
    not an error for a participant: nothing is recorded and they see where they are."""
    try:
        yield
    except Bad as err:
        if err.status != 409:
            raise
        abort(redirect(page_for(state().store.participant_by_id(p["id"])), 303))


def at_phase(*phases):
    """The participant when their session is at one of `phases`, else where to send them."""
    p = participant()
    if p is None:
        return None, redirect(url_for("pages.consent"), 303)
    if p["phase"] not in phases:
        return None, redirect(page_for(p), 303)
    return p, None


def _int(text):
    if text is None or not re.fullmatch(r"[0-9]{1,6}", text):  # not \d: that takes "٣" (any Unicode digit)
        raise Bad(400, "a whole number is expected")
    return int(text)


@bp.get("/")
def consent():
    p = participant()
    if p is not None:
        return redirect(page_for(p), 303)
    given = {request.args[k] for k in PLATFORM_KEYS if k in request.args}
    if len(given) > 1:
        raise Bad(400, f"the link gives two worker ids (as {', '.join(k for k in PLATFORM_KEYS if k in request.args)})")
    ext = given.pop() if given else ""
    if ext and not EXTERNAL.fullmatch(ext):
        raise Bad(400, "the worker id in the link is not valid")
    return render("consent.html", external_id=ext)


@bp.post("/consent")
def give_consent():
    only(request.form, "agree", "external_id")
    if request.form.get("agree") != "yes":
        raise Bad(400, "please tick the box to agree before you start")
    ext = request.form.get("external_id", "") or None
    if ext is not None and not EXTERNAL.fullmatch(ext):
        raise Bad(400, "the worker id is not valid")
    p = participant()
    tok = new_participant(ext)[0] if p is None else p["token"]
    resp = redirect(url_for("pages.instructions"), 303)
    resp.set_cookie(COOKIE, tok, max_age=14 * 24 * 3600, httponly=True, samesite="Strict",
                    secure=state().secure_cookies, path="/")
    return resp


def form_page(phases: tuple, template: str, record, then: str):
    """A page with a form: GET shows it at one of `phases`; POST records the form
    (`record(p)`, nothing when it is stale) and sends the participant on to `then`."""
    if request.method == "POST":
        p = form_participant()
        with stale_form_goes_on(p):
            record(p)
        return redirect(url_for(then), 303)
    p, go = at_phase(*phases)
    return go or render(template, p)


@bp.route("/instructions", methods=["GET", "POST"])
def instructions():
    def record(p):
        only(request.form, "csrf", "goal")
        state().live.goal(p, request.form.get("goal"))
    return form_page(("instructions",), "instructions.html", record, "pages.play")


@bp.route("/play", methods=["GET", "POST"])
def play():
    def record(p):
        only(request.form, "csrf", "round", "step", "move")
        state().live.step(p, _int(request.form.get("round")), _int(request.form.get("step")),
                          request.form.get("move"))
    return form_page(("play",), "play.html", record, "pages.play")


@bp.route("/questions", methods=["GET", "POST"])
def questions():
    def record(p):
        items = state().study.questions_after("round" if p["phase"] == "questions" else "end")
        only(request.form, "csrf", "round", *(q.id for q in items))
        values = {q.id: request.form.get(q.id) for q in items if request.form.get(q.id) not in (None, "")}
        state().live.answer(p, _int(request.form.get("round")), values)
    return form_page(("questions", "final"), "questions.html", record, "pages.consent")


@bp.get("/done")
def done():
    p, go = at_phase("done")
    return go or render("done.html", p)


@bp.get("/favicon.ico")
def favicon():
    """The pages link their icon (static/favicon.png); a browser or a crawler that asks
    for /favicon.ico by convention gets the same picture, not a 404 in its console."""
    return current_app.send_static_file("favicon.png")
