import json
import re
import subprocess
import sys

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from momdp_gen import policy as pol, sarsop
from momdp_gen.errors import MomdpError, ParseError
from momdp_gen.formats.policy import appl as appl_policy, polgraph
from momdp_gen.formats.pomdpx import read as pomdpx_read
from momdp_gen.policygraph import audit, export, graph
from momdp_gen.rebuild import build_variant

from tests.helpers import APPL_MODELS, APPL_OUT, POLICIES, VARIANTS


@pytest.mark.shared
@pytest.mark.parametrize("name", ["tiger.policy", "rs13.policy"])
def test_reads_real_appl_policies(name):
    p = appl_policy.read(APPL_OUT / name)
    assert len(p.actions) == {"tiger.policy": 5, "rs13.policy": 6}[name]


@pytest.mark.shared
def test_policy_checked_against_model(tmp_path):
    m = pomdpx_read.read(APPL_MODELS / "Tiger.pomdpx")
    with pytest.raises(ParseError, match="vectorLength 2 but the model has 256"):
        appl_policy.read(APPL_OUT / "tiger.policy").check_against(pomdpx_read.read(APPL_MODELS / "RockSample_7_8.pomdpx"))
    bad = tmp_path / "b.policy"
    bad.write_text((APPL_OUT / "tiger.policy").read_text().replace('obsValue="0">3.01448', 'obsValue="4">3.01448'))
    with pytest.raises(ParseError, match="obsValue 4 out of range"):
        appl_policy.read(bad)
    sparse = tmp_path / "s.policy"
    sparse.write_text('<?xml version="1.0"?>\n<Policy><AlphaVector vectorLength="2" numObsValue="1" numVectors="1">'
                      '<SparseVector action="1" obsValue="0"><Entry>1 5.5</Entry></SparseVector></AlphaVector></Policy>')
    p = appl_policy.read(sparse)
    assert list(p.vectors[0]) == [0.0, 5.5]
    assert p.action(0, [0.2, 0.8]) == 1 and m.n_a == 3


@pytest.mark.shared
def test_tiger_graph_keeps_both_observation_edges():
    m = pomdpx_read.read(APPL_MODELS / "Tiger.pomdpx")
    p = appl_policy.read(APPL_OUT / "tiger.policy")
    g = graph.build(m, p, lookahead=True)
    assert g.number_of_nodes() == 5  # as polgraph's DOT
    opens = [n for n, d in g.nodes(data=True) if m.action_names[d["action"]] == "open-right"]
    root = g.graph["roots"][0]
    edges = [d for _, v, d in g.out_edges(opens[0], data=True) if v == root]
    assert sorted(m.obs_names[d["obs"]] for d in edges) == ["obs-left", "obs-right"]  # polgraph drew one
    doc = json.loads(export.to_json(m, g))
    assert set(doc["nodes"][0]) >= {"id", "x", "action", "belief"}
    assert doc["nodes"][0]["x"] is None and doc["nodes"][0]["belief"] == {"state": [0.5, 0.5]}
    assert set(doc["edges"][0]) >= {"source", "target", "next_x", "observation", "probability"}


def test_compliance_graph_shows_insist_insist_command(paper_models, paper_policies):
    m, p = paper_models["compliance"], paper_policies["compliance"].policy
    g = graph.build(m, p)
    n = g.graph["roots"][0]
    seen = []
    for _ in range(3):  # follow a human who keeps playing ccw
        seen.append(m.action_names[g.nodes[n]["action"]])
        nxt = [v for _, v, d in g.out_edges(n, data=True) if "h-ccw" in m.x_names[d["next_x"]]]
        n = nxt[0]
    assert seen == ["rotate_cw", "rotate_cw", "say_cw"]


