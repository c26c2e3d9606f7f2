"""The online study's web app in process (Flask's test client over a real SQLite
file): the rules of a session, the robot's executor, export to learn's format,
the report, and hostile requests."""
from __future__ import annotations

import csv
import io
import json
import random
import re
from pathlib import Path

import pytest

pytest.importorskip("flask")
pytest.importorskip("sqlalchemy")

from momdp_gen.errors import ConfigError, MomdpError  # noqa: E402
from momdp_gen.web import conditions, export  # noqa: E402
from momdp_gen.web.app import create_app  # noqa: E402
from momdp_gen.web.db import SCHEMA_VERSION, Store, meta_t  # noqa: E402
from momdp_gen.web.robots import Robot  # noqa: E402

from tests.helpers import POLICIES as POL, ROOT, text_file  # noqa: E402

SECRET = "admin-secret-for-tests"

STUDY = f"""
title = "Carrying a table with a robot"
rounds = 2
max_steps = 25
[[condition]]
name = "baseline"
model = "{POL / 'baseline.pomdpx'}"
policy = "{POL / 'baseline.policy'}"
[[condition]]
name = "compliance"
model = "{POL / 'compliance.pomdpx'}"
policy = "{POL / 'compliance.policy'}"
[[condition]]
name = "state"
model = "{POL / 'state_conveying.pomdpx'}"
policy = "{POL / 'state_conveying.policy'}"
opening = {{ round2 = "say_state" }}
[[question]]
id = "trust"
kind = "likert"
text = "The robot is trustworthy."
[[question]]
id = "comments"
kind = "text"
after = "end"
required = false
text = "Comments?"
"""


@pytest.fixture(scope="module")
def study_file(tmp_path_factory):
    return text_file(tmp_path_factory, "study.toml", STUDY)


@pytest.fixture(scope="module")
def robots(study_file):
    st = conditions.load(study_file)
    return st, {c.name: Robot(c, st.max_steps) for c in st.conditions}


@pytest.fixture()
def server(robots, tmp_path):
    st, rb = robots
    store = Store(f"sqlite:///{tmp_path / 'study.db'}")
    app = create_app(st, store, SECRET, robots=rb)
    yield app, store
    store.close()


def start(client, **extra):
    r = client.post("/api/v1/session", json={"consent": True, **extra})
    assert r.status_code == 201, r.json
    return {"Authorization": "Bearer " + r.json["token"]}, r.json["token"]


def play_session(client, headers, rng, answers=None):
    """A whole session through the API; returns the moves per round."""
    assert client.post("/api/v1/goal", json={"goal": "goal2"}, headers=headers).status_code == 200
    v = client.get("/api/v1/session", headers=headers).json
    moves: dict = {}
    while v["phase"] != "done":
        if v["phase"] == "play":
            move = rng.choice(["cw", "ccw"])
            r = client.post("/api/v1/step", json={"round": v["round"], "step": v["next_step"], "move": move},
                            headers=headers)
            assert r.status_code == 200, r.json
            moves.setdefault(v["round"], []).append((move, r.json["played"]["action"]))
            v = r.json
        else:
            ans = answers or {q["id"]: 4 for q in v["questions"] if q["kind"] == "likert"}
            r = client.post("/api/v1/answers", json={"round": v["round"] if v["phase"] == "questions" else 0,
                                                     "answers": ans}, headers=headers)
            assert r.status_code == 200, r.json
            v = r.json
    return moves, v


def snapshot(store):
    from momdp_gen.web import db
    return {t.name: store.all(t, [list(t.primary_key.columns)[0]])
            for t in (db.participants, db.rounds, db.steps, db.answers)}


# --- the study file ----------------------------------------------------------------

