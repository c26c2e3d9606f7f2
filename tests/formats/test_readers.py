import functools
import re
import subprocess
import sys
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from momdp_gen.errors import MomdpError
from momdp_gen.formats.cassandra import read as pomdp_read, write as pomdp_write
from momdp_gen.formats.pomdpx import read as pomdpx_read, write as pomdpx_write
from momdp_gen.load import load_model
from momdp_gen.model import SparseObs

from tests.helpers import APPL_MODELS, APPL_OUT, BROKEN, MODELS, VARIANTS, needs_appl, real_pomdpsol

CASES = [line.rstrip("\n").split("\t") for line in open(BROKEN / "EXPECTED.tsv")]


def flat(m):
    """The flat view, sparse: per action the sorted (s, s', p) triples; P(o | a, s') with the
    observation joined to the next x; rewards per (a, s); the start; the discount."""
    S, n_o = m.n_states, (m.n_o if m.obs is not None else 1)
    trans = []
    for t in m.transitions:
        s1, s2 = t.x * m.n_y + t.y, t.x2 * m.n_y + t.y2
        order = np.lexsort((s2, s1))
        trans.append(np.stack([s1[order], s2[order], t.p[order]]))
    obs = np.zeros((m.n_a, S, m.n_x * n_o))
    for x2 in range(m.n_x):
        dense = m.obs.dense() if isinstance(m.obs, SparseObs) else m.obs  # a large .pomdp's table, at its non-zeros
        block = dense[:, x2] if m.obs is not None else np.ones((m.n_a, m.n_y, 1))
        obs[:, x2 * m.n_y:(x2 + 1) * m.n_y, x2 * n_o:(x2 + 1) * n_o] = block
    return trans, obs, m.reward.reshape(m.n_a, -1), m.initial.ravel(), m.discount


def assert_same_flat(a, b):
    (ta, *ra), (tb, *rb) = flat(a), flat(b)
    for u, v in zip(ta, tb):
        assert u.shape == v.shape and np.allclose(u, v, atol=1e-12)
    for u, v in zip(ra, rb):
        assert np.allclose(u, v, atol=1e-12)


APPL_FILES = [APPL_MODELS / "Tiger.pomdpx", APPL_MODELS / "Tiger.pomdp", APPL_MODELS / "Hallway.pomdp",
          APPL_MODELS / "RockSample_7_8.pomdpx", APPL_OUT / "rs13.pomdpx"]


@pytest.mark.shared
@pytest.mark.parametrize("path", APPL_FILES, ids=lambda p: p.name)
def test_round_trip_through_both_formats(tmp_path, path):
    """POMDPX -> .pomdp -> POMDPX. RockSample_7_8's .pomdp is read back, and its POMDPX
    round trip is the next test: its flat POMDPX (73 MB, one entry per non-zero) takes
    10 s to read, and the readers' speed on it is `make bench-readers`' figure."""
    m = load_model(path)
    m.check()
    pomdp_write.write(m, tmp_path / "a.pomdp")
    m2 = pomdp_read.read(tmp_path / "a.pomdp")
    assert_same_flat(m, m2)
    if m.n_states > 5000:
        return
    pomdpx_write.write(m2, tmp_path / "b.pomdpx")
    m3 = pomdpx_read.read(tmp_path / "b.pomdpx")
    assert_same_flat(m, m3)


@pytest.mark.shared
def test_rocksample_pomdpx_round_trip_keeps_factors(tmp_path):
    m = pomdpx_read.read(APPL_MODELS / "RockSample_7_8.pomdpx")
    assert (m.n_x, m.n_y, m.n_a, m.n_o) == (50, 256, 13, 2)
    pomdpx_write.write(m, tmp_path / "r.pomdpx")
    m2 = pomdpx_read.read(tmp_path / "r.pomdpx")
    assert [v.name for v in m2.y_vars] == [f"rock{i}" for i in range(8)]
    for t, u in zip(m.transitions, m2.transitions):
        assert np.array_equal(t.x2, u.x2) and np.allclose(t.p, u.p)
    assert np.allclose(m.obs, m2.obs) and np.allclose(m.reward, m2.reward)


