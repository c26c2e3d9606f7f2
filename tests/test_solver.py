import subprocess

import numpy as np
import pytest
from conftest import APPL_MODELS, EXPECTED, VARIANTS, needs_appl, real_pomdpsol

from momdp_gen import policy as pol
from momdp_gen import pomdp_read, pomdp_write, pomdpx_read, pomdpx_write, sarsop
from momdp_gen.executor import Executor


@pytest.mark.parametrize("variant", VARIANTS)
def test_native_reaches_model_md_values(paper_policies, variant):
    r = paper_policies[variant]
    assert r.reason == "target precision reached"
    assert r.upper - r.lower <= 1e-3
    assert abs(r.lower - EXPECTED[variant][2]) < 1.5e-3


def test_tiger_value():
    m = pomdpx_read.read(APPL_MODELS / "Tiger.pomdpx")
    r = sarsop.solve(m, 1e-3)
    assert abs(r.lower - 19.3711) < 0.01
    assert r.lower <= 19.3711 + 1e-3 <= r.upper + 2e-3


def test_bounds_are_valid_throughout():
    """Lower bound below upper bound at every progress row; the policy's value is the lower bound."""
    m = pomdpx_read.read(APPL_MODELS / "Tiger.pomdpx")
    rows = []
    r = sarsop.solve(m, 1e-2, progress=rows.append)
    vals = [line.split() for line in rows if line.strip() and line.strip()[0].isdigit()]
    for v in vals:
        assert float(v[3]) <= float(v[4]) + 1e-9
    b0 = m.initial[0]
    assert abs(r.policy.value(0, b0) - r.lower) < 1e-9


def _sawtooth(corner, pts, vals, b):
    """The sawtooth upper bound at b, straight from its definition."""
    best = float(corner @ b)
    for p, v in zip(pts, vals):
        supp = p > 0
        ratio = float(np.min(b[supp] / p[supp]))
        best = min(best, float(corner @ b) + (v - float(corner @ p)) * ratio)
    return best


def test_pruning_upper_bound_points_keeps_a_valid_bound():
    """Points the others already imply at their belief go; the sawtooth can only rise, and
    the nodes' cached bounds (which are no looser) still update with later points."""
    m = pomdp_read.read(APPL_MODELS / "Hallway.pomdp")
    s = sarsop.Sarsop(m, 1e-3, timeout=1.5)
    s.prune_points = lambda x: None  # let points pile up during the solve
    s.solve()
    del s.prune_points
    with np.errstate(invalid="ignore"):  # as in solve: 0 * inf off a point's support
        pts, vals, c = s.pts[0].copy(), s.pt_val[0].copy(), s.corner[0]
        nodes = s.nodes_at[0][::50]
        before = [_sawtooth(c, pts, vals, n.b) for n in nodes]
        cached = [s.ub(n) for n in nodes]
        s.prune_points(0)
        kept, kept_vals = s.pts[0], s.pt_val[0]
        assert 0 < len(kept) < len(pts)
        kept_rows = {p.tobytes() for p in kept}
        for p, v in zip(pts, vals):
            if p.tobytes() not in kept_rows:
                assert v >= _sawtooth(c, kept, kept_vals, p) - 1e-9
        for n, b_all, u in zip(nodes, before, cached):
            assert abs(u - b_all) < 1e-9
            assert _sawtooth(c, kept, kept_vals, n.b) >= b_all - 1e-9
            assert abs(s.ub(n) - u) < 1e-12  # the cache survives the compaction
        # a point added after the pruning reaches the cached nodes
        for n in nodes[:3]:
            new_u = s.ub(n) - 0.01
            s.add_point(0, n.b, new_u)
            assert abs(s.ub(n) - new_u) < 1e-9