@pytest.mark.parametrize("text, key", [
    ("rounds = 2", "condition"),
    ('[[condition]]\nname = "a"\nrobot = "magic"', "condition[0].robot"),
    ('[[condition]]\nname = "a"\nmodel = "x.pomdpx"', "condition[0].policy"),
    ('[[condition]]\nname = "1a"\nrobot = "probe"', "condition[0].name"),
    ('[[condition]]\nname = "a"\nrobot = "probe"\n[[condition]]\nname = "a"\nrobot = "probe"', "condition[1].name"),
    ('[[condition]]\nname = "a"\nrobot = "probe"\nopening = { round3 = "say_state" }', "condition[0].opening.round3"),
    ('[[condition]]\nname = "a"\nrobot = "probe"\nlog = "both"', "condition[0].log"),
    ('rounds = 0\n[[condition]]\nname = "a"\nrobot = "probe"', "rounds"),
    ('colour = 1\n[[condition]]\nname = "a"\nrobot = "probe"', "colour"),
    ('[[condition]]\nname = "a"\nrobot = "probe"\n[[question]]\nid = "q"\nkind = "slider"\ntext = "?"',
     "question[0].kind"),
    ('[[condition]]\nname = "a"\nrobot = "probe"\n[[question]]\nid = "q"\nkind = "likert"', "question[0].text"),
])
def test_conditions_file_errors_name_the_key(tmp_path, text, key):
    p = tmp_path / "c.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as err:
        conditions.load(p)
    msg = str(err.value)
    assert f"key '{key}'" in msg and str(p) in msg and "\n" not in msg


