"""The field's files as APPL and pomdp-solve read them (issue 11): format by content,
sums with each format's tolerance, discount 1, conversions that keep the model."""
import shutil
import signal
import subprocess
import warnings

import numpy as np
import pytest
from click.testing import CliRunner

from momdp_gen.cli.gen import main as gen
from momdp_gen.errors import MomdpError, SolverError
from momdp_gen.formats import sniff
from momdp_gen.formats.cassandra import write as pomdp_write
from momdp_gen.formats.pomdpx import write as pomdpx_write
from momdp_gen.formats.sums import SumWarning
from momdp_gen.load import load_model

from .test_readers import assert_same_flat
from tests.helpers import APPL_MODELS, BROKEN, MODELS, SHARED, needs_appl, real_pomdpsol

CORPUS = SHARED / "corpus" / "pomdp-solve"
FILES = sorted(CORPUS.glob("*.POMDP"))
REFUSED = {"ejs4", "ejs5", "ejs6", "ejs7"}  # `values: rewards`: every reader refuses them
READABLE = [f for f in FILES if f.stem not in REFUSED]


def quiet_load(path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SumWarning)
        return load_model(path)


def appl_reads(path) -> bool:
    """APPL reads every corpus file with a discount below 1 and a valid grammar."""
    return path.stem not in REFUSED and sniff.peek_discount(path) < 1


@pytest.mark.shared
@pytest.mark.parametrize("path", FILES, ids=lambda p: p.name)
def test_validate_takes_the_corpus_under_its_own_name(path):
    r = CliRunner().invoke(gen, ["validate", str(path)])
    if path.stem in REFUSED:
        assert r.exit_code == 2
        assert r.output.startswith(f"error: {path}:3: values must be 'reward' or 'cost', not 'rewards'")
        assert r.output.count("\n") == 1
    else:
        assert r.exit_code == 0, r.output
        assert f"{path}: valid" in r.output


@pytest.mark.shared
def test_sums_within_tolerance_warn_and_stay_as_written():
    with pytest.warns(SumWarning, match=r"aloha-10max.POMDP:\d+: T: 192 rows sum to 1 only within 1e-05"):
        m = load_model(CORPUS / "aloha-10max.POMDP")
    t = m.transitions[m.action_names.index("a1")]
    row = t.p[t.y == m.y_names.index("s3")]
    assert row.sum() == pytest.approx(0.999996, abs=1e-9)  # not renormalised


@pytest.mark.shared
@pytest.mark.parametrize("name", ["x", "tiger.TXT", "tiger.xml", "tiger.POMDP", "tiger.dat"])
@pytest.mark.parametrize("bom, crlf", [(False, False), (True, False), (False, True), (True, True)])
def test_format_by_content_with_bom_and_crlf(tmp_path, name, bom, crlf):
    for src in (APPL_MODELS / "Tiger.pomdp", APPL_MODELS / "Tiger.pomdpx"):
        data = src.read_bytes()
        if crlf:
            data = data.replace(b"\r\n", b"\n").replace(b"\n", b"\r\n")
        if bom:
            data = b"\xef\xbb\xbf" + data
        f = tmp_path / name
        f.write_bytes(data)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            m = load_model(f)
        assert_same_flat(m, load_model(APPL_MODELS / "Tiger.pomdpx"))


@pytest.mark.shared
def test_pomdpx_without_declaration_warns_that_appl_would_misread_it(tmp_path):
    text = (APPL_MODELS / "Tiger.pomdpx").read_text()
    f = tmp_path / "t.pomdpx"
    f.write_text("\n\n" + text)  # the declaration on line 3: APPL reads it as Cassandra
    with pytest.warns(UserWarning, match="would read this file as a Cassandra .pomdp"):
        m = load_model(f)
    assert_same_flat(m, load_model(APPL_MODELS / "Tiger.pomdpx"))
    assert not sniff.appl_reads_as_is(f) and sniff.appl_reads_as_is(APPL_MODELS / "Tiger.pomdpx")


def test_unknown_format_is_one_line_naming_the_file(tmp_path):
    f = tmp_path / "notes.pomdp"
    f.write_text("hello\n")
    r = CliRunner().invoke(gen, ["info", str(f)])
    assert r.exit_code == 2 and r.output.startswith(f"error: {f}: unknown model format")
    assert r.output.count("\n") == 1


@pytest.mark.shared
def test_discount_one_passes_validate_info_and_convert(tmp_path):
    for path in (CORPUS / "concert.POMDP", MODELS / "discount_one.pomdpx", MODELS / "discount_one.pomdp"):
        r = CliRunner().invoke(gen, ["validate", str(path)])
        assert r.exit_code == 0 and "valid" in r.output and "discount 1" in r.output
        r = CliRunner().invoke(gen, ["info", str(path)])
        assert r.exit_code == 0 and "discount: 1" in r.output
        out = tmp_path / (path.stem + ".pomdpx")
        r = CliRunner().invoke(gen, ["convert", str(path), "-o", str(out)])
        assert r.exit_code == 0, r.output
        assert load_model(out).discount == 1


