"""The study server as a process over loopback: killed and restarted mid-session,
a small load test (no step lost or duplicated), and PostgreSQL when the machine
has its binaries."""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

pytest.importorskip("flask")
pytest.importorskip("waitress")

from momdp_gen.errors import MomdpError  # noqa: E402
from momdp_gen.web import loadtest  # noqa: E402
from momdp_gen.web.db import Store  # noqa: E402

from tests.helpers import ROOT  # noqa: E402

STUDY = ROOT / "examples" / "study.toml"
PROBE = ROOT / "examples" / "collect.toml"  # no model to load: a quicker start


def call(port, method, path, body=None, token=None):
    req = urllib.request.Request(f"http://127.0.0.1:{port}{path}", method=method,
                                 data=json.dumps(body).encode() if body is not None else None)
    if body is not None:
        req.add_header("Content-Type", "application/json")
    if token:
        req.add_header("Authorization", "Bearer " + token)
    try:
        with urllib.request.urlopen(req, timeout=20) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read() or b"{}")


def stop(proc):
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def test_killed_mid_session_and_restarted_the_participant_continues(tmp_path):
    url = f"sqlite:///{tmp_path / 'study.db'}"
    proc, port = loadtest.start_server(STUDY, url)
    try:
        st, v = call(port, "POST", "/api/v1/session", {"consent": True})
        assert st == 201
        tok = v["token"]
        call(port, "POST", "/api/v1/goal", {"goal": "goal2"}, tok)
        acked = []
        for k in range(1, 4):
            st, v = call(port, "POST", "/api/v1/step", {"round": 1, "step": k, "move": "ccw"}, tok)
            assert st == 200
            acked.append(v["played"]["action"])
        before = v
        # a second server on the same database, or on the same port: a one-line error, the first goes on
        for db, p, what in ((url, "0", "another `momdp-run web` is serving this database"),
                            (f"sqlite:///{tmp_path / 'other.db'}", str(port), "error: --host 127.0.0.1 --port")):
            r = subprocess.run([os.sys.executable, "-m", "momdp_gen.cli.run", "web", str(PROBE), "--db", db, "--port", p,
                                "--admin-secret", "x" * 16], cwd=ROOT, capture_output=True, text=True, timeout=60)
            assert r.returncode == 2 and what in r.stderr and r.stderr.count("\n") == 1, r.stderr
        # a body far over the limit is refused before it is read whole, and the session is untouched
        import socket
        with socket.create_connection(("127.0.0.1", port), timeout=20) as sk:
            sk.sendall((f"POST /api/v1/step HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
                        f"Authorization: Bearer {tok}\r\nContent-Length: 2000000\r\n\r\n").encode())
            try:
                sk.sendall(b'{"round": 1, "step": 4, "move": "cw", "x": "' + b"y" * 100_000)
            except OSError:
                pass  # the server may close before taking it all
            assert sk.recv(200).split(b"\r\n")[0].split()[1] == b"413"
        assert call(port, "GET", "/api/v1/session", token=tok)[1]["next_step"] == 4
    finally:
        proc.send_signal(signal.SIGKILL)  # no clean shutdown
        proc.wait()
    proc, port = loadtest.start_server(STUDY, url)
    try:
        st, v = call(port, "GET", "/api/v1/session", token=tok)
        assert st == 200 and v["phase"] == "play" and v["next_step"] == 4
        assert v["angle"] == before["angle"] and v["last"] == before["last"]
        n = 3
        while v["phase"] != "done":
            if v["phase"] == "play":
                st, v = call(port, "POST", "/api/v1/step", {"round": v["round"], "step": v["next_step"],
                                                            "move": "ccw"}, tok)
                assert st == 200, v
                n += 1
            else:
                st, v = call(port, "POST", "/api/v1/answers", {"round": v["round"] if v["phase"] == "questions"
                                                               else 0, "answers": {"trust": 3}
                                                               if v["phase"] == "questions" else {}}, tok)
                assert st == 200, v
    finally:
        stop(proc)
    store = Store(url, create=False)
    rows = store.steps(store.participant(tok)["id"])
    assert len(rows) == n
    assert [r["action"] for r in rows[:3]] == acked
    for rnd in (1, 2):
        nums = [r["step"] for r in rows if r["round"] == rnd]
        assert nums == list(range(1, len(nums) + 1))
    store.close()