def test_a_policy_without_say_state_cannot_open_with_it(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text(f'[[condition]]\nname = "b"\nmodel = "{POL / "baseline.pomdpx"}"\n'
                 f'policy = "{POL / "baseline.policy"}"\nopening = {{ round2 = "say_state" }}\n')
    st = conditions.load(p)
    with pytest.raises(MomdpError, match="no say_state"):
        Robot(st.conditions[0])


# --- sessions ------------------------------------------------------------------------

def test_sessions_through_the_api_balanced_and_acted_by_the_executor(server):
    """Each condition's robot is the Executor of `serve`: replaying the moves through
    serve's Session gives the recorded actions; assignment is balanced."""
    from momdp_gen.formats.policy import appl as appl_policy
    from momdp_gen.load import load_model
    from momdp_gen.online.serve import Session
    app, store = server
    c = app.test_client()
    rng = random.Random(3)
    played = []
    for _ in range(6):
        h, tok = start(c)
        moves, done = play_session(c, h, rng)
        assert re.fullmatch(r"C[0-9A-F]{10}", done["completion_code"])
        played.append((store.participant(tok), moves))
    conds = sorted(p["condition"] for p, _ in played)
    assert conds == ["baseline", "baseline", "compliance", "compliance", "state", "state"]
    files = {"baseline": "baseline", "compliance": "compliance", "state": "state_conveying"}
    for p, moves in played:
        m = load_model(POL / f"{files[p['condition']]}.pomdpx")
        task = m.task
        for rnd, seq in moves.items():
            sess = Session(m, appl_policy.read(POL / f"{files[p['condition']]}.policy"))
            s = task.states[sess.ex.x]
            for k, (move, action) in enumerate(seq):
                if p["condition"] == "state" and rnd == 2 and k == 0:
                    assert action == "say_state"  # the round-2 opening
                    a = action
                    sess.ex.observe(task.index[task.step(s, a, move)], action=task.actions.index(a))
                else:
                    a = sess.handle(json.dumps({"cmd": "act"}))["action"]
                    assert a == action
                    s2 = task.step(s, a, move)
                    sess.handle(json.dumps({"cmd": "observe", "next_x": m.x_names[task.index[s2]]}))
                s = task.step(s, a, move)
            steps = store.steps(p["id"], rnd)
            assert [(st["human"], st["action"]) for st in steps] == seq
            assert steps[-1]["next_x"] in ("goal1", "goal2") or len(steps) == 25


def test_a_repeated_step_is_refused_and_not_recorded_twice(server):
    app, store = server
    c = app.test_client()
    h, tok = start(c)
    c.post("/api/v1/goal", json={"goal": "goal1"}, headers=h)
    assert c.post("/api/v1/step", json={"round": 1, "step": 1, "move": "ccw"}, headers=h).status_code == 200
    before = snapshot(store)
    for body in ({"round": 1, "step": 1, "move": "ccw"}, {"round": 1, "step": 1, "move": "cw"},
                 {"round": 1, "step": 3, "move": "cw"}, {"round": 2, "step": 2, "move": "cw"}):
        r = c.post("/api/v1/step", json=body, headers=h)
        assert r.status_code == 409 and "error" in r.json
    assert snapshot(store) == before
    assert c.get("/api/v1/session", headers=h).json["next_step"] == 2


def test_pages_with_cookies_reload_and_continue(server):
    """The pages: consent, instructions, rounds, questions, completion code; a reload
    (or a new visit to /) continues where the participant was."""
    app, store = server
    c = app.test_client()
    assert b"Consent" in c.get("/?PROLIFIC_PID=abc123").data
    r = c.post("/consent", data={"agree": "yes", "external_id": "abc123"})
    assert r.status_code == 303 and r.headers["Location"].endswith("/instructions")
    cookie = c.get_cookie("momdp_token")
    assert cookie.http_only and cookie.same_site == "Strict"
    page = c.get("/instructions").get_data(as_text=True)
    csrf = re.search(r'name="csrf" value="([0-9a-f]+)"', page).group(1)
    assert c.post("/instructions", data={"csrf": csrf, "goal": "goal2"}).status_code == 303
    assert c.get("/").headers["Location"].endswith("/play")
    rng = random.Random(1)
    seen_rounds = set()
    for _ in range(200):
        page = c.get("/play")
        if page.status_code != 200:
            break
        text = page.get_data(as_text=True)
        assert c.get("/play").get_data(as_text=True) == text  # a reload shows the same step
        rnd = int(re.search(r'name="round" value="(\d+)"', text).group(1))
        step = int(re.search(r'name="step" value="(\d+)"', text).group(1))
        seen_rounds.add(rnd)
        r = c.post("/play", data={"csrf": csrf, "round": rnd, "step": step, "move": rng.choice(["cw", "ccw"])})
        assert r.status_code == 303
        loc = c.get("/play").headers.get("Location", "")
        if loc.endswith("/questions"):
            q = c.get("/questions").get_data(as_text=True)
            assert "The robot is trustworthy." in q
            c.post("/questions", data={"csrf": csrf, "round": rnd, "trust": "5"})
    assert seen_rounds == {1, 2}
    # a form from an old page (the back button, a second tab): nothing recorded, back to where they are
    before = snapshot(store)
    r = c.post("/play", data={"csrf": csrf, "round": "1", "step": "1", "move": "cw"})
    assert r.status_code == 303 and r.headers["Location"].endswith("/questions")
    assert snapshot(store) == before
    assert "A last question" in c.get("/questions").get_data(as_text=True)
    c.post("/questions", data={"csrf": csrf, "round": "0", "comments": "It <b>insisted</b>."})
    done = c.get("/").headers["Location"]
    code = store.all(__import__("momdp_gen.web.db", fromlist=["x"]).participants, ["id"])[0]["completion_code"]
    assert done.endswith("/done") and code in c.get("/done").get_data(as_text=True)
    p = export.participants_frame(store)
    assert list(p["external_id"]) == ["abc123"] and list(p["trust_round1"]) == ["5"]
    # the same worker id again, from another browser: nobody plays twice (between subjects)
    other = app.test_client()
    r = other.post("/consent", data={"agree": "yes", "external_id": "abc123"})
    assert r.status_code == 409 and "already taken part" in r.get_data(as_text=True)
    r = other.post("/api/v1/session", json={"consent": True, "external_id": "abc123"})
    assert r.status_code == 409 and "already taken part" in r.json["error"]
    assert len(export.participants_frame(store)) == 1
    assert list(p["comments"]) == ["It <b>insisted</b>."]



def test_the_pages_have_an_icon_and_favicon_ico_answers(server):
    """A browser asks for the page's icon, or for /favicon.ico by convention: either is a
    small PNG, so its console shows no 404."""
    app, _ = server
    c = app.test_client()
    page = c.get("/").get_data(as_text=True)
    link = re.search(r'<link rel="icon" type="image/png" href="([^"]+)">', page).group(1)
    icon = c.get(link)
    assert icon.status_code == 200 and icon.mimetype == "image/png"
    assert icon.data.startswith(b"\x89PNG\r\n\x1a\n") and len(icon.data) < 2048
    r = c.get("/favicon.ico")
    assert r.status_code == 200 and r.mimetype == "image/png" and r.data == icon.data
    assert r.headers["X-Content-Type-Options"] == "nosniff"
    assert link in c.get("/no/such/page").get_data(as_text=True)  # the error page links it too

# --- export, learn, report ----------------------------------------------------------------

def test_probe_study_export_is_learns_format(tmp_path):
    """The data-collection robot: the export has exactly learn's columns and `learn`
    estimates the priors and T_alpha from it."""
    from momdp_gen import learn
    st = conditions.load(ROOT / "examples" / "collect.toml")
    store = Store(f"sqlite:///{tmp_path / 'collect.db'}")
    app = create_app(st, store, SECRET)
    c = app.test_client()
    rng = random.Random(7)
    for _ in range(9):
        h, _ = start(c)
        play_session(c, h, rng)
    out, people, n_steps, n_people = export.export(store, tmp_path / "logs.csv")
    assert n_people == 9 and people.name == "logs.participants.csv"
    rows = list(csv.reader(io.StringIO(out.read_text())))
    assert tuple(rows[0]) == learn.COLUMNS and len(rows) == n_steps + 1
    assert {r[1] for r in rows[1:]} == {"action", "verbal", "state"}
    state_round2 = [r for r in rows[1:] if r[1] == "state" and r[2] == "2" and r[3] == "1"]
    assert state_round2 and all(r[4] == "say_state" for r in state_round2)
    verbal = [r for r in rows[1:] if r[1] == "verbal"]
    assert any(r[4].startswith("say_") for r in verbal)
    df = learn.read_logs(out)
    res = learn.learn(df)
    assert res.prior_alpha is not None and res.prior_compliance is not None and res.t_alpha is not None
    again = tmp_path / "again.csv"
    export.export(store, again)
    assert again.read_bytes() == out.read_bytes()  # deterministic
    store.close()


def test_report_measures_match_the_participants_table(server, tmp_path):
    from momdp_gen.online.study import wilson
    app, store = server
    c = app.test_client()
    rng = random.Random(11)
    ratings = iter([1, 2, 3, 4, 5, 5, 4, 3, 2, 1, 3, 3, 5, 5, 1, 2, 4, 4])
    for _ in range(9):
        h, _ = start(c)
        assert c.post("/api/v1/goal", json={"goal": "goal1"}, headers=h).status_code == 200
        v = c.get("/api/v1/session", headers=h).json
        while v["phase"] != "done":
            if v["phase"] == "play":
                v = c.post("/api/v1/step", json={"round": v["round"], "step": v["next_step"],
                                                 "move": rng.choice(["cw", "ccw"])}, headers=h).json
            else:
                ans = {"trust": next(ratings)} if v["phase"] == "questions" else {}
                v = c.post("/api/v1/answers", json={"round": v["round"] if v["phase"] == "questions" else 0,
                                                    "answers": ans}, headers=h).json
    h, _ = start(c)  # an unfinished session: left out by default
    paths = export.report(store, tmp_path / "rep")
    names = sorted(p.name for p in paths)
    assert names == ["goal1.png", "rating_trust.png", "report.json", "report.md"]
    res = json.loads((tmp_path / "rep" / "report.json").read_text())
    people = export.participants_frame(store)
    done = people[people["complete"]]
    assert res["participants"] == 9 == len(done)
    for cond, cres in res["conditions"].items():
        g = done[done["condition"] == cond]
        for r in ("1", "2"):
            goals = list(g[f"round{r}_goal"])
            k, n = goals.count("goal1"), len(goals)
            assert (cres["rounds"][r]["goal1"], cres["rounds"][r]["played"]) == (k, n)
            assert cres["rounds"][r]["interval"] == [round(x, 4) for x in wilson(k, n)]
            vals = [int(x) for x in g[f"trust_round{r}"]]
            assert cres["rounds"][r]["ratings"]["trust"]["mean"] == round(sum(vals) / len(vals), 4)
            assert sum(cres["rounds"][r]["ratings"]["trust"]["counts"]) == len(vals)
    first = {p.name: p.read_bytes() for p in paths}
    export.report(store, tmp_path / "rep")
    assert {p.name: p.read_bytes() for p in paths} == first  # deterministic



def test_report_md_keeps_its_columns_whatever_a_database_names(server, tmp_path):
    """The study file allows no `|` in a name, but a database written by another tool can
    hold one: report.md escapes it, so every row keeps the header's columns."""
    import re

    from sqlalchemy import update

    from momdp_gen.web import db
    app, store = server
    c = app.test_client()
    play_session(c, start(c)[0], random.Random(3))
    with store.engine.begin() as conn:
        conn.execute(update(db.participants).values(condition="x|y`<b>\n|"))
    store._by_id.clear(), store._by_hash.clear()
    export.report(store, tmp_path / "rep")
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "x\\|y\\`\\<b\\>" in md
    for table in re.findall(r"(?:^\|.*\n)+", md, flags=re.M):
        rows = table.splitlines()
        widths = {len(re.findall(r"(?<!\\)\|", r)) for r in rows}
        assert len(widths) == 1 and len(rows) >= 3, table


def contents(folder: Path) -> dict:
    """Every entry of a folder, temporary files too: a file's bytes, or None for a folder."""
    if not folder.exists():
        return {}
    return {p.name: None if p.is_dir() else p.read_bytes() for p in sorted(folder.iterdir())}


def test_export_writes_both_files_or_neither(server, tmp_path):
    app, store = server
    c = app.test_client()
    play_session(c, start(c)[0], random.Random(6))
    out = tmp_path / "out"  # the database is in tmp_path
    export.export(store, out / "l.csv")
    (out / "folder").mkdir()
    before = contents(out)
    assert set(before) == {"l.csv", "l.participants.csv", "folder"}
    play_session(c, start(c)[0], random.Random(7))  # the database moves on: an export would differ
    for logs in ("l.csv", "new.csv"):  # the log is written first; then the table cannot be
        with pytest.raises(MomdpError, match="folder"):
            export.export(store, out / logs, people_path=out / "folder")
        assert contents(out) == before  # neither replaced nor created, no temporary file left
    export.export(store, out / "l.csv")
    after = contents(out)
    assert after["l.csv"] != before["l.csv"] and after["l.participants.csv"] != before["l.participants.csv"]


def test_report_writes_every_file_or_none(server, tmp_path, monkeypatch):
    from momdp_gen.runtime import plots
    app, store = server
    c = app.test_client()
    play_session(c, start(c)[0], random.Random(8))
    export.report(store, tmp_path / "rep")
    before = contents(tmp_path / "rep")
    assert set(before) == {"report.json", "report.md", "goal1.png", "rating_trust.png"}
    play_session(c, start(c)[0], random.Random(9))  # the database moves on: a report would differ
    real, saved = plots.save, []

    def fails_after_the_first(fig, path, *a, **kw):
        if saved:
            plots.pyplot().close(fig)
            raise MomdpError(f"{path}: cannot write: No space left on device")
        saved.append(path)
        real(fig, path, *a, **kw)
    monkeypatch.setattr(plots, "save", fails_after_the_first)
    for folder in ("rep", "new/rep"):  # goal1.png saved, then rating_trust.png fails
        saved.clear()
        with pytest.raises(MomdpError, match="rating_trust.png: cannot write"):
            export.report(store, tmp_path / folder)
        assert [p.name for p in saved] == ["goal1.png"]
        assert contents(tmp_path / "rep") == before  # nothing replaced, no temporary file left
    assert not (tmp_path / "new").exists()  # nor a folder made for it
    monkeypatch.undo()
    export.report(store, tmp_path / "rep")
    after = contents(tmp_path / "rep")
    assert set(after) == set(before) and after["report.json"] != before["report.json"]

def test_cli_export_and_report(server, tmp_path):
    from click.testing import CliRunner

    from momdp_gen.cli.run import main
    app, store = server
    c = app.test_client()
    h, _ = start(c)
    play_session(c, h, random.Random(2))
    url = str(store.engine.url)
    r = CliRunner().invoke(main, ["web-export", "--db", url, "-o", str(tmp_path / "l.csv")])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "l.participants.csv").exists()
    r = CliRunner().invoke(main, ["web-report", "--db", url, "-o", str(tmp_path / "rep")])
    assert r.exit_code == 0 and "| condition | round |" in r.output
    r = CliRunner().invoke(main, ["web-export", "--db", f"sqlite:///{tmp_path / 'none.db'}", "-o", "x.csv"])
    assert r.exit_code == 2 and "no such file" in r.output and not (tmp_path / "none.db").exists()
    r = CliRunner().invoke(main, ["web-export", "--db", "mysql://u@h/db", "-o", "x.csv"])
    assert r.exit_code == 2 and "not supported" in r.output
    r = CliRunner().invoke(main, ["web", str(tmp_path / "missing.toml")])
    assert r.exit_code == 2 and "no such file" in r.output
    bad = tmp_path / "bad.toml"
    bad.write_text("[[condition]]\nname = 'a'\nrobot = 'probe'\nlog = 'sometimes'\n")
    r = CliRunner().invoke(main, ["web", str(bad), "--db", url])
    assert r.exit_code == 2 and "condition[0].log" in r.output and "Traceback" not in r.output
    db_file = store.engine.url.database
    r = CliRunner().invoke(main, ["web-export", "--db", url, "-o", db_file])
    assert r.exit_code == 2 and "never replaces an input" in r.output


