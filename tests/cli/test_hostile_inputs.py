"""Input that used to crash (exit 3) gets one line and exit 2, and writes nothing: a
DOT with a malformed number, empty conditions, timeouts and memory bounds past what
the timers hold, a Description whose TOML is nested past Python's parser."""
import pytest
from click.testing import CliRunner

from momdp_gen.cli.gen import main as gen
from momdp_gen.cli.run import main as run
from momdp_gen.formats.pomdpx import write as pomdpx_write
from momdp_gen.load import load_model
from momdp_gen.tasks import build_model
from momdp_gen.tasks.config import build_config

from tests.helpers import EXAMPLES, POLICIES

DOT = ('digraph G {\nroot [label="X (s1) 1\\lY (good) 0.5.5\\lA (amw)\\l" shape=doublecircle];\n'
       'n1 [label="X (s0)\\lY (good) 0.5\\lA (ac)\\l"];\nroot -> n1 [label="X (s0) 1"];\n}\n')


def one_line_error(r, *words):
    assert r.exit_code == 2, (r.exit_code, r.output, r.stderr)
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("error: "), r.stderr
    for w in words:
        assert w in r.stderr, r.stderr


def test_a_polgraph_dot_with_a_malformed_number(tmp_path):
    dot = tmp_path / "bad.dot"
    dot.write_text(DOT)
    out = tmp_path / "out.json"
    one_line_error(CliRunner().invoke(gen, ["polgraph-import", str(dot), "-o", str(out)]),
                   f"{dot}:2:", "'0.5.5' is not a number")
    assert not out.exists()


def test_collect_with_no_condition(tmp_path):
    out = tmp_path / "logs.csv"
    for conditions in ("", " , "):
        one_line_error(CliRunner().invoke(run, ["collect", "--conditions", conditions, "--users", "2", "-o", str(out)]),
                       "--conditions: name at least one of action, verbal, state")
    assert not out.exists()


@pytest.mark.parametrize("args, words", [
    (["solve", "paper", "--timeout", "1e300"], ["--timeout 1e+300", "at most 1e+08"]),
    (["sweep", "SWEEP", "--timeout", "1e300", "--dry-run"], ["more than 1e+08 (seconds)"]),
    (["sweep", "SWEEP", "--memory", "1e300", "--dry-run"], ["more than 1e+09 (MB)"])])
def test_bounds_past_what_the_timers_hold(tmp_path, args, words):
    sweep = tmp_path / "s.toml"
    sweep.write_text("[grid]\nverbal_cost = [0]\n")
    out = tmp_path / "out"
    args = [str(sweep) if a == "SWEEP" else a for a in args]
    one_line_error(CliRunner().invoke(gen, [*args, "-o", str(out)]), *words)
    assert not out.exists()


def test_a_description_nested_past_the_parser_is_a_model_without_its_task(tmp_path):
    """A file from elsewhere: its Description is text; TOML too deep to read restores no task."""
    path = tmp_path / "m.pomdpx"
    pomdpx_write.write(build_model(build_config(variant="baseline")), path)
    text = path.read_text(encoding="iso-8859-1")
    deep = "[momdp-gen configuration]\nx = " + "[" * 5000 + "]" * 5000
    a, b = text.index("<Description>") + len("<Description>"), text.index("</Description>")
    path.write_text(text[:a] + deep + text[b:], encoding="iso-8859-1")
    m = load_model(path)
    assert m.task is None and m.n_x == 34
    r = CliRunner().invoke(gen, ["info", str(path)])
    assert r.exit_code == 0 and "observable states: 34" in r.output


@pytest.mark.parametrize("host", ["no.such.host.invalid", "", "a" * 300])
def test_web_with_a_host_that_resolves_to_nothing(tmp_path, host):
    db = tmp_path / "s.db"
    r = CliRunner().invoke(run, ["web", str(EXAMPLES / "collect.toml"), "--db", f"sqlite:///{db}", "--host", host,
                                 "--port", "0", "--admin-secret", "x" * 16])
    one_line_error(r, "--host", "not an address this machine can listen on")
    assert not db.exists()