@pytest.mark.shared
def test_both_solvers_refuse_discount_one_before_any_work(tmp_path):
    path = CORPUS / "concert.POMDP"
    r = CliRunner().invoke(gen, ["solve", str(path), "--solver", "native", "-o", str(tmp_path / "p.policy")])
    assert r.exit_code == 2 and "discount 1: the embedded SARSOP solver needs a discount below 1" in r.output
    assert not (tmp_path / "p.policy").exists()
    from momdp_gen.external import appl

    # the adapter refuses before it starts the binary: a missing one would fail otherwise
    with pytest.raises(SolverError, match=r"concert.POMDP: discount 1: APPL's pomdpsol needs a discount below 1"):
        appl.solve(str(tmp_path / "no-such-pomdpsol"), path, tmp_path / "a.policy")
    with pytest.raises(SolverError, match="discount 1"):
        appl.solve(str(tmp_path / "no-such-pomdpsol"), MODELS / "discount_one.pomdpx", tmp_path / "a.policy")
    assert not (tmp_path / "a.policy").exists()


@pytest.mark.shared
@pytest.mark.parametrize("path", READABLE, ids=lambda p: p.name)
def test_round_trip_pomdp_pomdpx_pomdp_keeps_the_model(tmp_path, path):
    """Every number as read, except a start vector off 1 by more than POMDPX's 1e-6,
    which is written divided by its sum (with a warning), and a number of exactly 1e-6,
    written one unit in the last place further from 0 (APPL's POMDPX reader drops 1e-6)."""
    m = quiet_load(path)
    start_sum = m.initial.sum()
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        pomdpx_write.write(m, tmp_path / "a.pomdpx")
    assert any("start belief sums to" in str(x.message) for x in w) == (abs(start_sum - 1) > 1e-6)
    mx = quiet_load(tmp_path / "a.pomdpx")
    pomdp_write.write(mx, tmp_path / "b.pomdp")
    mp = quiet_load(tmp_path / "b.pomdp")
    if abs(start_sum - 1) > 1e-6:
        m.initial = m.initial / start_sum
    for other in (mx, mp):
        assert other.discount == m.discount
        for t, u in zip(m.transitions, other.transitions):  # rows exactly as read
            assert np.array_equal(t.y, u.y) and np.array_equal(t.y2, u.y2)
            assert np.array_equal(pomdpx_write.appl_kept(t.p), u.p)
        assert np.array_equal(pomdpx_write.appl_kept(m.obs), other.obs)
        assert np.allclose(m.reward, other.reward, rtol=0, atol=1e-12)
        assert np.array_equal(m.initial, other.initial)
        assert other.action_names == m.action_names and other.y_names == m.y_names


def first_row(path, cwd):
    """APPL's initial bounds: the first row of its table (the run is stopped there)."""
    from momdp_gen.external.appl import ApplRun, parse_line
    proc = subprocess.Popen([real_pomdpsol(), str(path), "-o", "out.policy"], cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, errors="replace")
    run = ApplRun()
    try:
        for line in proc.stdout:
            if parse_line(run, line.rstrip("\n")):
                break
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert run.rows, "\n".join(run.lines[-10:])
    return run.rows[0], run.lines


@pytest.mark.shared
@needs_appl
@pytest.mark.parametrize("path", [f for f in READABLE if appl_reads(f)], ids=lambda p: p.name)
def test_appl_reads_the_pomdpx_conversion_with_the_same_initial_bounds(tmp_path, path):
    shutil.copy(path, tmp_path / "orig.pomdp")
    r = CliRunner().invoke(gen, ["convert", str(path), "-o", str(tmp_path / "conv.pomdpx")])
    assert r.exit_code == 0, r.output
    a, _ = first_row(tmp_path / "orig.pomdp", tmp_path)
    b, lines = first_row(tmp_path / "conv.pomdpx", tmp_path)
    assert not any("rror" in ln for ln in lines)
    for u, v in ((a.lower, b.lower), (a.upper, b.upper)):
        assert abs(u - v) <= 2e-5 * max(abs(u), 1e-9), (a, b)


def test_negative_probability_refused_in_both_formats():
    for name, line in (("negative_row.pomdp", 16), ("negative_prob.pomdpx", None)):
        with pytest.raises(MomdpError, match="negative") as err:
            load_model(BROKEN / name)
        if line:
            assert f"{name}:{line}:" in str(err.value)


START_OFF = MODELS / "tiger_start_off.pomdp"  # start 0.5 0.500008: Cassandra takes it, POMDPX not


