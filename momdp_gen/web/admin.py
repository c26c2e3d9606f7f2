"""The admin views, behind HTTP basic auth with the secret set at start-up (any
user name): the study's progress, the latest free-text answers, and the two
exports as downloads (the same CSVs as `momdp-run web-export`)."""
from __future__ import annotations

import hmac

from flask import Blueprint, Response, abort, make_response, render_template, request

from ..errors import MomdpError
from . import export
from .context import error_response, state

bp = Blueprint("admin", __name__)


def admin_only():
    """Abort with a 401 and a basic-auth challenge unless the request carries the secret."""
    try:
        auth = request.authorization
    except ValueError:  # werkzeug lets base64's ValueError out for a value that is not ASCII
        auth = None
    given = (auth.password or "") if auth else ""
    if not auth or not hmac.compare_digest(given.encode(), state().admin_secret.encode()):
        resp = make_response(error_response(401, "the admin views need the secret set at start-up"))
        resp.headers["WWW-Authenticate"] = 'Basic realm="momdp-web admin"'
        abort(resp)


def csv_download(text: str, filename: str) -> Response:
    return Response(text, mimetype="text/csv", headers={"Content-Disposition": f"attachment; filename={filename}"})


@bp.get("/admin")
def index():
    admin_only()
    study, store = state().study, state().store
    return render_template("admin.html", study=study, counts=store.counts(), view={},
                           texts=store.recent_texts([q.id for q in study.questions if q.kind == "text"]))


@bp.get("/admin/export/logs.csv")
def logs():
    admin_only()
    return csv_download(export.logs_csv(state().store), "logs.csv")


@bp.get("/admin/export/participants.csv")
def participants():
    admin_only()
    try:
        return csv_download(export.participants_csv(state().store), "participants.csv")
    except MomdpError as err:  # a database whose questions cannot have columns of their own (export says why)
        return error_response(409, str(err))
