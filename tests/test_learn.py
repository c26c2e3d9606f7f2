import subprocess
import sys

import numpy as np
import pytest

from momdp_gen import learn
from momdp_gen.errors import ParseError
from momdp_gen.tasks.config import PAPER, build_config

HAND = """user,condition,round,step,robot,human
A,action,1,1,rotate_cw,ccw
A,action,1,2,rotate_cw,ccw
A,action,1,3,rotate_cw,cw
A,action,1,4,rotate_cw,cw
B,action,1,1,rotate_cw,ccw
B,action,1,2,rotate_cw,ccw
B,action,1,3,rotate_cw,ccw
B,action,1,4,rotate_cw,ccw
C,action,1,1,rotate_cw,cw
C,action,1,2,rotate_cw,cw
D,verbal,1,1,say_cw,ccw
D,verbal,1,2,rotate_cw,cw
D,verbal,1,3,rotate_ccw,cw
D,verbal,1,4,say_ccw,cw
D,verbal,1,5,say_ccw,cw
D,verbal,1,6,rotate_ccw,ccw
E,state,1,1,rotate_cw,ccw
E,state,1,2,rotate_cw,cw
E,state,2,1,say_state,ccw
E,state,2,2,rotate_cw,ccw
E,state,2,3,rotate_cw,ccw
E,state,2,4,rotate_cw,cw
F,state,1,1,rotate_cw,ccw
F,state,1,2,rotate_cw,ccw
F,state,1,3,rotate_cw,ccw
F,state,1,4,rotate_cw,cw
F,state,2,1,say_state,ccw
F,state,2,2,rotate_cw,ccw
F,state,2,3,rotate_cw,cw
"""


def test_hand_made_log_gives_hand_counts(tmp_path):
    f = tmp_path / "log.csv"
    f.write_text(HAND)
    res = learn.learn(learn.read_logs(f))
    est = res.estimates.set_index(["estimate", "user"])
    assert est.loc[("alpha", "A"), "raw"] == 0.5 and est.loc[("alpha", "A"), "opportunities"] == 2
    assert est.loc[("alpha", "B"), "raw"] == 0.0 and est.loc[("alpha", "B"), "opportunities"] == 3
    assert ("alpha", "C") not in est.index and res.left_out["alpha"] == 1
    assert est.loc[("compliance", "D"), "raw"] == pytest.approx(2 / 3)
    assert est.loc[("compliance", "D"), "level"] == 0.75
    assert est.loc[("alpha_round1", "E"), "raw"] == 1.0 and est.loc[("alpha_round2", "E"), "raw"] == 0.5
    assert est.loc[("alpha_round1", "F"), "level"] == 0.25 and est.loc[("alpha_round2", "F"), "raw"] == 1.0
    assert res.prior_alpha == [0.5, 0.0, 0.5, 0.0, 0.0]
    assert res.prior_compliance == [0.0, 0.0, 0.0, 1.0, 0.0]
    assert res.t_alpha == [[0, 0, 0, 0, 1], [0, 0, 0, 0, 1], [0, 0, 0, 0, 1], [0, 0, 1, 0, 0], [0, 0, 1, 0, 0]]
    # the result is a configuration the generator takes
    cfg_file = tmp_path / "p.toml"
    cfg_file.write_text(res.to_toml())
    cfg = build_config(files=[cfg_file], variant="full")
    assert cfg["prior_compliance"] == [0.0, 0.0, 0.0, 1.0, 0.0]


