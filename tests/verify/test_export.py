"""`momdp-gen convert --format prism|drn` (issue 27): both files parse in stormpy with the
states, choices and observations of our model (its reachable part, the last observation
kept in the state where the model has observations, and a start state drawing the initial
belief), and Storm's value of the fully observable relaxation is our MDP upper bound."""
from collections import deque

import numpy as np
import pytest
from click.testing import CliRunner

from momdp_gen.cli.gen import main as gen
from momdp_gen.load import load_model
from momdp_gen.sarsop.initial import FlatDynamics, mdp_upper

from tests.helpers import APPL_MODELS, POLICIES

stormpy = pytest.importorskip("stormpy", reason="stormpy (Storm's Python bindings, the [verify] extra) is not installed")

import stormpy.developer  # noqa: E402

stormpy.developer.set_log_level(stormpy.developer.LogLevel.OFF)

CASES = [pytest.param(APPL_MODELS / "Tiger.pomdp", id="tiger", marks=pytest.mark.shared),
         pytest.param(POLICIES / "baseline.pomdpx", id="baseline"), pytest.param(POLICIES / "full.pomdpx", id="full")]


def expected_counts(m):
    """States, choices and observations, counted here from the model's arrays: every (x, y,
    last observation) reachable from the initial belief, plus the start state."""
    succ = {}
    for a, t in enumerate(m.transitions):
        for x, y, x2, y2, p in zip(t.x, t.y, t.x2, t.y2, t.p):
            for o in range(m.n_o):
                q = p if m.obs is None else p * m.obs[a, x2, y2, o]
                if q > 0:
                    succ.setdefault((int(x), int(y)), set()).add((int(x2), int(y2), o if m.obs is not None else 0))
    first = [(int(x), int(y), -1 if m.obs is not None else 0) for x, y in np.argwhere(m.initial > 0)]
    seen, todo = set(first), deque(first)
    while todo:
        x, y, _ = todo.popleft()
        for s in succ.get((x, y), ()):
            if s not in seen:
                seen.add(s)
                todo.append(s)
    start = len(first) > 1
    n = len(seen) + start
    return n, len(seen) * m.n_a + start, len({(x, o) for x, _, o in seen}) + start


def export(tmp_path, src, fmt):
    out = tmp_path / f"m.{fmt}"
    r = CliRunner().invoke(gen, ["convert", str(src), "--format", fmt, "-o", str(out)])
    assert r.exit_code == 0, r.output
    return out


def parsed(path):
    if path.suffix == ".prism":
        return stormpy.build_model(stormpy.parse_prism_program(str(path)), options=stormpy.BuilderOptions(build_full=True))
    opts = stormpy.io.DirectEncodingParserOptions()
    opts.build_choice_labeling = True
    return stormpy.build_model_from_drn(str(path), options=opts)


@pytest.fixture(scope="module")
def storm_models(tmp_path_factory):
    """Per model file, our model and Storm's parse of each export (made once: Storm builds
    a PRISM file in seconds)."""
    cache = {}

    def get(src):
        if src not in cache:
            tmp = tmp_path_factory.mktemp("export")
            cache[src] = load_model(src), {f: parsed(export(tmp, src, f)) for f in ("prism", "drn")}
        return cache[src]
    return get


@pytest.mark.parametrize("src", CASES)
def test_prism_and_drn_parse_with_our_counts(storm_models, src):
    m, storm = storm_models(src)
    want = expected_counts(m)
    for fmt, s in storm.items():
        assert s.model_type == stormpy.models.ModelType.POMDP
        assert (s.nr_states, s.nr_choices, s.nr_observations) == want, fmt
        assert {"reward", "steps"} <= set(s.reward_models)
        assert set(m.action_names) & set(s.choice_labeling.get_labels()) or m.task is None


