import json
import subprocess
import sys

import numpy as np
import pytest

from momdp_gen.executor import Executor
from momdp_gen.serve import Session
from momdp_gen.simulate import run_episode, symbols

# MODEL.md's five simulated users
RUNS = [
    ("compliance", 1, 1, None, "+-  --  --  --  --  --", "goal1"),
    ("compliance", 0, 0, None, "+-  +-  +C  +-  ++  ++  ++  ++", "goal2"),
    ("compliance", 0, 1, None, "+-  +-  +C  --  --  --  --  --", "goal1"),
    ("state_conveying", 0, 1, {"alpha": 1.0}, "+-  +-  +S  --  --  --  --  --", "goal1"),
    ("baseline", 0, 1, None, "+-  +-  ++  ++  ++  ++", "goal2"),
]


@pytest.mark.parametrize("variant, alpha, c, after, expected, goal", RUNS)
def test_paper_sample_runs(paper_models, paper_policies, variant, alpha, c, after, expected, goal):
    steps = run_episode(paper_models[variant], paper_policies[variant].policy, alpha, c,
                        script=["ccw"], after_say_state=after)
    assert symbols(steps) == expected
    assert steps[-1].next_x == goal


@pytest.mark.parametrize("variant", ["compliance", "full"])
def test_belief_equals_update_formula(paper_models, paper_policies, variant):
    """b'(a', c') = eta sum T_alpha T_c sum_h T_x pi_h b, evaluated directly from TableTask."""
    m, p = paper_models[variant], paper_policies[variant].policy
    task = m.task
    mats = task.hidden_factors
    rng = np.random.default_rng(3)
    for _ in range(20):
        ex = Executor(m, p)
        b = ex.b.copy()
        s = task.states[ex.x]
        for _ in range(12):
            if isinstance(s, str):
                break
            a = ex.act()
            name = task.actions[a]
            h = ["cw", "ccw"][rng.integers(2)]
            s2 = task.step(s, name, h)
            pm = task.mode_probs(s)
            like = np.zeros(m.n_y)
            for move, ph in zip(("cw", "ccw"), pm):
                if task.step(s, name, move) == s2:
                    like += ph
            ty = np.kron(mats[0][a], mats[1][a])
            expected = (b * like) @ ty
            prob = ex.observe(task.index[s2])
            if expected.sum() == 0:
                assert prob == 0 and ex.surprise and np.array_equal(ex.b, b)
            else:
                assert prob == pytest.approx(expected.sum())
                assert np.allclose(ex.b, expected / expected.sum(), atol=1e-12)
            b = ex.b.copy()
            s = s2


def test_zero_probability_observation_leaves_belief(paper_models, paper_policies):
    m, p = paper_models["compliance"], paper_policies["compliance"].policy
    ex = Executor(m, p)
    before = ex.b.copy()
    ex.act()
    prob = ex.observe(m.x_names.index("goal1"))  # cannot follow the start
    assert prob == 0 and ex.surprise and np.array_equal(ex.b, before)
    assert not np.isnan(ex.b).any()


def test_observe_outside_the_model_is_an_error(paper_models, paper_policies):
    m, p = paper_models["compliance"], paper_policies["compliance"].policy
    ex = Executor(m, p)
    ex.act()
    for x2, o in ((m.n_x, 0), (-1, 0), (0, 1)):
        with pytest.raises(ValueError, match="out of range"):
            ex.observe(x2, o)
    assert ex.observe(1) > 0  # the executor is still usable
    for x, belief in ((m.n_x, None), (0, [1.0, 0.0]), (0, [0.0] * m.n_y), (0, [float("nan")] * m.n_y)):
        with pytest.raises(ValueError, match="out of range|belief must be"):
            ex.reset(x, belief)


def test_serve_session_handles_bad_lines(paper_models, paper_policies):
    s = Session(paper_models["compliance"], paper_policies["compliance"].policy)
    assert "error" in s.handle("{not json")
    assert "error" in s.handle('{"cmd": "observe", "next_x": "t5_h-ccw_r-cw_b0"}')
    assert s.handle('{"cmd": "act"}')["action"] == "rotate_cw"
    out = s.handle('{"cmd": "observe", "next_x": "t5_h-ccw_r-cw_b0"}')
    assert out["probability"] == pytest.approx(0.5) and len(out["belief"]["alpha"]) == 5
    assert "error" in s.handle('{"cmd": "observe", "next_x": "nowhere"}')
    assert "error" in s.handle('{"cmd": "fly"}')