def test_http_export_needs_the_secret_and_matches_the_cli(server):
    app, store = server
    c = app.test_client()
    h, _ = start(c)
    play_session(c, h, random.Random(5))
    for auth in (None, ("admin", "wrong"), ("admin", "")):
        for path in ("/admin", "/admin/export/logs.csv", "/admin/export/participants.csv"):
            r = c.get(path, auth=auth)
            assert r.status_code == 401 and "WWW-Authenticate" in r.headers
    r = c.get("/admin/export/logs.csv", auth=("admin", SECRET))
    assert r.status_code == 200 and r.get_data(as_text=True) == export.logs_csv(store)
    assert "1" in c.get("/admin", auth=("anyone", SECRET)).get_data(as_text=True)


# --- the database --------------------------------------------------------------------

def test_schema_is_created_once_and_a_newer_one_refused(tmp_path):
    from sqlalchemy import update
    url = f"sqlite:///{tmp_path / 's.db'}"
    s = Store(url)
    assert s.migrate() == SCHEMA_VERSION and s.meta("schema_version") == str(SCHEMA_VERSION)
    with s.engine.begin() as conn:
        conn.execute(update(meta_t).where(meta_t.c.key == "schema_version").values(value="99"))
    s.close()
    with pytest.raises(MomdpError, match="schema version 99 is newer"):
        Store(url)
    # a version-1 database (before the platform-id index) is migrated when opened
    v1 = tmp_path / "v1.db"
    s = Store(f"sqlite:///{v1}")
    with s.engine.begin() as conn:
        from sqlalchemy import text
        conn.execute(text("DROP INDEX ix_participants_external_id"))
        conn.execute(update(meta_t).where(meta_t.c.key == "schema_version").values(value="1"))
    s.close()
    import sqlite3
    has_index = ("SELECT count(*) FROM sqlite_master WHERE type = 'index' "
                 "AND name = 'ix_participants_external_id'")
    assert sqlite3.connect(v1).execute(has_index).fetchone() == (0,)
    s = Store(f"sqlite:///{v1}")
    assert s.meta("schema_version") == str(SCHEMA_VERSION) == "3"
    assert sqlite3.connect(v1).execute(has_index).fetchone() == (1,)
    s.close()
    (tmp_path / "other.db").write_bytes(b"")
    sqlite3.connect(tmp_path / "other.db").execute("create table t (x)").connection.commit()
    with pytest.raises(MomdpError, match="not a study database"):
        Store(f"sqlite:///{tmp_path / 'other.db'}", create=False)
    with pytest.raises(MomdpError, match="in-memory"):
        Store("sqlite://")


