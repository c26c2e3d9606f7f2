"""The public study treats every request as hostile (issue 24): a validating pattern
matches the whole input, a form comes from the study's own pages, odd input is a 4xx
and never a 500, the one-server lock follows the real file, and one client cannot
fill the server with sessions."""
from __future__ import annotations

import pytest

pytest.importorskip("flask")
pytest.importorskip("sqlalchemy")

from momdp_gen.errors import ConfigError  # noqa: E402
from momdp_gen.web import conditions, export  # noqa: E402

from tests.web.test_web import robots, server, snapshot, start, study_file  # noqa: E402,F401


# --- 1. a pattern validates the whole input (`$` matches before a final newline) --------

def test_a_trailing_newline_does_not_make_a_second_worker(server):
    app, store = server
    c = app.test_client()
    assert c.post("/consent", data={"agree": "yes", "external_id": "W1"}).status_code == 303
    other = app.test_client()
    r = other.post("/consent", data={"agree": "yes", "external_id": "W1\n"})
    assert r.status_code == 400 and "not valid" in r.get_data(as_text=True)
    assert app.test_client().get("/?PROLIFIC_PID=W1%0A").status_code == 400
    r = app.test_client().post("/api/v1/session", json={"consent": True, "external_id": "W1\n"})
    assert r.status_code == 400
    assert list(export.participants_frame(store)["external_id"]) == ["W1"]
    # a token with a trailing newline is not the token
    _, tok = start(app.test_client())
    c2 = app.test_client()
    c2.set_cookie("momdp_token", tok + "\n")
    assert c2.get("/instructions").status_code == 303  # no session: back to the consent page


def test_a_study_file_name_with_a_trailing_newline_is_refused(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text('[[condition]]\nname = "a\\n"\nrobot = "probe"\n')
    with pytest.raises(ConfigError) as err:
        conditions.load(p)
    assert "condition[0].name" in str(err.value)


# --- 2. a form is posted from the study's own pages -----------------------------------

def test_a_cross_site_post_is_refused_and_records_nothing(server):
    app, store = server
    c = app.test_client()
    foreign = [{"Origin": "https://evil.example"}, {"Origin": "null"}, {"Origin": "http://localhost.evil.example"},
               {"Referer": "https://evil.example/page"}, {"Origin": "javascript:1"}]
    for h in foreign:
        r = c.post("/consent", data={"agree": "yes", "external_id": "VICTIM"}, headers=h)
        assert r.status_code == 403 and "another site" in r.get_data(as_text=True), h
        r = c.post("/api/v1/session", json={"consent": True, "external_id": "VICTIM"}, headers=h)
        assert r.status_code == 403 and set(r.json) == {"error"}, h
    assert len(export.participants_frame(store)) == 0 and c.get_cookie("momdp_token") is None
    # the study's own page (Origin, or Referer alone) and a client that sends neither: accepted
    for h in ({"Origin": "http://localhost"}, {"Referer": "http://localhost/?PROLIFIC_PID=V1"}, {}):
        own = app.test_client()
        assert own.post("/consent", data={"agree": "yes"}, headers=h).status_code == 303, h
    # a session's own form, with its right form token, from a foreign page: refused too
    import re
    page = own.get("/instructions").get_data(as_text=True)
    csrf = re.search(r'name="csrf" value="([0-9a-f]+)"', page).group(1)
    before = snapshot(store)
    r = own.post("/instructions", data={"csrf": csrf, "goal": "goal2"}, headers={"Origin": "https://evil.example"})
    assert r.status_code == 403 and snapshot(store) == before
    r = own.post("/instructions", data={"csrf": csrf, "goal": "goal2"}, headers={"Origin": "http://localhost:80"})
    assert r.status_code == 303 and snapshot(store) != before
    assert own.get("/").headers["Referrer-Policy"] == "same-origin"
