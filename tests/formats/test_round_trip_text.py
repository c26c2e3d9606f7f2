"""Issue 24: a name, a number or a character that a writer takes must mean the same on
the next read. For random models whose names use every character class a file could hold
(spaces, separators, comment marks, XML's specials, Unicode, invisible characters), each
writer either refuses in one line and writes nothing, or writes a file that reads back as
the same model (a .pomdp's file is then a fixed point: read and written, the same bytes)."""
from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings, strategies as st

from momdp_gen.errors import MomdpError
from momdp_gen.formats import read_model, write_model
from momdp_gen.model import Model, Transition, Var

from tests.formats.test_readers import assert_same_flat
from tests.helpers import MODELS

ODD = list("aZ09_-.:#*%<>&\"'/\\|=+@;,()[]{}") + [" ", "\t", "\n", "\r", "\x00", "\x0b", "ß", "é", "中",
                                                    "\u200b", "\ufeff", "\U0001f600", "\u00a0", "\x85"]
# mostly names that some format takes (so that most examples are written, and read back),
# and some with anything at all
SAFE = st.from_regex(r"[A-Za-z][A-Za-z0-9_-]{0,3}", fullmatch=True)
NAME = st.one_of(SAFE,
                 st.text(st.sampled_from([c for c in ODD if not c.isspace() and c.isprintable()]), min_size=1,
                         max_size=4),
                 st.text(st.sampled_from(ODD), max_size=5))
# numbers a file may carry: tiny, subnormal, huge, thirds, negative zero
NUMBER = st.sampled_from([0.0, -0.0, 1.0, -1.0, 1 / 3, 0.1, 1e-300, 5e-324, 2.5e-310, 1e300, -7.25, 123456789.125])


def values(draw, k, names):
    return tuple(draw(st.lists(names, min_size=k, max_size=k, unique=True)))


