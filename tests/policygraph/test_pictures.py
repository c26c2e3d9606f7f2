"""The pictures a person reads: the static policy graph, the sample-run figure, the
learning report's plots, the progress display and the HTML report (without a browser;
tests/policygraph/test_report_browser.py loads it in Chromium)."""
import io
import re
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from momdp_gen.cli.gen import main as gen
from momdp_gen.cli.run import main as runner
from momdp_gen.formats.policy import appl as appl_policy
from momdp_gen.load import load_model
from momdp_gen.online.simulate import run_episode
from momdp_gen.online.study import sample_run_figure
from momdp_gen.policygraph import graph, report
from momdp_gen.policygraph.view import View, render
from momdp_gen.runtime import progress
from momdp_gen.tasks.spec import TABLE_LEGEND as LEGEND

from tests.helpers import APPL_MODELS, APPL_OUT, POLICIES


def run(cli, args):
    """A command in this process (CliRunner): what a user sees, without a new interpreter."""
    from click.testing import CliRunner
    return CliRunner().invoke(cli, args)


def svg_text(path) -> list[str]:
    return [re.sub(r"\s+", " ", t).strip() for t in re.findall(r"<text[^>]*>(.*?)</text>", Path(path).read_text(), re.S)]


@pytest.fixture(scope="module")
def compliance():
    m = load_model(POLICIES / "compliance.pomdpx")
    p = appl_policy.read(POLICIES / "compliance.policy")
    return m, p, graph.build(m, p, max_depth=60)


@pytest.fixture(scope="module")
def tiger():
    m = load_model(APPL_MODELS / "Tiger.pomdpx")
    return m, appl_policy.read(APPL_OUT / "tiger.policy")


def test_view_says_the_moves_marks_terminals_and_lays_out_without_overlap(compliance):
    m, p, g = compliance
    view = View(m, g)
    assert view.cut_depth is None and len(view.nodes) > 300
    terminals = [n for n in view.nodes.values() if n.kind == "terminal"]
    assert terminals and all(n.action is None and n.lines[0].startswith("goal") for n in terminals)
    assert all(m.x_names[g.nodes[n.id]["x"]] in ("goal1", "goal2") for n in terminals)
    assert all(re.fullmatch(r"(cw|ccw) [01]\.\d\d", e.text) for e in view.edges), view.edges[:3]
    # the root's two edges: the human's first move, half and half as MODEL.md's start
    root = g.graph["roots"][0]
    assert sorted(e.text for e in view.edges if e.source == root) == ["ccw 0.50", "cw 0.50"]
    says = [n for n in view.nodes.values() if n.kind == "verbal"]
    assert says and all(n.utterance and n.utterance.startswith("Let's rotate") for n in says)
    pos = view.layout()
    assert len(set(pos.values())) == len(pos)  # one slot per node
    assert all(pos[n][1] == view.nodes[n].depth for n in pos)


def test_view_cuts_a_large_graph_at_a_depth_and_says_so(compliance):
    m, p, g = compliance
    view = View(m, g, max_nodes=60)
    assert view.cut_depth is not None and len(view.nodes) <= 60
    assert all(n.depth <= view.cut_depth for n in view.nodes.values())
    assert f"cut at depth {view.cut_depth}" in view.note() and f"of {view.total} nodes" in view.note()
    assert view.continues  # the nodes whose successors are not drawn are marked


@pytest.mark.shared
def test_static_graph_has_edge_labels_legend_and_terminals(tmp_path, compliance, tiger):
    m, p, g = compliance
    out = tmp_path / "g.svg"
    render(m, graph.build(m, p, max_depth=8), out, "svg")
    texts = svg_text(out)
    assert "cw 0.50" in texts and "ccw 0.50" in texts
    assert "terminal state: the episode ends" in texts and "the robot speaks" in texts
    assert any(t.startswith("edge: the human's move") for t in texts)
    assert "goal 1 (the door side)" in texts
    assert any(t.startswith("policy graph of table_compliance") for t in texts)
    m, p = tiger
    render(m, graph.build(m, p, lookahead=True), out, "svg")
    texts = svg_text(out)
    assert "obs-left 0.50" in texts and any("does listen" in t for t in texts)
    assert any(t.startswith("edge: the observation") for t in texts)


def test_graph_command_says_where_the_picture_is_cut(tmp_path):
    out = tmp_path / "g.svg"
    r = run(gen, ["graph", str(POLICIES / "compliance.pomdpx"), str(POLICIES / "compliance.policy"),
                  "--max-drawn", "40", "-o", str(out)])
    assert r.exit_code == 0, r.stderr
    assert "the picture is cut at depth" in r.stdout
    assert any(t.startswith("policy graph of table_compliance (compliance.pomdpx): cut at depth")
               for t in svg_text(out))
    assert r.stderr == ""  # no progress display when stderr is not a terminal