@pytest.mark.parametrize("variant", VARIANTS)
def test_generated_models_read_back_exactly(tmp_path, paper_models, variant):
    m = paper_models[variant]
    pomdpx_write.write(m, tmp_path / "m.pomdpx")
    r = pomdpx_read.read(tmp_path / "m.pomdpx")
    assert r.task is None and "[momdp-gen configuration]" in r.description  # formats know no tasks
    assert_same_flat(m, r)
    r = load_model(tmp_path / "m.pomdpx")  # the loader, above both, restores the task
    assert r.task is not None and r.task.cfg["variant"] == variant
    assert_same_flat(m, r)
    pomdp_write.write(m, tmp_path / "m.pomdp")
    f = pomdp_read.read(tmp_path / "m.pomdp")
    assert_same_flat(m, f)


@pytest.mark.shared
def test_joint_indices_follow_appl_order():
    m = pomdpx_read.read(APPL_MODELS / "RockSample_7_8.pomdpx")
    assert m.x_vars[0].name == "robot"
    assert m.y_names[1] == "bad_bad_bad_bad_bad_bad_bad_good"  # last declared varies fastest


def test_corpus_has_25_distinct_faults():
    assert len(CASES) >= 25
    assert len({msg for _, msg in CASES}) >= 25


@pytest.mark.parametrize("name, message", CASES, ids=[c[0] for c in CASES])
def test_broken_file_rejected_with_specific_message(name, message):
    with pytest.raises(MomdpError) as err:
        m = load_model(BROKEN / name)
        m.check()
    text = str(err.value)
    assert message in text
    assert "\n" not in text and name in text
    if "unknown model format" not in text:  # every refusal of a file's content names its line
        assert re.search(re.escape(name) + r":\d+: ", text), text


