"""POMDPX -> POMDPX keeps the file's own factored and sparse sections (issue 28): a
2 MB public model of three state variables, two of them observed, grew to 85 MB
through the writer's joint tables, and APPL took 17 GB to read that. Shown on a small
file of our own with the same constructs (tests/models/sub.pomdpx: two observed
variables, a hidden one whose transition depends on them, `*` over them in every table)."""
import re
import subprocess

import numpy as np
from lxml import etree

from momdp_gen.formats.pomdpx import read as pomdpx_read, write as pomdpx_write

from tests.helpers import MODELS, needs_appl, real_pomdpsol

SUB = MODELS / "sub.pomdpx"


def _tables(data: bytes) -> dict[str, list[bytes]]:
    """Each section's functions, whitespace aside."""
    root = etree.fromstring(data, etree.XMLParser(remove_blank_text=True))
    for e in root.iter():
        e.text = e.text.strip() if e.text else e.text
    return {tag: [re.sub(rb' xmlns:\w+="[^"]*"', b"", etree.tostring(f)) for sec in root.findall(tag) for f in sec]
            for tag in ("InitialStateBelief", "StateTransitionFunction", "ObsFunction", "RewardFunction")}


def _same_model(a, b):
    assert a.x_vars == b.x_vars and a.y_vars == b.y_vars and a.obs_vars == b.obs_vars
    assert np.array_equal(a.initial, b.initial) and np.array_equal(a.reward, b.reward)
    assert np.array_equal(a.obs, b.obs)
    for t, u in zip(a.transitions, b.transitions):
        for k in ("x", "y", "x2", "y2", "p"):
            assert np.array_equal(getattr(t, k), getattr(u, k))


def test_conversion_keeps_the_files_sections(tmp_path):
    m = pomdpx_read.read(SUB)
    out = pomdpx_write.to_bytes(m)
    assert len(out) <= SUB.stat().st_size  # the file's own tables, not the joint ones
    assert _tables(out) == _tables(SUB.read_bytes())
    assert b"<Parent>move depth_0 heading_0 cell_0</Parent>" in out and b"<Instance>* * deep * blind</Instance>" in out
    assert b"A small submarine" in out  # its Description too
    (tmp_path / "again.pomdpx").write_bytes(out)
    again = pomdpx_read.read(tmp_path / "again.pomdpx")
    _same_model(m, again)
    assert pomdpx_write.to_bytes(again) == out  # and a fixed point


def test_a_changed_model_is_written_from_its_arrays(tmp_path):
    m = pomdpx_read.read(SUB)
    m.reward = m.reward * 2
    out = pomdpx_write.to_bytes(m)
    assert _tables(out)["RewardFunction"] != _tables(SUB.read_bytes())["RewardFunction"]
    (tmp_path / "c.pomdpx").write_bytes(out)
    got = pomdpx_read.read(tmp_path / "c.pomdpx")
    assert np.array_equal(got.reward, m.reward) and np.array_equal(got.obs, m.obs)
    m = pomdpx_read.read(SUB)
    m.transitions[0].p[:] *= 1.0  # the same numbers: still the file's
    assert pomdpx_write.to_bytes(m) == pomdpx_write.to_bytes(pomdpx_read.read(SUB))
    m.transitions[0].p[0] = 0.5  # not the same: written from the arrays
    assert _tables(pomdpx_write.to_bytes(m))["StateTransitionFunction"] != _tables(SUB.read_bytes())["StateTransitionFunction"]


def test_for_despot_observes_each_observed_variable(tmp_path):
    """`--for despot` on a file's own sections: an <ObsVar> per observed variable, each
    reporting its next value; the rest of the model unchanged."""
    m = pomdpx_read.read(SUB)
    (tmp_path / "d.pomdpx").write_bytes(pomdpx_write.to_bytes(m, observe_x=True))
    d = pomdpx_read.read(tmp_path / "d.pomdpx")
    assert [v.name for v in d.obs_vars] == ["sonar", "depth_seen", "heading_seen"]
    obs = d.obs.reshape(m.n_a, m.n_x, m.n_y, 5, 2, 2)  # (sonar, depth, heading), last fastest
    assert np.array_equal(obs.sum(axis=(4, 5)), m.obs)
    seen = obs.sum(axis=3).reshape(m.n_a, 2, 2, m.n_y, 2, 2)  # (a, depth', heading', y', depth_seen, heading_seen)
    for dep in range(2):
        for head in range(2):
            assert np.allclose(seen[:, dep, head, :, dep, head], 1)
    assert np.array_equal(d.reward, m.reward)
    for t, u in zip(m.transitions, d.transitions):
        assert np.array_equal(t.p, u.p) and np.array_equal(t.x2, u.x2)
    again = pomdpx_read.read(tmp_path / "d.pomdpx")
    assert pomdpx_write.to_bytes(again, observe_x=True).count(b"<ObsVar") == 3  # not a second time


@needs_appl
def test_appl_reads_the_conversion_as_the_original(tmp_path):
    """pomdpsol's first rows on the file and on its conversion: the same, trial by trial."""
    (tmp_path / "c.pomdpx").write_bytes(pomdpx_write.to_bytes(pomdpx_read.read(SUB)))
    rows = []
    for f in (SUB, tmp_path / "c.pomdpx"):
        r = subprocess.run([real_pomdpsol(), str(f), "--timeout", "0.5", "-o", str(tmp_path / "o.policy")],
                           capture_output=True, text=True, cwd=tmp_path)
        rows.append([ln.split()[1:6] for ln in r.stdout.splitlines() if re.match(r"\s*[\d.]+\s+\d+\s+\d+\s", ln)][:4])
    assert rows[0] == rows[1] and len(rows[0]) == 4