def test_sample_run_figure_names_the_human_numbers_steps_explains_symbols(tmp_path, compliance):
    m, p, _ = compliance
    steps = run_episode(m, p, 0.0, 1.0, ["ccw"], np.random.default_rng(0))
    out = tmp_path / "run.svg"
    sample_run_figure(m, steps, out, "svg", human="alpha 0, compliance 1")
    texts = svg_text(out)
    assert any(t.startswith("sample run, human alpha 0, compliance 1: goal 1 after") for t in texts)
    assert "probability" in texts  # the colour scale's label
    assert any(t.startswith("symbols per step") for t in texts)
    assert [str(k) for k in range(1, len(steps) + 1)] == [t for t in texts if t.isdigit()][:len(steps)]


def test_simulate_prints_the_symbol_legend():
    r = run(runner, ["simulate", str(POLICIES / "compliance.pomdpx"), str(POLICIES / "compliance.policy")])
    assert r.exit_code == 0, r.stderr
    assert r.stdout.splitlines()[-1] == LEGEND
    assert LEGEND in (POLICIES.parent / "README.md").read_text()


def test_progress_shows_on_a_terminal_only_and_not_with_quiet(monkeypatch):
    class Tty(io.StringIO):
        def isatty(self):
            return True
    err = Tty()
    monkeypatch.setattr(sys, "stderr", err)
    with progress.working("reading big.pomdpx"):
        time.sleep(1.3)
    assert "reading big.pomdpx" in err.getvalue()
    err.truncate(0)
    with progress.working("short"):
        pass
    assert "short" not in err.getvalue()  # nothing for a call under a second
    progress.set_quiet(True)
    try:
        assert not progress.enabled()
        with progress.working("quiet"):
            time.sleep(1.1)
        assert "quiet" not in err.getvalue()
    finally:
        progress.set_quiet(False)


@pytest.mark.shared
def test_report_page(compliance_report, compliance, tiger):
    page = compliance_report
    m, p, _ = compliance
    one = [{"alpha": 0.0, "compliance": 1.0}]
    assert report.build(m, p, "c", "p", one) == report.build(m, p, "c", "p", one)  # deterministic
    outside = re.sub(r"<script.*?</script>", "", page, flags=re.S)
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:)?//""", outside)  # nothing to fetch
    assert "Content-Security-Policy" in outside and "default-src 'none'" in outside
    for words in ("Outcomes per human type", "Action use at reachable nodes", "Liveness", "The controller",
                  "lower bound at the initial belief", "vectors"):
        assert words in outside, words
    assert outside.count('src="data:image/png;base64,') == 4  # alpha 0/1 x compliance 1/0
    assert "human alpha 1, compliance 0" in outside
    m, p = tiger
    page = report.build(m, p, "Tiger.pomdpx", "tiger.policy")
    assert page == report.build(m, p, "Tiger.pomdpx", "tiger.policy")
    outside = re.sub(r"<script.*?</script>", "", page, flags=re.S)
    assert "Not a task model" in outside and "Outcomes per human type" not in outside
    assert "Not checked: the model has no absorbing state" in outside


@pytest.mark.shared
def test_report_command_errors(tmp_path):
    r = run(gen, ["report", str(APPL_MODELS / "Tiger.pomdpx"), str(APPL_OUT / "tiger.policy"), "--human",
                  "alpha=0", "-o", str(tmp_path / "r.html")])
    assert r.exit_code == 2 and "needs a task model" in r.stderr and not (tmp_path / "r.html").exists()
    r = run(gen, ["report", str(POLICIES / "compliance.pomdpx"), str(POLICIES / "compliance.policy"),
                  "--human", "alpha=0.3", "-o", str(tmp_path / "r.html")])
    assert r.exit_code == 2 and r.stderr.startswith("error: ") and "not one of the levels" in r.stderr
    r = run(gen, ["report", str(POLICIES / "compliance.pomdpx"), str(POLICIES / "compliance.policy"),
                  "-o", str(tmp_path / "r.txt")])
    assert r.exit_code == 2 and "names no format" in r.stderr and not (tmp_path / "r.txt").exists()


def test_history_2_audit_and_graph_words():
    """At history 2 a move of no probability leads outside the reachable states: the audit,
    the simulated runs and the graph's edge words still work (a KeyError before)."""
    from momdp_gen import sarsop
    from momdp_gen.policygraph import audit
    from momdp_gen.tasks import build_model
    from momdp_gen.tasks.config import build_config
    m = build_model(build_config(variant="full", overrides=["history=2"]))
    p = sarsop.solve(m, 1e-2).policy
    report = audit.audit(m, p)
    assert report["ok"] and len(report["human_types"]) == 25
    view = View(m, graph.build(m, p))
    assert all(re.fullmatch(r"(cw|ccw) [01]\.\d\d", e.text) for e in view.edges)
    assert run_episode(m, p, 0.0, 1.0, ["ccw"])[-1].next_x in ("goal1", "goal2")