def test_audit_per_human_type(paper_models, paper_policies):
    m = paper_models["compliance"]
    r = audit.audit(m, paper_policies["compliance"].policy)
    assert r["ok"] and len(r["human_types"]) == 25
    full = [t for t in r["human_types"] if t["alpha"] == 0 and t["compliance"] == 1][0]
    assert full["p_goal1"] == pytest.approx(1.0)
    none = [t for t in r["human_types"] if t["alpha"] == 0 and t["compliance"] == 0][0]
    assert none["p_goal1"] == pytest.approx(0.5)  # only a human who starts cw gets there


def test_cli_graph_and_audit(tmp_path):
    r = subprocess.run([sys.executable, "-m", "momdp_gen.cli.gen", "graph", str(POLICIES / "compliance.pomdpx"),
                        str(POLICIES / "compliance.policy"), "-o", str(tmp_path / "g.json")],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "g.json").read_text())["nodes"]
    r = subprocess.run([sys.executable, "-m", "momdp_gen.cli.gen", "audit", str(POLICIES / "compliance.pomdpx"),
                        str(POLICIES / "compliance.policy")], capture_output=True, text=True)
    assert r.returncode == 0 and "checks: passed" in r.stdout


def svg_text(data: bytes) -> list[str]:
    """The labels of a drawing: what must match, whatever matplotlib version drew it."""
    import re
    return re.findall(r"<text[^>]*>(.*?)</text>", data.decode(), re.S)


@pytest.mark.parametrize("variant", VARIANTS)
def test_policies_folder_is_not_stale(variant):
    for name, data in build_variant(variant).items():
        have = (POLICIES / name).read_bytes()
        if name.endswith(".svg"):
            assert svg_text(have) == svg_text(data) and svg_text(data), f"policies/{name} is stale"
        else:
            assert have == data, f"policies/{name} is stale: run `make policies`"


@pytest.mark.parametrize("variant", VARIANTS)
def test_controller_value_matches_bound(paper_models, paper_policies, variant):
    m, r = paper_models[variant], paper_policies[variant]
    g = graph.build(m, r.policy)
    fsc = audit.vector_fsc(m, r.policy, g)
    assert fsc["nodes"] <= len(r.policy.actions)
    assert abs(fsc["value"] - r.lower) < 1e-3


@pytest.mark.shared
def test_polgraph_import_loses_edges_ours_keeps():
    ours = graph.build(pomdpx_read.read(APPL_MODELS / "Tiger.pomdpx"), appl_policy.read(APPL_OUT / "tiger.policy"),
                       lookahead=True)
    theirs = polgraph.import_polgraph_dot(APPL_OUT / "tiger.dot")
    assert theirs.number_of_nodes() == ours.number_of_nodes() == 5
    assert theirs.number_of_edges() == 8 and ours.number_of_edges() == 10
    assert theirs.nodes["root"]["action"] == "listen" and theirs.graph["roots"] == ["root"]
    with pytest.raises(ParseError):
        polgraph.import_polgraph_dot(APPL_OUT / "tiger.sol.out")


