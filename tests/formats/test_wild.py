"""Constructs of files from the wild, on small files of our own: Cassandra's `reset`,
`start:` numbers, and .pomdp exports that stay at their non-zeros."""
import re
import subprocess

import numpy as np
import pytest

from momdp_gen.formats.cassandra import read as pomdp_read, write as pomdp_write
from momdp_gen.formats.pomdpx import read as pomdpx_read, write as pomdpx_write
from momdp_gen.model import Model, SparseObs, Transition, Var

from tests.helpers import MODELS, needs_appl, real_pomdpsol

RESET = """\
discount: 0.9
values: reward
states: s0 s1 s2 s3 s4
actions: go stay
observations: near far
start include: s0 s1
T: stay identity
T: go : s0 : s1 1
T: go : s1 : s2 1
T: go : s2 reset
T: go : s3 : s3 1
T: go : s4 : s4 1
T: stay : s1 reset
T: stay : s2 reset
T: stay : s0 reset
T: stay : s0 : s0 1
T: stay : s0 : s1 0
O: * : * : near 0.25
O: * : * : far 0.75
R: go : s2 : * : * 5
"""


def test_reset_draws_the_next_state_from_the_start(tmp_path):
    """`T: a : s reset` is the start distribution as the row, as APPL's and pomdp-solve's
    parsers enter it (a wildcard state too); a later statement still writes over it."""
    f = tmp_path / "r.pomdp"
    f.write_text(RESET)
    m = pomdp_read.read(f)
    rows = {a: np.zeros((5, 5)) for a in range(2)}
    for a, t in enumerate(m.transitions):
        rows[a][t.y, t.y2] = t.p
    assert np.array_equal(rows[0], [[0, 1, 0, 0, 0], [0, 0, 1, 0, 0], [0.5, 0.5, 0, 0, 0], [0, 0, 0, 1, 0],
                                    [0, 0, 0, 0, 1]])
    assert np.array_equal(rows[1], [[1, 0, 0, 0, 0], [0.5, 0.5, 0, 0, 0], [0.5, 0.5, 0, 0, 0], [0, 0, 0, 1, 0],
                                    [0, 0, 0, 0, 1]])


def test_reset_kept_in_pomdp_and_expanded_in_pomdpx(tmp_path):
    f = tmp_path / "r.pomdp"
    f.write_text(RESET)
    m = pomdp_read.read(f)
    text = pomdp_write.to_text(m)
    assert "T: go : s2 reset" in text and "T: stay : s1 reset" in text and "T: stay : s2 reset" in text
    # identity first, so that the reset rows (and the others) are written over it
    assert text.index("T: stay identity") < text.index("T: stay : s1 reset")
    again = tmp_path / "again.pomdp"
    again.write_text(text)
    for t, u in zip(m.transitions, pomdp_read.read(again).transitions):
        assert np.array_equal(t.y, u.y) and np.array_equal(t.y2, u.y2) and np.array_equal(t.p, u.p)
    assert pomdp_write.to_text(pomdp_read.read(again)).split("\n", 1)[1] == text.split("\n", 1)[1]
    pomdpx_write.write(m, tmp_path / "r.pomdpx")
    assert "reset" not in (tmp_path / "r.pomdpx").read_text()
    back = pomdpx_read.read(tmp_path / "r.pomdpx")
    for t, u in zip(m.transitions, back.transitions):
        assert np.array_equal(t.y, u.y) and np.array_equal(t.y2, u.y2) and np.array_equal(t.p, u.p)


def test_start_numbers_are_probabilities(tmp_path):
    """`start: s1` names a state (`start: 0` is refused: tests/broken/start_index.pomdp)."""
    f = tmp_path / "s.pomdp"
    f.write_text(RESET.replace("start include: s0 s1", "start: s1"))
    assert np.array_equal(pomdp_read.read(f).initial.ravel(), [0, 1, 0, 0, 0])


