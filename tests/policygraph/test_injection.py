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
    text = re.sub(r'ahead = "Let\'s take the table through the door ahead\."',
                  lambda _: "ahead = " + json.dumps(HOSTILE_SAY), text)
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


# --- pictures: text drawn as written, and bounded -------------------------------------

def hostile_variant(tmp_path, old: str, new: str) -> Path:
    p = tmp_path / "variant.pomdpx"
    p.write_text((MODELS / "hostile.pomdpx").read_text().replace(old, new))
    return p


@pytest.mark.parametrize("fmt", ["svg", "png"])
def test_picture_draws_dollars_as_written(tmp_path, fmt):
    """`$x^{$` is a mathtext syntax error: matplotlib raised on it; now it is drawn as text."""
    from momdp_gen.policygraph.view import render
    m = load_model(hostile_variant(tmp_path, "$x^2$", "$x^{$"))
    g = graph.build(m, solve_model(m, SolveSettings(solver="native")).policy, max_depth=3)
    render(m, g, tmp_path / f"g.{fmt}", fmt)
    if fmt == "svg":
        assert "$x^{$" in (tmp_path / "g.svg").read_text()


def test_picture_of_a_long_name_is_bounded(tmp_path):
    """A 9,000-character name once made a picture some 200,000 px high; now cut with an ellipsis."""
    from PIL import Image

    from momdp_gen.policygraph.view import render
    from momdp_gen.runtime.plots import ELLIPSIS, MAX_DRAWN
    long = "w" * 9000
    m = load_model(hostile_variant(tmp_path, "q\\", long))
    g = graph.build(m, solve_model(m, SolveSettings(solver="native")).policy, max_depth=3)
    render(m, g, tmp_path / "g.png", "png")
    with Image.open(tmp_path / "g.png") as im:
        assert im.width < 4000 and im.height < 4000, im.size
    render(m, g, tmp_path / "g.svg", "svg")
    svg = (tmp_path / "g.svg").read_text()
    assert ELLIPSIS in svg and "w" * MAX_DRAWN not in svg



def test_a_long_edge_text_is_drawn_in_short_lines(hostile):
    """Two edges leave a box about 0.8 inch apart: an observation name drawn on one line
    ran over the label beside it. Each edge's text is at most three short lines, the last
    with the probability."""
    from momdp_gen.policygraph.view import EDGE_WRAP, View
    m, g = hostile
    texts = [e.text for e in View(m, g, 30).edges]
    assert any(len(t.splitlines()) > 1 for t in texts)  # the hostile names are long
    for t in texts:
        lines = t.splitlines()
        assert len(lines) <= 3 and all(len(ln) <= EDGE_WRAP + len(" 0.00") for ln in lines), t
        assert re.search(r" [01]\.\d\d\Z", lines[-1]), t

def test_every_figure_is_guarded(tmp_path):
    """Any figure saved through runtime.plots: mathtext off, long lines and many lines cut."""
    from momdp_gen.runtime import plots
    plt = plots.pyplot()
    fig, ax = plt.subplots()
    ax.set_title("$\\frac{$ " + "t" * 10_000)
    ax.text(0, 0, "\n".join(["line"] * 1000))
    plots.save(fig, tmp_path / "f.svg", "svg")
    svg = (tmp_path / "f.svg").read_text()
    assert "$\\frac{$ " in svg and "t" * (plots.MAX_DRAWN + 1) not in svg and svg.count(">line<") < plots.MAX_LINES