# --- hostile requests ---------------------------------------------------------------

def test_hostile_requests_get_a_clear_4xx_and_change_nothing(server):
    app, store = server
    c = app.test_client()
    ha, tok_a = start(c)
    hb, tok_b = start(c)
    c.post("/api/v1/goal", json={"goal": "goal1"}, headers=ha)
    c.post("/api/v1/step", json={"round": 1, "step": 1, "move": "ccw"}, headers=ha)
    pa, pb = store.participant(tok_a), store.participant(tok_b)
    before = snapshot(store)
    big = {"round": 1, "step": 2, "move": "cw", "pad": "x" * 40000}
    cases = [
        # no token, a guessed one, a malformed one
        ("post", "/api/v1/step", {"json": {"round": 1, "step": 2, "move": "cw"}}, 401),
        ("post", "/api/v1/step", {"json": {"round": 1, "step": 2, "move": "cw"},
                                  "headers": {"Authorization": "Bearer " + "A" * 32}}, 401),
        ("get", "/api/v1/session", {"headers": {"Authorization": "Bearer ../../etc/passwd"}}, 401),
        # forged ids: naming another participant, by public id or row id
        ("post", "/api/v1/step", {"json": {"round": 1, "step": 2, "move": "cw", "user": pa["public_id"]},
                                  "headers": hb}, 400),
        ("post", "/api/v1/step", {"json": {"round": 1, "step": 2, "move": "cw", "participant_id": pa["id"]},
                                  "headers": hb}, 400),
        # B playing A's round: B is at its instructions
        ("post", "/api/v1/step", {"json": {"round": 1, "step": 2, "move": "cw"}, "headers": hb}, 409),
        # sizes, JSON, types
        ("post", "/api/v1/step", {"json": big, "headers": ha}, 413),
        ("post", "/api/v1/step", {"data": "{not json", "content_type": "application/json", "headers": ha}, 400),
        ("post", "/api/v1/step", {"data": "[1, 2]", "content_type": "application/json", "headers": ha}, 400),
        ("post", "/api/v1/step", {"data": "[" * 8000, "content_type": "application/json", "headers": ha}, 400),
        ("post", "/api/v1/step", {"data": '{"round": 1, "step": 2, "move": "cw", "move": "ccw"}',
                                  "content_type": "application/json", "headers": ha}, 400),
        ("post", "/api/v1/step", {"data": '{"round": 1, "step": NaN, "move": "cw"}',
                                  "content_type": "application/json", "headers": ha}, 400),
        ("post", "/api/v1/step", {"data": b'{"round": 1, "step": 2, "move": "\xff"}',
                                  "content_type": "application/json", "headers": ha}, 400),
        ("post", "/api/v1/answers", {"json": {"round": True, "answers": {}}, "headers": ha}, 400),
        ("post", "/api/v1/step", {"data": "round=1", "content_type": "text/plain", "headers": ha}, 415),
        ("post", "/api/v1/step", {"json": {"round": 1, "step": "2", "move": "cw"}, "headers": ha}, 400),
        ("post", "/api/v1/step", {"json": {"round": 1, "step": 2, "move": "up"}, "headers": ha}, 400),
        ("post", "/api/v1/step", {"json": {"round": 1, "step": True, "move": "cw"}, "headers": ha}, 400),
        ("post", "/api/v1/step", {"json": {"round": 1, "step": 10 ** 30, "move": "cw"}, "headers": ha}, 409),
        ("post", "/api/v1/goal", {"json": {"goal": "goal3"}, "headers": hb}, 400),
        ("post", "/api/v1/answers", {"json": {"round": 1, "answers": {"trust": 9}}, "headers": ha}, 409),
        ("post", "/api/v1/session", {"json": {"consent": "yes"}}, 400),
        ("post", "/api/v1/session", {"json": {"consent": True, "external_id": "<script>"}}, 400),
        # pages: another's cookie with A's form token; no cookie; a bad worker id in the link
        ("post", "/play", {"data": {"csrf": "0" * 32, "round": "1", "step": "2", "move": "cw"}}, 403),
        ("get", "/?PROLIFIC_PID=%3Cscript%3E", {}, 400),
        ("post", "/consent", {"data": {"agree": "no"}}, 400),
        ("get", "/no/such/page", {}, 404),
        ("delete", "/api/v1/session", {"headers": ha}, 405),
    ]
    for method, path, kw, status in cases:
        r = getattr(c, method)(path, **kw)
        assert r.status_code == status, (path, kw.get("json"), r.status_code, r.get_data(as_text=True)[:200])
        body = r.get_data(as_text=True)
        assert "Traceback" not in body and "sqlalchemy" not in body.lower() and "File \"" not in body
        if path.startswith("/api/"):
            assert set(r.json) == {"error"} and r.json["error"]
    # the shared strict parser's refusals, in the API's words
    for data, error in (('{"round": 1, "round": 1}', "a key is given twice in the JSON object"),
                        ('{"round": 1, "step": Infinity}', "Infinity is not a JSON number")):
        r = c.post("/api/v1/step", data=data, content_type="application/json", headers=ha)
        assert (r.status_code, r.json) == (400, {"error": error})
    # B's cookie, A's form token: refused
    c.set_cookie("momdp_token", tok_b)
    from momdp_gen.web.context import csrf_of
    r = c.post("/play", data={"csrf": csrf_of(tok_a), "round": "1", "step": "2", "move": "cw"})
    assert r.status_code == 403
    assert snapshot(store) == before