def test_backup_counts_successors_impossible_at_the_belief(tmp_path):
    """A vector backed up where an observation cannot happen must still bound the value
    at the hidden values where it can: every step costs 10 here, so no value is above
    -10 / (1 - 0.9) = -100 anywhere."""
    f = tmp_path / "seen.pomdp"
    f.write_text("discount: 0.9\nvalues: reward\nstates: y0 y1\nactions: a b\nobservations: o0 o1\n"
                 "start: 1 0\nT: * : y0 : y0 1\nT: * : y1 : y1 1\nO: * : y0 : o0 1\nO: * : y1 : o1 1\n"
                 "R: * : * : * : * -10\n")
    m = pomdp_read.read(f)
    s = sarsop.Sarsop(m, 1e-3)
    with np.errstate(invalid="ignore"):
        s._init_bounds()
        s.alphas[0], s.alpha_act[0] = np.array([[-1000.0, -1000.0]]), np.array([0])  # a poor pool
        s.backup(s.node(0, np.array([1.0, 0.0])))  # o1 is impossible at this belief
    assert len(s.alphas[0]) == 2
    assert s.alphas[0][-1][0] == pytest.approx(-910)
    assert s.alphas[0][-1][1] <= -100


def test_timeout_stops(paper_models):
    m = pomdpx_read.read(APPL_MODELS / "RockSample_7_8.pomdpx")
    r = sarsop.solve(m, 1e-6, timeout=1.0)
    assert r.reason == "Preset timeout reached"
    assert r.lower < r.upper


def test_policy_evaluates_to_its_bound(paper_models, paper_policies):
    """Monte Carlo return of the argmax policy agrees with the lower bound (compliance model)."""
    m, p = paper_models["compliance"], paper_policies["compliance"].policy
    ex = Executor(m, p)
    rng = np.random.default_rng(1)
    total = []
    for _ in range(3000):
        ex.reset()
        ret, g = 0.0, 1.0
        # sample y from the prior, x' from the model
        y = rng.choice(m.n_y, p=m.initial[ex.x] / m.initial[ex.x].sum())
        for _ in range(60):
            a = ex.act()
            ret += g * m.reward[a, ex.x, y]
            t = m.transitions[a]
            sel = np.flatnonzero((t.x == ex.x) & (t.y == y))
            k = rng.choice(sel, p=t.p[sel] / t.p[sel].sum())
            ex.observe(int(t.x2[k]))
            y = int(t.y2[k])
            g *= m.discount
        total.append(ret)
    assert abs(np.mean(total) - paper_policies["compliance"].lower) < 3 * np.std(total) / np.sqrt(len(total)) + 0.01


def test_policy_file_round_trip(tmp_path, paper_policies):
    p = paper_policies["full"].policy
    pol.write(p, tmp_path / "p.policy")
    q = pol.read(tmp_path / "p.policy")
    assert np.array_equal(p.vectors, q.vectors) and np.array_equal(p.actions, q.actions)
    assert np.array_equal(p.obs_values, q.obs_values)


@needs_appl
@pytest.mark.parametrize("variant", VARIANTS)
def test_appl_on_generated_models(tmp_path, paper_models, variant):
    f = tmp_path / f"{variant}.pomdpx"
    pomdpx_write.write(paper_models[variant], f)
    out = subprocess.run([real_pomdpsol(), str(f), "--precision", "1e-3", "-o", str(tmp_path / "a.policy")],
                         capture_output=True, text=True, cwd=tmp_path)
    assert out.returncode == 0, out.stdout[-500:]
    from external.appl import parse_output
    run = parse_output(out.stdout)
    assert abs(run.lower - EXPECTED[variant][2]) < 1.5e-3
    # the policy APPL wrote for our model reads back and acts as ours at the initial belief
    theirs = pol.read(tmp_path / "a.policy")
    m = paper_models[variant]
    theirs.check_against(m)
    x0 = int(np.argmax(m.initial.sum(axis=1)))
    b0 = m.initial[x0] / m.initial[x0].sum()
    assert abs(theirs.value(x0, b0) - run.lower) < 1e-3
    # and the flat .pomdp export solves to the same value
    pomdp_write.write(m, tmp_path / f"{variant}.pomdp")
    out = subprocess.run([real_pomdpsol(), f"{variant}.pomdp", "--precision", "1e-3", "-o", "f.policy"],
                         capture_output=True, text=True, cwd=tmp_path)
    assert out.returncode == 0, out.stdout[-500:]
    assert abs(parse_output(out.stdout).lower - EXPECTED[variant][2]) < 1.5e-3