@pytest.mark.shared
def test_validate_cli_exit_status_and_line(tmp_path):
    r = subprocess.run([sys.executable, "-m", "momdp_gen.cli.gen", "validate", str(BROKEN / "row_not_one.pomdpx")],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stderr.startswith("error: ") and "row_not_one.pomdpx:" in r.stderr
    assert "Traceback" not in r.stderr and r.stderr.count("\n") == 1
    r = subprocess.run([sys.executable, "-m", "momdp_gen.cli.gen", "validate", str(APPL_MODELS / "Tiger.pomdpx")],
                       capture_output=True, text=True)
    assert r.returncode == 0 and "valid" in r.stdout


@pytest.mark.shared
def test_fullyobs_capitalised_warns_and_is_hidden(tmp_path):
    text = (APPL_OUT / "rs13.pomdpx").read_text().replace('fullyObs="true"', 'fullyObs="True"')
    f = tmp_path / "w.pomdpx"
    f.write_text(text)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        m = pomdpx_read.read(f)
    assert any("fullyObs='True'" in str(x.message) for x in w)
    assert m.n_x == 1 and m.n_y == 6


@pytest.mark.shared
def test_later_entries_override_and_numvalues():
    m = pomdpx_read.read(APPL_OUT / "rs13.pomdpx")
    assert m.x_names == ["s0", "s1", "s2"]
    # 'as s0 * -' overrides the identity: sampling at s0 makes the rock bad
    a = m.action_names.index("as")
    t = m.transitions[a]
    sel = (t.x == 0) & (t.y == 0)
    assert list(t.y2[sel]) == [1]


@pytest.mark.shared
def test_cost_values_negate(tmp_path):
    text = (APPL_MODELS / "Tiger.pomdp").read_text().replace("values: reward", "values: cost")
    f = tmp_path / "c.pomdp"
    f.write_text(text)
    assert np.allclose(pomdp_read.read(f).reward, -pomdp_read.read(APPL_MODELS / "Tiger.pomdp").reward)


ONE_LINE_MODEL = """discount: 0.9
values: reward
states: s0 s1
actions: a0 a1
observations: o0 o1
start: uniform
T: * : * : * 0.5
T: a0 : s0 : s0 1.0
T: a0 : s0 : s1 0
T : a0:1:1 1
T: a0 : 1 : 0 0
T: a1 : s0 : s0 1.0
T: a1 : s0 : s1 0.0
O: * : * : * 0.5
O: a1 : s1 : o0 0.9
O: a1 : s1 : o1 0.1
R: * : * : * : * 0
R: a0 : s0 : s0 : o0 5
T: a1 : s0
0.2 0.8
"""


def test_one_line_statements_read_as_the_general_grammar(tmp_path):
    """Runs of one-line statements (read without tokens) mixed with the general forms:
    the same model as when every line goes through the general reader, later wins."""
    fast, slow = tmp_path / "fast.pomdp", tmp_path / "slow.pomdp"
    fast.write_text(ONE_LINE_MODEL)
    slow.write_text("".join(line + "  # every line through the tokens\n" for line in ONE_LINE_MODEL.splitlines()))
    a, b = pomdp_read.read(fast), pomdp_read.read(slow)
    assert_same_flat(a, b)
    assert np.array_equal(a.reward, b.reward) and np.array_equal(a.obs, b.obs)
    t = {(ai, int(y), int(y2)): float(p) for ai, tr in enumerate(a.transitions) for y, y2, p in zip(tr.y, tr.y2, tr.p)}
    assert t == {(0, 0, 0): 1.0, (0, 1, 1): 1.0, (1, 0, 0): 0.2, (1, 0, 1): 0.8, (1, 1, 0): 0.5, (1, 1, 1): 0.5}
    assert np.allclose(a.obs[1, 0, 1], [0.9, 0.1])
    assert a.reward[0, 0, 0] == pytest.approx(2.5)  # T 1 x O 0.5 x R 5


def test_one_line_statement_error_names_its_line(tmp_path):
    f = tmp_path / "bad.pomdp"
    f.write_text(ONE_LINE_MODEL.replace("T: a0 : 1 : 0 0", "T: a0 : 1 : s7 0"))
    with pytest.raises(MomdpError, match=r"bad.pomdp:11: 's7' is not a known state"):
        pomdp_read.read(f)


def test_rewards_on_next_state_and_observation_follow_statement_order(tmp_path):
    """R(a, s) = sum T O R(a, s, s', o) with each cell's R from its last statement,
    whether that is an (a, s) or (a, s, s') form or a single cell, before or after it."""
    statements = [("*", "*", "*", "*", 0), ("a1", "s1", "s1", "o1", 100), ("a0", "s0", "s1", "*", 10),
                  ("a1", "*", "*", "*", 2), ("a1", "s0", "s0", "o0", 7), ("a0", "s1", "*", "*", 3),
                  ("a0", "s0", "s1", "o0", -4), ("*", "*", "s0", "*", 6), ("a1", "s1", "s0", "o1", 9),
                  ("a0", "s1", "*", "o1", 1), ("a1", "s1", "*", "*", 5)]
    head = ONE_LINE_MODEL.split("R: *")[0]
    f = tmp_path / "r.pomdp"
    f.write_text(head + "".join(f"R: {a} : {s} : {s2} : {o} {v}\n" for a, s, s2, o, v in statements)
                 + "T: a1 : s0\n0.2 0.8\n")
    m = pomdp_read.read(f)
    names = {"a": ["a0", "a1"], "s": ["s0", "s1"], "o": ["o0", "o1"]}
    R = np.zeros((2, 2, 2, 2))  # the statements applied in order, cell by cell
    for a, s, s2, o, v in statements:
        pick = [range(2) if tok == "*" else [names[k].index(tok)] for tok, k in zip((a, s, s2, o), "asso")]
        for cell in np.ndindex(2, 2, 2, 2):
            if all(c in p for c, p in zip(cell, pick)):
                R[cell] = v
    T = np.zeros((2, 2, 2))
    for ai, t in enumerate(m.transitions):
        T[ai, t.y, t.y2] = t.p
    O = m.obs[:, 0]  # (a, s', o)
    expected = np.einsum("ast,ato,asto->as", T, O, R)
    assert np.allclose(m.reward[:, 0, :], expected)
    assert not np.allclose(expected, expected[0, 0])  # the statements do change the rewards


@pytest.mark.shared
@pytest.mark.parametrize("start, expected", [
    ("start: uniform", [0.5, 0.5]), ("start: tiger-right", [0, 1]), ("start: 0.25 0.75", [0.25, 0.75]),
    ("start include: tiger-left", [1, 0]), ("start exclude: tiger-left", [0, 1])])
def test_start_forms(tmp_path, start, expected):
    text = (APPL_MODELS / "Tiger.pomdp").read_text().replace(
        "observations: obs-left obs-right", "observations: obs-left obs-right\n" + start)
    f = tmp_path / "s.pomdp"
    f.write_text(text)
    assert np.allclose(pomdp_read.read(f).initial.ravel(), expected)


@functools.lru_cache(maxsize=None)
def tiger_sources():
    """Tiger as POMDPX, as .pomdp and in our one-line .pomdp export's form."""
    one_line = pomdp_write.to_text(pomdpx_read.read(APPL_MODELS / "Tiger.pomdpx")).encode()
    return [((APPL_MODELS / "Tiger.pomdpx").read_bytes(), ".pomdpx"), ((APPL_MODELS / "Tiger.pomdp").read_bytes(), ".pomdp"),
            (one_line, ".pomdp")]


@pytest.mark.shared
@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_random_corruptions_give_clean_errors(tmp_path, data):
    src, suffix = data.draw(st.sampled_from(tiger_sources()))
    buf = bytearray(src)
    for _ in range(data.draw(st.integers(1, 4))):
        op = data.draw(st.sampled_from(["flip", "delete", "insert"]))
        i = data.draw(st.integers(0, len(buf) - 1))
        if op == "flip":
            buf[i] = data.draw(st.sampled_from(list(b"<>/ \n:*-01.9aZ\"=")))
        elif op == "delete":
            del buf[i:i + data.draw(st.integers(1, 40))]
        else:
            buf[i:i] = data.draw(st.sampled_from([b"<", b"</Entry>", b" 0.5", b"-", b"*", b"\n", b"T:", b"nan",
                                                  b"1e999", b" : s9"]))
    f = tmp_path / ("c" + suffix)
    f.write_bytes(bytes(buf))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            load_model(f).check()
    except MomdpError as e:
        assert "\n" not in str(e)


@pytest.mark.shared
@needs_appl
def test_appl_solves_converted_tiger(tmp_path):
    m = pomdpx_read.read(APPL_MODELS / "Tiger.pomdpx")
    pomdp_write.write(m, tmp_path / "t.pomdp")
    pomdpx_write.write(pomdp_read.read(tmp_path / "t.pomdp"), tmp_path / "t.pomdpx")
    from momdp_gen.external.appl import parse_output
    for f in ("t.pomdp", "t.pomdpx"):
        out = subprocess.run([real_pomdpsol(), f, "-o", "t.policy"], capture_output=True, text=True, cwd=tmp_path)
        assert out.returncode == 0
        assert abs(parse_output(out.stdout).lower - 19.3711) < 2e-3


MULTI = MODELS / "multi.pomdpx"


def test_multi_variable_model_by_hand():
    """Two observed, two hidden, two observation, two action and two reward variables."""
    m = pomdpx_read.read(MULTI)
    assert m.x_names == ["p0_m0", "p0_m1", "p1_m0", "p1_m1"]
    assert m.y_names == ["a_s0", "a_s1", "b_s0", "b_s1"]
    assert m.action_names == ["go_a0", "go_a1", "stay_a0", "stay_a1"]
    assert m.obs_names == ["yes_o0", "yes_o1", "no_o0", "no_o1"]
    # initial: pos p0, mode uniform; h1 (0.6, 0.4), h2 uniform
    assert np.allclose(m.initial[0], [0.15, 0.15, 0.1, 0.1]) and np.allclose(m.initial[1], m.initial[0])
    assert np.allclose(m.initial[2:], 0)
    # from x = (p0, m1), y = (a, s0), action (go, a1): pos flips to p1, mode kept (identity), h1 a->a .9 / b .1
    t = m.transitions[m.action_names.index("go_a1")]
    sel = (t.x == 1) & (t.y == 0)
    got = {(m.x_names[a], m.y_names[b]): p for a, b, p in zip(t.x2[sel], t.y2[sel], t.p[sel])}
    assert got == pytest.approx({("p1_m1", "a_s0"): 0.9, ("p1_m1", "b_s0"): 0.1})
    # with action a0 the mode is redrawn uniformly; h2 is noisy when h1 was b
    t = m.transitions[m.action_names.index("stay_a0")]
    sel = (t.x == 0) & (t.y == 3)  # (p0, m0), (b, s1)
    got = {(m.x_names[a], m.y_names[b]): p for a, b, p in zip(t.x2[sel], t.y2[sel], t.p[sel])}
    assert got == pytest.approx({("p0_m0", "b_s0"): 0.35, ("p0_m0", "b_s1"): 0.15,
                                 ("p0_m1", "b_s0"): 0.35, ("p0_m1", "b_s1"): 0.15})
    # rewards summed over the two reward variables
    assert m.reward[m.action_names.index("go_a1"), 0, 2] == -1 + 5
    assert m.reward[m.action_names.index("stay_a0"), 3, 0] == 2
    # observations: product of the two observation variables
    o = m.obs[m.action_names.index("go_a0"), 3, 3]  # x' = (p1, m1), y' = (b, s1)
    assert np.allclose(o, [0.3 * 0.5, 0.3 * 0.5, 0.7 * 0.5, 0.7 * 0.5])
    m.check()


def test_multi_variable_round_trip(tmp_path):
    m = pomdpx_read.read(MULTI)
    pomdpx_write.write(m, tmp_path / "m.pomdpx")
    pomdp_write.write(m, tmp_path / "m.pomdp")
    assert_same_flat(m, pomdpx_read.read(tmp_path / "m.pomdpx"))
    assert_same_flat(m, pomdp_read.read(tmp_path / "m.pomdp"))


@needs_appl
def test_multi_variable_model_solves_as_appl(tmp_path):
    from momdp_gen import sarsop
    from momdp_gen.external.appl import parse_output
    out = subprocess.run([real_pomdpsol(), str(MULTI), "--precision", "0.01", "-o", "a.policy"],
                         capture_output=True, text=True, cwd=tmp_path)
    assert out.returncode == 0, out.stdout[-400:]
    appl_lb = parse_output(out.stdout).lower
    r = sarsop.solve(pomdpx_read.read(MULTI), 0.01, timeout=60)
    assert r.lower <= appl_lb + 0.01 + 1e-6 and r.upper >= appl_lb - 1e-6
    assert abs(r.lower - appl_lb) < 0.02


@pytest.mark.parametrize("old, new, message", [
    ("tiger-left", "left:x", "the state name 'left:x' cannot be written in a .pomdp"),
    ("listen", "#listen", "the action name '#listen' cannot be written in a .pomdp")])
def test_names_a_pomdp_cannot_hold_are_refused_not_changed(tmp_path, old, new, message):
    """A POMDPX may name a value `left:x` or `#listen`; a .pomdp would read them back as two
    fields or a comment. convert refuses in one line, naming the output, and writes nothing."""
    from click.testing import CliRunner

    from momdp_gen.cli.gen import main as gen
    from tests.helpers import MODELS
    src = (MODELS / "tiger_start_off.pomdp").read_text()
    base = tmp_path / "t.pomdpx"
    assert CliRunner().invoke(gen, ["convert", str(MODELS / "tiger_start_off.pomdp"), "-o", str(base)]).exit_code == 0
    assert old in src
    bad = tmp_path / "bad.pomdpx"
    bad.write_text(base.read_text().replace(old, new))
    out = tmp_path / "out.pomdp"
    r = CliRunner().invoke(gen, ["convert", str(bad), "-o", str(out)])
    assert r.exit_code == 2 and r.stderr.startswith(f"error: {out}: {message}"), r.stderr
    assert not out.exists()
