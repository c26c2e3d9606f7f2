"""The JSON API under /api/v1: the pages' rules for a client that holds a bearer
token instead of a cookie. A body is one strict JSON object (repeated keys, NaN
and unknown fields refused), so no request can name another participant; and
/healthz for a load balancer."""
from __future__ import annotations

from flask import Blueprint, jsonify, request

from ..runtime import strictjson
from .context import EXTERNAL, new_participant, only, participant, state
from .rounds import Bad, describe

bp = Blueprint("api", __name__)


def body() -> dict:
    if not request.is_json:
        raise Bad(415, "send JSON (Content-Type: application/json)")
    try:  # bounded by MAX_CONTENT_LENGTH; deep nesting, NaN and repeated keys refused
        data = strictjson.loads(request.get_data(cache=False))
    except strictjson.Refused as err:
        raise Bad(400, "a key is given twice in the JSON object" if err.key is not None else str(err)) from None
    except (ValueError, RecursionError):
        raise Bad(400, "the body is not valid JSON") from None
    if not isinstance(data, dict):
        raise Bad(400, "the body is not a JSON object")
    return data


def bearer_participant() -> dict:
    p = participant(api=True)
    if p is None:
        raise Bad(401, "unknown or missing token")
    return p


def current_view(p: dict) -> dict:
    """The session as it is now in the database, after a request changed it."""
    return state().live.view(state().store.participant_by_id(p["id"]))


@bp.post("/api/v1/session")
def start():
    data = body()
    only(data, "consent", "external_id")
    if data.get("consent") is not True:
        raise Bad(400, "consent must be true")
    ext = data.get("external_id")
    if ext is not None and (not isinstance(ext, str) or not EXTERNAL.fullmatch(ext)):
        raise Bad(400, "external_id: 1 to 64 letters, digits or _.:-")
    tok, p = new_participant(ext)
    return jsonify(token=tok, **state().live.view(p)), 201


@bp.get("/api/v1/session")
def view():
    return jsonify(state().live.view(bearer_participant()))


@bp.post("/api/v1/goal")
def goal():
    data, p = body(), bearer_participant()
    only(data, "goal")
    state().live.goal(p, data.get("goal"))
    return jsonify(current_view(p))


@bp.post("/api/v1/step")
def step():
    data, p = body(), bearer_participant()
    only(data, "round", "step", "move")
    rec = state().live.step(p, data.get("round"), data.get("step"), data.get("move"))
    return jsonify(played=describe(rec), ended=rec["outcome"], **current_view(p))


@bp.post("/api/v1/answers")
def answers():
    data, p = body(), bearer_participant()
    only(data, "round", "answers")
    state().live.answer(p, data.get("round"), data.get("answers"))
    return jsonify(current_view(p))


@bp.get("/healthz")
def health():
    return jsonify(ok=True)