def test_script_in_free_text_is_escaped_where_shown(server):
    app, store = server
    c = app.test_client()
    h, _ = start(c)
    attack = '<script>alert("x")</script><img src=x onerror=alert(1)>'
    play_session(c, h, random.Random(4), answers=None)
    # the end comment was optional and empty: answer a second participant with the attack
    h2, _ = start(c)
    c.post("/api/v1/goal", json={"goal": "goal2"}, headers=h2)
    v = c.get("/api/v1/session", headers=h2).json
    while v["phase"] != "done":
        if v["phase"] == "play":
            v = c.post("/api/v1/step", json={"round": v["round"], "step": v["next_step"], "move": "ccw"},
                       headers=h2).json
        elif v["phase"] == "questions":
            v = c.post("/api/v1/answers", json={"round": v["round"], "answers": {"trust": 3}}, headers=h2).json
        else:
            v = c.post("/api/v1/answers", json={"round": 0, "answers": {"comments": "=HYPERLINK(1)" + attack}},
                       headers=h2).json
    page = c.get("/admin", auth=("admin", SECRET)).get_data(as_text=True)
    assert "<script>alert" not in page and "&lt;script&gt;alert" in page and "<img src=x" not in page
    assert "script-src 'self'" in c.get("/admin", auth=("admin", SECRET)).headers["Content-Security-Policy"]
    table = export.participants_csv(store)
    assert "'=HYPERLINK(1)<script>" in table  # never a spreadsheet formula
    from tests.runtime.test_csvsafe import dangerous  # nor a piece after a ; or , (issue 24)
    for text in (table, export.logs_csv(store)):
        assert not any(dangerous(c) for row in csv.reader(io.StringIO(text)) for c in row)