@pytest.mark.parametrize("what", ["missing.pomdpx", "folder"])
def test_solve_says_a_bad_input_before_it_names_a_solver(tmp_path, what):
    """The error is the whole answer: no "solver: ..." line printed first."""
    (tmp_path / "folder").mkdir()
    out = tmp_path / "p.policy"
    r = CliRunner().invoke(gen, ["solve", str(tmp_path / what), "-o", str(out)])
    one_line_error(r, what)
    assert "solver" not in r.stderr and not out.exists()


@pytest.mark.parametrize("digits", [4000, 5000])
def test_an_integer_of_thousands_of_digits_is_one_line(tmp_path, digits):
    """tomllib parses 4,000 digits (then a check overflows converting it to a float) and
    stops at 4,300 with Python's ValueError: both were exit 3."""
    big = "9" * digits
    cfg = tmp_path / "c.toml"
    cfg.write_text(f"history = {big}\n")
    one_line_error(CliRunner().invoke(gen, ["info", str(cfg)]), "c.toml", "digits")
    one_line_error(CliRunner().invoke(gen, ["info", "paper", "--set", f"history={big}"]), "--set", "digits")
    task = tmp_path / "t.toml"
    task.write_text((EXAMPLES / "doors.toml").read_text().replace("door_right = 10.0", f"door_right = {big}"))
    one_line_error(CliRunner().invoke(gen, ["generate", str(task), "-o", str(tmp_path / "x.pomdpx")]), "t.toml")
    assert not (tmp_path / "x.pomdpx").exists()


def test_a_description_whose_configuration_cannot_be_read_is_said(tmp_path):
    """The model is read, without its task, and a warning says why (simulate's "needs a
    task model" alone did not)."""
    path = tmp_path / "m.pomdpx"
    text = pomdpx_write.to_bytes(build_model(build_config())).decode("latin-1")
    assert "verbal_cost = 0.0" in text
    path.write_text(text.replace("verbal_cost = 0.0", "verbal_cost = 0.0\nz = " + "9" * 5000), encoding="latin-1")
    r = CliRunner().invoke(gen, ["info", str(path)])
    assert r.exit_code == 0 and "warning: " in r.stderr and "thousands of digits" in r.stderr
    assert "without its task" in r.stderr and "task:" not in r.output


@pytest.mark.parametrize("args", [
    ["graph", "{m}", "{p}", "-o", "{out}.dot", "--min-prob", "nan"],
    ["solve", "{m}", "-o", "{out}.policy", "--precision", "nan"],
    ["solve", "{m}", "-o", "{out}.policy", "--timeout", "inf"],
    ["learn", "{m}", "--delta", "nan", "-o", "{out}.toml"],
    ["report", "{m}", "{p}", "-o", "{out}.html", "--human", "alpha=nan"]])
def test_nan_and_inf_options_are_refused(tmp_path, args):
    """nan passes every range check, so it was taken as a level, a width or a bound."""
    subst = {"{m}": str(POLICIES / "compliance.pomdpx"), "{p}": str(POLICIES / "compliance.policy")}
    argv = [subst.get(a, a.replace("{out}", str(tmp_path / "out"))) for a in args]
    one_line_error(CliRunner().invoke(gen, argv), "finite")
    assert list(tmp_path.iterdir()) == []


def test_simulate_refuses_a_nan_human(tmp_path):
    r = CliRunner().invoke(run, ["simulate", str(POLICIES / "compliance.pomdpx"), str(POLICIES / "compliance.policy"),
                                 "--hidden", "alpha=nan,compliance=1"])
    one_line_error(r, "--hidden", "finite")


def test_an_error_that_quotes_a_huge_input_is_cut(tmp_path):
    """A 9 MB cell or a 100 KB key made an error line of as many bytes."""
    r = CliRunner().invoke(gen, ["info", "paper", "--set", "k" * 100_000 + "=1"])
    one_line_error(r)
    assert len(r.stderr) < 2100
