"""`momdp-gen verify` with Storm (issue 27): the closed loop's values equal the audit's
exact outcomes per human type, bounds that fail exit 1 with the most probable path to the
violation, --json, property files, one-line errors, --bound, a .pg's controller."""
import json

import numpy as np
import pytest
from click.testing import CliRunner

from momdp_gen.cli.gen import main as gen
from momdp_gen.formats.policy import imported as policy_import
from momdp_gen.load import load_model
from momdp_gen.policygraph import audit as au

from tests.helpers import POLICIES, SHARED, VARIANTS

pytest.importorskip("stormpy", reason="stormpy (Storm's Python bindings, the [verify] extra) is not installed")

from momdp_gen.verify import run as vrun  # noqa: E402  (after the skip: it needs stormpy to check)

FULL = [str(POLICIES / "full.pomdpx"), str(POLICIES / "full.policy")]


def verify(*args, env=None):
    return CliRunner().invoke(gen, ["verify", *args], env=env)


@pytest.fixture(scope="module")
def loaded():
    out = {}
    for v in VARIANTS:
        m = load_model(POLICIES / f"{v}.pomdpx")
        out[v] = (m, policy_import.load(POLICIES / f"{v}.policy", m).policy)
    return out


@pytest.mark.parametrize("variant", VARIANTS)
def test_storm_equals_the_audits_exact_outcomes_per_human_type(loaded, variant):
    m, p = loaded[variant]
    rows = au.audit(m, p)["human_types"]
    # `cut`: past the graph's depth limit (the audit's horizon), reached with probability ~1e-17 in
    # the baseline and the compliance variants
    props = [('P=? [F "goal1"]', "p_goal1"), ('P=? [F "goal2"]', "p_goal2"),
             ('R{"steps"}=? [F "terminal" | "cut"]', "steps"), ('R{"verbal"}=? [F "terminal" | "cut"]', "verbal")]
    types = vrun.human_types(m, [], False)
    _, results, _ = vrun.verify(m, p, [(t, t) for t, _ in props], types)
    assert len(results) == len(props) * len(rows) == len(props) * m.task.n_y
    for k, (text, key) in enumerate(props):
        got = [r.value for r in results if r.prop == text]
        want = [row[key] for row in rows]
        assert np.allclose(got, want, atol=1e-6, rtol=0), (text, got, want)
        for r, row in zip([r for r in results if r.prop == text], rows):
            assert r.human["alpha"] == row["alpha"] and r.holds is None


def test_a_failed_bound_exits_1_naming_the_types_with_the_path_to_the_violation(loaded):
    m, _ = loaded["full"]
    rows = au.audit(*loaded["full"])["human_types"]
    r = verify(*FULL, 'P>=0.9 [F "goal1"]', "--json")
    assert r.exit_code == 1, r.output
    out = json.loads(r.output)
    failing = {(o["human"]["alpha"], o["human"]["compliance"]) for o in out if o["holds"] is False}
    assert failing == {(row["alpha"], row["compliance"]) for row in rows if row["p_goal1"] < 0.9}
    assert len(failing) == 7
    for o in out:
        if o["holds"] is False:  # the path runs from the start to goal 2, each step of positive probability
            steps = o["path"]["steps"]
            assert steps[0]["x"] == m.x_names[int(np.flatnonzero(m.initial.sum(axis=1))[0])]
            assert steps[-1]["x"] == "goal2" and 0 < o["path"]["probability"] <= 1 - o["value"] + 1e-9
        else:
            assert "path" not in o
    text = verify(*FULL, 'P>=0.9 [F "goal1"]').output
    assert "fails for 7 of 25: alpha=0, compliance=0; alpha=0, compliance=0.25" in text
    assert "alpha=0, compliance=0: the most probable path to the violation (probability 0.5):" in text
    assert 'say_cw "Let\'s rotate the table clockwise."  ccw' in text and "goal2" in text  # the human: ccw


def test_a_step_bounded_property_and_its_path(loaded):
    r = verify(*FULL, 'P>=0.95 [F<=6 "goal1"]', "--human", "alpha=1,compliance=1", "--human", "alpha=0,compliance=1",
               "--json")
    assert r.exit_code == 1, r.output
    a1, a0 = json.loads(r.output)
    assert a1["holds"] is True and a1["value"] == pytest.approx(1.0)  # 5.5 steps on average: at most 6
    assert a0["holds"] is False and a0["value"] == pytest.approx(0.5)  # ccw first, then an insisting robot
    # the violation: 6 steps taken without reaching goal 1 (7 states)
    assert len(a0["path"]["steps"]) == 7 and "goal1" not in [s["x"] for s in a0["path"]["steps"]]


def test_values_json_and_the_prior(loaded):
    m, _ = loaded["full"]
    per_type = json.loads(verify(*FULL, 'P=? [F "goal1"]', "--json").output)
    r = verify(*FULL, 'P=? [F "goal1"]', "--over-prior", "--json")
    assert r.exit_code == 0, r.output
    out = per_type + json.loads(r.output)
    assert [set(o) for o in out] == [{"property", "human", "value", "holds"}] * 26
    assert out[-1]["human"] is None and all(o["holds"] is None for o in out)
    prior = m.initial.sum(axis=0)
    assert out[-1]["value"] == pytest.approx(sum(w * o["value"] for w, o in zip(prior, out[:-1])), abs=1e-12)
    r = verify(*FULL, 'P>=0.95 [F "goal1"]', "--over-prior", "--human", "alpha=1,compliance=1")
    assert r.exit_code == 0 and "holds for all 2" in r.output, r.output


