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


def test_a_platform_id_in_another_case_is_the_same_worker(server):
    """MTurk's ids are upper case, Prolific's lower: one typed in the other case is the
    same worker, and gets no second session or completion code."""
    app, store = server
    assert app.test_client().post("/consent", data={"agree": "yes", "external_id": "A1b2"}).status_code == 303
    assert app.test_client().post("/consent", data={"agree": "yes", "external_id": "a1B2"}).status_code == 409
    r = app.test_client().post("/api/v1/session", json={"consent": True, "external_id": "A1B2"})
    assert r.status_code == 409
    assert list(export.participants_frame(store)["external_id"]) == ["A1b2"]  # kept as it was given


def test_the_database_itself_holds_one_participant_per_platform_id(tmp_path):
    """The unique index, not only the lock in the server: a second row with the id in any
    case is refused by the database; NULL ids (no platform) stay many."""
    import sqlite3
    from momdp_gen.web.db import Store
    f = tmp_path / "s.db"
    s = Store(f"sqlite:///{f}")
    s.create_participant({"a": "action"}, "W9", None)
    s.create_participant({"a": "action"}, None, None)
    s.create_participant({"a": "action"}, None, None)
    s.close()
    con = sqlite3.connect(f)
    row = con.execute("SELECT public_id, token_hash, condition, log, phase, round, completion_code, created_at "
                      "FROM participants WHERE external_id = 'W9'").fetchone()
    with pytest.raises(sqlite3.IntegrityError):
        con.execute("INSERT INTO participants (public_id, token_hash, condition, log, phase, round, "
                    "completion_code, created_at, external_id) VALUES (?, ?, ?, ?, ?, ?, ?, ?, 'w9')",
                    ("px", "h" * 64) + row[2:])


def test_an_old_database_whose_ids_clash_by_case_is_refused_as_it_was(tmp_path):
    """Upgrading to the unique index cannot choose which of two participants to keep: it
    names the id, and leaves the database as it was (version 2)."""
    import sqlite3
    from momdp_gen.errors import MomdpError
    from momdp_gen.web.db import Store
    f = tmp_path / "s.db"
    Store(f"sqlite:///{f}").close()
    con = sqlite3.connect(f)
    con.execute("DROP INDEX ux_participants_external_id")
    con.execute("UPDATE momdp_meta SET value = '2' WHERE key = 'schema_version'")
    for i, ext in enumerate(("W7", "w7")):
        con.execute("INSERT INTO participants (public_id, token_hash, condition, log, phase, round, "
                    "completion_code, created_at, external_id) VALUES (?, ?, 'a', 'action', 'instructions', "
                    "1, 'C', 0, ?)", (f"p{i}", str(i) * 64, ext))
    con.commit()
    con.close()
    with pytest.raises(MomdpError, match=r"schema version 3: participants share a platform id .*'w7'"):
        Store(f"sqlite:///{f}")
    con = sqlite3.connect(f)
    assert con.execute("SELECT value FROM momdp_meta WHERE key = 'schema_version'").fetchone() == ("2",)
    assert con.execute("SELECT count(*) FROM participants").fetchone() == (2,)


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


# --- 3. odd input is a 4xx with a message, never a server error -------------------------

ODD_JSON = ["²", "٣", "9" * 5000, None, [], {}, ["cw"], {"a": 1}, 1e308, -1, 0, 2 ** 63, "", " 1", "1\n",
            "\x00", "\ud800", True, 1.5, "goal3", "cw", "3 "]
ODD_FORM = ["²", "٣", "9" * 5000, "", "\x00", "1\n", "-1", "1.0", "goal1", "cw", "３"]


def to_questions(c, h):
    c.post("/api/v1/goal", json={"goal": "goal1"}, headers=h)
    v = c.get("/api/v1/session", headers=h).json
    while v["phase"] == "play":
        v = c.post("/api/v1/step", json={"round": v["round"], "step": v["next_step"], "move": "cw"}, headers=h).json
    assert v["phase"] == "questions"
    return v


def test_odd_values_anywhere_are_a_4xx_and_record_nothing(server):
    import json
    import re
    app, store = server
    c = app.test_client()
    h, tok = start(c)
    for path, fields in (("/api/v1/goal", ["goal"]), ("/api/v1/step", ["round", "step", "move"]),
                         ("/api/v1/answers", ["round", "answers"]), ("/api/v1/session", ["consent", "external_id"])):
        for f in fields:
            for v in ODD_JSON:
                if path == "/api/v1/session" and v is True:
                    continue  # consent given: a session
                r = c.post(path, data=json.dumps({f: v}), content_type="application/json", headers=h)
                assert 400 <= r.status_code < 500 and r.json["error"], (path, f, repr(v)[:30], r.status_code)
    to_questions(c, h)
    before = snapshot(store)
    for v in ODD_JSON:  # a rating: 1 to 5, as a number or ASCII digits, nothing else
        for body in ({"round": 1, "answers": {"trust": v}}, {"round": v, "answers": {"trust": 3}},
                     {"round": 1, "answers": v}):
            r = c.post("/api/v1/answers", data=json.dumps(body), content_type="application/json", headers=h)
            assert 400 <= r.status_code < 500 and r.json["error"], (body.__repr__()[:60], r.status_code)
    assert snapshot(store) == before
    # the same through the pages' forms
    p = app.test_client()
    p.set_cookie("momdp_token", tok)
    csrf = re.search(r'name="csrf" value="([0-9a-f]+)"', p.get("/questions").get_data(as_text=True)).group(1)
    for v in ODD_FORM:
        for data in ({"round": "1", "trust": v}, {"round": v, "trust": "3"}):
            r = p.post("/questions", data={"csrf": csrf, **data})
            assert 400 <= r.status_code < 500 and "went wrong" not in r.get_data(as_text=True), (data, r.status_code)
    assert snapshot(store) == before
    assert p.post("/questions", data={"csrf": csrf, "round": "1", "trust": "3"}).status_code == 303