def test_cli_simulate_jsonl_and_serve(tmp_path):
    run = [sys.executable, "-m", "cli.gen"]
    subprocess.run(run + ["generate", "--variant", "compliance", "-o", str(tmp_path / "c.pomdpx")], check=True,
                   capture_output=True)
    subprocess.run(run + ["solve", str(tmp_path / "c.pomdpx"), "--solver", "native", "-o",
                          str(tmp_path / "c.policy")], check=True, capture_output=True)
    r = subprocess.run([sys.executable, "-m", "cli.run", "simulate", str(tmp_path / "c.pomdpx"),
                        str(tmp_path / "c.policy"), "--hidden", "alpha=0,compliance=1", "--human-script", "ccw",
                        "--jsonl"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    rows = [json.loads(line) for line in r.stdout.splitlines()]
    assert [row["human"] for row in rows][:3] == ["ccw", "ccw", "ccw"]
    assert rows[2]["action"] == "say_cw" and rows[-1]["next_x"] == "goal1"
    assert set(rows[0]) >= {"step", "x", "action", "next_x", "human", "belief"}
    assert abs(sum(rows[0]["belief"]["compliance"]) - 1) < 1e-9
    r = subprocess.run([sys.executable, "-m", "cli.run", "serve", str(tmp_path / "c.pomdpx"),
                        str(tmp_path / "c.policy")], input='{"cmd":"act"}\nbad\n{"cmd":"belief"}\n',
                       capture_output=True, text=True)
    replies = [json.loads(line) for line in r.stdout.splitlines()]
    assert replies[0]["action"] == "rotate_cw" and "error" in replies[1] and "belief" in replies[2]


def test_study_rates(paper_models, paper_policies):
    from momdp_gen.study import run_study
    r = run_study(paper_models["compliance"], paper_policies["compliance"].policy, 400, seed=1)
    b = run_study(paper_models["baseline"], paper_policies["baseline"].policy, 400, seed=1)
    assert r["interval"][0] <= r["rate"] <= r["interval"][1]
    assert r["rate"] > b["rate"]  # commands bring more humans to goal 1, as in the paper
    assert r["verbal"] > 0 and b["verbal"] == 0


POL = __import__("pathlib").Path(__file__).resolve().parents[1] / "policies"


def test_interactive_person_at_the_terminal():
    r = subprocess.run([sys.executable, "-m", "cli.run", "interactive", str(POL / "compliance.pomdpx"),
                        str(POL / "compliance.policy")], input="ccw\nccw\nccw\n" + "cw\n" * 6,
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "robot: \"Let's rotate the table clockwise.\"" in r.stdout
    assert r.stdout.strip().endswith("the table reached goal1.")


def test_cli_study_and_figures(tmp_path):
    r = subprocess.run([sys.executable, "-m", "cli.run", "study", str(POL / "baseline.pomdpx"),
                        str(POL / "compliance.pomdpx"), "--policy", str(POL / "baseline.policy"),
                        "--policy", str(POL / "compliance.policy"), "--episodes", "300",
                        "--png", str(tmp_path / "s.png")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[1].startswith("baseline") and lines[2].startswith("compliance")
    assert (tmp_path / "s.png").read_bytes()[:4] == b"\x89PNG"
    r = subprocess.run([sys.executable, "-m", "cli.run", "figure", str(POL / "state_conveying.pomdpx"),
                        str(POL / "state_conveying.policy"), "--hidden", "alpha=0", "--after-say-state",
                        "alpha=1", "-o", str(tmp_path / "f.png")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "f.png").read_bytes()[:4] == b"\x89PNG"
    r = subprocess.run([sys.executable, "-m", "cli.run", "simulate", str(POL / "compliance.pomdpx"),
                        str(POL / "compliance.policy"), "--hidden", "alpha=0.3"], capture_output=True, text=True)
    assert r.returncode == 2 and "not one of the levels" in r.stderr