@pytest.mark.parametrize("edit, line, message", [
    (lambda t: t.replace("user,condition", "usr,condition"), 1, "missing column 'user'"),
    (lambda t: t.replace("B,action,1,3,rotate_cw", "B,action,1,3,jump"), 8, "unknown robot action 'jump'"),
    (lambda t: t.replace("B,action,1,3,", "B,action,1,5,"), 8, "out of order"),
    (lambda t: t.replace("D,verbal,1,6", "D,action,1,6"), 17, "two conditions in round 1"),
    (lambda t: t.replace("A,action,1,2,rotate_cw,ccw", "A,action,1,2,rotate_cw,left"), 3, "'left' is not cw or ccw"),
    (lambda t: t.replace("C,action,1,1", "C,action,x,1"), 10, "round 'x' is not an integer"),
    (lambda t: t.replace("E,state,1,1", "E,talk,1,1"), 18, "unknown condition 'talk'"),
    # a row of a million fields: refused before pandas makes a column of each (it took 4 GB)
    (lambda t: t.replace("C,action,1,1", "C,action,1,1" + ",x" * 1_000_000), 10, "1,000,00"),
])
def test_malformed_logs(tmp_path, edit, line, message):
    f = tmp_path / "bad.csv"
    f.write_text(edit(HAND))
    with pytest.raises(ParseError) as err:
        learn.read_logs(f)
    assert f"{f}:{line}:" in str(err.value) and message in str(err.value)


def test_cli_bad_log_writes_nothing(tmp_path):
    f = tmp_path / "bad.csv"
    f.write_text(HAND.replace("B,action,1,3,", "B,action,1,7,"))
    out = tmp_path / "p.toml"
    r = subprocess.run([sys.executable, "-m", "momdp_gen.cli.gen", "learn", str(f), "-o", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and ":8:" in r.stderr
    assert not out.exists()


def expected_t_alpha(prior, t_alpha, levels, delta=0.25):
    """What the pooled estimator converges to when per-user estimates are exact."""
    prior, t_alpha, levels = np.array(prior), np.array(t_alpha), np.array(levels)
    rows = []
    for lv in levels:
        w = prior * (np.abs(levels - lv) <= delta + 1e-9)
        rows.append(w @ t_alpha / w.sum() if w.sum() else np.eye(len(levels))[list(levels).index(lv)])
    return np.array(rows)


def test_simulated_population_is_learned_back():
    pa, pc, ta, lv = PAPER["prior_alpha"], PAPER["prior_compliance"], PAPER["t_alpha"], PAPER["levels"]
    df = learn.simulate_logs(2000, pa, pc, ta, lv, steps=200, seed=7)
    res = learn.learn(df.assign(line=np.arange(len(df)) + 2))
    n = {k: int((res.estimates["estimate"] == k).sum()) for k in ("alpha", "compliance", "alpha_round1")}
    for got, want, users in ((res.prior_alpha, pa, n["alpha"]), (res.prior_compliance, pc, n["compliance"])):
        sd = np.sqrt(np.array(want) * (1 - np.array(want)) / users)
        assert np.all(np.abs(np.array(got) - want) <= 4 * sd + 0.01), (got, want)
    exp = expected_t_alpha(pa, ta, lv)
    got = np.array(res.t_alpha)
    assert np.all(np.abs(got - exp) <= 0.08), (got, exp)
    assert got[4, 4] == 1.0 and got[3, 4] == 1.0  # alpha >= 0.75 stays 1 in the paper's table


def test_cli_collect_learn_generate_solve_loop(tmp_path):
    logs, pri = tmp_path / "l.csv", tmp_path / "p.toml"
    run = lambda *a: subprocess.run([sys.executable, "-m", *a], capture_output=True, text=True)
    r = run("momdp_gen.cli.run", "collect", "--users", "90", "--steps", "60", "-o", str(logs))
    assert r.returncode == 0, r.stderr
    r = run("momdp_gen.cli.gen", "learn", str(logs), "-o", str(pri), "--report", str(tmp_path / "rep"))
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "rep" / "histograms.png").read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "rep" / "estimates.csv").exists()
    r = run("momdp_gen.cli.gen", "solve", str(pri), "--variant", "full", "--solver", "native", "-o", str(tmp_path / "x.policy"))
    assert r.returncode == 0, r.stderr
