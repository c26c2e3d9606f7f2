import json
import subprocess
import sys

import numpy as np
import pytest

from momdp_gen.online.executor import Executor
from momdp_gen.online.serve import Session
from momdp_gen.online.simulate import run_episode, symbols

from tests.helpers import POLICIES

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
    assert symbols(paper_models[variant].task, steps) == expected
    assert steps[-1].next_x == goal


def model_md_human(h, r, b, alpha, c, cfg):
    """P(the human plays ccw) by MODEL.md's rules, written out here (not the generator's):
    1 first step: p_start_suboptimal; 2 B = 1: the commanded mode (r's newest) with
    probability c, else maj(h); 3 maj(r) undefined or equal to maj(h): maj(h); 4 else
    maj(r) with probability alpha, else maj(h); 5 noise mixes with (1/2, 1/2)."""
    def maj(seq):
        entries = [m for m in seq if m != "none"]
        if not entries:
            return None
        top = max(entries.count(m) for m in set(entries))
        return next(m for m in reversed(entries) if entries.count(m) == top)
    if all(m == "none" for m in h):
        p = cfg["p_start_suboptimal"]
    else:
        m_h = maj(h)
        m_o, w = (r[-1], c) if b == 1 else (maj(r), alpha)
        if m_o is None or m_o == m_h:
            p = 1.0 if m_h == "ccw" else 0.0
        else:
            p = w if m_o == "ccw" else 1 - w
    return (1 - cfg["noise"]) * p + cfg["noise"] / 2