def test_an_internal_error_leaks_nothing(server, monkeypatch):
    app, store = server
    c = app.test_client()
    h, _ = start(c)
    c.post("/api/v1/goal", json={"goal": "goal1"}, headers=h)

    def boom(*a, **k):
        raise RuntimeError("secret internal detail /srv/db password=hunter2")
    monkeypatch.setattr(store, "add_step", boom)
    r = c.post("/api/v1/step", json={"round": 1, "step": 1, "move": "cw"}, headers=h)
    assert r.status_code == 500 and "hunter2" not in r.get_data(as_text=True)
    assert r.json == {"error": "something went wrong on our side; please try again"}
    monkeypatch.undo()
    # the failed step was not kept in memory either: the same step can be played now
    r = c.post("/api/v1/step", json={"round": 1, "step": 1, "move": "cw"}, headers=h)
    assert r.status_code == 200 and len(store.steps(store.participant(h["Authorization"][7:])["id"])) == 1


@pytest.mark.parametrize("suffix", ["-wal", "-shm", "-journal", ".lock"])
def test_export_never_replaces_a_file_the_database_keeps(tmp_path, suffix):
    from click.testing import CliRunner
    """An SQLite database's sidecars are part of it: as -o or --participants they are refused,
    whether or not they exist yet, and nothing is written."""
    from momdp_gen.cli.run import main as run_cli
    db = tmp_path / "study.db"
    Store(f"sqlite:///{db}").close()
    side = tmp_path / f"study.db{suffix}"
    for args in (["-o", str(side)], ["-o", str(tmp_path / "logs.csv"), "--participants", str(side)]):
        r = CliRunner().invoke(run_cli, ["web-export", "--db", f"sqlite:///{db}", *args])
        assert r.exit_code == 2 and "a file an input keeps beside it" in r.stderr, r.stderr
    assert not (tmp_path / "logs.csv").exists() and (not side.exists() or side.stat().st_size == 0)


