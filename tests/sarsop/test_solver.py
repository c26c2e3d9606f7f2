import subprocess
import warnings

import numpy as np
import pytest

from momdp_gen import sarsop
from momdp_gen.formats.cassandra import read as pomdp_read, write as pomdp_write
from momdp_gen.formats.policy import appl as appl_policy
from momdp_gen.formats.pomdpx import read as pomdpx_read, write as pomdpx_write
from momdp_gen.online.executor import Executor

from tests.helpers import APPL_MODELS, EXPECTED, VARIANTS, needs_appl, real_pomdpsol


@pytest.mark.parametrize("variant", VARIANTS)
def test_native_reaches_model_md_values(paper_policies, variant):
    r = paper_policies[variant]
    assert r.reason == "target precision reached"
    assert r.upper - r.lower <= 1e-3
    assert abs(r.lower - EXPECTED[variant][2]) < 1.5e-3


@pytest.mark.shared
def test_tiger_value():
    m = pomdpx_read.read(APPL_MODELS / "Tiger.pomdpx")
    r = sarsop.solve(m, 1e-3)
    assert abs(r.lower - 19.3711) < 0.01
    assert r.lower <= 19.3711 + 1e-3 <= r.upper + 2e-3


@pytest.mark.shared
def test_bounds_are_valid_throughout():
    """Lower bound below upper bound at every progress row; the policy's value is the lower bound."""
    m = pomdpx_read.read(APPL_MODELS / "Tiger.pomdpx")
    rows = []
    r = sarsop.solve(m, 1e-2, progress=rows.append)
    assert len(rows) >= 3 and rows[0].trials == 0 and rows[-1].final and not any(p.final for p in rows[:-1])
    for p in rows:
        assert p.lower <= p.upper + 1e-9
    for a, b in zip(rows, rows[1:]):  # the bounds only tighten, the counts only grow
        assert b.lower >= a.lower - 1e-12 and b.upper <= a.upper + 1e-12
        assert b.trials >= a.trials and b.backups >= a.backups and b.time >= a.time
    assert (rows[-1].lower, rows[-1].upper, rows[-1].trials) == (r.lower, r.upper, r.trials)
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


@pytest.mark.shared
def test_pruning_upper_bound_points_keeps_a_valid_bound(monkeypatch):
    """Points the others already imply at their belief go; the sawtooth can only rise, and
    the nodes' cached bounds (which are no looser) still update with later points."""
    from momdp_gen.sarsop import prune
    m = pomdp_read.read(APPL_MODELS / "Hallway.pomdp")
    s = sarsop.Sarsop(m, 1e-3, timeout=1.5)
    with monkeypatch.context() as patch:
        patch.setattr(prune, "prune_points", lambda *args: None)  # let points pile up during the solve
        s.solve()
    up, ps = s.upper, s.upper.at[0]
    with np.errstate(invalid="ignore"):  # as in solve: 0 * inf off a point's support
        pts, vals, c = ps.points.copy(), ps.values.copy(), ps.corner
        nodes = s.tree.nodes_at[0][::50]
        before = [_sawtooth(c, pts, vals, n.b) for n in nodes]
        cached = [up.value(n) for n in nodes]
        prune.prune_points(s.tree, up, 0, s.params)
        kept, kept_vals = ps.points, ps.values
        assert 0 < len(kept) < len(pts)
        kept_rows = {p.tobytes() for p in kept}
        for p, v in zip(pts, vals):
            if p.tobytes() not in kept_rows:
                assert v >= _sawtooth(c, kept, kept_vals, p) - 1e-9
        for n, b_all, u in zip(nodes, before, cached):
            assert abs(u - b_all) < 1e-9
            assert _sawtooth(c, kept, kept_vals, n.b) >= b_all - 1e-9
            assert abs(up.value(n) - u) < 1e-12  # the cache survives the compaction
        # a point added after the pruning reaches the cached nodes
        for n in nodes[:3]:
            new_u = up.value(n) - 0.01
            up.add(0, n.b, new_u)
            assert abs(up.value(n) - new_u) < 1e-9


def test_backup_counts_successors_impossible_at_the_belief(tmp_path):
    """A vector backed up where an observation cannot happen must still bound the value
    at the hidden values where it can: every step costs 10 here, so no value is above
    -10 / (1 - 0.9) = -100 anywhere."""
    from momdp_gen.sarsop.backup import backup
    f = tmp_path / "seen.pomdp"
    f.write_text("discount: 0.9\nvalues: reward\nstates: y0 y1\nactions: a b\nobservations: o0 o1\n"
                 "start: 1 0\nT: * : y0 : y0 1\nT: * : y1 : y1 1\nO: * : y0 : o0 1\nO: * : y1 : o1 1\n"
                 "R: * : * : * : * -10\n")
    m = pomdp_read.read(f)
    s = sarsop.Sarsop(m, 1e-3)
    with np.errstate(invalid="ignore"):
        s.start()
        vs = s.lower.at[0]
        vs.replace(vectors=np.array([[-1000.0, -1000.0]]), actions=np.array([0]))  # a poor pool
        backup(s.tree, s.lower, s.upper, s.tree.node(0, np.array([1.0, 0.0])))  # o1 is impossible at this belief
    assert len(vs.vectors) == 2
    assert vs.vectors[-1][0] == pytest.approx(-910)
    assert vs.vectors[-1][1] <= -100