def _rocks(n_x=300, n_y=8, n_o=2):
    """A MOMDP shaped as RockSample: actions move x (a ring) or check (x, y stay), the
    observation is y's last bit, noisy under the check, and a reward at one place."""
    xs, ys = np.meshgrid(np.arange(n_x), np.arange(n_y), indexing="ij")
    xs, ys = xs.ravel(), ys.ravel()
    move = Transition.from_arrays(xs, ys, (xs + 1) % n_x, ys, np.ones(len(xs)), n_y, n_x)
    check = Transition.from_arrays(xs, ys, xs, ys, np.ones(len(xs)), n_y, n_x)
    obs = np.zeros((3, n_x, n_y, n_o))
    obs[0, :, :, 0] = obs[2, :, :, 0] = 1
    bit = np.arange(n_y) % 2
    obs[1, :, :, 0] = np.where(bit == 0, 0.8, 0.3)[None, :]
    obs[1, :, :, 1] = 1 - obs[1, :, :, 0]
    reward = np.zeros((3, n_x, n_y))
    reward[0, 7, :] = 10
    reward[1] = -1
    init = np.zeros((n_x, n_y))
    init[0] = 1 / n_y
    return Model(x_vars=(Var("x", tuple(f"p{i}" for i in range(n_x))),),
                 y_vars=(Var("rock", tuple(f"r{i}" for i in range(n_y))),),
                 action_vars=(Var("action", ("move", "check", "wait")),), obs_vars=(Var("obs", ("o0", "o1")),),
                 discount=0.95, initial=init, transitions=[move, check, check], reward=reward, obs=obs, name="rocks")


def test_pomdp_export_is_sparse_and_exact(tmp_path):
    m = _rocks()
    f = tmp_path / "rocks.pomdp"
    pomdp_write.write(m, f)
    text = f.read_text()
    lines = text.splitlines()
    S = m.n_states
    # beyond 256 states, actions, states and observations by number, no blanks around ':'
    assert "T:1 identity" in lines and "T:2 identity" in lines  # check, wait
    assert sum(line.startswith("T:0:") for line in lines) == S  # one entry per row, none for the identities
    assert "start include: " + " ".join(str(i) for i in range(8)) in lines
    # the row every action but check shares is written once, check's row over it
    assert sum(line.startswith("O:*:") for line in lines) == S
    assert sum(line.startswith("O:1:") for line in lines) == 2 * S
    assert "R:1:*:*:* -1" in lines and sum(line.startswith("R:") for line in lines) == 1 + 8
    assert not any(" : " in line for line in lines)
    back = pomdp_read.read(f)
    assert isinstance(back.obs, SparseObs)  # 3 x 2400 x 600 cells dense: kept at its 12,000 non-zeros
    assert back.obs.nnz == 4 * S
    dense = back.obs.dense()
    for a in range(3):
        for x2 in (0, 7, 299):
            block = dense[a, 0, x2 * 8:(x2 + 1) * 8, x2 * 2:(x2 + 1) * 2]
            assert np.array_equal(block, m.obs[a, x2])
    assert np.array_equal(back.reward.ravel(), m.reward.ravel())
    assert np.array_equal(back.initial.ravel(), m.initial.ravel())
    for t, u in zip(m.transitions, back.transitions):
        assert np.array_equal(t.x * 8 + t.y, u.y) and np.array_equal(t.x2 * 8 + t.y2, u.y2)
    back.check()
    # and the same numbers again, from the table at its non-zeros
    assert pomdp_write.to_text(back).split("\n", 1)[1] == text.split("\n", 1)[1]


def test_sparse_read_within_a_small_cap(tmp_path, monkeypatch):
    """The caps count non-zeros: under a cap that the dense observation table (35 MB) would
    pass, the export reads; POMDPX written from it keeps the non-zeros too."""
    f = tmp_path / "rocks.pomdp"
    pomdp_write.write(_rocks(), f)
    monkeypatch.setenv("MOMDP_MAX_STATES", "20000")  # a memory cap of 20 MB
    back = pomdp_read.read(f)
    pomdpx_write.write(back, tmp_path / "rocks.pomdpx")
    assert (tmp_path / "rocks.pomdpx").stat().st_size < 4_300_000  # dense, 4.3M numbers: 8.6 MB
    monkeypatch.delenv("MOMDP_MAX_STATES")
    again = pomdpx_read.read(tmp_path / "rocks.pomdpx")
    assert np.array_equal(np.asarray(again.obs).reshape(-1)[back.obs.key], back.obs.p)


