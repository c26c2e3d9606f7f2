"""Untrusted names in the files and pages the policy graph is written to (issue 24): a
model's state, observation and action names and a task file's utterances reach DOT,
GraphML, JSON and the HTML report as text, never as syntax."""
import json
import re
from pathlib import Path

import networkx as nx
import pytest

from momdp_gen.load import load_model
from momdp_gen.policygraph import export, graph, report
from momdp_gen.solve import SolveSettings, solve_model

from tests.helpers import EXAMPLES, MODELS

HOSTILE_NAMES = ['p"];evil[image="/etc/passwd"];x[label="', "q\\", "</script><b>y", "$x^2$", "<!--<script>",
                 '=1+2;=HYPERLINK("x")', "go$", "@stay"]
HOSTILE_SAY = 'Go "];n9[image="/etc/passwd"]; \\N \\l </script><!--<script> $x^2$ =1+1'

# a DOT line as to_dot writes it: an ID, an optional edge, one quoted label (escapes only
# \\ \" and the \l line ends), an optional shape
DOT_LINE = re.compile(r'  n\d+( -> n\d+)? \[label="((?:[^"\\]|\\.)*)"( shape=doubleoctagon)?\];\Z')


def dot_unquote(s: str) -> str:
    return re.sub(r"\\(.)", lambda m: "\n" if m.group(1) == "l" else m.group(1), s)


def hostile_task(tmp_path) -> Path:
    text = (EXAMPLES / "doors.toml").read_text()
    text = re.sub(r'ahead = "Let\'s take the table through the door ahead\."', lambda _: "ahead = " + json.dumps(HOSTILE_SAY),
                  text)
    assert HOSTILE_SAY.split()[0] in text
    p = tmp_path / "doors.toml"
    p.write_text(text)
    return p


@pytest.fixture(scope="module")
def hostile():
    m = load_model(MODELS / "hostile.pomdpx")
    return m, graph.build(m, solve_model(m, SolveSettings(solver="native")).policy, max_depth=3)


@pytest.fixture(scope="module")
def hostile_doors(tmp_path_factory):
    m = load_model(hostile_task(tmp_path_factory.mktemp("task")))
    return m, graph.build(m, solve_model(m, SolveSettings(solver="native", precision=0.1)).policy, max_depth=8)


def check_dot(text: str) -> list[str]:
    lines = text.splitlines()
    assert lines[:2] == ["digraph policy {", '  node [shape=box fontname="Helvetica"];'] and lines[-1] == "}"
    labels = []
    for ln in lines[2:-1]:
        m = DOT_LINE.match(ln)
        assert m, ln
        labels.append(dot_unquote(m.group(2)))
    return labels


def test_dot_quotes_every_name(hostile):
    m, g = hostile
    labels = check_dot(export.to_dot(m, g))
    assert len(labels) == g.number_of_nodes() + g.number_of_edges()
    text = "\n".join(labels)
    for name in HOSTILE_NAMES[:4] + HOSTILE_NAMES[4:6]:  # states, hidden values, observations
        assert name in text, name
    assert "A @stay" in text or "A go$" in text


def test_dot_quotes_a_task_utterance(hostile_doors):
    m, g = hostile_doors
    labels = check_dot(export.to_dot(m, g))
    assert any(f"says '{HOSTILE_SAY}'" in t for t in labels)


def test_graphml_and_json_keep_the_names(hostile, tmp_path):
    m, g = hostile
    export.write(m, g, tmp_path / "g.graphml", "graphml")
    h = nx.read_graphml(tmp_path / "g.graphml")
    assert {d["x"] for _, d in h.nodes(data=True)} == {HOSTILE_NAMES[0], HOSTILE_NAMES[1]}
    assert {d["observation"] for *_, d in h.edges(data=True)} == {HOSTILE_NAMES[4], HOSTILE_NAMES[5]}
    data = json.loads(export.to_json(m, g))
    assert {n["x"] for n in data["nodes"]} == {HOSTILE_NAMES[0], HOSTILE_NAMES[1]}


def strings(v):
    if isinstance(v, str):
        yield v
    elif isinstance(v, (list, dict)):
        for w in (v.values() if isinstance(v, dict) else v):
            yield from strings(w)


def scripts(page: str) -> list[str]:
    """The bodies of the page's scripts, as an HTML parser splits them (a body ends at the
    first `</script`; `<!--` then `<script` in one would hide that end)."""
    return re.findall(r"<script[^>]*>(.*?)</script", page, re.S)


@pytest.mark.parametrize("which", ["hostile", "hostile_doors"])
def test_report_page_keeps_names_text(which, request, tmp_path):
    m, g = request.getfixturevalue(which)
    policy = solve_model(m, SolveSettings(solver="native", precision=0.1)).policy
    page = report.build(m, policy, "model", "policy", max_depth=3, script=("ahead",) if m.task else ("ccw",))
    bodies = scripts(page)
    assert len(bodies) == page.count("<script")  # every script ends at its own end tag
    for body in bodies:
        assert "<!--" not in body and "<script" not in body.lower() and "<b>y" not in body
    nodes = json.loads(re.search(r"const NODES = (.*?);\nfunction esc", page, re.S).group(1))
    words = "\n".join(strings(nodes))
    if which == "hostile":
        assert HOSTILE_NAMES[0] in words and "</script><b>y" in words
    else:
        assert HOSTILE_SAY in words
    outside = re.sub(r"<script[^>]*>.*?</script>", "", page, flags=re.S)
    assert "<b>y" not in outside and "<!--" not in outside
    # plotly reads tags in its text: the names arrive as entities (plotly shows them as written)
    figure = json.loads(re.search(r'Plotly.newPlot\(\s*"graph",\s*(\[.*?\]),\s*\{', page, re.S).group(1))
    text = "\n".join(strings([t.get("text") for t in figure] + [t.get("hovertext") for t in figure]))
    assert "<b>" not in text and "<!--" not in text and "<script" not in text
    if which == "hostile":
        assert "&lt;/script&gt;&lt;b&gt;y" in text