@pytest.mark.parametrize("variant", ["compliance", "full"])
def test_belief_equals_update_formula(paper_models, paper_policies, variant):
    """The paper's update, as MODEL.md states it: b'(alpha', c') = eta sum_{alpha, c}
    T_alpha(alpha' | alpha) T_c(c' | c) P(h | x, alpha, c) b(alpha, c), with h the human's
    move seen in x' (the newest entry of its history), T_alpha and T_c the configuration's
    matrices after say_state and the identity after any other action."""
    m, p = paper_models[variant], paper_policies[variant].policy
    cfg, levels = m.task.cfg, np.array(m.task.cfg["levels"])
    n = len(levels)
    t_alpha = np.array(cfg["t_alpha"])
    t_c = np.eye(n) if cfg.get("t_compliance") is None else np.array(cfg["t_compliance"])
    rng = np.random.default_rng(3)
    for _ in range(20):
        ex = Executor(m, p)
        b = ex.b.reshape(n, n).copy()  # b[alpha, c]: compliance varies fastest
        for _ in range(12):
            x = m.task.states[ex.x]
            if isinstance(x, str):
                break
            a = m.action_names[ex.act()]
            _, h_hist, r_hist, flag = x
            moves = ["cw", "ccw"]
            h = moves[rng.integers(2)]
            p_ccw = np.array([[model_md_human(h_hist, r_hist, flag, al, c, cfg) for c in levels] for al in levels])
            like = p_ccw if h == "ccw" else 1 - p_ccw
            post = b * like
            if a == "say_state":
                post = t_alpha.T @ post @ t_c  # sum over alpha, c of T_alpha[alpha, alpha'] T_c[c, c'] post
            # the x' the robot sees: the table moves iff the human rotates with a rotate_*
            theta = x[0] + {"rotate_cw": -1, "rotate_ccw": 1}.get(a, 0) * (a == f"rotate_{h}")
            entry = {"rotate_cw": "cw", "rotate_ccw": "ccw", "say_cw": "cw", "say_ccw": "ccw"}.get(a, r_hist[-1])
            x2 = ("goal1" if theta == 0 else "goal2" if theta == cfg["positions"] - 1 else
                  (theta, h_hist[1:] + (h,), r_hist[1:] + (entry,), 1 if a in ("say_cw", "say_ccw") else 0))
            prob = ex.observe(m.task.index[x2])
            if post.sum() == 0:
                assert prob == 0 and ex.surprise
            else:
                assert prob == pytest.approx(post.sum())
                assert np.allclose(ex.b, (post / post.sum()).ravel(), atol=1e-12)
            b = ex.b.reshape(n, n).copy()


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
    run = [sys.executable, "-m", "momdp_gen.cli.gen"]
    subprocess.run(run + ["generate", "--variant", "compliance", "-o", str(tmp_path / "c.pomdpx")], check=True,
                   capture_output=True)
    subprocess.run(run + ["solve", str(tmp_path / "c.pomdpx"), "--solver", "native", "-o",
                          str(tmp_path / "c.policy")], check=True, capture_output=True)
    r = subprocess.run([sys.executable, "-m", "momdp_gen.cli.run", "simulate", str(tmp_path / "c.pomdpx"),
                        str(tmp_path / "c.policy"), "--hidden", "alpha=0,compliance=1", "--human-script", "ccw",
                        "--jsonl"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    rows = [json.loads(line) for line in r.stdout.splitlines()]
    assert [row["human"] for row in rows][:3] == ["ccw", "ccw", "ccw"]
    assert rows[2]["action"] == "say_cw" and rows[-1]["next_x"] == "goal1"
    assert set(rows[0]) >= {"step", "x", "action", "next_x", "human", "belief"}
    assert abs(sum(rows[0]["belief"]["compliance"]) - 1) < 1e-9
    r = subprocess.run([sys.executable, "-m", "momdp_gen.cli.run", "serve", str(tmp_path / "c.pomdpx"),
                        str(tmp_path / "c.policy")], input='{"cmd":"act"}\nbad\n{"cmd":"belief"}\n',
                       capture_output=True, text=True)
    replies = [json.loads(line) for line in r.stdout.splitlines()]
    assert replies[0]["action"] == "rotate_cw" and "error" in replies[1] and "belief" in replies[2]


def test_study_rates(paper_models, paper_policies):
    from momdp_gen.online.study import run_study
    r = run_study(paper_models["compliance"], paper_policies["compliance"].policy, 400, seed=1)
    b = run_study(paper_models["baseline"], paper_policies["baseline"].policy, 400, seed=1)
    assert r["interval"][0] <= r["rate"] <= r["interval"][1]
    assert r["rate"] > b["rate"]  # commands bring more humans to goal 1, as in the paper
    assert r["verbal"] > 0 and b["verbal"] == 0


def test_interactive_person_at_the_terminal():
    r = subprocess.run([sys.executable, "-m", "momdp_gen.cli.run", "interactive", str(POLICIES / "compliance.pomdpx"),
                        str(POLICIES / "compliance.policy")], input="ccw\nccw\nccw\n" + "cw\n" * 6,
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "robot: \"Let's rotate the table clockwise.\"" in r.stdout
    assert r.stdout.strip().endswith("the table reached goal1.")


def test_cli_study_and_figures(tmp_path):
    r = subprocess.run([sys.executable, "-m", "momdp_gen.cli.run", "study", str(POLICIES / "baseline.pomdpx"),
                        str(POLICIES / "compliance.pomdpx"), "--policy", str(POLICIES / "baseline.policy"),
                        "--policy", str(POLICIES / "compliance.policy"), "--episodes", "300",
                        "--png", str(tmp_path / "s.png")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[1].startswith("baseline") and lines[2].startswith("compliance")
    assert (tmp_path / "s.png").read_bytes()[:4] == b"\x89PNG"
    r = subprocess.run([sys.executable, "-m", "momdp_gen.cli.run", "figure", str(POLICIES / "state_conveying.pomdpx"),
                        str(POLICIES / "state_conveying.policy"), "--hidden", "alpha=0", "--after-say-state",
                        "alpha=1", "-o", str(tmp_path / "f.png")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "f.png").read_bytes()[:4] == b"\x89PNG"
    r = subprocess.run([sys.executable, "-m", "momdp_gen.cli.run", "simulate", str(POLICIES / "compliance.pomdpx"),
                        str(POLICIES / "compliance.policy"), "--hidden", "alpha=0.3"], capture_output=True, text=True)
    assert r.returncode == 2 and "not one of the levels" in r.stderr
