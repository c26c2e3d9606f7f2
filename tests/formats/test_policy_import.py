"""Policies from pomdp-solve (.alpha, .pg) and ZMDP, on the real outputs of
../shared/corpus/outputs/ (issue 11): their values, graph, audit, simulate, and
conversion to APPL's .policy; one-line errors with the line for broken ones."""
import json
import re
import shutil
import warnings

import numpy as np
import pytest
from click.testing import CliRunner

from momdp_gen.cli.gen import main as gen
from momdp_gen.cli.run import main as run
from momdp_gen.errors import MomdpError
from momdp_gen.formats.policy import appl as appl_policy, imported as policy_import
from momdp_gen.fsc import evaluate
from momdp_gen.load import load_model
from momdp_gen.online.executor import Executor

from tests.helpers import BROKEN_POLICIES, SHARED

pytestmark = pytest.mark.shared  # every test reads the corpus's models or policies
OUT = SHARED / "corpus" / "outputs"
TIGER = SHARED / "corpus" / "pomdp-solve" / "tiger.95.POMDP"
BASELINE = OUT / "baseline.pomdp"
PS, ZM = OUT / "pomdp-solve", OUT / "zmdp"
CASES = [line.rstrip("\n").split("\t") for line in open(BROKEN_POLICIES / "EXPECTED.tsv")]