def test_a_lowered_max_steps_ends_the_rounds_in_progress_cleanly(robots, tmp_path):
    from momdp_gen.web.app import create_app
    from momdp_gen.web.db import Store
    from momdp_gen.web.robots import Robot
    from tests.web.test_web import SECRET, STUDY
    st, rb = robots
    url = f"sqlite:///{tmp_path / 'study.db'}"
    store = Store(url)
    app = create_app(st, store, SECRET, robots=rb)
    c = app.test_client()
    tokens = []
    while len(tokens) < 2:  # sessions with 4 steps played in round 1, still going
        h, tok = start(c)
        c.post("/api/v1/goal", json={"goal": "goal2"}, headers=h)
        for step in range(1, 5):
            v = c.post("/api/v1/step", json={"round": 1, "step": step, "move": "cw" if step % 2 else "ccw"},
                       headers=h).json
        if v["phase"] == "play":
            tokens.append(tok)
    store.close()
    # the study file now says 3 steps at most, and the server restarts
    p = tmp_path / "lower.toml"
    p.write_text(STUDY.replace("max_steps = 25", "max_steps = 3"))
    st3 = __import__("momdp_gen.web.conditions", fromlist=["load"]).load(p)
    store = Store(url)
    app = create_app(st3, store, SECRET, robots={c.name: Robot(c, st3.max_steps) for c in st3.conditions})
    api, page = app.test_client(), app.test_client()
    page.set_cookie("momdp_token", tokens[0])
    r = page.get("/play")  # the page: the round is over, on to its questions
    assert r.status_code == 303 and r.headers["Location"].endswith("/questions")
    assert page.get("/questions").status_code == 200
    h = {"Authorization": "Bearer " + tokens[1]}
    r = api.post("/api/v1/step", json={"round": 1, "step": 5, "move": "cw"}, headers=h)
    assert r.status_code == 409 and r.json["error"]
    v = api.get("/api/v1/session", headers=h)
    assert v.status_code == 200 and v.json["phase"] == "questions" and v.json["outcome"] == "none"
    from momdp_gen.web import db
    ends = store.all(db.rounds, ["participant_id"])
    assert [(e["round"], e["outcome"], e["steps"]) for e in ends] == [(1, "none", 3)] * 2
    store.close()


# --- 4. the one-server lock follows the real file ---------------------------------------

def test_the_one_server_lock_follows_a_symlink_to_the_database(tmp_path):
    import os

    from momdp_gen.errors import MomdpError
    from momdp_gen.web.db import Store
    real = tmp_path / "real" / "study.db"
    real.parent.mkdir()
    first = Store(f"sqlite:///{real}")
    first.claim()
    link = tmp_path / "link.db"
    link.symlink_to(real)
    os.symlink(real.parent, tmp_path / "dir")
    try:
        for other in (link, tmp_path / "dir" / "study.db", tmp_path / "real" / ".." / "real" / "study.db"):
            second = Store(f"sqlite:///{other}")
            with pytest.raises(MomdpError, match="another `momdp-run web` is serving"):
                second.claim()
            second.close()
    finally:
        first.close()
    again = Store(f"sqlite:///{link}")  # the first server gone: a server through the link may start
    again.claim()
    again.close()


# --- 5. one client cannot fill the server ----------------------------------------------

def test_new_sessions_per_client_are_bounded_with_a_clear_429(robots, tmp_path):
    from momdp_gen.web.app import create_app
    from momdp_gen.web.context import SessionLimit
    from momdp_gen.web.db import Store
    from tests.web.test_web import SECRET
    st, rb = robots
    store = Store(f"sqlite:///{tmp_path / 'study.db'}")
    app = create_app(st, store, SECRET, robots=rb, sessions_per_client=3)
    c = app.test_client()
    for _ in range(2):
        assert c.post("/api/v1/session", json={"consent": True}).status_code == 201
    assert app.test_client().post("/consent", data={"agree": "yes"}).status_code == 303
    r = c.post("/api/v1/session", json={"consent": True})
    assert r.status_code == 429 and "too many new sessions" in r.json["error"]
    r = app.test_client().post("/consent", data={"agree": "yes"})
    assert r.status_code == 429 and "too many new sessions" in r.get_data(as_text=True)
    r = c.post("/api/v1/session", json={"consent": True}, environ_base={"REMOTE_ADDR": "192.0.2.7"})
    assert r.status_code == 201  # another client
    assert len(export.participants_frame(store)) == 4
    store.close()
    # the window slides; the addresses remembered are bounded
    now = [0.0]
    lim = SessionLimit(2, window=60, clients=100, clock=lambda: now[0])
    assert [lim.take("a") for _ in range(3)] == [True, True, False]
    now[0] = 61
    assert lim.take("a")
    for i in range(1000):
        lim.take(f"10.0.{i // 256}.{i % 256}")
    assert len(lim.seen) == 100