def relaxed_value(pomdp, g):
    """Storm's optimal discounted value of the POMDP read as an MDP, at the initial belief:
    discount as a stop state reached with probability 1 - g at every step (rewards shifted
    to be non-negative, the shift taken off after), by policy iteration."""
    from stormpy import datastructures as ds, environments as en, models
    tm, n = pomdp.transition_matrix, pomdp.nr_states
    rew = list(pomdp.reward_models["reward"].state_action_rewards)
    c = max(0.0, -min(rew))
    b = ds.SparseMatrixBuilder(rows=0, columns=0, entries=0, force_dimensions=False, has_custom_row_grouping=True)
    row, rw = 0, []
    for s in range(n):
        b.new_row_group(row)
        for r in range(tm.get_row_group_start(s), tm.get_row_group_end(s)):
            for col, v in sorted((e.column, e.value) for e in tm.get_row(r)):
                b.add_next_value(row, col, g * v)
            b.add_next_value(row, n, 1 - g)
            rw.append(rew[r] + c)
            row += 1
    b.new_row_group(row)
    b.add_next_value(row, n, 1.0)
    rw.append(0.0)
    lab = models.StateLabeling(n + 1)
    lab.add_label("stop")
    lab.add_label_to_state("stop", n)
    comp = models.SparseModelComponents(transition_matrix=b.build(), state_labeling=lab, reward_models={
        "r": models.SparseRewardModel(optional_state_action_reward_vector=rw)})
    env = stormpy.Environment()
    env.solver().min_max().method = en.MinMaxMethod.POLICY_ITERATION
    res = stormpy.model_checking(models.SparseMdp(comp), stormpy.parse_properties('Rmax=? [F "stop"]')[0],
                                 environment=env)
    v = np.array(res.get_value_vector())[:n] - c / (1 - g)
    (start,) = pomdp.initial_states  # the start state: its one choice draws the initial belief
    return sum(e.value * v[e.column] for e in tm.get_row(tm.get_row_group_start(start)))


@pytest.mark.parametrize("src", [CASES[0], CASES[2]])
def test_storms_fully_observable_value_is_our_mdp_bound(storm_models, src):
    m, storm = storm_models(src)
    ours = float(mdp_upper(FlatDynamics(m), np.zeros(m.n_states), 1e-12) @ m.initial.ravel())
    for fmt, s in storm.items():
        assert relaxed_value(s, m.discount) == pytest.approx(ours, abs=1e-6), fmt
    assert ours == pytest.approx(200.0 if m.task is None else 10.8497, abs=1e-4)


def test_the_extension_picks_the_format(tmp_path):
    for name, head in (("m.prism", "// "), ("m.pm", "// "), ("m.drn", "// ")):
        out = tmp_path / name
        r = CliRunner().invoke(gen, ["convert", str(POLICIES / "state_conveying.pomdpx"), "-o", str(out)])
        assert r.exit_code == 0, r.output
        text = out.read_text()
        assert text.startswith(head) and ("@type: POMDP" in text) == (name.endswith(".drn"))
        assert ("\npomdp\n" in text) == (not name.endswith(".drn"))


@pytest.mark.shared
def test_a_point_initial_belief_needs_no_start(tmp_path):
    """Tiger with the tiger known to be left: one initial state, no start; Storm starts there."""
    from momdp_gen.formats import write_model
    m = load_model(APPL_MODELS / "Tiger.pomdp")
    m.initial = np.array([[1.0, 0.0]])
    want = expected_counts(m)
    assert want == (5, 15, 3)  # (s, last o) for both s, and (left, no observation yet)
    for fmt in ("prism", "drn"):
        write_model(m, tmp_path / f"t.{fmt}")
        s = parsed(tmp_path / f"t.{fmt}")
        assert (s.nr_states, s.nr_choices, s.nr_observations) == want and len(s.initial_states) == 1


def test_the_exports_are_deterministic(tmp_path):
    for fmt in ("prism", "drn"):
        a, b = (export(tmp_path / d, POLICIES / "baseline.pomdpx", fmt) for d in "ab")
        assert a.read_bytes() == b.read_bytes()