def test_pomdpx_names_and_elements_as_appl_takes_them(tmp_path):
    """A RewardVar (or ObsVar) named with a space, `<Var>` naming it whole (blanks condensed,
    as APPL's XML parser gives the text), and a section's functions written as `<CondProb>`
    or `<Func>`, either one, the section saying which it is: all read as APPL reads them."""
    f = tmp_path / "r.pomdp"
    f.write_text(RESET)
    m = pomdp_read.read(f)
    pomdpx_write.write(m, tmp_path / "r.pomdpx")
    text = (tmp_path / "r.pomdpx").read_text()
    loose = (text.replace('<RewardVar vname="reward"/>', '<RewardVar vname="reward rover"/>')
             .replace("<Var>reward</Var>", "<Var>\n  reward \t rover </Var>")
             .replace('<ObsVar vname="obs">', '<ObsVar vname="what is seen">').replace("<Var>obs</Var>", "<Var>what is seen</Var>")
             )
    i, j = loose.index("<StateTransitionFunction>"), loose.index("</StateTransitionFunction>")
    k = loose.index("<RewardFunction>")
    loose = (loose[:i] + loose[i:j].replace("CondProb>", "Func>") + loose[j:k]
             + loose[k:].replace("Func>", "CondProb>"))
    assert "<Func>" in loose and "<CondProb>\n      <Var>\n  reward" in loose
    (tmp_path / "loose.pomdpx").write_text(loose)
    got = pomdpx_read.read(tmp_path / "loose.pomdpx")
    assert got.reward_names == ("reward rover",) and got.obs_vars[0].name == "what is seen"
    assert np.array_equal(got.reward, m.reward) and np.array_equal(got.obs, m.obs)
    for t, u in zip(m.transitions, got.transitions):
        assert np.array_equal(t.y2, u.y2) and np.array_equal(t.p, u.p)
    pomdpx_write.write(got, tmp_path / "again.pomdpx")  # and written so that it reads back the same
    assert pomdpx_read.read(tmp_path / "again.pomdpx").reward_names == ("reward rover",)


def test_pomdpx_keeps_what_appl_drops(tmp_path):
    """APPL's POMDPX reader drops every entry of magnitude up to 1e-6, its Cassandra reader
    only those below 1e-10: 0.000001 is written one unit in the last place above (APPL then
    reads the model of the .pomdp); a smaller number is written as read, with a warning."""
    m = pomdp_read.read(MODELS / "tiny_entries.pomdp")
    text = pomdpx_write.to_bytes(m).decode("latin-1")
    assert "1.0000000000000002e-06" in text and "1e-06" not in text
    (tmp_path / "t.pomdpx").write_text(text)
    got = pomdpx_read.read(tmp_path / "t.pomdpx")
    assert np.allclose(got.obs, m.obs, rtol=0, atol=1e-21) and got.obs[0, 0, 0, 1] > 1e-6
    smaller = (MODELS / "tiny_entries.pomdp").read_text().replace("0.000001", "0.0000005").replace("0.999999", "0.9999995")
    (tmp_path / "s.pomdp").write_text(smaller)
    with pytest.warns(UserWarning, match="2 numbers of magnitude below 1e-06: APPL's POMDPX reader drops them"):
        text = pomdpx_write.to_bytes(pomdp_read.read(tmp_path / "s.pomdp")).decode("latin-1")
    assert "5e-07" in text


@needs_appl
def test_appl_reads_the_converted_model_as_the_original(tmp_path):
    """pomdpsol's first row (its initial bounds) on the .pomdp and on its POMDPX conversion."""
    pomdpx_write.write(pomdp_read.read(MODELS / "tiny_entries.pomdp"), tmp_path / "t.pomdpx")
    rows = []
    for f in (MODELS / "tiny_entries.pomdp", tmp_path / "t.pomdpx"):
        r = subprocess.run([real_pomdpsol(), "--timeout", "0.5", str(f), "-o", str(tmp_path / "o.policy")],
                           capture_output=True, text=True, cwd=tmp_path)
        assert "sum up to" not in r.stderr
        rows.append(next(ln.split()[3:5] for ln in r.stdout.splitlines() if re.match(r"\s*[\d.]+\s+0\s+\d+\s", ln)))
    assert rows[0] == rows[1]


