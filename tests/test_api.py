"""The public API (`momdp_gen`'s own names, loaded on first use) and the one spelling
of what a user types: MODEL across commands, task names as people write them."""
import subprocess
import sys

import pytest
from click.testing import CliRunner

import momdp_gen
from momdp_gen.cli.gen import main as gen

from tests.helpers import EXAMPLES


def test_every_public_name_resolves_and_the_import_is_light():
    code = ("import sys, momdp_gen\n"
            "assert 'numpy' not in sys.modules, 'import momdp_gen loaded numpy'\n"
            "for name in momdp_gen.__all__: getattr(momdp_gen, name)\n"
            "assert sorted(set(momdp_gen.__all__) - set(dir(momdp_gen))) == []\n"
            "print(len(momdp_gen.__all__))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert int(r.stdout) == len(momdp_gen.__all__) >= 13
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        momdp_gen.nope  # noqa: B018


def test_the_readme_workflow_through_the_public_api(tmp_path):
    from momdp_gen import (Executor, MomdpError, SolveSettings, build_model, load_model, read_model, read_policy,
                           solve_model, write_model, write_policy)
    from momdp_gen.tasks.config import build_config
    model = build_model(build_config(variant="compliance"))
    out = solve_model(model, SolveSettings(solver="native"))
    assert out.solver == "native" and out.lower == pytest.approx(10.565, abs=1e-3) and out.policy is not None
    write_model(model, tmp_path / "m.pomdpx")
    write_policy(out.policy, tmp_path / "m.policy")
    assert read_model(tmp_path / "m.pomdpx").task is None  # a format knows no tasks
    loaded = load_model(tmp_path / "m.pomdpx")  # the loader restores the task from the Description
    assert loaded.task is not None and loaded.task.cfg["variant"] == "compliance"
    robot = Executor(loaded, read_policy(tmp_path / "m.policy"))
    assert loaded.action_names[robot.act()] in loaded.action_names
    assert robot.observe(robot.x) >= 0
    with pytest.raises(MomdpError):
        load_model(tmp_path / "missing.pomdpx")


def test_generate_takes_model_as_the_other_commands_do(tmp_path):
    run = CliRunner().invoke
    a, b, c = (tmp_path / n for n in ("a.pomdpx", "b.pomdpx", "c.pomdpx"))
    assert run(gen, ["generate", "-o", str(a)]).exit_code == 0
    assert run(gen, ["generate", "paper", "-o", str(b)]).exit_code == 0
    assert run(gen, ["generate", "--preset", "paper", "-o", str(c)]).exit_code == 0  # the alias
    assert a.read_bytes() == b.read_bytes() == c.read_bytes()
    d = tmp_path / "d.pomdpx"
    assert run(gen, ["generate", str(EXAMPLES / "doors.toml"), "--variant", "full", "-o", str(d)]).exit_code == 0
    info = run(gen, ["info", str(EXAMPLES / "doors.toml"), "--variant", "full"])
    assert info.exit_code == 0 and "task: doors" in info.output
    r = run(gen, ["generate", str(a), "-o", str(tmp_path / "e.pomdpx")])
    assert r.exit_code == 2 and "momdp-gen convert" in r.stderr and not (tmp_path / "e.pomdpx").exists()
    r = run(gen, ["generate", "x.toml", "--preset", "paper", "-o", str(tmp_path / "e.pomdpx")])
    assert r.exit_code == 2 and r.stderr.startswith("error: give MODEL or --preset, not both")


def test_a_task_name_as_people_write_it(tmp_path):
    """`three-doors`: accepted, carried through every format that names the model."""
    text = (EXAMPLES / "doors.toml").read_text().replace('name = "doors"', 'name = "three-doors"')
    assert 'name = "three-doors"' in text
    cfg = tmp_path / "three.toml"
    cfg.write_text(text)
    run = CliRunner().invoke
    m, p, flat = tmp_path / "t.pomdpx", tmp_path / "t.policy", tmp_path / "t.pomdp"
    assert run(gen, ["generate", str(cfg), "-o", str(m)]).exit_code == 0
    assert run(gen, ["solve", str(m), "--solver", "native", "--quiet", "-o", str(p)]).exit_code == 0
    assert run(gen, ["convert", str(m), "-o", str(flat)]).exit_code == 0
    assert run(gen, ["validate", str(flat)]).exit_code == 0
    info = run(gen, ["info", str(m)])
    assert "name: three-doors_compliance" in info.output and "task: three-doors (3 modes" in info.output
    assert 'model="three-doors_compliance"' in p.read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace('name = "three-doors"', 'name = "three doors"'))
    r = run(gen, ["generate", str(bad), "-o", str(tmp_path / "x.pomdpx")])
    assert r.exit_code == 2 and "'three doors' is not a valid task name" in r.stderr


def test_solve_names_solve_model_for_a_model_in_memory(tmp_path):
    from momdp_gen import MomdpError, load_model
    from momdp_gen.solve import solve
    with pytest.raises(MomdpError, match="not a Model; a Model in memory is solve_model's"):
        solve(load_model("paper"), tmp_path / "p.policy")
    assert not (tmp_path / "p.policy").exists()
