"""`momdp-run evaluate` and the simulation core it shares with `study` and `simulate`
(online/batch.py): the core against the Executor on the same random stream, common random
numbers, exact values inside the intervals, APPL's real pomdpeval output, bad input."""
import json
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from momdp_gen.load import load_model
from momdp_gen.formats.policy.imported import load as load_policy
from momdp_gen.online.batch import Beliefs, TrueModel, run, stream
from momdp_gen.online.evaluate import ends, evaluate, exact_values, interval
from momdp_gen.online.executor import Executor

from tests.helpers import APPL_MODELS, APPL_OUT, POLICIES, SHARED

TIGER = APPL_MODELS / "Tiger.pomdpx"
CORPUS = SHARED / "corpus"
RUN = [sys.executable, "-m", "momdp_gen.cli.run"]


def load(model, policy):
    m = load_model(str(model))
    return m, load_policy(str(policy), m).policy


def reference(m, policy, lookahead, episodes, steps, seed):
    """The scalar loop the core must agree with: each episode drawn, one number at a time,
    from the core's own uniforms (its stream), the robot being the Executor; episodes end
    at an absorbing state (every action keeps it, reward 0) or after acting at a stop state."""
    n_y, S = m.n_y, m.n_states
    stop = set(ends(m)[0] or [])
    absorbing = np.ones(S, dtype=bool)
    rows = {}
    for a, t in enumerate(m.transitions):
        s, s2 = t.x * n_y + t.y, t.x2 * n_y + t.y2
        for k in range(len(s)):
            rows.setdefault((a, int(s[k])), []).append((int(s2[k]), float(t.p[k])))
        for st in range(S):
            row = rows.get((a, st), [])
            if not (len(row) == 1 and row[0][0] == st and row[0][1] > 1 - 1e-9 and m.reward[a].ravel()[st] == 0):
                absorbing[st] = False
    rng = stream(seed, 0)
    start_u = rng.random(episodes)
    us = [rng.random((2, episodes)) for _ in range(steps)]
    cum0 = np.cumsum(m.initial.ravel())
    single = int((m.initial.sum(axis=1) > 0).sum()) == 1
    out = []
    for e in range(episodes):
        s = int(np.searchsorted(cum0, start_u[e] * cum0[-1], side="right"))
        ex = Executor(m, policy, lookahead)
        if single:
            ex.reset()
        else:
            ex.reset(s // n_y)
        acts, ret = [], 0.0
        for t in range(steps):
            if absorbing[s]:
                break
            a = ex.act()
            acts.append(a)
            ret += m.discount ** t * m.reward[a, s // n_y, s % n_y]
            if s // n_y in stop:
                break
            row = rows[(a, s)]
            c = np.cumsum([p for _, p in row])
            s2 = row[int(np.searchsorted(c / c[-1], us[t][0, e], side="right"))][0]
            o = 0
            if m.obs is not None:
                po = np.cumsum(m.obs[a, s2 // n_y, s2 % n_y])
                o = int(np.sum(po[:-1] / po[-1] <= us[t][1, e]))
            ex.observe(s2 // n_y, o)
            s = s2
        out.append((acts, ret))
    return out


def core(m, policy, lookahead, episodes, steps, seed):
    beliefs = Beliefs(m, policy, lookahead)
    acts = [[] for _ in range(episodes)]

    def record(t, idx, s, rows, a, s2, o, r, nxt):
        for e, act in zip(idx, a):
            acts[e].append(int(act))
    ep = run(m, beliefs, TrueModel(m), episodes, steps, seed, record=record, stop_x=ends(m)[0])
    return [(acts[e], ep.discounted[e]) for e in range(episodes)]


def agree(m, policy, lookahead, episodes=25, steps=40, seed=3):
    ours = core(m, policy, lookahead, episodes, steps, seed)
    ref = reference(m, policy, lookahead, episodes, steps, seed)
    for (a1, r1), (a2, r2) in zip(ours, ref):
        assert a1 == a2
        assert r1 == pytest.approx(r2, abs=1e-9)
    return ours


def test_core_acts_as_the_executor_on_a_task_model():
    m, p = load(POLICIES / "compliance.pomdpx", POLICIES / "compliance.policy")
    runs = agree(m, p, False)
    assert len({tuple(a) for a, _ in runs}) > 1  # the stream gives different humans different runs
    agree(m, p, True, episodes=10)


@pytest.mark.shared
def test_core_acts_as_the_executor_on_field_models():
    m, p = load(TIGER, APPL_OUT / "tiger.policy")
    agree(m, p, True)
    # a pomdp-solve controller, followed node by node, on a flat model with goals
    m, p = load(CORPUS / "outputs" / "baseline.pomdp", CORPUS / "outputs" / "pomdp-solve" / "baseline.grid.pg")
    assert p.controller is not None
    agree(m, p, False, episodes=15)
    m, p = load(CORPUS / "pomdp-solve" / "tiger.95.POMDP", CORPUS / "outputs" / "zmdp" / "tiger.95.zmdp.policy")
    agree(m, p, False)


def test_common_random_numbers_and_any_order():
    """The same policy twice differs by exactly 0 on every episode; chunks run in another
    order (as Dask returns them) give the same numbers."""
    m, p = load(POLICIES / "baseline.pomdpx", POLICIES / "baseline.policy")
    res, full = evaluate(m, [p, p], ["a", "b"], 2500, 60, seed=5, stop_x=ends(m)[0], chunk_size=1000)
    assert full and np.array_equal(res[0].discounted, res[1].discounted)
    from momdp_gen.online.evaluate import run_job

    def backwards(jobs):
        for job in reversed(jobs):
            args = {k: v for k, v in job.items() if k != "policy"}
            yield job, run_job(m, p, **args)
    again, _ = evaluate(m, [p, p], ["a", "b"], 2500, 60, seed=5, stop_x=ends(m)[0], chunk_size=1000,
                        mapper=backwards)
    assert np.array_equal(again[0].discounted, res[0].discounted)
    other, _ = evaluate(m, [p], ["a"], 2500, 60, seed=6, stop_x=ends(m)[0], chunk_size=1000)
    assert not np.array_equal(other[0].discounted, res[0].discounted)


def test_exact_value_inside_the_interval_on_a_task_model():
    m, p = load(POLICIES / "full.pomdpx", POLICIES / "full.policy")
    value, at_steps, how = exact_values(m, p, False, 100, ends(m)[0])
    assert value == pytest.approx(10.565, abs=2e-3) and at_steps == pytest.approx(value, abs=1e-6)
    res, _ = evaluate(m, [p], ["c"], 4000, 100, seed=1, stop_x=ends(m)[0])
    for sample in (res[0].discounted, res[0].believed):
        _, lo, hi = interval(sample)
        assert lo <= value <= hi
    assert res[0].ended.all()  # every human reaches a goal


@pytest.mark.shared
def test_exact_value_of_a_controller_inside_the_interval():
    m, p = load(CORPUS / "pomdp-solve" / "tiger.95.POMDP", CORPUS / "outputs" / "pomdp-solve" / "tiger.95.pg")
    value, _, how = exact_values(m, p, False, 200)
    assert value == pytest.approx(19.3714, abs=1e-4) and "controller" in how
    res, _ = evaluate(m, [p], ["pg"], 30000, 200, seed=2)
    for sample in (res[0].discounted, res[0].believed):
        _, lo, hi = interval(sample)
        assert lo <= value <= hi


def pomdpeval_figures(path):
    """(episodes, mean, low, high) from pomdpeval's final table."""
    m = re.search(r"^\s*(\d+)\s+([-\d.]+)\s+\(([-\d.]+), ([-\d.]+)\)", path.read_text(), re.M)
    return int(m.group(1)), float(m.group(2)), float(m.group(3)), float(m.group(4))


@pytest.mark.shared
def test_tiger_against_pomdpeval():
    """APPL's real pomdpeval output: Tiger, 100,000 episodes x 60 steps, its own policy, one-step
    lookahead. Our estimate at the belief (pomdpeval's estimator) and pomdpeval's agree
    within their intervals; the exact 60-step value lies in both; the gap to the policy's
    bound (19.37) is the truncation, discount^60 times the value at step 60, not the first
    reward (which both count in full)."""
    n, mean, lo, hi = pomdpeval_figures(APPL_OUT / "tiger.eval100000.out")
    m, p = load(TIGER, APPL_OUT / "tiger.eval100000.policy")
    value, at60, _ = exact_values(m, p, True, 60)
    assert lo <= at60 <= hi
    assert value == pytest.approx(19.3711, abs=1e-3)
    assert value - at60 == pytest.approx(0.9986, abs=1e-3)  # truncation
    res, _ = evaluate(m, [p], ["appl"], n, 60, seed=7, lookahead=True)
    ours, olo, ohi = interval(res[0].believed)
    assert olo <= at60 <= ohi
    assert abs(ours - mean) <= np.hypot(ohi - ours, hi - mean)
    _, slo, shi = interval(res[0].discounted)  # the rewards drawn: the same mean, a wider interval
    assert slo <= at60 <= shi and shi - slo > ohi - olo


@pytest.mark.shared
def test_rocksample_against_pomdpeval():
    n, mean, lo, hi = pomdpeval_figures(APPL_OUT / "rocksample_7_8.eval10000.out")
    m, p = load(APPL_MODELS / "RockSample_7_8.pomdpx", APPL_OUT / "rocksample_7_8.eval10000.policy")
    res, _ = evaluate(m, [p], ["appl"], n, 100, seed=7, lookahead=True)
    for sample in (res[0].believed, res[0].discounted):
        ours, olo, ohi = interval(sample)
        assert abs(ours - mean) <= np.hypot(ohi - ours, hi - mean)
    assert res[0].ended.all()  # every episode exits the grid within 100 steps


# --- the command ------------------------------------------------------------------
def cli(*args, env=None, **kw):
    return subprocess.run([*RUN, *map(str, args)], capture_output=True, text=True,
                          env={**os.environ, **(env or {})}, **kw)


def test_cli_json_csv_and_table(tmp_path):
    from click.testing import CliRunner

    from momdp_gen.cli.run import main

    def cli_here(*args):
        return CliRunner().invoke(main, [str(a) for a in args])
    model, pol = POLICIES / "full.pomdpx", POLICIES / "full.policy"
    other = POLICIES / "baseline.policy"
    r = cli_here("evaluate", model, pol, "--episodes", 3000, "--steps", 80, "--json")
    assert r.exit_code == 0, r.output
    (row,) = [json.loads(line) for line in r.stdout.splitlines()]
    assert {"policy", "episodes", "steps", "mean", "ci_low", "ci_high", "seconds", "exact"} <= set(row)
    assert row["ci_low"] <= row["exact"] <= row["ci_high"] and row["absorbed"] == 1.0
    r1 = cli_here("evaluate", model, pol, pol, "--episodes", 2000, "--csv", tmp_path / "a.csv")
    r2 = cli_here("evaluate", model, pol, pol, "--episodes", 2000, "--csv", tmp_path / "b.csv")
    assert r1.exit_code == 0 and r2.exit_code == 0, r1.output
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()
    assert "paired differences" in r1.stdout and "0.0000" in r1.stdout
    # a policy for another model: one line, exit 2, no output written
    r = cli_here("evaluate", model, other, "--csv", tmp_path / "c.csv")
    assert r.exit_code == 2 and r.stderr.count("\n") == 1 and "error:" in r.stderr
    assert not (tmp_path / "c.csv").exists()
    r = cli_here("evaluate", model, pol, "--episodes", 0)
    assert r.exit_code == 2 and r.stderr.count("\n") == 1
    r = cli_here("evaluate", model, pol, "--episodes", 10 ** 9)
    assert r.exit_code == 2 and "memory cap" in r.stderr and r.stderr.count("\n") == 1
    r = cli_here("evaluate", model, pol, "--csv", model)
    assert r.exit_code == 2 and "never replaces an input" in r.stderr


def test_cli_interrupted_prints_partial_results():
    proc = subprocess.Popen([*RUN, "evaluate", str(POLICIES / "baseline.pomdpx"), str(POLICIES / "baseline.policy"),
                             "--episodes", "50000000", "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    time.sleep(4)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    (row,) = [json.loads(line) for line in out.splitlines()]
    assert row["partial"] is True and 0 < row["episodes"] < 50000000 and row["episodes"] % 10000 == 0
    assert "interrupted: partial (SIGTERM)" in err


def test_workers_give_the_same_numbers():
    """The chunks as Dask tasks on local workers (the sweep's path) give the local numbers."""
    from momdp_gen.online.evaluate import on_cluster
    from momdp_gen.sweep.run import jobs
    m, p = load(POLICIES / "baseline.pomdpx", POLICIES / "baseline.policy")
    here, _ = evaluate(m, [p], ["b"], 25000, 100, seed=4, stop_x=ends(m)[0])
    with jobs(workers=2) as cluster:
        there, full = evaluate(m, [p], ["b"], 25000, 100, seed=4, stop_x=ends(m)[0],
                               mapper=on_cluster(cluster, m, [p]))
    assert full and "2 local worker processes" in cluster.where
    assert np.array_equal(here[0].discounted, there[0].discounted)
    assert np.array_equal(here[0].length, there[0].length)


@pytest.mark.shared
def test_cli_simulate_any_model():
    r = cli("simulate", TIGER, APPL_OUT / "tiger.policy", "--steps", 12, "--seed", 1)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0].split()[:5] == ["step", "hidden", "action", "observation", "reward"] and len(lines) == 14
    assert lines[-1].startswith("12 steps; return")
    r = cli("simulate", APPL_MODELS / "RockSample_7_8.pomdpx", APPL_OUT / "rocksample_7_8.eval10000.policy", "--jsonl")
    rows = [json.loads(line) for line in r.stdout.splitlines()]
    assert rows[-1]["next_x"] == "st" and {"x", "hidden", "action", "observation", "reward", "belief"} <= set(rows[0])
    assert abs(sum(rows[0]["belief"].values()) - 1) < 0.99  # the top three of 256
    r = cli("simulate", TIGER, APPL_OUT / "tiger.policy", "--steps", 10 ** 8)
    assert r.returncode == 2 and "memory cap" in r.stderr and r.stderr.count("\n") == 1


@pytest.mark.shared
def test_against_a_real_pomdpeval(tmp_path):
    """With APPL built (pomdpeval beside pomdpsol, found as the adapter finds pomdpsol): a
    fresh pomdpeval run on Tiger and ours agree within their intervals."""
    from tests.helpers import real_pomdpsol
    sol = real_pomdpsol()
    binary = os.path.join(os.path.dirname(sol), "pomdpeval") if sol else None
    if not binary or not os.access(binary, os.X_OK):
        pytest.skip("no pomdpeval beside pomdpsol (MOMDP_POMDPSOL or PATH)")
    out = tmp_path / "eval.out"
    r = subprocess.run([binary, str(TIGER), "--policy-file", str(APPL_OUT / "tiger.policy"), "--simLen", "80",
                        "--simNum", "20000", "--srand", "3"], capture_output=True, text=True, cwd=tmp_path)
    out.write_text(r.stdout)
    _, mean, lo, hi = pomdpeval_figures(out)
    m, p = load(TIGER, APPL_OUT / "tiger.policy")
    res, _ = evaluate(m, [p], ["appl"], 20000, 80, seed=3, lookahead=True)
    ours, olo, ohi = interval(res[0].believed)
    assert abs(ours - mean) <= np.hypot(ohi - ours, hi - mean)
    _, at80, _ = exact_values(m, p, True, 80)
    assert lo <= at80 <= hi and olo <= at80 <= ohi


def test_a_model_read_with_its_observations_sparse_runs_as_the_dense_one():
    """The Cassandra reader keeps a large flat model's observations as a SparseObs (no
    reshape, no size): the simulation draws the same observations from it, from the
    cumulative table (a small model) and from the rows as it goes (one past the cap)."""
    import copy

    from momdp_gen.model import SparseObs
    from momdp_gen.solve import SolveSettings, solve_model
    from tests.helpers import MODELS
    m = load_model(MODELS / "multi.pomdpx")  # observations that depend on the action and the state
    p = solve_model(m, SolveSettings(solver="native", timeout=1, seed=0)).policy
    sparse = copy.copy(m)
    nz = np.flatnonzero(m.obs.ravel())
    sparse.obs = SparseObs(m.obs.shape, nz, m.obs.ravel()[nz])
    dense, _ = evaluate(m, [p], ["dense"], 300, 40, seed=3, stop_x=ends(m)[0])
    got, _ = evaluate(sparse, [p], ["sparse"], 300, 40, seed=3, stop_x=ends(m)[0])
    assert np.array_equal(got[0].discounted, dense[0].discounted)
    rng = np.random.default_rng(0)
    one, two = TrueModel(m), TrueModel(sparse)
    e, u = rng.integers(len(one.keys), size=500), rng.random(500)  # transition entries: (a, s') pairs
    one.cobs = two.cobs = None  # as past the cap: the rows read as they are needed
    assert np.array_equal(one.observe(e, u), two.observe(e, u))
