"""The smaller promises of the command line: bare commands print their help, interactive
play is forgiving, one population keyword, --levels checked as the configuration is,
audit's counts agree, and the README lists every option of every command."""
import re

import click
import pytest
from click.testing import CliRunner

from momdp_gen.cli.gen import main as gen
from momdp_gen.cli.run import main as run

from tests.helpers import POLICIES, ROOT


@pytest.mark.parametrize("cli", [gen, run])
def test_bare_commands_print_help_and_exit_0(cli):
    r = CliRunner().invoke(cli, [])
    assert r.exit_code == 0 and r.stdout.startswith("Usage:") and "Commands:" in r.stdout and r.stderr == ""


def test_interactive_takes_spaced_any_case_moves_and_eof_quits():
    r = CliRunner().invoke(run, ["interactive", str(POLICIES / "compliance.pomdpx"),
                                 str(POLICIES / "compliance.policy")], input=" CCW \nCw\nsideways\n")
    assert r.exit_code == 0, r.output
    assert r.stdout.count("robot:") == 2 and "'sideways' is not a move" in r.stderr
    assert r.stdout.rstrip().endswith("quit.")


def test_one_population_keyword(tmp_path):
    r = CliRunner().invoke(run, ["collect", "--users", "3", "--steps", "5", "--population", "prior",
                                 "-o", str(tmp_path / "logs.csv")])
    assert r.exit_code == 0, r.output
    for cmd in ("collect", "study"):
        out = " ".join(CliRunner().invoke(run, [cmd, "--help"]).stdout.split())
        assert "--population TEXT `prior`" in out and "[default: prior]" in out, out


@pytest.mark.parametrize("levels, message", [("0,2", "expected a list of numbers in [0, 1]"),
                                             ("0.5,0.25", "must be strictly increasing"),
                                             ("0,nan", "expected a list of numbers in [0, 1]")])
def test_learn_levels_are_checked_as_the_configuration_checks_them(tmp_path, levels, message):
    logs = tmp_path / "logs.csv"
    logs.write_text("user,condition,round,step,robot,human\n")
    r = CliRunner().invoke(gen, ["learn", str(logs), "--levels", levels, "-o", str(tmp_path / "p.toml")])
    assert r.exit_code == 2 and f"--levels {levels}: {message}" in r.stderr
    assert not (tmp_path / "p.toml").exists()


def test_audit_counts_agree():
    r = CliRunner().invoke(gen, ["audit", str(POLICIES / "full.pomdpx"), str(POLICIES / "full.policy"), "--json"])
    import json
    rep = json.loads(r.stdout)
    text = CliRunner().invoke(gen, ["audit", str(POLICIES / "full.pomdpx"), str(POLICIES / "full.policy")]).stdout
    used = int(re.search(r"\((\d+) used by reachable nodes\)", text).group(1))
    m = re.search(r"controller: (\d+) nodes, one per vector: (\d+) used by reachable nodes and (\d+)", text)
    assert int(m.group(1)) == rep["controller_nodes"] == int(m.group(2)) + int(m.group(3))
    assert int(m.group(2)) == used == rep["vectors_used"]


def test_readme_lists_every_option_of_every_command():
    readme = (ROOT / "README.md").read_text()
    missing = []
    for group, name in ((gen, "momdp-gen"), (run, "momdp-run")):
        for cname, cmd in group.commands.items():
            lines = [ln for ln in readme.splitlines() if ln.startswith(f"{name} {cname} ") or ln == f"{name} {cname}"]
            if not lines:
                missing.append(f"{name} {cname}: no usage line")
                continue
            for p in cmd.params:
                if isinstance(p, click.Option) and not any(
                        re.search(r"(?<![\w-])" + re.escape(o) + r"(?![\w-])", lines[0]) for o in p.opts):
                    missing.append(f"{name} {cname} {p.opts[0]}")
    assert not missing, missing


def test_hostile_inputs_found_by_probing_are_one_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_bytes(b"\xff\xfe = 1\n")
    r = CliRunner().invoke(gen, ["generate", "--config", str(bad), "-o", str(tmp_path / "m.pomdpx")])
    assert r.exit_code == 2 and r.stderr == f"error: {bad}: not valid TOML: not UTF-8 (byte 0)\n"
    dot = tmp_path / "bad.dot"
    dot.write_bytes(b"digraph { \xff }")
    r = CliRunner().invoke(gen, ["polgraph-import", str(dot)])
    assert r.exit_code == 2 and "not UTF-8" in r.stderr
    r = CliRunner().invoke(gen, ["generate", "-o", ""])
    assert r.exit_code == 2 and "an output needs a file name" in r.stderr
    r = CliRunner().invoke(run, ["collect", "--users", "100000000", "-o", str(tmp_path / "logs.csv")])
    assert r.exit_code == 2 and "100,000,000 users x 200 steps of logs needs about" in r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.dot", "bad.toml"]


def test_an_unexpected_error_is_one_line(monkeypatch):
    import momdp_gen.cli.gen as cli_gen

    def boom(*a, **k):
        raise ZeroDivisionError("division by zero")
    monkeypatch.setattr(cli_gen, "load_model", boom)
    r = CliRunner().invoke(gen, ["validate", "x.pomdpx"])
    assert r.exit_code == 3 and r.stderr.count("\n") == 1
    assert r.stderr.startswith("error: unexpected ZeroDivisionError: division by zero (a bug")


def test_sighup_stops_like_sigterm_unless_ignored():
    import os
    import signal

    from momdp_gen.runtime.signals import stop_requests
    previous = signal.signal(signal.SIGHUP, signal.SIG_DFL)  # (a suite run under nohup starts with it ignored)
    try:
        with stop_requests() as stop:
            os.kill(os.getpid(), signal.SIGHUP)
        assert stop and stop.name == "SIGHUP"
        signal.signal(signal.SIGHUP, signal.SIG_IGN)  # as under nohup
        with stop_requests() as stop:
            assert signal.getsignal(signal.SIGHUP) is signal.SIG_IGN
            os.kill(os.getpid(), signal.SIGHUP)
        assert not stop
    finally:
        signal.signal(signal.SIGHUP, previous)
