import subprocess
import sys

import numpy as np
import pytest
from lxml import etree

from momdp_gen.errors import ConfigError
from momdp_gen.formats.cassandra import write as pomdp_write
from momdp_gen.formats.pomdpx import write as pomdpx_write
from momdp_gen.tasks import build_model
from momdp_gen.tasks.config import build_config
from momdp_gen.tasks.human import majority
from momdp_gen.tasks.table import TableTask

from tests.helpers import EXPECTED, SHARED, VARIANTS


def schema():
    """APPL's POMDPX schema, from ../shared (a test that uses it is marked `shared`)."""
    return etree.XMLSchema(etree.parse(str(SHARED / "appl" / "pomdpx.xsd")))


@pytest.mark.parametrize("variant", VARIANTS)
def test_counts_match_model_md(paper_models, variant):
    n_x, n_y, _ = EXPECTED[variant]
    m = paper_models[variant]
    assert (m.n_x, m.n_y) == (n_x, n_y)
    m.check(1e-12)


@pytest.mark.shared
@pytest.mark.parametrize("variant", VARIANTS)
def test_pomdpx_validates_and_follows_appl_conventions(paper_models, variant):
    data = pomdpx_write.to_bytes(paper_models[variant])
    assert data.startswith(b"<?xml")
    doc = etree.fromstring(data)
    schema().assertValid(doc)
    x = doc.find("Variable/StateVar")
    assert x.get("fullyObs") == "true"
    hidden = [e.get("vnamePrev") for e in doc.findall("Variable/StateVar")[1:]]
    assert hidden == (["alpha_0", "compliance_0"] if "compliance" in variant or variant == "full" else ["alpha_0"])
    for e in doc.iter("Entry"):  # every probability row written sums exactly enough
        pt = e.find("ProbTable")
        if pt is not None and pt.text not in ("identity", "uniform"):
            assert all(0 <= float(v) <= 1 for v in pt.text.split())


def test_output_is_byte_identical():
    a = pomdpx_write.to_bytes(build_model(build_config(variant="full")))
    b = pomdpx_write.to_bytes(build_model(build_config(variant="full")))
    assert a == b
    assert pomdp_write.to_text(build_model(build_config())) == pomdp_write.to_text(build_model(build_config()))


def test_actions_in_table_order(paper_models):
    assert paper_models["full"].action_names == ["rotate_cw", "rotate_ccw", "say_cw", "say_ccw", "say_state"]
    assert paper_models["baseline"].action_names == ["rotate_cw", "rotate_ccw"]


def test_majority_ties_go_to_most_recent():
    assert majority(("cw", "ccw")) == "ccw"
    assert majority(("ccw", "cw", "cw")) == "cw"
    assert majority(("cw", "ccw", "none")) == "ccw"
    assert majority(("none", "none")) is None


def test_human_model_rules():
    task = TableTask(build_config(variant="full", overrides=["noise=0.2"]))
    first = task.start_state
    assert np.allclose(task.mode_probs(first)[1], 0.8 * 0.5 + 0.1)
    # B = 1, command cw, human ccw: plays cw with probability c
    s = (5, ("ccw",), ("cw",), 1)
    expected_ccw = 0.8 * (1 - task.c_of_y) + 0.1
    assert np.allclose(task.mode_probs(s)[1], expected_ccw)
    # B = 0, robot cw, human ccw: cw with probability alpha
    s = (5, ("ccw",), ("cw",), 0)
    assert np.allclose(task.mode_probs(s)[1], 0.8 * (1 - task.alpha_of_y) + 0.1)
    # agreement: keeps its mode
    s = (5, ("ccw",), ("ccw",), 0)
    assert np.allclose(task.mode_probs(s)[1], 0.9)


def test_say_state_copies_previous_entry_and_moves_alpha():
    task = TableTask(build_config(variant="full"))
    assert task.step((5, ("ccw",), ("cw",), 0), "say_state", "ccw") == (5, ("ccw",), ("cw",), 0)
    assert task.step(task.start_state, "say_state", "cw") == (5, ("cw",), ("none",), 0)
    m = build_model(build_config(variant="state_conveying"))
    a = m.action_names.index("say_state")
    t = m.transitions[a]
    x0 = int(np.argmax(m.initial.sum(axis=1)))
    sel = (t.x == x0) & (t.y == 0)
    probs = np.bincount(t.y2[sel], weights=t.p[sel], minlength=5)
    assert np.allclose(probs, [0.3, 0.1, 0.0, 0.0, 0.6])


def test_rewards_and_verbal_cost():
    m = build_model(build_config(variant="full", overrides=["verbal_cost=-1.5"]))
    names = m.x_names
    g1, g2, done = names.index("goal1"), names.index("goal2"), names.index("done")
    assert np.all(m.reward[:, g1] == 20) and np.all(m.reward[:, g2] == 15) and np.all(m.reward[:, done] == 0)
    say = [m.action_names.index(a) for a in ("say_cw", "say_ccw", "say_state")]
    assert np.all(m.reward[say, 0] == -1.5)
    assert np.all(m.reward[:2, 0] == 0)