def test_for_despot_observes_x(tmp_path):
    """`--for despot`: an <ObsVar> reporting the next x, for planners that ignore fullyObs;
    the model is otherwise the same, and APPL's bounds on it are the same."""
    from click.testing import CliRunner

    from momdp_gen.cli.gen import main as gen
    r = CliRunner().invoke(gen, ["generate", "--variant", "compliance", "--for", "despot", "-o", str(tmp_path / "d.pomdpx")])
    assert r.exit_code == 0, r.output
    CliRunner().invoke(gen, ["generate", "--variant", "compliance", "-o", str(tmp_path / "p.pomdpx")])
    text = (tmp_path / "d.pomdpx").read_text()
    assert '<ObsVar vname="x_seen">' in text and "<Var>x_seen</Var>" in text
    d, p = pomdpx_read.read(tmp_path / "d.pomdpx"), pomdpx_read.read(tmp_path / "p.pomdpx")
    assert p.obs is None and d.obs_vars[0].values == tuple(p.x_names)
    seen = np.argmax(d.obs, axis=3)  # (a, x', y'): the one observation, which is x'
    assert np.array_equal(seen, np.broadcast_to(np.arange(d.n_x)[None, :, None], seen.shape))
    assert np.all(d.obs.max(axis=3) == 1) and np.array_equal(d.reward, p.reward)
    for t, u in zip(d.transitions, p.transitions):
        assert np.array_equal(t.p, u.p) and np.array_equal(t.x2, u.x2) and np.array_equal(t.y2, u.y2)
    assert pomdpx_write.to_bytes(d, observe_x=True).count(b"<ObsVar") == 1  # not a second time
    if real_pomdpsol():
        rows = []
        for f in ("d", "p"):
            r = subprocess.run([real_pomdpsol(), str(tmp_path / f"{f}.pomdpx"), "-o", str(tmp_path / f"{f}.policy")],
                               capture_output=True, text=True, cwd=tmp_path)
            rows.append([ln.split()[1:6] for ln in r.stdout.splitlines() if re.match(r"\s*[\d.]+\s+\d+\s+\d+\s", ln)])
        assert rows[0] == rows[1] and rows[0]  # trials, backups and bounds, row by row


def test_pomdpx_conversion_keeps_the_files_own_sections(tmp_path):
    """POMDPX -> POMDPX writes the file's observation and reward sections back as they were
    (their wildcards, and two reward variables, no table of ours holds), while the model's
    arrays are still the ones they gave; a changed model is written from its arrays."""
    f = tmp_path / "r.pomdp"
    f.write_text(RESET)
    pomdpx_write.write(pomdp_read.read(f), tmp_path / "r.pomdpx")
    text = (tmp_path / "r.pomdpx").read_text()
    own = ('<RewardFunction>\n    <Func>\n      <Var>cost</Var>\n      <Parent>action</Parent>\n'
           '      <Parameter type="TBL">\n        <Entry>\n          <Instance>*</Instance>\n'
           '          <ValueTable>-1</ValueTable>\n        </Entry>\n      </Parameter>\n    </Func>\n    <Func>')
    text = text.replace('<RewardVar vname="reward"/>', '<RewardVar vname="reward"/>\n    <RewardVar vname="cost"/>')
    text = text.replace("<RewardFunction>\n    <Func>", own)
    (tmp_path / "own.pomdpx").write_text(text)
    m = pomdpx_read.read(tmp_path / "own.pomdpx")
    assert m.reward_names == ("reward", "cost") and m.reward[0, 0, 2] == 4
    out = pomdpx_write.to_bytes(m).decode("latin-1")
    assert own in out and "<Instance>* * -</Instance>" in out and '<RewardVar vname="cost"/>' in out
    (tmp_path / "again.pomdpx").write_text(out)
    again = pomdpx_read.read(tmp_path / "again.pomdpx")
    assert np.array_equal(again.reward, m.reward) and np.array_equal(again.obs, m.obs)
    m.reward = m.reward * 2  # no longer what the sections say
    (tmp_path / "c.pomdpx").write_bytes(pomdpx_write.to_bytes(m))
    assert own not in (tmp_path / "c.pomdpx").read_text()
    assert np.array_equal(pomdpx_read.read(tmp_path / "c.pomdpx").reward, m.reward)