def test_convert_says_when_it_normalises_a_start_vector(tmp_path):
    with pytest.warns(SumWarning, match=r"tiger_start_off.pomdp:9: start: a row sums to 1 only within 1e-05"):
        m = load_model(START_OFF)
    r = CliRunner().invoke(gen, ["convert", str(START_OFF), "-o", str(tmp_path / "t.pomdpx")])
    assert r.exit_code == 0
    assert "the start belief sums to 1.000008" in r.output and "written divided by its sum" in r.output
    m2 = load_model(tmp_path / "t.pomdpx")
    assert np.allclose(m2.initial, m.initial / m.initial.sum(), rtol=0, atol=1e-15)
    assert abs(m2.initial.sum() - 1) < 1e-12


@needs_appl
def test_appl_bounds_of_a_normalised_start_within_2e5(tmp_path):
    test_appl_reads_the_pomdpx_conversion_with_the_same_initial_bounds(tmp_path, START_OFF)


def tiger_with_next_state_reward(tmp_path, parents, entries):
    """Tiger.pomdpx plus a second reward variable over current-slice parents."""
    text = (APPL_MODELS / "Tiger.pomdpx").read_text()
    text = text.replace('<RewardVar vname="reward_agent"/>',
                        '<RewardVar vname="reward_agent"/>\n<RewardVar vname="moved"/>')
    func = (f"<Func><Var>moved</Var><Parent>{parents}</Parent><Parameter type=\"TBL\">"
            + "".join(f"<Entry><Instance>{i}</Instance><ValueTable>{v}</ValueTable></Entry>" for i, v in entries)
            + "</Parameter></Func>\n</RewardFunction>")
    f = tmp_path / "t.pomdpx"
    f.write_text(text.replace("</RewardFunction>", func))
    return f


@pytest.mark.shared
def test_pomdpx_reward_on_the_next_state_is_its_expectation(tmp_path):
    """R(s, a, s') = 8 when the tiger moves, -2 when it stays at the right: after
    listening (identity) it never moves; after opening (uniform) it moves half the time."""
    f = tiger_with_next_state_reward(tmp_path, "action_agent state_0 state_1", [
        ("* tiger-left tiger-right", 8), ("* tiger-right tiger-left", 8), ("* tiger-right tiger-right", -2)])
    m = load_model(f)
    base = load_model(APPL_MODELS / "Tiger.pomdpx")
    extra = m.reward - base.reward  # (a, x, y)
    li, ol = m.action_names.index("listen"), m.action_names.index("open-left")
    assert extra[li, 0].tolist() == [0, -2]
    assert extra[ol, 0].tolist() == [4, 0.5 * 8 + 0.5 * -2]
    # only the next state as a parent, too
    g = tiger_with_next_state_reward(tmp_path, "state_1", [("tiger-right", 3)])
    assert (load_model(g).reward - base.reward)[ol, 0].tolist() == [1.5, 1.5]


@pytest.mark.shared
@needs_appl
def test_appl_reads_next_state_rewards_as_we_do(tmp_path):
    """The same initial bounds from APPL on R(s, a, s') and on our expected R(s, a)."""
    f = tiger_with_next_state_reward(tmp_path, "action_agent state_0 state_1", [
        ("* tiger-left tiger-right", 8), ("* tiger-right tiger-left", 8), ("* tiger-right tiger-right", -2)])
    pomdpx_write.write(load_model(f), tmp_path / "expected.pomdpx")
    a, _ = first_row(f, tmp_path)
    b, _ = first_row(tmp_path / "expected.pomdpx", tmp_path)
    assert abs(a.lower - b.lower) <= 1e-5 * abs(a.lower) and abs(a.upper - b.upper) <= 1e-5 * abs(a.upper)


def test_next_state_reward_over_observed_and_hidden_variables(tmp_path):
    """multi.pomdpx (two observed, two hidden, two action variables) with a reward over
    act1, pos_0, pos_1 and h1_1: the expectation, computed here from the joint transitions."""
    text = (MODELS / "multi.pomdpx").read_text()
    func = ('<Func><Var>r3</Var><Parent>act1 pos_0 pos_1 h1_1</Parent><Parameter type="TBL">'
            '<Entry><Instance>go p0 p1 b</Instance><ValueTable>7</ValueTable></Entry>'
            '<Entry><Instance>* * p0 a</Instance><ValueTable>-3</ValueTable></Entry></Parameter></Func>')
    f = tmp_path / "m.pomdpx"
    f.write_text(text.replace('<RewardVar vname="r2"/>', '<RewardVar vname="r2"/><RewardVar vname="r3"/>')
                 .replace("</RewardFunction>", func + "</RewardFunction>"))
    m, base = load_model(f), load_model(MODELS / "multi.pomdpx")
    want = np.zeros_like(m.reward)
    for a, t in enumerate(m.transitions):
        act1, pos, pos2, h1 = a // 2, t.x // 2, t.x2 // 2, t.y2 // 2  # last declared varies fastest
        r = np.where((act1 == 0) & (pos == 0) & (pos2 == 1) & (h1 == 1), 7.0, 0.0)
        r = np.where((pos2 == 0) & (h1 == 0), -3.0, r)
        np.add.at(want[a], (t.x, t.y), t.p * r)
    assert np.allclose(m.reward - base.reward, want) and np.abs(want).sum() > 0