def test_small_load_no_step_lost_or_duplicated(tmp_path):
    """The bench's load test, smaller: 20 participants at once, no think time."""
    url = f"sqlite:///{tmp_path / 'load.db'}"
    proc, port = loadtest.start_server(PROBE, url)
    try:
        res = loadtest.run("127.0.0.1", port, n=20, think=0.0, seconds=20, ramp=0.2)
    finally:
        stop(proc)
    assert not res.errors, res.errors[:3]
    assert res.participants == 20 and res.finished == 20 and len(res.step_latency) > 100
    store = Store(url, create=False)
    assert loadtest.check_against_db(store, res) == []
    assert store.counts()["steps"] == len(res.step_latency)
    store.close()


# --- PostgreSQL ------------------------------------------------------------------

def _postgres_skip_reason():
    if not (shutil.which("initdb") and shutil.which("postgres")):
        return "no PostgreSQL binaries (initdb, postgres) on PATH"
    if os.geteuid() == 0 and not shutil.which("runuser"):
        return "postgres refuses root and there is no runuser to drop to an unprivileged user"
    return None


@pytest.fixture(scope="module")
def postgres():
    reason = _postgres_skip_reason()
    if reason:
        pytest.skip(reason)
    base = Path(tempfile.mkdtemp(prefix="momdp-pg-"))
    data, sock = base / "data", base / "sock"
    sock.mkdir()
    prefix = ["runuser", "-u", "nobody", "--"] if os.geteuid() == 0 else []
    if prefix:
        os.chmod(base, 0o755)
        shutil.chown(base, "nobody")
        shutil.chown(sock, "nobody")
    r = subprocess.run(prefix + ["initdb", "-N", "-D", str(data), "-U", "study", "--auth=trust", "-E", "UTF8"],
                       capture_output=True, text=True, timeout=120)
    if r.returncode != 0:
        shutil.rmtree(base, ignore_errors=True)
        pytest.skip(f"initdb failed: {r.stderr.strip()[-200:]}")
    proc = subprocess.Popen(prefix + ["postgres", "-D", str(data), "-k", str(sock), "-c", "listen_addresses=",
                                      "-p", "54329", "-c", "fsync=on"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    url = f"postgresql://study@/postgres?host={sock}&port=54329"
    t0 = time.monotonic()
    while time.monotonic() - t0 < 30:
        if (sock / ".s.PGSQL.54329").exists():
            break
        if proc.poll() is not None:
            pytest.skip(f"postgres did not start: {proc.stderr.read().strip()[-200:]}")
        time.sleep(0.2)
    time.sleep(0.5)
    yield url
    proc.terminate()
    proc.wait(timeout=30)
    shutil.rmtree(base, ignore_errors=True)


def test_postgresql_study_export_and_restart(postgres, tmp_path):
    """The same study on PostgreSQL: sessions through a real server, a kill and a
    restart, and an export identical in form to SQLite's."""
    from momdp_gen import learn
    from momdp_gen.web import export
    proc, port = loadtest.start_server(PROBE, postgres)
    try:
        res = loadtest.run("127.0.0.1", port, n=6, think=0.0, seconds=20, ramp=0.1)
        other = Store(postgres, create=False)  # a second server would be refused
        with pytest.raises(MomdpError, match="another `momdp-run web` is serving"):
            other.claim()
        other.close()
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert not res.errors and res.finished == 6
    store = Store(postgres, create=False)
    assert loadtest.check_against_db(store, res) == []
    out, people, n_steps, n_people = export.export(store, tmp_path / "pg.csv")
    assert n_people == 6 and n_steps == len(res.step_latency)
    assert len(learn.read_logs(out)) == n_steps
    store.close()
    proc, port = loadtest.start_server(PROBE, postgres)  # the schema is there: migrate is a no-op
    try:
        assert call(port, "GET", "/healthz")[0] == 200
    finally:
        stop(proc)