@needs_appl
def test_appl_simulator_accepts_native_policy(tmp_path, paper_models, paper_policies):
    import os
    f = tmp_path / "c.pomdpx"
    pomdpx_write.write(paper_models["compliance"], f)
    pol.write(paper_policies["compliance"].policy, tmp_path / "c.policy")
    sim = os.path.join(os.path.dirname(real_pomdpsol()), "pomdpsim")
    if not os.access(sim, os.X_OK):
        pytest.skip("no pomdpsim beside pomdpsol")
    out = subprocess.run([sim, str(f), "--policy-file", str(tmp_path / "c.policy"), "--simLen", "30",
                          "--simNum", "200"], capture_output=True, text=True, cwd=tmp_path)
    assert out.returncode == 0, out.stdout[-800:] + out.stderr[-800:]
    assert "Exp Total Reward" in out.stdout


def test_ctrl_c_still_writes_a_policy(tmp_path):
    """SIGINT to a long native solve: the policy is written, the reason says so."""
    import signal
    import sys
    import time
    out = tmp_path / "r.policy"
    proc = subprocess.Popen([sys.executable, "-m", "cli.gen", "solve", str(APPL_MODELS / "RockSample_7_8.pomdpx"),
                             "--solver", "native", "--precision", "1e-9", "-o", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(6)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 0, stderr
    assert "interrupted (SIGINT)" in stdout
    assert pol.read(out).n_y == 256


def test_sigint_is_deferred_to_the_end_of_a_trial():
    """In-process: one SIGINT ends the solve with a policy, two abort it; the caller's
    handler is back afterwards either way."""
    import os
    import signal
    m = pomdpx_read.read(APPL_MODELS / "RockSample_7_8.pomdpx")
    before = signal.getsignal(signal.SIGINT)

    def interrupt(times):
        sent = []

        def progress(line):  # at the first progress row, as a user's Ctrl-C
            if line.strip()[:1].isdigit() and not sent:
                sent.append(times)
                for _ in range(times):
                    os.kill(os.getpid(), signal.SIGINT)
        return progress
    r = sarsop.solve(m, 1e-9, progress=interrupt(1))
    assert r.reason == "interrupted (SIGINT)" and r.lower < r.upper
    assert len(r.policy.actions) > 0
    assert signal.getsignal(signal.SIGINT) is before
    with pytest.raises(KeyboardInterrupt):
        sarsop.solve(m, 1e-9, progress=interrupt(2))
    assert signal.getsignal(signal.SIGINT) is before


def _tool(name):
    import os
    path = os.path.join(os.path.dirname(real_pomdpsol()), name)
    if not os.access(path, os.X_OK):
        pytest.skip(f"no {name} beside pomdpsol")
    return path


@needs_appl
@pytest.mark.parametrize("model", ["compliance", "tiger"])
def test_pomdpeval_scores_native_as_appl(tmp_path, paper_models, paper_policies, model):
    """APPL's evaluator, same seed: the native policy scores as APPL's own policy does."""
    import re
    if model == "tiger":
        f = APPL_MODELS / "Tiger.pomdpx"
        native = sarsop.solve(pomdpx_read.read(f)).policy
    else:
        f = tmp_path / "c.pomdpx"
        pomdpx_write.write(paper_models[model], f)
        native = paper_policies[model].policy
    pol.write(native, tmp_path / "n.policy")
    subprocess.run([real_pomdpsol(), str(f), "-o", str(tmp_path / "a.policy")], check=True,
                   capture_output=True, cwd=tmp_path)
    scores = []
    for p in ("n.policy", "a.policy"):
        out = subprocess.run([_tool("pomdpeval"), str(f), "--policy-file", p, "--simLen", "80", "--simNum", "3000",
                              "--srand", "7"], capture_output=True, text=True, cwd=tmp_path).stdout
        m = re.findall(r"^\s*3000\s+([-\d.]+)\s+\(([-\d.]+), ([-\d.]+)\)", out, re.M)
        scores.append(tuple(float(v) for v in m[-1]))
    (n, nlo, nhi), (a, alo, ahi) = scores
    assert abs(n - a) <= max(nhi - nlo, ahi - alo) / 2, scores
