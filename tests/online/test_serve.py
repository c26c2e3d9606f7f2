"""`momdp-run serve`: exactly one reply per line, whatever the line; a strict protocol;
replies say when the episode is over."""
import io
import json
import os
import subprocess
import sys

from hypothesis import HealthCheck, given, settings, strategies as st

from momdp_gen.formats.policy import appl as appl_policy
from momdp_gen.load import load_model
from momdp_gen.online.serve import MAX_LINE, Session, lines, run

from tests.helpers import POLICIES as POL

MODEL, POLICY = POL / "compliance.pomdpx", POL / "compliance.policy"
_M = load_model(MODEL)
_P = appl_policy.read(POLICY)


def session():
    return Session(_M, _P)


def replies(data: bytes, cap=MAX_LINE, s=None):
    out = io.StringIO()
    run(s or session(), io.BytesIO(data), out, cap)
    return [json.loads(line) for line in out.getvalue().splitlines()]


def n_lines(data: bytes) -> int:
    return data.count(b"\n") + (0 if data.endswith(b"\n") or not data else 1)


def still_works(s):
    s.handle('{"cmd": "reset"}')
    assert s.handle('{"cmd": "act"}')["action"] == "rotate_cw"
    assert s.handle('{"cmd": "observe", "next_x": "t5_h-ccw_r-cw_b0"}')["probability"] > 0


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.binary(max_size=60).map(lambda b: b.replace(b"\n", b"")), max_size=6))
def test_any_bytes_one_reply_per_line(chunks):
    data = b"\n".join(chunks)
    s = session()
    got = replies(data, s=s)
    assert len(got) == n_lines(data)
    assert all(isinstance(r, dict) and r for r in got)
    still_works(s)


JSON = st.recursive(st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=8),
                    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner,
                                                                                max_size=4), max_leaves=12)
REQUEST = st.fixed_dictionaries({"cmd": st.sampled_from(["reset", "act", "observe", "belief", "fly"])},
                                optional={"next_x": JSON | st.sampled_from(_M.x_names), "obs": JSON,
                                          "x": JSON, "belief": JSON, "extra": JSON})


@settings(max_examples=200, deadline=None)
@given(st.lists(JSON | REQUEST, max_size=8))
def test_any_json_one_reply_per_line(requests):
    data = "\n".join(json.dumps(r) for r in requests).encode()
    s = session()
    got = replies(data, s=s)
    assert len(got) == len(requests)
    for req, rep in zip(requests, got):
        ok = isinstance(req, dict) and req.get("cmd") in ("reset", "act", "observe", "belief")
        assert ok or "error" in rep
        if "error" not in rep:
            assert set(rep) >= {"x", "belief", "done"}
    still_works(s)


def test_hostile_lines_each_get_an_error_and_the_session_goes_on():
    data = b"\n".join([
        b"[" * 100_000,  # deep nesting
        b'{"cmd": "act", "n": ' + b"7" * 5000 + b"}",  # an integer past Python's digit limit
        b"\xff\xfe{}",  # not UTF-8
        b"", b"   ",  # empty lines get a reply too
        b'{"cmd": "observe", "next_x": NaN}',
        b'{"cmd": "act", "cmd": "reset"}',
        b'{"cmd": "reset", "belief": [1, 0]}',
        b'{"cmd": "act"}',
    ])
    got = replies(data)
    assert [("error" in r) for r in got] == [True] * 8 + [False]
    assert "nested too deeply" in got[0]["error"] and "not UTF-8" in got[2]["error"]
    assert "empty line" in got[3]["error"] and "given twice" in got[6]["error"]
    assert got[8]["action"] == "rotate_cw"


def test_over_length_lines_are_refused_without_being_held():
    class Counting(io.BytesIO):
        biggest = 0

        def readline(self, size=-1):
            got = super().readline(size)
            Counting.biggest = max(Counting.biggest, len(got))
            return got
    cap = 1000
    data = b'{"cmd": "act"}\n' + b"x" * 200_000 + b"\n" + b'{"cmd": "belief"}\n' + b"y" * 5000
    out = io.StringIO()
    run(session(), Counting(data), out, cap)
    got = [json.loads(line) for line in out.getvalue().splitlines()]
    assert len(got) == 4
    assert "action" in got[0] and got[1]["error"] == f"line longer than {cap} bytes: refused"
    assert "belief" in got[2] and "longer than" in got[3]["error"]
    assert Counting.biggest <= cap + 1
    assert list(lines(io.BytesIO(b"a\r\nb"), 10)) == [b"a", b"b"]


def test_protocol_is_strict():
    s = session()
    assert "unknown cmd" in s.handle('{"cmd": "fly"}')["error"]
    assert "unknown key 'belief'" in s.handle('{"cmd": "act", "belief": [1]}')["error"]
    assert "unknown key 'speed'" in s.handle('{"cmd": "reset", "speed": 1}')["error"]
    assert "an act before it" in s.handle('{"cmd": "observe", "next_x": "t5_h-ccw_r-cw_b0"}')["error"]
    s.handle('{"cmd": "act"}')
    assert "probability" in s.handle('{"cmd": "observe", "next_x": "t5_h-ccw_r-cw_b0"}')
    # a second observe does not reuse the last action
    assert "an act before it" in s.handle('{"cmd": "observe", "next_x": "t5_h-ccw_r-cw_b0"}')["error"]
    assert "observe needs next_x" in (s.handle('{"cmd": "act"}') and s.handle('{"cmd": "observe"}'))["error"]
    assert s.handle('{"cmd": "reset", "x": 0, "belief": ' + json.dumps([1 / 25] * 25) + "}")["ok"]
    # the shared strict parser's refusals, in this protocol's words
    assert s.handle('{"cmd": "act", "cmd": "act"}')["error"] == "key 'cmd' given twice"
    assert s.handle('{"cmd": "reset", "x": -Infinity}')["error"] == "-Infinity is not a JSON number"


def test_replies_say_when_the_episode_is_over():
    s = session()
    task = _M.task
    x = task.states[s.ex.x]
    for _ in range(100):  # a human who always turns ccw: the robot gives in, the table reaches a goal
        rep = s.handle('{"cmd": "act"}')
        assert rep["done"] is False
        x = task.step(x, rep["action"], "ccw")
        name = x if isinstance(x, str) else _M.x_names[task.index[x]]
        rep = s.handle(json.dumps({"cmd": "observe", "next_x": name}))
        if isinstance(x, str):
            break
    assert rep["done"] is True and rep["x"] in ("goal1", "goal2")
    rep = s.handle('{"cmd": "act"}')
    assert rep["done"] is True and "episode is over" in rep["error"]
    assert s.handle('{"cmd": "belief"}')["done"] is True
    assert s.handle('{"cmd": "reset"}')["done"] is False


def test_cli_serve_under_a_strict_locale():
    data = b'{"cmd":"act"}\n\xff\n\n' + b"[" * 5000 + b'\n{"cmd":"belief"}'
    env = dict(os.environ, LC_ALL="C", LANG="C", PYTHONIOENCODING="")
    r = subprocess.run([sys.executable, "-m", "momdp_gen.cli.run", "serve", str(MODEL), str(POLICY)], input=data,
                       capture_output=True, env=env)
    assert r.returncode == 0 and r.stderr == b""
    got = [json.loads(line) for line in r.stdout.splitlines()]
    assert len(got) == 5 and "action" in got[0] and all("error" in g for g in got[1:4]) and "belief" in got[4]