def test_idle_rounds_leave_memory_and_are_replayed(server):
    import gc
    app, store = server
    live = app.extensions["momdp"].live
    now = [1000.0]
    live.clock = lambda: now[0]
    c = app.test_client()
    ha, _ = start(c)
    hb, _ = start(c)
    for h in (ha, hb):
        c.post("/api/v1/goal", json={"goal": "goal2"}, headers=h)
    a1 = c.post("/api/v1/step", json={"round": 1, "step": 1, "move": "ccw"}, headers=ha).json
    assert len(live.rounds) == 2
    now[0] += live.idle + 1
    c.post("/api/v1/step", json={"round": 1, "step": 1, "move": "ccw"}, headers=hb)
    assert len(live.rounds) == 1  # A's round, idle, left memory; B's is there
    assert c.get("/api/v1/session", headers=ha).json["last"] == a1["last"]  # A's, replayed from the database
    r = c.post("/api/v1/step", json={"round": 1, "step": 2, "move": "cw"}, headers=ha)
    assert r.status_code == 200 and r.json["played"]["step"] == 2
    gc.collect()
    assert len(live.locks) == 0  # a participant's lock lives while a request holds it
    # the participants the database layer keeps in memory are bounded too
    store.cached = 3
    toks = [start(c)[1] for _ in range(6)]
    assert len(store._by_id) <= 3 and len(store._by_hash) <= 3
    for t in toks:
        assert c.get("/api/v1/session", headers={"Authorization": "Bearer " + t}).status_code == 200


def test_half_open_connections_are_closed_and_others_served(tmp_path):
    """Slowloris over loopback, bounded: more half-sent requests than the connection
    limit; the server closes them after --channel-timeout and answers a new client."""
    import socket
    import time
    import urllib.request

    pytest.importorskip("waitress")
    from momdp_gen.web import loadtest
    from tests.helpers import ROOT
    from tests.web.test_web_server import stop
    proc, port = loadtest.start_server(ROOT / "examples" / "collect.toml", f"sqlite:///{tmp_path / 'study.db'}",
                                       "--channel-timeout", "2", "--connection-limit", "20")
    socks = []
    try:
        for _ in range(30):
            s = socket.create_connection(("127.0.0.1", port), timeout=5)
            s.sendall(b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\n")  # and never the end of it
            socks.append(s)
        t0 = time.monotonic()
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=20) as r:
            assert r.status == 200
        assert time.monotonic() - t0 < 15
        s = socks[0]
        s.settimeout(10)
        try:
            assert s.recv(100) == b""  # closed by the server, idle too long
        except ConnectionResetError:
            pass
    finally:
        for s in socks:
            s.close()
        stop(proc)


def test_behind_a_trusted_proxy_the_bound_counts_the_forwarded_client(tmp_path):
    import json
    import urllib.error
    import urllib.request

    pytest.importorskip("waitress")
    from momdp_gen.web import loadtest
    from tests.helpers import ROOT
    from tests.web.test_web_server import stop
    proc, port = loadtest.start_server(ROOT / "examples" / "collect.toml", f"sqlite:///{tmp_path / 'study.db'}",
                                       "--trusted-proxy", "127.0.0.1", "--sessions-per-client", "1")

    def new_session(client):
        req = urllib.request.Request(f"http://127.0.0.1:{port}/api/v1/session", method="POST",
                                     data=json.dumps({"consent": True}).encode(),
                                     headers={"Content-Type": "application/json", "X-Forwarded-For": client})
        try:
            with urllib.request.urlopen(req, timeout=20) as r:
                return r.status
        except urllib.error.HTTPError as e:
            return e.code
    try:
        assert [new_session(c) for c in ("198.51.100.1", "198.51.100.2", "198.51.100.1")] == [201, 201, 429]
    finally:
        stop(proc)