@st.composite
def models(draw):
    nx, ny, na, no = (draw(st.integers(1, 3)) for _ in range(4))
    names = draw(st.sampled_from([SAFE, SAFE, NAME]))  # a third of the models with odd names
    x, y, a, o = (Var(v, values(draw, n, names))
                  for v, n in zip(draw(st.lists(names, min_size=4, max_size=4, unique=True)), (nx, ny, na, no)))
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 32 - 1)))

    def dist(n):
        w = rng.integers(0, 4, n).astype(float)
        w[rng.integers(n)] += 1.0
        return w / w.sum()
    trans = []
    for _ in range(na):
        cols = {k: [] for k in ("x", "y", "x2", "y2", "p")}
        for s in range(nx * ny):
            p = dist(nx * ny)
            for s2 in np.flatnonzero(p):
                for k, v in zip(cols, (s // ny, s % ny, s2 // ny, s2 % ny, p[s2])):
                    cols[k].append(v)
        trans.append(Transition.from_arrays(*cols.values(), n_y=ny, n_x=nx))
    obs = np.stack([[[dist(no) for _ in range(ny)] for _ in range(nx)] for _ in range(na)])
    reward = np.array([draw(NUMBER) for _ in range(na * nx * ny)]).reshape(na, nx, ny)
    initial = np.outer(dist(nx), dist(ny)) if draw(st.booleans()) else dist(nx * ny).reshape(nx, ny)
    return Model(x_vars=(x,) if draw(st.booleans()) or nx > 1 else (), y_vars=(y,), action_vars=(a,),
                 obs_vars=(o,), discount=draw(st.sampled_from([0.95, 0.5, 1 / 3, 0.0])), initial=initial,
                 transitions=trans, reward=reward, obs=obs, name="odd")


def same_meaning(a: Model, b: Model) -> None:
    """The same discount, start, rewards, observations and transitions. A POMDPX holds
    the joint transition as P(x'|..) times P(y'|x',..), and the start as a product of
    marginals: read back, a probability may differ in its last bit, never more."""
    assert a.discount == b.discount
    close = {"rtol": 1e-12, "atol": 1e-300}
    assert np.allclose(a.initial, b.initial, **close) and np.allclose(a.obs, b.obs, **close)
    assert np.array_equal(a.reward, b.reward)
    for s, t in zip(a.transitions, b.transitions, strict=True):
        assert all(np.array_equal(getattr(s, k), getattr(t, k)) for k in ("x", "y", "x2", "y2"))
        assert np.allclose(s.p, t.p, **close)


def names_kept(m: Model, back: Model, fmt: str) -> None:
    """A POMDPX keeps every variable and its values; a .pomdp is flat: its states and
    observations carry the joint names of x with y, and of x with o."""
    from momdp_gen.formats.cassandra.write import flat_obs_names, flat_state_names
    if fmt == "pomdpx":
        assert [v.name for v in back.x_vars + back.y_vars] == [v.name for v in m.x_vars + m.y_vars]
        assert (back.x_names if back.x_vars else None, back.y_names) == (m.x_names if m.x_vars else None, m.y_names)
        assert back.obs_names == m.obs_names
    else:
        assert flat_state_names(back) == flat_state_names(m) and flat_obs_names(back) == flat_obs_names(m)
    assert back.action_names == m.action_names


@pytest.mark.parametrize("fmt", ["pomdpx", "pomdp"])
@settings(max_examples=int(os.environ.get("ROUND_TRIP_EXAMPLES", 150)), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(m=models())
def test_a_written_name_or_number_reads_back_as_written_or_is_refused(tmp_path_factory, fmt, m):
    folder = tmp_path_factory.mktemp(fmt)
    path = folder / f"m.{fmt}"
    try:
        write_model(m, path, fmt)
    except MomdpError as err:
        event("refused")
        if os.environ.get("ROUND_TRIP_SHOW"):
            print(err)
        assert "\n" not in str(err) and str(path) in str(err), str(err)
        assert list(folder.iterdir()) == [], "a refused write leaves nothing behind"
        return
    event("written")
    back = read_model(path)
    names_kept(m, back, fmt)
    if fmt == "pomdpx":
        same_meaning(m, back)
    else:
        assert_same_flat(m, back)  # the flat view: states x__y, observations x__o
    # a model read back may write another form (its factors), with the same meaning; a
    # .pomdp, flat, is then a fixed point (a file's name is its model's: the same name in
    # other folders)
    again, third = folder / "a" / path.name, folder / "b" / path.name
    again.parent.mkdir(), third.parent.mkdir()
    write_model(back, again, fmt)
    back2 = read_model(again)
    same_meaning(back, back2)
    names_kept(back, back2, fmt)
    write_model(back2, third, fmt)
    if fmt == "pomdp":
        assert third.read_bytes() == again.read_bytes(), "a model read back writes the file it came from"


@pytest.mark.filterwarnings("ignore::momdp_gen.formats.sums.SumWarning")  # that Tiger's start is off 1 by 8e-6
@pytest.mark.parametrize("name", ['a"<&b', "evil\ndiscount: 0.1\n#", "ctl\x01x", "名前 ünï"])
def test_a_model_name_cannot_break_or_add_to_the_files_written(tmp_path, name):
    """A model's name (a POMDPX id, or a file's name) is written in a policy's XML and in
    the comment that opens a .pomdp: quoted there, kept on one line, and never read back
    as anything but a name."""
    from momdp_gen.formats.policy import read_policy, write_policy
    from momdp_gen.policy import Policy
    tiger = read_model(MODELS / "tiger_start_off.pomdp")
    tiger.name = name
    write_model(tiger, tmp_path / "t.pomdp")
    text = (tmp_path / "t.pomdp").read_text()
    lines = text.splitlines()
    assert lines[0].startswith("# ") and sum(ln.startswith("discount:") for ln in lines) == 1
    back = read_model(tmp_path / "t.pomdp")
    assert back.discount == tiger.discount
    write_model(tiger, tmp_path / "t.pomdpx")
    assert read_model(tmp_path / "t.pomdpx").discount == tiger.discount
    pol = Policy(np.zeros((1, 2)), np.array([0]), np.array([0]), 1, model_name=name)
    write_policy(pol, tmp_path / "t.policy")
    assert np.array_equal(read_policy(tmp_path / "t.policy").vectors, pol.vectors)