def test_a_question_renamed_between_restarts_stays_exportable(tmp_path):
    """The study file renames `trust` to `trust_robot`: the answers stored under `trust` stay
    in the export (the old item kept, marked retired), beside the new item's column."""
    from momdp_gen.web.app import describe_study
    from momdp_gen.web.conditions import load as load_study
    first = tmp_path / "a.toml"
    first.write_text(STUDY)
    store = Store(f"sqlite:///{tmp_path / 'study.db'}")
    try:
        describe_study(store, load_study(first))
        app = create_app(load_study(first), store, admin_secret="s" * 16)
        c = app.test_client()
        r = c.post("/api/v1/session", json={"consent": True})
        assert r.status_code in (200, 201), r.get_data(as_text=True)
        pid = store.all(__import__("momdp_gen.web.db", fromlist=["x"]).participants, ["id"])[0]["id"]
        store.add_answers(pid, 1, {"trust": "4"}, {"phase": "questions"})
        renamed = tmp_path / "b.toml"
        assert 'id = "trust"' in STUDY
        renamed.write_text(STUDY.replace('id = "trust"', 'id = "trust_robot"'))
        describe_study(store, load_study(renamed))
        p = export.participants_frame(store)
        assert list(p["trust_round1"]) == ["4"] and "trust_robot_round1" in p.columns
        items = {q["id"]: q.get("retired", False) for q in export.study_meta(store)["questions"]}
        assert items["trust"] is True and items["trust_robot"] is False
    finally:
        store.close()