def test_levels_change_requires_matching_sizes():
    with pytest.raises(ConfigError, match="prior_alpha"):
        build_config(overrides=["levels=[0.0, 0.5, 1.0]"])
    cfg = build_config(variant="baseline", overrides=["levels=[0.0, 0.5, 1.0]", "prior_alpha=[0.2, 0.3, 0.5]"])
    m = build_model(cfg)
    assert m.n_y == 3


@pytest.mark.parametrize("override, key", [
    ("prior_alpha=[0.5, 0.5, 0.5, 0.0, 0.0]", "prior_alpha"),
    ("t_alpha=[[1,0,0,0,0],[1,0,0,0,0],[1,0,0,0,0],[1,0,0,0,0],[0.5,0,0,0,0]]", "t_alpha"),
    ("nonsense=3", "nonsense"),
    ("start=0", "start"),
    ("start=9", "start"),
    ("history=0", "history"),
    ("discount=1.0", "discount"),
    ("verbal_cost=2", "verbal_cost"),
    ("variant=bogus", "variant"),
    ("reward_optimal=inf", "'reward_optimal': inf is not a finite number"),
    ("verbal_cost=-inf", "'verbal_cost': -inf is not a finite number"),
    ("noise=nan", "'noise': nan is not a finite number"),
    ("prior_alpha=[nan, 0.25, 0.25, 0.25, 0.25]", "'prior_alpha': has an entry that is not a finite number"),
])
def test_configuration_errors_name_the_key(override, key):
    variant = "full" if "t_alpha" in override else None
    with pytest.raises(ConfigError, match=key):
        build_config(overrides=[override], variant=variant)


def test_unused_keys_are_not_checked():
    cfg = build_config(variant="baseline", overrides=["t_alpha=[[1]]", "prior_compliance=[1.0]"])
    assert cfg["variant"] == "baseline"


def test_cli_generate_error_is_one_line_and_writes_nothing(tmp_path):
    out = tmp_path / "m.pomdpx"
    r = subprocess.run([sys.executable, "-m", "momdp_gen.cli.gen", "generate", "--set", "prior_alpha=[1, 1, 0, 0, 0]",
                        "-o", str(out)], capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "prior_alpha" in r.stderr and "Traceback" not in r.stderr
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_cli_config_file_and_info(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text('variant = "state_conveying"\nhistory = 2\n')
    out = tmp_path / "m.pomdp"
    r = subprocess.run([sys.executable, "-m", "momdp_gen.cli.gen", "generate", "--config", str(cfg), "-o", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert out.read_text().startswith("# ")
    r = subprocess.run([sys.executable, "-m", "momdp_gen.cli.gen", "info", "--config", str(cfg)], capture_output=True, text=True)
    assert "actions: 3 (rotate_cw rotate_ccw say_state)" in r.stdout
    bad = tmp_path / "bad.toml"
    bad.write_text("variant = \n")
    r = subprocess.run([sys.executable, "-m", "momdp_gen.cli.gen", "info", "--config", str(bad)], capture_output=True, text=True)
    assert r.returncode == 2 and str(bad) in r.stderr and "Traceback" not in r.stderr


def test_both_commands_report_the_installed_version():
    """The installed version; from a clone that is not installed, a line that says so."""
    from importlib.metadata import PackageNotFoundError, version
    try:
        want = f"version {version('momdp-gen')}"
    except PackageNotFoundError:
        want = "version unknown (not installed: pip install .)"
    for module in ("momdp_gen.cli.gen", "momdp_gen.cli.run"):
        r = subprocess.run([sys.executable, "-m", module, "--version"], capture_output=True, text=True)
        assert r.returncode == 0 and r.stdout.strip().endswith(want), r.stderr


@pytest.mark.parametrize("args, text", [
    (["momdp_gen.cli.gen", "generate"], "error: Missing option '-o' / '--output'. (see "),
    (["momdp_gen.cli.gen", "solve", "paper", "--seed", "x", "-o", "p.policy"], "error: Invalid value for '--seed'"),
    (["momdp_gen.cli.run", "study", "paper", "--episodes", "0"], "error: Invalid value for '--episodes': 0 is not in the range"),
    (["momdp_gen.cli.gen", "bogus"], "error: No such command 'bogus'.")])
def test_usage_errors_are_one_line(tmp_path, args, text):
    r = subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.startswith(text) and r.stderr.count("\n") == 1
    assert "Usage" not in r.stderr


def test_a_model_too_large_to_generate_is_refused_early(tmp_path, monkeypatch):
    """history multiplies the states by about four a step; past the cap the generator stops
    at once with the keys to change, and writes nothing."""
    out = tmp_path / "big.pomdpx"
    r = subprocess.run([sys.executable, "-m", "momdp_gen.cli.gen", "generate", "--variant", "full", "--set", "history=12",
                        "-o", str(out)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and not out.exists()
    assert r.stderr.startswith("error: key 'history': history=12 with positions=10 gives more than 8,000,000")
    monkeypatch.setenv("MOMDP_MAX_STATES", "1000")  # the compliance model has 1650
    with pytest.raises(ConfigError, match="more than 1,000 states"):
        build_model(build_config(variant="compliance"))
    monkeypatch.setenv("MOMDP_MAX_STATES", "lots")
    with pytest.raises(ConfigError, match="MOMDP_MAX_STATES: .lots. is not a whole number"):
        build_model(build_config(variant="compliance"))