def test_a_property_file_stands_for_the_arguments(tmp_path):
    f = tmp_path / "props.txt"
    f.write_text('# the two goals\nP=? [F "goal1"]\n\n  P=? [F "goal2"]  # the other\n')
    a = verify(*FULL, str(f), "--json", "--over-prior")
    b = verify(*FULL, 'P=? [F "goal1"]', 'P=? [F "goal2"]', "--json", "--over-prior")
    assert a.exit_code == b.exit_code == 0 and a.output == b.output
    assert [o["property"] for o in json.loads(a.output)] == ['P=? [F "goal1"]', 'P=? [F "goal2"]']


def test_a_state_formula_and_a_nested_one(loaded):
    """Three commands in a row never happen (a nested property), the start is no goal."""
    r = verify(*FULL, 'P<=0 [F ("command" & P>0 [X ("command" & P>0 [X "command"])])]', '!"goal"', "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.output)
    assert all(o["holds"] is True for o in out) and out[-1]["value"] is None


@pytest.mark.parametrize("prop, words", [
    ('P>=0.9 [F "goal1"', ["does not parse", 'expecting "]"']),
    ('P=? [F "goal3"]', ["unknown label 'goal3'", "goal1", "command"]),
    ('R=? [F "goal1"]', ["reward model is not unique"])])
def test_bad_properties_one_line(prop, words):
    r = verify(*FULL, prop)
    assert r.exit_code == 2 and len(r.output.strip().splitlines()) == 1, r.output
    assert all(w in r.output for w in words), r.output


def test_a_closed_loop_beyond_the_cap_is_refused_in_one_line():
    r = verify(str(POLICIES / "baseline.pomdpx"), str(POLICIES / "baseline.policy"), 'P=? [F "goal1"]',
               env={"MOMDP_MAX_STATES": "1000"})
    assert r.exit_code == 2 and len(r.output.strip().splitlines()) == 1, r.output
    assert "the closed loop passes 1,024 states" in r.output and "MOMDP_MAX_STATES=1,000" in r.output


def test_bound_any_policy_beside_this_one():
    r = verify(str(POLICIES / "state_conveying.pomdpx"), str(POLICIES / "state_conveying.policy"), 'P=? [F "goal1"]',
               'R{"steps"}min=? [F "terminal"]', "--bound", "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.output)
    p, steps = out["bounds"]
    assert p["direction"] == "max" and p["lower"] <= p["upper"] and p["policy"] <= p["upper"] + 1e-9
    assert steps["direction"] == "min" and steps["lower"] <= steps["upper"] and steps["lower"] <= steps["policy"]
    assert p["policy"] == [o for o in out["results"] if o["human"] is None][0]["value"]


@pytest.mark.shared
def test_a_pomdp_solve_controller_is_composed_as_it_is(tmp_path):
    """baseline.grid.pg (pomdp-solve) on the baseline MOMDP: its own controller's chain, no
    depth limit, and the audit's exact outcomes (the graph follows the same controller)."""
    f = tmp_path / "baseline.pomdpx"
    assert CliRunner().invoke(gen, ["generate", "--variant", "baseline", "-o", str(f)]).exit_code == 0
    m = load_model(f)
    p = policy_import.load(SHARED / "corpus" / "outputs" / "pomdp-solve" / "baseline.grid.pg", m).policy
    assert p.controller is not None
    chain, results, _ = vrun.verify(m, p, [('P=? [F "goal1"]', "p"), ('P=? [F "cut"]', "c")],
                                 vrun.human_types(m, [], False))
    assert chain.node.max() < len(p.controller.actions)
    rows = au.audit(m, p)["human_types"]
    got = [r.value for r in results if r.prop == 'P=? [F "goal1"]']
    assert np.allclose(got, [row["p_goal1"] for row in rows], atol=1e-6, rtol=0)
    assert max(r.value for r in results if r.prop == 'P=? [F "cut"]') < 1e-12


def test_a_task_files_goals_are_labels_and_match_the_audit():
    """The doors task (examples/doors.toml): each of its three goals a label, as the audit."""
    from momdp_gen import sarsop
    from momdp_gen.tasks import build_model
    from momdp_gen.tasks.config import build_config
    from tests.helpers import EXAMPLES
    m = build_model(build_config(files=[EXAMPLES / "doors.toml"], variant="compliance"))
    p = sarsop.solve(m, 1e-3).policy
    rows = au.audit(m, p)["human_types"]
    props = [(f'P=? [F "{g}"]', g) for g in m.task.goals]
    _, results, _ = vrun.verify(m, p, props, vrun.human_types(m, [], False))
    for text, goal in props:
        got = [r.value for r in results if r.prop == text]
        assert np.allclose(got, [row[f"p_{goal}"] for row in rows], atol=1e-6, rtol=0), goal


def test_a_shallow_graph_leaves_runs_in_cut_and_says_so():
    r = verify(*FULL, 'P=? [F "cut"]', 'R{"steps"}=? [F "terminal"]', "--max-depth", "7", "--over-prior", "--json")
    cut, steps = json.loads(r.output)
    assert r.exit_code == 0 and 0 < cut["value"] < 1, r.output
    assert steps["value"] is None and steps["infinite"] is True  # runs in `cut` never reach a terminal state
    text = verify(*FULL, 'P=? [F "goal1"]', "--max-depth", "7", "--over-prior").output
    assert f"with probability up to {cut['value']:.3g}" in text and '[F "terminal" | "cut"]' in text