@pytest.mark.parametrize("fmt, magic", [("png", b"\x89PNG"), ("svg", b"<?xml")])
def test_graph_pictures(tmp_path, fmt, magic):
    out = tmp_path / f"g.{fmt}"
    r = subprocess.run([sys.executable, "-m", "momdp_gen.cli.gen", "graph", str(POLICIES / "state_conveying.pomdpx"),
                        str(POLICIES / "state_conveying.policy"), "--max-depth", "5", "-o", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert out.read_bytes()[:len(magic)] == magic


def test_compare_native_and_other_policy(paper_models, paper_policies):
    m = paper_models["compliance"]
    p = paper_policies["compliance"].policy
    g = graph.build(m, p)
    assert audit.compare(m, p, p, g) == []
    baseline_like = pol.Policy(p.vectors.copy(), p.actions.copy(), p.obs_values.copy(), p.n_x)
    baseline_like.actions[:] = 0  # always rotate_cw
    diffs = audit.compare(m, p, baseline_like, g)
    assert any(d["action"] == "say_cw" and d["other"] == "rotate_cw" for d in diffs)


def test_audit_fails_for_a_robot_that_never_moves_the_table(tmp_path, paper_models, paper_policies):
    """A policy that only ever says 'clockwise' never reaches a goal: the check fails, exit 1."""
    p = paper_policies["compliance"].policy
    stuck = pol.Policy(p.vectors.copy(), p.actions.copy(), p.obs_values.copy(), p.n_x)
    stuck.actions[:] = paper_models["compliance"].action_names.index("say_cw")
    appl_policy.write(stuck, tmp_path / "stuck.policy")
    r = subprocess.run([sys.executable, "-m", "momdp_gen.cli.gen", "audit", str(POLICIES / "compliance.pomdpx"),
                        str(tmp_path / "stuck.policy")], capture_output=True, text=True)
    assert r.returncode == 1
    assert "checks: FAILED" in r.stdout
    report = audit.audit(paper_models["compliance"], stuck)
    assert not report["ok"] and report["nodes_not_reaching_terminal"] > 0
    assert all(t["p_goal1"] == 0 for t in report["human_types"])


@pytest.mark.shared
def test_cli_polgraph_import(tmp_path):
    r = subprocess.run([sys.executable, "-m", "momdp_gen.cli.gen", "polgraph-import", str(APPL_OUT / "rs13.dot"),
                        "-o", str(tmp_path / "g.json")], capture_output=True, text=True)
    assert r.returncode == 0 and "6 nodes, 7 edges" in r.stdout
    doc = json.loads((tmp_path / "g.json").read_text())
    root = [n for n in doc["nodes"] if n["root"]][0]
    assert root["x"] == "s1" and root["action"] == "amw"


@pytest.mark.shared
def test_terminal_check_needs_an_absorbing_state():
    """Tiger never ends: the terminal check does not apply there (and does not fail);
    RockSample's exit stays put under every action, so there it does."""
    tiger = pomdpx_read.read(APPL_MODELS / "Tiger.pomdpx")
    assert not tiger.has_absorbing_state()
    report = audit.audit(tiger, sarsop.solve(tiger, 1e-2).policy)
    assert report["nodes_not_reaching_terminal"] is None and report["ok"]
    assert "not checked (the model has no absorbing state)" in audit.to_text(tiger, report)
    assert pomdpx_read.read(APPL_OUT / "rs13.pomdpx").has_absorbing_state()




@pytest.mark.shared
@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_random_policy_corruptions_give_clean_errors(tmp_path, data):
    """A damaged APPL policy is read, or refused with one line naming the file."""
    buf = bytearray((APPL_OUT / "tiger.policy").read_bytes())
    for _ in range(data.draw(st.integers(1, 3))):
        i = data.draw(st.integers(0, len(buf) - 1))
        op = data.draw(st.sampled_from(["flip", "delete", "insert"]))
        if op == "flip":
            buf[i] = data.draw(st.sampled_from(list(b'<>/ "=01.9-eaZ')))
        elif op == "delete":
            del buf[i:i + data.draw(st.integers(1, 30))]
        else:
            buf[i:i] = data.draw(st.sampled_from([b"<Vector>", b" nan", b' action="7"', b" 1e999", b"</AlphaVector>"]))
    f = tmp_path / "c.policy"
    f.write_bytes(bytes(buf))
    try:
        appl_policy.read(f).check_against(pomdpx_read.read(APPL_MODELS / "Tiger.pomdpx"), f)
    except MomdpError as e:
        assert "\n" not in str(e) and "c.policy" in str(e)


@pytest.mark.shared
def test_non_finite_policy_entry_is_refused_with_its_line(tmp_path):
    text = (APPL_OUT / "tiger.policy").read_text().splitlines(keepends=True)
    k = next(i for i, line in enumerate(text) if "<Vector" in line)
    text[k] = re.sub(r">\S+ ", ">nan ", text[k], count=1)  # the vector's first entry
    f = tmp_path / "nan.policy"
    f.write_text("".join(text))
    with pytest.raises(ParseError, match=rf"nan.policy:{k + 1}: 'nan' is not a finite number"):
        appl_policy.read(f)


def test_the_same_seed_gives_the_same_policy(tmp_path):
    """Two runs with --seed 5, in two processes: byte-identical policies (ties between
    children are broken by the seed, never by the run)."""
    out = []
    for k in range(2):
        f = tmp_path / f"s{k}.policy"
        r = subprocess.run([sys.executable, "-m", "momdp_gen.cli.gen", "solve", "paper", "--variant", "full", "--solver",
                            "native", "--seed", "5", "--precision", "1e-4", "--quiet", "-o", str(f)],
                           capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        out.append(f.read_bytes())
    assert out[0] == out[1]


@pytest.mark.parametrize("variant", VARIANTS)
def test_lookahead_on_the_table_models(paper_models, paper_policies, variant):
    """One-step lookahead on a policy solved to 1e-3 picks the best one-step value at every
    node it reaches; at the initial belief the argmax vector's action is within the
    precision of it; its graph reaches both goals; it plays MODEL.md's sample runs as the
    argmax does."""
    from momdp_gen.belief import Dynamics
    from momdp_gen.online.executor import Executor
    from momdp_gen.online.simulate import run_episode, symbols
    m, res = paper_models[variant], paper_policies[variant]
    p = res.policy
    dyn = Dynamics(m)
    ahead = graph.build(m, p, lookahead=True, dyn=dyn)
    ex = Executor(m, p, dyn=dyn)

    def q(x, b, a):
        return float(m.reward[a, x] @ b) + m.discount * sum(s.p * p.value(s.x2, s.b) for s in dyn.successors(x, b, a))
    for _, d in ahead.nodes(data=True):  # the lookahead's action is the best one-step value
        x, b = d["x"], d["belief"]
        assert q(x, b, d["action"]) >= max(q(x, b, a) for a in range(m.n_a)) - 1e-12
    # at the initial belief, where the bounds are within the precision, the argmax
    # vector's action is as good, one step ahead, up to that precision
    root = ahead.nodes[ahead.graph["roots"][0]]
    x, b = root["x"], root["belief"]
    assert q(x, b, root["action"]) - q(x, b, ex.policy.action(x, b)) <= res.upper - res.lower + 1e-9
    assert {m.x_names[d["x"]] for _, d in ahead.nodes(data=True)} >= {"goal1", "goal2"}
    for alpha, c in ((1, 1), (0, 1)):
        after = {"alpha": 1.0} if variant == "state_conveying" and alpha == 0 else None
        runs = [symbols(m.task, run_episode(m, p, alpha, c, ["ccw"], after_say_state=after, lookahead=look))
                for look in (False, True)]
        assert runs[0] == runs[1]


def test_graphml_output(tmp_path):
    """GraphML that networkx reads back: the JSON's nodes and edges, with their names."""
    import networkx as nx
    for fmt in ("graphml", "json"):
        r = subprocess.run([sys.executable, "-m", "momdp_gen.cli.gen", "graph", str(POLICIES / "compliance.pomdpx"),
                            str(POLICIES / "compliance.policy"), "-o", str(tmp_path / f"g.{fmt}")],
                           capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
    g = nx.read_graphml(tmp_path / "g.graphml")
    doc = json.loads((tmp_path / "g.json").read_text())
    assert g.number_of_nodes() == len(doc["nodes"]) and g.number_of_edges() == len(doc["edges"])
    by_id = {str(n["id"]): n for n in doc["nodes"]}
    for n, d in g.nodes(data=True):
        assert d["x"] == by_id[n]["x"] and d["action"] == by_id[n]["action"]
        assert json.loads(d["belief"]) == by_id[n]["belief"]
    assert sum(d["probability"] for u, _, d in g.edges(data=True) if u == "0") == pytest.approx(1.0)