def test_a_round_whose_recorded_moves_the_robot_no_longer_knows_is_a_410(server):
    from sqlalchemy import update

    from momdp_gen.web import db
    app, store = server
    c = app.test_client()
    h, tok = start(c)
    c.post("/api/v1/goal", json={"goal": "goal2"}, headers=h)
    c.post("/api/v1/step", json={"round": 1, "step": 1, "move": "cw"}, headers=h)
    # the study file now names another model for this condition: its steps' actions are not the model's
    with store.engine.begin() as conn:
        conn.execute(update(db.steps).values(action="not_an_action"))
    app.extensions["momdp"].live.rounds.clear()  # a restart
    r = c.get("/api/v1/session", headers=h)
    assert r.status_code == 410 and "robot has changed" in r.json["error"]
    r = c.post("/api/v1/step", json={"round": 1, "step": 2, "move": "cw"}, headers=h)
    assert r.status_code == 410
    page = app.test_client()
    page.set_cookie("momdp_token", tok)
    assert page.get("/play").status_code == 410


# --- 1b. nobody plays twice, even with two requests at once ------------------------------

from tests.web.test_web_server import postgres  # noqa: E402,F401


@pytest.mark.parametrize("backend", ["sqlite", "postgresql"])
def test_one_platform_id_sent_twice_at_once_makes_one_session(backend, request, tmp_path, monkeypatch):
    import threading

    from momdp_gen.web import db
    from momdp_gen.web.db import AlreadyStarted, Store
    url = request.getfixturevalue("postgres") if backend == "postgresql" else f"sqlite:///{tmp_path / 's.db'}"
    store = Store(url)
    meet = threading.Barrier(2, timeout=2)

    class Slow:  # the two requests meet between the platform id's check and the insert
        def choice(self, seq):
            try:
                meet.wait()
            except threading.BrokenBarrierError:
                pass
            return seq[0]
    monkeypatch.setattr(db.secrets, "SystemRandom", Slow)
    ext = f"RACE-{backend}"
    made, twice = [], []

    def consent():
        try:
            made.append(store.create_participant({"a": "action"}, ext, None))
        except AlreadyStarted:
            twice.append(ext)
    threads = [threading.Thread(target=consent) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(20)
    rows = [r for r in store.all(db.participants, [db.participants.c.id]) if r["external_id"] == ext]
    store.close()
    assert (len(made), len(twice), len(rows)) == (1, 1, 1)


# --- 6. a question's id never stands for another column of the export --------------------

def _with_questions(questions: str) -> str:
    from tests.web.test_web import STUDY
    return STUDY[:STUDY.index("[[question]]")] + questions


def _load(path, st):
    """The study file at `path`, its conditions labelled as the fixture's robots label them."""
    study = conditions.load(path)
    for c in study.conditions:
        c.log = st.condition(c.name).log
    return study


def _one_round(text: str) -> str:
    return text.replace("rounds = 2", "rounds = 1").replace('opening = { round2 = "say_state" }', "")


Q_ROUND = '[[question]]\nid = "{}"\nkind = "likert"\ntext = "A rating."\n'
Q_END = '[[question]]\nid = "{}"\nkind = "text"\nafter = "end"\nrequired = false\ntext = "A comment."\n'


@pytest.mark.parametrize("questions, bad, why", [
    (Q_ROUND.format("trust") + Q_END.format("condition"), 1, "a column of web-export's participants table"),
    (Q_ROUND.format("trust") + Q_END.format("Phase"), 1, "a column of web-export's participants table"),
    (Q_ROUND.format("round1_goal"), 0, "a column of web-export's participants table"),
    (Q_END.format("ROUND7_steps"), 0, "a column of web-export's participants table"),
    (Q_ROUND.format("trust") + Q_END.format("trust_round1"), 1, "the column of 'trust' (asked after each round)"),
    (Q_END.format("Trust_Round9") + Q_ROUND.format("trust"), 1, "the column of 'trust' (asked after each round)"),
    (Q_ROUND.format("trust") + Q_END.format("TRUST"), 1, "differ only in the case"),
    (Q_ROUND.format("round"), 0, "a field of the questionnaire's own form"),
    (Q_END.format("csrf"), 0, "a field of the questionnaire's own form"),
])
def test_a_question_id_that_is_another_column_is_refused_in_one_line(tmp_path, questions, bad, why):
    """Issue 24 (4): `id = "condition"` let a participant's answer overwrite their
    condition in web-export's participants table; `trust_round1` beside a per-round
    `trust` shared its column. The study file is refused, naming the key."""
    p = tmp_path / "study.toml"
    p.write_text(_with_questions(questions))
    with pytest.raises(ConfigError) as err:
        conditions.load(p)
    msg = str(err.value)
    assert f"key 'question[{bad}].id'" in msg and why in msg and "\n" not in msg, msg


def test_question_ids_near_a_column_but_not_one_are_taken(tmp_path):
    p = tmp_path / "study.toml"
    # trust_round1's columns are trust_round1_round1, ...: none is another's
    p.write_text(_with_questions(Q_ROUND.format("trust") + Q_ROUND.format("trust_round1")
                                 + Q_END.format("ease_round1") + Q_END.format("conditions") + Q_END.format("round1")))
    assert [q.id for q in conditions.load(p).questions] == ["trust", "trust_round1", "ease_round1", "conditions",
                                                            "round1"]


def test_the_forged_condition_of_the_issue_is_refused_at_start(tmp_path):
    from click.testing import CliRunner

    from momdp_gen.cli.run import main
    p = tmp_path / "study.toml"
    p.write_text(_one_round(_with_questions(Q_ROUND.format("trust") + Q_END.format("condition"))))
    r = CliRunner().invoke(main, ["web", str(p), "--db", f"sqlite:///{tmp_path / 's.db'}", "--port", "0"])
    assert r.exit_code == 2 and "question[1].id" in r.output and "'condition'" in r.output
    assert r.output.count("\n") == 1 and "Traceback" not in r.output


def test_a_new_id_whose_column_an_earlier_study_files_question_has_is_refused(robots, tmp_path):
    """The database keeps an earlier file's questions (their answers stay exportable): a
    new id whose column is one of theirs would mix the two items' answers."""
    from momdp_gen.web.app import create_app
    from momdp_gen.web.db import Store
    from tests.web.test_web import SECRET
    st, rb = robots
    store = Store(f"sqlite:///{tmp_path / 'study.db'}")
    first = tmp_path / "first.toml"
    first.write_text(_with_questions(Q_ROUND.format("trust") + Q_END.format("ease_round1")))
    create_app(_load(first, st), store, SECRET, robots=rb)
    second = tmp_path / "second.toml"
    second.write_text(_with_questions(Q_ROUND.format("trust") + Q_ROUND.format("ease")))  # ease_round1 retired
    with pytest.raises(ConfigError, match=r"second.toml: key 'question\[1\].id': 'ease_round1' \(asked at the end\) "
                                          r"is also .*column of 'ease'.*in round 1 \(a question of an earlier study"):
        create_app(_load(second, st), store, SECRET, robots=rb)
    store.close()


def test_an_old_database_whose_question_is_a_column_is_not_exported_wrong(server):
    """A database written before the refusal at start: the export says why, in one line,
    rather than let an answer stand in the participant's condition column."""
    import json

    from momdp_gen.errors import MomdpError
    from tests.web.test_web import SECRET
    app, store = server
    c = app.test_client()
    h, _ = start(c)
    info = json.loads(store.meta("study"))
    info["questions"].append({"id": "condition", "kind": "text", "after": "end"})
    store.set_meta("study", json.dumps(info))
    with pytest.raises(MomdpError, match=r"question 'condition' .* a column of web-export's participants table"):
        export.participants_frame(store)
    import base64
    auth = {"Authorization": "Basic " + base64.b64encode(f"admin:{SECRET}".encode()).decode()}
    r = c.get("/admin/export/participants.csv", headers=auth)
    assert r.status_code == 409 and "a column of web-export's participants table" in r.json["error"]


def test_a_text_question_named_like_an_element_of_the_page_keeps_the_page_working(robots, tmp_path):
    import re

    from momdp_gen.web.app import create_app
    from momdp_gen.web.db import Store
    from tests.web.test_web import SECRET
    st, rb = robots
    p = tmp_path / "study.toml"
    p.write_text(_one_round(_with_questions(Q_END.format("submit"))))
    store = Store(f"sqlite:///{tmp_path / 'study.db'}")
    app = create_app(_load(p, st), store, SECRET, robots=rb)
    c = app.test_client()
    h, tok = start(c)
    c.post("/api/v1/goal", json={"goal": "goal1"}, headers=h)
    v = c.get("/api/v1/session", headers=h).json
    while v["phase"] == "play":
        v = c.post("/api/v1/step", json={"round": 1, "step": v["next_step"], "move": "cw"}, headers=h).json
    page = app.test_client()
    page.set_cookie("momdp_token", tok)
    html = page.get("/questions").get_data(as_text=True)
    assert len(re.findall(r'id="submit"', html)) == 1 and 'name="submit"' in html
    store.close()



def test_a_question_moved_from_each_round_to_the_end_after_answers_is_refused(robots, tmp_path):
    """Its answers, stored per round, would lose their columns (an end item has one)."""
    from momdp_gen.web.app import create_app
    from momdp_gen.web.db import Store
    from tests.web.test_web import SECRET
    st, rb = robots
    store = Store(f"sqlite:///{tmp_path / 'study.db'}")
    first = tmp_path / "first.toml"
    first.write_text(_with_questions(Q_ROUND.format("trust")))
    moved = tmp_path / "moved.toml"
    moved.write_text(_with_questions(Q_ROUND.format("trust").replace('kind = "likert"',
                                                                     'kind = "likert"\nafter = "end"')))
    create_app(_load(first, st), store, SECRET, robots=rb)
    create_app(_load(moved, st), store, SECRET, robots=rb)  # nobody has answered yet: it may move
    app = create_app(_load(first, st), store, SECRET, robots=rb)
    c = app.test_client()
    h, _ = start(c)
    to_questions(c, h)
    assert c.post("/api/v1/answers", json={"round": 1, "answers": {"trust": 2}}, headers=h).status_code == 200
    with pytest.raises(ConfigError, match=r"moved.toml: key 'question\[0\].after': 'trust' was asked after each "
                                          r"round by an earlier study file, and .* holds answers to it"):
        create_app(_load(moved, st), store, SECRET, robots=rb)
    assert list(export.participants_frame(store)["trust_round1"]) == ["2"]
    store.close()

# --- 7. a header that is not ASCII is a 4xx, never a server error ------------------------

ODD_HEADERS = [{"Authorization": "Basic \xff=="}, {"Authorization": "Basic \xe9t\xe9:x"},
               {"Authorization": "Bearer \xff"}, {"Authorization": "Digest username=\"\xff\""},
               {"Authorization": "\xff"}, {"Cookie": "momdp_token=\xff\xfe; x=\"\xff"}, {"Cookie": "\xff"},
               {"Origin": "http://\xff"}, {"Referer": "http://[zz]/\xff"}, {"Host": "\xff"},
               {"Content-Type": "application/x-www-form-urlencoded; charset=\xff"}]


def test_headers_that_are_not_ascii_are_a_4xx_never_a_500(server):
    """Issue 24 (9): `Authorization: Basic \\xff==` on /admin was a 500 (werkzeug lets
    base64's ValueError out); it is a 401 with the challenge. The other headers the app
    reads (the cookie, Origin, Referer, Host, the body's type) are never a 500 either."""
    app, _ = server
    c = app.test_client()
    for path in ("/admin", "/admin/export/participants.csv", "/admin/export/logs.csv"):
        r = c.get(path, headers={"Authorization": "Basic \xff=="})
        assert r.status_code == 401 and r.headers["WWW-Authenticate"].startswith("Basic"), path
    for h in ODD_HEADERS:
        for method, path in (("GET", "/admin"), ("GET", "/admin/export/logs.csv"), ("GET", "/api/v1/session"),
                             ("GET", "/instructions"), ("POST", "/consent"), ("POST", "/api/v1/session")):
            r = c.open(path, method=method, headers=h, data="agree=yes" if path == "/consent" else None)
            assert r.status_code < 500, (h, path, r.status_code)


def test_a_real_server_answers_odd_headers_and_forwarded_addresses_without_a_500(tmp_path):
    """Over a socket, as the issue sent them (bytes that are not UTF-8), with
    --trusted-proxy so the forwarded headers are read."""
    import socket

    pytest.importorskip("waitress")
    from momdp_gen.web import loadtest
    from tests.helpers import ROOT
    from tests.web.test_web_server import stop
    proc, port = loadtest.start_server(ROOT / "examples" / "collect.toml", f"sqlite:///{tmp_path / 'study.db'}",
                                       "--trusted-proxy", "127.0.0.1")

    def status(line: bytes, headers: bytes, body: bytes = b"") -> int:
        with socket.create_connection(("127.0.0.1", port), timeout=20) as s:
            s.sendall(line + b" HTTP/1.1\r\nHost: 127.0.0.1:%d\r\n" % port + headers
                      + b"Content-Length: %d\r\nConnection: close\r\n\r\n" % len(body) + body)
            return int(s.makefile("rb").readline().split()[1])
    js = b"Content-Type: application/json\r\n"
    try:
        assert status(b"GET /admin", b"Authorization: Basic \xff==\r\n") == 401
        assert status(b"GET /admin/export/participants.csv", b"Authorization: Basic \xff==\r\n") == 401
        for h in (b"X-Forwarded-For: \xff\r\n", b"X-Forwarded-For: 198.51.100.9, zz\r\n",
                  b"X-Forwarded-For: [::1\r\n", b"X-Forwarded-Proto: \xff\r\n", b"Cookie: momdp_token=\xff\r\n",
                  b"Origin: http://\xff\r\n"):
            assert 200 <= status(b"POST /api/v1/session", js + h, b'{"consent": true}') < 500, h
        assert status(b"GET /healthz", b"") == 200
    finally:
        stop(proc)
    err = proc.stderr_file
    err.seek(0)
    assert "Traceback" not in err.read()


# --- 8. a round the study no longer has ends cleanly ------------------------------------

@pytest.mark.parametrize("backend", ["sqlite", "postgresql"])
def test_a_lowered_rounds_ends_the_rounds_beyond_it_cleanly(backend, request, robots, tmp_path):
    """Issue 24 (12): restarted with `rounds = 1`, a participant in round 2 saw "round 2
    of 1" and its steps were still recorded. The round ends as the step limit ends one,
    its questions are not asked, and the participant goes on to the end questions."""
    from momdp_gen.web import db
    from momdp_gen.web.app import create_app
    from momdp_gen.web.db import Store
    from momdp_gen.web.robots import Robot
    from tests.web.test_web import SECRET, STUDY
    st, rb = robots
    url = request.getfixturevalue("postgres") if backend == "postgresql" else f"sqlite:///{tmp_path / 'study.db'}"
    store = Store(url)
    app = create_app(st, store, SECRET, robots=rb)
    c = app.test_client()

    def to_round_2(steps):
        while True:
            h, tok = start(c)
            to_questions(c, h)
            v = c.post("/api/v1/answers", json={"round": 1, "answers": {"trust": 3}}, headers=h).json
            for _ in range(steps):
                v = c.post("/api/v1/step", json={"round": 2, "step": v["next_step"], "move": "ccw"}, headers=h).json
            if v["phase"] == "play" and v["round"] == 2:
                return h, tok
    playing = [to_round_2(2), to_round_2(1)]
    asked = start(c)[0]  # round 2 over, at its questions
    to_questions(c, asked)
    v = c.post("/api/v1/answers", json={"round": 1, "answers": {"trust": 3}}, headers=asked).json
    while v["phase"] == "play":
        v = c.post("/api/v1/step", json={"round": 2, "step": v["next_step"], "move": "cw"}, headers=asked).json
    assert (v["phase"], v["round"]) == ("questions", 2)
    early = start(c)[0]  # in round 1: plays on as before
    c.post("/api/v1/goal", json={"goal": "goal1"}, headers=early)
    store.close()

    p = tmp_path / "one.toml"
    p.write_text(_one_round(STUDY))
    st1 = conditions.load(p)
    store = Store(url)
    app = create_app(st1, store, SECRET, robots={c.name: Robot(c, st1.max_steps) for c in st1.conditions})
    c = app.test_client()
    n_steps = len(store.all(db.steps, ["id"]))
    page = app.test_client()
    page.set_cookie("momdp_token", playing[0][1])
    r = page.get("/play")
    assert r.status_code == 303 and r.headers["Location"].endswith("/questions")
    html = page.get("/questions").get_data(as_text=True)
    assert "A last question" in html and "of 1" not in html
    h = playing[1][0]
    r = c.post("/api/v1/step", json={"round": 2, "step": 2, "move": "cw"}, headers=h)
    assert r.status_code == 409
    v = c.get("/api/v1/session", headers=h).json
    assert v["phase"] == "final" and [q["id"] for q in v["questions"]] == ["comments"]
    assert len(store.all(db.steps, ["id"])) == n_steps  # no step recorded in a round the study has not
    r = c.post("/api/v1/answers", json={"round": 2, "answers": {"trust": 4}}, headers=asked)
    assert r.status_code == 409
    v = c.get("/api/v1/session", headers=asked).json
    assert v["phase"] == "final"
    assert c.post("/api/v1/answers", json={"round": 0, "answers": {}}, headers=asked).json["phase"] == "done"
    v = c.get("/api/v1/session", headers=early).json
    while v["phase"] == "play":
        v = c.post("/api/v1/step", json={"round": 1, "step": v["next_step"], "move": "cw"}, headers=early).json
    v = c.post("/api/v1/answers", json={"round": 1, "answers": {"trust": 2}}, headers=early).json
    assert v["phase"] == "final"
    ends = {(e["participant_id"], e["round"]): (e["outcome"], e["steps"])
            for e in store.all(db.rounds, ["participant_id"])}
    ids = [store.participant(tok)["id"] for _, tok in playing]
    assert [ends[(i, 2)] for i in ids] == [("none", 2), ("none", 1)]  # ended as the step limit ends one
    people = export.participants_frame(store).set_index("user")  # the rounds played beyond it are exported too
    shown = [store.participant(tok)["public_id"] for _, tok in playing]
    assert list(people.loc[shown, "round2_goal"]) == ["none", "none"]
    assert list(people.loc[shown, "round2_steps"]) == [2, 1]
    store.close()



def test_a_questionnaire_the_study_file_no_longer_has_is_passed(robots, tmp_path):
    """Restarted without the per-round items (or the end ones), a participant at those
    questions goes on to the next round (or is done), not to an empty form."""
    from momdp_gen.web.app import create_app
    from momdp_gen.web.db import Store
    from tests.web.test_web import SECRET
    st, rb = robots
    url = f"sqlite:///{tmp_path / 'study.db'}"
    store = Store(url)
    app = create_app(st, store, SECRET, robots=rb)
    c = app.test_client()
    asked, _ = start(c)
    to_questions(c, asked)
    ending, tok = start(c)
    v = to_questions(c, ending)
    while v["phase"] != "final":
        v = (c.post("/api/v1/answers", json={"round": v["round"], "answers": {"trust": 3}}, headers=ending).json
             if v["phase"] == "questions" else
             c.post("/api/v1/step", json={"round": v["round"], "step": v["next_step"], "move": "cw"},
                    headers=ending).json)
    no_round = tmp_path / "no_round.toml"
    no_round.write_text(_with_questions(Q_END.format("comments")))
    app = create_app(_load(no_round, st), store, SECRET, robots=rb)
    c = app.test_client()
    v = c.get("/api/v1/session", headers=asked).json
    assert (v["phase"], v["round"], v["step"]) == ("play", 2, 0)
    no_end = tmp_path / "no_end.toml"
    no_end.write_text(_with_questions(Q_ROUND.format("trust")))
    app = create_app(_load(no_end, st), store, SECRET, robots=rb)
    page = app.test_client()
    page.set_cookie("momdp_token", tok)
    r = page.get("/questions")
    assert r.status_code == 303 and r.headers["Location"].endswith("/done")
    assert "completion_code" in app.test_client().get("/api/v1/session", headers=ending).json
    store.close()

# --- 9. a key given twice in a form or a link is a 400 ----------------------------------

def test_a_key_given_twice_in_a_form_or_a_link_is_a_400_and_records_nothing(server):
    """Issue 24 (13): `trust=4&trust=5` on /questions was a 303 with one of the two
    stored; every form (and the consent page's link) refuses a repeated key, as the
    JSON API does."""
    import re

    from werkzeug.datastructures import MultiDict
    app, store = server
    c = app.test_client()
    r = c.post("/consent", data=MultiDict([("agree", "yes"), ("agree", "yes")]))
    assert r.status_code == 400 and "2 times; send it once" in r.get_data(as_text=True)
    r = c.post("/consent", data=MultiDict([("agree", "yes"), ("external_id", "A1"), ("external_id", "B2")]))
    assert r.status_code == 400 and len(export.participants_frame(store)) == 0
    for link in ("/?PROLIFIC_PID=A1&PROLIFIC_PID=B2", "/?PROLIFIC_PID=A1&workerId=B2"):
        assert c.get(link).status_code == 400, link
    assert c.get("/?PROLIFIC_PID=A1&workerId=A1").status_code == 200
    assert c.post("/consent", data={"agree": "yes"}).status_code == 303

    def csrf(page):
        return re.search(r'name="csrf" value="([0-9a-f]+)"', c.get(page).get_data(as_text=True)).group(1)
    token = csrf("/instructions")
    before = snapshot(store)
    for data in ([("csrf", token), ("goal", "goal1"), ("goal", "goal2")], [("csrf", token), ("csrf", token),
                                                                            ("goal", "goal1")]):
        assert c.post("/instructions", data=MultiDict(data)).status_code == 400 and snapshot(store) == before
    assert c.post("/instructions", data={"csrf": token, "goal": "goal1"}).status_code == 303
    before = snapshot(store)
    for data in ([("round", "1"), ("step", "1"), ("move", "cw"), ("move", "ccw")],
                 [("round", "1"), ("step", "1"), ("step", "2"), ("move", "cw")]):
        r = c.post("/play", data=MultiDict([("csrf", token)] + data))
        assert r.status_code == 400 and snapshot(store) == before
    step = 1
    while c.get("/play").status_code == 200:
        c.post("/play", data={"csrf": token, "round": "1", "step": str(step), "move": "cw"})
        step += 1
    before = snapshot(store)
    r = c.post("/questions", data=MultiDict([("round", "1"), ("trust", "4"), ("trust", "5"), ("csrf", token)]))
    assert r.status_code == 400 and "trust&#39; 2 times" in r.get_data(as_text=True) and snapshot(store) == before
    assert c.post("/questions", data={"csrf": token, "round": "1", "trust": "4"}).status_code == 303
    assert snapshot(store) != before



def test_a_form_takes_its_own_fields_only_and_one_study_cookie(server):
    """As the JSON API's bodies: an unknown field in any form is a 400 and records
    nothing; a form token that is not ASCII is a 403 (compare_digest refuses such text:
    it was a 500); a second study cookie (a sibling site's, on a parent domain) is a 400,
    never a guess at which session is the participant's."""
    import re
    app, store = server
    c = app.test_client()
    r = c.post("/consent", data={"agree": "yes", "condition": "baseline"})
    assert r.status_code == 400 and "unknown field" in r.get_data(as_text=True)
    assert len(export.participants_frame(store)) == 0
    assert c.post("/consent", data={"agree": "yes"}).status_code == 303
    token = re.search(r'name="csrf" value="([0-9a-f]+)"', c.get("/instructions").get_data(as_text=True)).group(1)
    before = snapshot(store)
    assert c.post("/instructions", data={"csrf": token, "goal": "goal1", "round": "2"}).status_code == 400
    for odd in ("\xe9", "\u00b2" * 32, "\ufffd"):
        assert c.post("/instructions", data={"csrf": odd, "goal": "goal1"}).status_code == 403, repr(odd)
    assert snapshot(store) == before
    assert c.post("/instructions", data={"csrf": token, "goal": "goal1"}).status_code == 303
    r = c.post("/play", data={"csrf": token, "round": "1", "step": "1", "move": "cw", "human": "ccw"})
    assert r.status_code == 400 and snapshot(store) != before and len(snapshot(store)["steps"]) == 0
    mine = c.get_cookie("momdp_token").value
    other = app.test_client()
    _, theirs = start(other)
    two = {"Cookie": f"momdp_token={theirs}; momdp_token={mine}"}
    raw = app.test_client(use_cookies=False)  # the header as sent, not the client's own cookie jar
    for method, path in (("GET", "/play"), ("POST", "/play")):
        r = raw.open(path, method=method, headers=two, data={"csrf": token, "round": "1", "step": "1", "move": "cw"})
        assert r.status_code == 400 and "two study cookies" in r.get_data(as_text=True), path
    assert len(snapshot(store)["steps"]) == 0