@pytest.mark.shared
def test_timeout_stops():
    """Hallway starts its bounds in a fraction of a second and is far from 1e-6 after one:
    the solve runs trials, then stops at the timeout with valid bounds."""
    m = pomdp_read.read(APPL_MODELS / "Hallway.pomdp")
    records = []
    r = sarsop.solve(m, 1e-6, timeout=1.0, progress=records.append)
    assert r.reason == "Preset timeout reached"
    assert r.trials > 0 and r.backups > 0 and r.seconds >= 1.0
    assert r.lower < r.upper and r.lower > records[0].lower  # the trials raised the lower bound


def test_policy_evaluates_to_its_bound(paper_models, paper_policies):
    """Monte Carlo return of the argmax policy agrees with the lower bound (compliance model)."""
    m, p = paper_models["compliance"], paper_policies["compliance"].policy
    ex = Executor(m, p)
    rng = np.random.default_rng(1)
    total = []
    for _ in range(1000):  # (the interval below is as wide as the number of episodes makes it)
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
    appl_policy.write(p, tmp_path / "p.policy")
    q = appl_policy.read(tmp_path / "p.policy")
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
    from momdp_gen.external.appl import parse_output
    run = parse_output(out.stdout)
    assert abs(run.lower - EXPECTED[variant][2]) < 1.5e-3
    # the policy APPL wrote for our model reads back and acts as ours at the initial belief
    theirs = appl_policy.read(tmp_path / "a.policy")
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
    appl_policy.write(paper_policies["compliance"].policy, tmp_path / "c.policy")
    sim = os.path.join(os.path.dirname(real_pomdpsol()), "pomdpsim")
    if not os.access(sim, os.X_OK):
        pytest.skip("no pomdpsim beside pomdpsol")
    out = subprocess.run([sim, str(f), "--policy-file", str(tmp_path / "c.policy"), "--simLen", "30",
                          "--simNum", "200"], capture_output=True, text=True, cwd=tmp_path)
    assert out.returncode == 0, out.stdout[-800:] + out.stderr[-800:]
    assert "Exp Total Reward" in out.stdout


@pytest.mark.shared
def test_ctrl_c_still_writes_a_policy(tmp_path):
    """SIGINT to a long native solve: the policy is written, the reason says so."""
    import signal
    import sys
    import time
    out = tmp_path / "r.policy"
    proc = subprocess.Popen([sys.executable, "-m", "momdp_gen.cli.gen", "solve", str(APPL_MODELS / "RockSample_7_8.pomdpx"),
                             "--solver", "native", "--precision", "1e-9", "-o", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(6)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 0, stderr
    assert "interrupted (SIGINT)" in stdout
    assert appl_policy.read(out).n_y == 256


@pytest.mark.shared
def test_sigint_is_deferred_to_the_end_of_a_trial(monkeypatch):
    """In-process: a SIGINT that lands in the middle of a trial (between its descent and its
    backups) ends the solve after that trial, with a policy; two abort it at once. The
    caller's handler is back afterwards either way."""
    import os
    import signal

    from momdp_gen.sarsop import solver
    m = pomdpx_read.read(APPL_MODELS / "Tiger.pomdpx")
    before = signal.getsignal(signal.SIGINT)
    real = solver.backup_path

    def interrupt(times, at_trial=3):
        calls = []

        def backup_path(*args):  # the third trial's path is sampled, its backups not yet done
            calls.append(1)
            if len(calls) == at_trial:
                for _ in range(times):
                    os.kill(os.getpid(), signal.SIGINT)
            return real(*args)
        return backup_path
    monkeypatch.setattr(solver, "backup_path", interrupt(1))
    records = []
    r = sarsop.solve(m, 1e-9, progress=records.append)
    assert r.reason == "interrupted (SIGINT)" and r.lower < r.upper
    assert r.trials == 3 and r.backups == records[-1].backups > 0  # the trial under way was finished
    assert len(r.policy.actions) > 0 and abs(r.policy.value(0, m.initial[0]) - r.lower) < 1e-9
    assert signal.getsignal(signal.SIGINT) is before
    monkeypatch.setattr(solver, "backup_path", interrupt(2))
    with pytest.raises(KeyboardInterrupt):
        sarsop.solve(m, 1e-9)
    assert signal.getsignal(signal.SIGINT) is before


def _tool(name):
    import os
    path = os.path.join(os.path.dirname(real_pomdpsol()), name)
    if not os.access(path, os.X_OK):
        pytest.skip(f"no {name} beside pomdpsol")
    return path


@needs_appl
@pytest.mark.parametrize("model", ["compliance", pytest.param("tiger", marks=pytest.mark.shared)])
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
    appl_policy.write(native, tmp_path / "n.policy")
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


@pytest.mark.parametrize("scale", [1e11, 1e160])
def test_values_too_large_for_the_precision_stop_saying_so(tmp_path, scale):
    """Rewards of 1e11 stalled the gap one floating-point step above 1e-3, forever; past 1e154
    the bins' squared errors overflowed (exit 3). Both stop, with the reason and a policy."""
    from momdp_gen.formats.cassandra import read as pomdp_read
    from momdp_gen.sarsop import Params
    from tests.helpers import MODELS
    text = (MODELS / "tiger_start_off.pomdp").read_text()
    for a, b in (("* -1\n", f"* {-scale:g}\n"), ("-100", f"{-100 * scale:g}"), ("* 10 ", f"* {10 * scale:g} ")):
        assert a in text
        text = text.replace(a, b)
    path = tmp_path / "scaled.pomdp"
    path.write_text(text)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m = pomdp_read.read(path)
    res = sarsop.solve(m, params=Params(precision=1e-3, stall_trials=50))
    assert res.reason.startswith("the gap stopped at") and "floating point cannot narrow it" in res.reason
    assert 0 < res.upper - res.lower <= 1e-9 * abs(res.lower) and np.isfinite(res.policy.vectors).all()