def load(path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_model(path)


@pytest.fixture(scope="module")
def models():
    return {"tiger": load(TIGER), "baseline": load(BASELINE)}


@pytest.fixture(scope="module")
def momdp(tmp_path_factory):
    """The baseline as the MOMDP it was exported from (34 observable states x 5)."""
    f = tmp_path_factory.mktemp("m") / "baseline.pomdpx"
    assert CliRunner().invoke(gen, ["generate", "--variant", "baseline", "-o", str(f)]).exit_code == 0
    return f


def start_value(model, p):
    px = model.initial.sum(axis=1)
    return sum(px[x] * p.value(x, model.initial[x] / px[x]) for x in np.flatnonzero(px > 0))


@pytest.mark.parametrize("model, path, value", [
    ("tiger", PS / "tiger.95.alpha", 19.3714), ("baseline", PS / "baseline.grid.alpha", 10.4848),
    ("tiger", PS / "tiger.95.pg", 19.3714), ("baseline", PS / "baseline.grid.pg", 10.4848),
    ("tiger", ZM / "tiger.95.zmdp.policy", 19.3711), ("baseline", ZM / "baseline.zmdp.policy", 10.4848)])
def test_values_at_the_start_belief(models, model, path, value):
    imp = policy_import.load(path, models[model])
    assert round(start_value(models[model], imp.policy), 4) == value


def test_zmdp_tiger_bounds_from_its_log(models):
    imp = policy_import.load(ZM / "tiger.95.zmdp.policy", models["tiger"])
    assert imp.kind == "zmdp" and imp.solver_bounds == (19.3711, 19.3719)
    assert imp.bounds_from.endswith("tiger.95.zmdp.log")
    r = CliRunner().invoke(gen, ["audit", str(TIGER), str(ZM / "tiger.95.zmdp.policy")])
    assert r.exit_code == 0
    assert "value bound at the initial belief: 19.3711 (the solver's own bounds: [19.3711, 19.3719]" in r.output


def test_zmdp_plane_applies_only_within_its_entries(models):
    """Baseline planes with 3 entries: never chosen at a belief with mass elsewhere."""
    m = models["baseline"]
    vecs, acts, mask = policy_import.read_zmdp(ZM / "baseline.zmdp.policy", m.n_states, m.n_a)
    sparse = int(np.flatnonzero(mask.sum(axis=1) == 3)[0])
    p = policy_import.to_policy(m, vecs, acts, mask)
    inside = mask[sparse] / mask[sparse].sum()
    k, v = p.best(0, inside)
    assert v >= vecs[sparse] @ inside - 1e-12
    outside = inside * 0.5 + 0.5 / m.n_states  # every state has mass
    k, v = p.best(0, outside)
    assert p.support[k].all()  # only full planes apply
    assert v == pytest.approx(max(vecs[j] @ outside for j in np.flatnonzero(mask.all(axis=1))))


@pytest.mark.parametrize("model, path, nodes, reachable", [
    ("tiger", PS / "tiger.95.pg", 9, 5), ("baseline", PS / "baseline.grid.pg", 34, 17)])
def test_pg_audited_as_a_controller(models, model, path, nodes, reachable):
    r = CliRunner().invoke(gen, ["audit", str(TIGER if model == "tiger" else BASELINE), str(path), "--json"])
    assert r.exit_code == 0, r.output
    c = json.loads(r.output[r.output.index("{"):])["controller"]
    assert (c["controller_nodes"], c["reachable_nodes"]) == (nodes, reachable)
    value = {"tiger": 19.3714, "baseline": 10.4848}[model]
    assert round(c["controller_value"], 4) == value and round(c["value_bound"], 4) == value
    assert c["vectors_from"].endswith(".alpha") and c["missing_successor_probability"] == 0
    # the controller's own evaluation, checked by simulating it from the start belief
    m = models[model]
    imp = policy_import.load(path, m)
    values, _ = evaluate(m, imp.controller)
    assert values[imp.controller.start] @ m.initial.ravel() == pytest.approx(c["controller_value"])


def test_pg_evaluation_matches_monte_carlo_free_rollout(models):
    """Tiger's controller value by an independent check: the expectation over every
    observation sequence to depth 40, pushed forward exactly (discount^40 ~ 0.13 left)."""
    m = models["tiger"]
    imp = policy_import.load(PS / "tiger.95.pg", m)
    ctrl = imp.controller
    dist = {ctrl.start: m.initial.ravel().copy()}  # node -> unnormalised state distribution
    total = 0.0
    values, _ = evaluate(m, ctrl)
    for t in range(40):
        nxt = {}
        for k, d in dist.items():
            a = int(ctrl.actions[k])
            total += m.discount ** t * float(m.reward[a, 0] @ d)
            tr = np.zeros((m.n_y, m.n_y))
            tr[m.transitions[a].y, m.transitions[a].y2] = m.transitions[a].p
            after = d @ tr
            for o in range(m.n_o):
                k2 = int(ctrl.succ[k, o])
                nxt[k2] = nxt.get(k2, 0) + after * m.obs[a, 0, :, o]
        dist = nxt
    tail = sum(m.discount ** 40 * float(values[k] @ d) for k, d in dist.items())
    assert total + tail == pytest.approx(values[ctrl.start] @ m.initial.ravel(), rel=1e-9)


def test_pg_alone_is_evaluated(tmp_path, models):
    shutil.copy(PS / "tiger.95.pg", tmp_path / "t.pg")
    imp = policy_import.load(tmp_path / "t.pg", models["tiger"])
    assert imp.vectors_from == "policy evaluation of the controller"
    assert round(start_value(models["tiger"], imp.policy), 4) == 19.3714


def test_graph_follows_the_controller(tmp_path):
    out = tmp_path / "g.json"
    r = CliRunner().invoke(gen, ["graph", str(TIGER), str(PS / "tiger.95.pg"), "-o", str(out)])
    assert r.exit_code == 0, r.output
    g = json.loads(out.read_text())
    root = next(n for n in g["nodes"] if n["root"])
    assert root["action"] == "listen" and root["controller_node"] == 4
    by_id = {n["id"]: n for n in g["nodes"]}
    pg = [line.split() for line in (PS / "tiger.95.pg").read_text().splitlines()]
    for e in g["edges"]:  # every edge goes where the .pg says
        src = by_id[e["source"]]
        o = ["tiger-left", "tiger-right"].index(e["observation"])  # tiger.95 names them so
        assert by_id[e["target"]]["controller_node"] == int(pg[src["controller_node"]][2 + o])
    for name in ("tiger.95.alpha",):
        r = CliRunner().invoke(gen, ["graph", str(TIGER), str(PS / name), "-o", str(tmp_path / "a.dot")])
        assert r.exit_code == 0 and "5 nodes" in r.output


@pytest.mark.parametrize("path", [PS / "baseline.grid.alpha", PS / "baseline.grid.pg", ZM / "baseline.zmdp.policy"],
                         ids=lambda p: p.name)
def test_simulate_and_convert_on_the_momdp(tmp_path, momdp, path):
    """On the generated MOMDP: flat states x__y map to (x, y); simulate, and the APPL
    .policy conversion gives the same value and the same actions along the run."""
    r = CliRunner().invoke(run, ["simulate", str(momdp), str(path), "--hidden", "alpha=0", "--jsonl"])
    assert r.exit_code == 0, r.output
    steps = [json.loads(line) for line in r.output.splitlines()]
    assert steps[-1]["next_x"] in ("goal1", "goal2")
    out = tmp_path / "p.policy"
    r = CliRunner().invoke(gen, ["import-policy", str(momdp), str(path), "-o", str(out)])
    assert r.exit_code == 0 and "value 10.4848 at the initial belief" in r.output, r.output
    m = load(momdp)
    appl = appl_policy.read(out)
    appl.check_against(m)
    r2 = CliRunner().invoke(run, ["simulate", str(momdp), str(out), "--hidden", "alpha=0", "--jsonl"])
    assert [json.loads(line)["action"] for line in r2.output.splitlines()] == [s["action"] for s in steps]
    assert round(start_value(m, appl), 4) == 10.4848


def test_tiger_conversions_to_appl_policy(tmp_path, models):
    m = models["tiger"]
    for path, value in ((PS / "tiger.95.alpha", 19.3714), (ZM / "tiger.95.zmdp.policy", 19.3711)):
        out = tmp_path / "t.policy"
        r = CliRunner().invoke(gen, ["import-policy", str(TIGER), str(path), "-o", str(out)])
        assert r.exit_code == 0, r.output
        p = appl_policy.read(out)
        assert round(start_value(m, p), 4) == value
        # the same actions as the imported policy along every belief of its graph
        imp = policy_import.load(path, m).policy
        ex = Executor(m, imp)
        for b in np.linspace(0, 1, 101):
            assert p.action(0, [b, 1 - b]) == imp.action(0, [b, 1 - b])
        assert ex.act() == 0


def test_discount_one_model_graph_and_audit(tmp_path):
    model, alpha = SHARED / "corpus" / "pomdp-solve" / "ejs1.POMDP", SHARED / "corpus" / "pomdp-solve" / "ejs1.initial.alpha"
    r = CliRunner().invoke(gen, ["audit", str(model), str(alpha)])
    assert r.exit_code == 0, r.output
    assert "value by policy evaluation undefined (no finite limit at discount 1)" in r.output
    r = CliRunner().invoke(gen, ["graph", str(model), str(alpha), "-o", str(tmp_path / "g.dot")])
    assert r.exit_code == 0 and (tmp_path / "g.dot").exists()


@pytest.mark.parametrize("name, model, message", CASES, ids=[c[0] for c in CASES])
def test_broken_policy_one_line_with_its_line(models, name, model, message):
    with pytest.raises(MomdpError) as err:
        policy_import.load(BROKEN_POLICIES / name, models[model])
    text = str(err.value)
    assert message in text and "\n" not in text
    assert re.search(re.escape(name) + r":\d+: ", text), text


def test_broken_policy_through_the_cli_is_one_line():
    r = CliRunner().invoke(gen, ["audit", str(TIGER), str(BROKEN_POLICIES / "short_vector.alpha")])
    assert r.exit_code == 2 and r.output.count("\n") == 1
    assert r.output.startswith("error: ") and "short_vector.alpha:5: vector has 1 values" in r.output


def test_zmdp_planes_that_cover_no_reached_belief_are_a_clean_error(tmp_path, models):
    """Only sparse planes: at the uniform start no plane applies; one line, no traceback."""
    text = (ZM / "tiger.95.zmdp.policy").read_text()
    f = tmp_path / "sparse.policy"
    f.write_text(text.replace("numEntries => 2,\n      entries => [\n        0, 19.3711,\n        1, 19.3711",
                              "numEntries => 1,\n      entries => [\n        0, 19.3711")
                 .replace("        0, 28.4025,\n        1, -81.5975", "        0, 28.4025")
                 .replace("numEntries => 2,\n      entries => [\n        0, 28.4025", "numEntries => 1,\n      entries => [\n        0, 28.4025")
                 .replace("        0, 24.6954,\n        1, 3.01447", "        0, 24.6954")
                 .replace("numEntries => 2,\n      entries => [\n        0, 24.6954", "numEntries => 1,\n      entries => [\n        0, 24.6954")
                 .replace("        0, -81.5974,\n        1, 28.4026", "        1, 28.4026")
                 .replace("numEntries => 2,\n      entries => [\n        1, 28.4026", "numEntries => 1,\n      entries => [\n        1, 28.4026")
                 .replace("        0, 3.01454,\n        1, 24.6954", "        1, 24.6954")
                 .replace("numEntries => 2,\n      entries => [\n        1, 24.6954", "numEntries => 1,\n      entries => [\n        1, 24.6954"))
    imp = policy_import.load(f, models["tiger"])
    assert imp.flat_mask.sum() == 5
    r = CliRunner().invoke(gen, ["audit", str(TIGER), str(f)])
    assert r.exit_code == 2 and r.output.startswith("error: ") and "no plane of the policy applies" in r.output
    assert r.output.count("\n") == 1


def test_controller_evaluation_is_bounded(monkeypatch, models):
    """Memory stays bounded whatever a .pg declares: beyond the cap, a one-line refusal."""
    from momdp_gen import fsc as controller
    imp = policy_import.load(PS / "tiger.95.pg", models["tiger"])
    monkeypatch.setattr(controller, "MAX_UNKNOWNS", 10)
    with pytest.raises(MomdpError, match="a controller of 9 nodes on 2 states"):
        controller.evaluate(models["tiger"], imp.controller)
