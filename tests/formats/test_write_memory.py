"""The model writers stream their files: the same bytes as a file made whole, memory
that does not grow with the file (a child process's peak, measured after its model is
built: no timing), a refusal before any byte of a file beyond the output cap, and no
file left by an interrupted write."""
import hashlib
import os
import re
import subprocess
import sys
import warnings

import numpy as np
import pytest
from lxml import etree

from momdp_gen.errors import MomdpError
from momdp_gen.formats.cassandra import write as pomdp_write
from momdp_gen.formats.pomdpx import read as pomdpx_read, write as pomdpx_write
from momdp_gen.model import Model, SparseObs, Transition, Var
from momdp_gen.tasks import build_model
from momdp_gen.tasks.config import build_config

from tests.formats.test_wild import _rocks
from tests.helpers import MODELS, ROOT


def flat(n: int = 300, actions: int = 3, name: str = "s") -> Model:
    """A flat POMDP as a large .pomdp reads: n states on a ring (move, stay, a noisy
    step), two observations per next state kept sparse, a reward at one state."""
    s = np.arange(n)
    moves = [Transition.from_arrays(np.zeros(n, int), s, np.zeros(n, int), (s + 1) % n, np.ones(n), n, 1),
             Transition.from_arrays(np.zeros(n, int), s, np.zeros(n, int), s, np.ones(n), n, 1)]
    rows = np.repeat(s, 2)
    moves.append(Transition.from_arrays(np.zeros(2 * n, int), rows, np.zeros(2 * n, int),
                                        (rows + np.tile([0, 1], n)) % n, np.tile([0.75, 0.25], n), n, 1))
    a, s2 = np.divmod(np.arange(actions * n), n)
    key = np.concatenate([(a * n + s2) * 2, (a * n + s2) * 2 + 1])
    p = np.concatenate([np.where(s2 % 3 == 0, 0.9, 0.2), np.where(s2 % 3 == 0, 0.1, 0.8)])
    p[: n] = 1.0 / 3  # action 0's rows differ from the others': an entry per action there
    p[actions * n: actions * n + n] = 2.0 / 3
    reward = np.zeros((actions, 1, n))
    reward[:, 0, n // 2] = 10
    reward[1] = -0.1
    init = np.full((1, n), 1.0 / n)
    return Model(x_vars=(), y_vars=(Var("state", tuple(f"{name}{i}" for i in range(n))),),
                 action_vars=(Var("action", ("move", "stay", "step")[:actions]),),
                 obs_vars=(Var("obs", ("hit", "miss")),), discount=0.95, initial=init,
                 transitions=moves[:actions], reward=reward, obs=SparseObs((actions, 1, n, 2), key, p), name="flat")


def branching(n: int = 300, actions: int = 8) -> Model:
    """A flat POMDP whose .pomdp is nearly all transitions: three successors a state and
    action, at probabilities of 16 digits, one observation."""
    s = np.repeat(np.arange(n), 3)
    p = np.tile([0.6180339887498949, 0.2360679774997897, 0.1458980337503154], n)
    moves = [Transition.from_arrays(np.zeros(3 * n, int), s, np.zeros(3 * n, int),
                                    (s + np.tile([0, 1 + a, 2 + 2 * a], n)) % n, p, n, 1) for a in range(actions)]
    return Model(x_vars=(), y_vars=(Var("state", tuple(f"s{i}" for i in range(n))),),
                 action_vars=(Var("action", tuple(f"a{i}" for i in range(actions))),), obs_vars=(Var("obs", ("o",)),),
                 discount=0.95, initial=np.full((1, n), 1.0 / n), transitions=moves, reward=np.zeros((actions, 1, n)),
                 obs=SparseObs((actions, 1, n, 1), np.arange(actions * n), np.ones(actions * n)), name="branching")


def hostile() -> Model:
    """The hand-written model whose names XML must escape, written from its arrays (a
    hidden part by x, one variable) rather than from the file's own sections."""
    m = pomdpx_read.read(MODELS / "hostile.pomdpx")
    m.meta.pop("pomdpx", None)
    m.factors = None
    return m


def laid_out_by_lxml(data: bytes) -> bytes:
    """The file parsed and pretty-printed again by lxml: a file the writer streams is
    the same bytes as lxml writing the tree whole."""
    root = etree.fromstring(data, etree.XMLParser(remove_blank_text=True))
    return etree.tostring(root, xml_declaration=True, encoding="ISO-8859-1", pretty_print=True)


@pytest.mark.parametrize("make", [flat, hostile, lambda: _rocks(n_x=40), lambda: flat(n=50, name="é€&<")],
                         ids=["flat", "hostile", "rocks", "escaped"])
def test_streamed_pomdpx_is_lxml_layout(make, tmp_path):
    m = make()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        data = pomdpx_write.to_bytes(m)
        for observe_x in (False, True):
            pomdpx_write.write(m, tmp_path / "m.pomdpx", observe_x=observe_x)
            out = (tmp_path / "m.pomdpx").read_bytes()
            assert out == laid_out_by_lxml(out)
            assert pomdpx_write.size(m, observe_x=observe_x) == len(out)
    assert data == pomdpx_write.to_bytes(m)
    assert b"momdp-gen-entries" not in data


# the files the writers made whole before they streamed (sha256 of 69c2712's output)
BEFORE = {
    "pomdpx flat": "810c6bfdf12e157a138a6f398265e4138a0a78dec5d3cd609ae424b68bbd83aa",
    "pomdp flat": "66f9af8314407f44d45e3e13d8ea97a5d7512560e5e197763f7b1242c9f2e5f1",
    "pomdpx hostile": "0f263ff0ec564c862634295330caca2885835e55ecf830b223062a5f514b4c83",
    "pomdpx rocks": "9cee0709cf43d9e0fd1d3027e0deb95f7f73f1f80c75a3f60120ef64d4ca2f45",
    "pomdp rocks": "1716cc94bc9f32bf21e1588be736f10c711d8205657f16c8fda81e4ed86a3524",
    "pomdpx full": "04a47ed35528c94c8d8570df9ddc7f888fa45f6bf117c69d83f3da5d85342779",
    "pomdp full": "7ffd3ee14350c702c00f39ff7a7d45d18cb0b1877f3e522686186f43e093f9ba",
}


@pytest.mark.parametrize("case", sorted(BEFORE))
def test_bytes_as_before(case):
    fmt, name = case.split()
    m = {"flat": lambda: flat(), "hostile": hostile, "rocks": lambda: _rocks(n_x=40),
         "full": lambda: build_model(build_config(variant="full"))}[name]()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        data = pomdpx_write.to_bytes(m) if fmt == "pomdpx" else pomdp_write.to_text(m).encode()
    assert hashlib.sha256(data).hexdigest() == BEFORE[case]


# a child's peak memory from the model built on: VmHWM reset (clear_refs 5) before the write
PEAK = """import re, sys
sys.path.insert(0, {root!r})
from tests.formats.test_write_memory import {make} as make, model_bytes
from momdp_gen.formats.pomdpx import write as px
from momdp_gen.formats.cassandra import write as cw

def status(key):
    return int(re.search(key + r":\\s*(\\d+)", open("/proc/self/status").read()).group(1)) * 1024

m = make({n})
open("/proc/self/clear_refs", "w").write("5")
before = status("VmRSS")
(px if sys.argv[1] == "pomdpx" else cw).write(m, sys.argv[2])
print(status("VmHWM") - before, model_bytes(m))"""


def model_bytes(m: Model) -> int:
    """The bytes of a flat model's arrays (its transitions, sparse observations, rewards, start)."""
    return (sum(a.nbytes for t in m.transitions for a in (t.x, t.y, t.x2, t.y2, t.p)) + m.obs.key.nbytes
            + m.obs.p.nbytes + m.reward.nbytes + m.initial.nbytes)


def peak(fmt: str, make: str, n: int, out) -> tuple[int, int]:
    """The memory a child process's write of `make(n)` adds to its peak, and the model's bytes."""
    try:
        open("/proc/self/clear_refs", "w").write("5")
    except OSError:
        pytest.skip("no /proc/self/clear_refs to reset the peak memory with")
    r = subprocess.run([sys.executable, "-c", PEAK.format(root=str(ROOT), make=make, n=n), fmt, str(out)],
                       capture_output=True, text=True, check=True)
    grown, arrays = map(int, r.stdout.split())
    return grown, arrays


def test_pomdpx_memory_follows_the_model_not_the_file(tmp_path):
    """Writing a flat model of 15,000 states (3.4 MB of arrays, an 18.5 MB POMDPX) adds
    less than 8x the model's arrays to the peak (4x measured; a whole tree added 46x,
    155 MB): one Entry per non-zero is spelled a block at a time."""
    out = tmp_path / "m.pomdpx"
    grown, arrays = peak("pomdpx", "flat", 15_000, out)
    assert out.stat().st_size > 5 * arrays  # the file is far larger than the model
    assert grown < 8 * arrays, (grown, arrays)


def test_pomdp_memory_follows_the_model_not_the_file(tmp_path):
    """A .pomdp of 20,000 states x 8 actions x 3 successors (15.5 MB of arrays, a 16.5 MB
    file) adds less than 2x the model's arrays to the peak (0.9x measured; the whole text
    and its lines' objects took 3.3x): the lines are joined a chunk at a time."""
    out = tmp_path / "m.pomdp"
    grown, arrays = peak("pomdp", "branching", 20_000, out)
    assert out.stat().st_size > arrays  # the file is larger than the model
    assert grown < 2 * arrays, (grown, arrays)


def test_output_beyond_the_cap_is_refused_before_writing(tmp_path, monkeypatch):
    """A POMDPX past the output cap (the memory cap: 1 KiB per allowed state) is refused
    in one line naming the file and its size, and nothing is written; a file it would
    replace stays as it was."""
    m = flat(300)
    need = pomdpx_write.size(m)
    out = tmp_path / "big.pomdpx"
    out.write_bytes(b"before")
    monkeypatch.setenv("MOMDP_MAX_STATES", str(need // 1024 - 1))
    with pytest.raises(MomdpError) as err:
        pomdpx_write.write(m, out)
    msg = str(err.value)
    assert msg.startswith(f"{out}: the POMDPX would be {need / 1e3:.3g} kB, beyond the output cap") and "\n" not in msg
    assert out.read_bytes() == b"before" and sorted(p.name for p in tmp_path.iterdir()) == ["big.pomdpx"]
    monkeypatch.setenv("MOMDP_MAX_STATES", str(need // 1024 + 1))
    pomdpx_write.write(m, out)
    assert out.stat().st_size == need


def test_cli_refuses_with_exit_2(tmp_path):
    """`convert` of a small .pomdp (6 kB: `T: * identity` over long names) to a 2.6 MB
    POMDPX, past the output cap: exit 2, one line, no file."""
    names = " ".join(f"s{i}_" + "x" * 200 for i in range(50))
    src = tmp_path / "m.pomdp"
    src.write_text(f"discount: 0.95\nvalues: reward\nstates: {names}\nactions: 100\nobservations: 1\n"
                   "start: uniform\nT: * identity\nO: * uniform\nR: 0 : 0 : * : * 1\n")
    out = tmp_path / "m.pomdpx"
    r = subprocess.run([sys.executable, "-m", "momdp_gen.cli.gen", "convert", str(src), "-o", str(out)],
                       capture_output=True, text=True, cwd=ROOT, env={**os.environ, "MOMDP_MAX_STATES": "1500"})
    assert r.returncode == 2 and not out.exists(), r.stderr
    assert re.fullmatch(f"error: {re.escape(str(out))}: the POMDPX would be 2.5[0-9] MB, beyond the output cap of "
                        r"1.54 MB \(MOMDP_MAX_STATES=1,500; raise it to allow more\)\n", r.stderr), r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.pomdp"]


def test_no_room_on_the_disk_is_refused(tmp_path, monkeypatch):
    import shutil
    m = flat(300)
    monkeypatch.setattr(shutil, "disk_usage", lambda p: shutil._ntuple_diskusage(10 ** 9, 10 ** 9, 1000))
    with pytest.raises(MomdpError, match=r"the POMDPX would be .* kB, more than the 1 kB free on its disk"):
        pomdpx_write.write(m, tmp_path / "m.pomdpx")
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("fmt", ["pomdpx", "pomdp"])
def test_interrupted_write_leaves_nothing(fmt, tmp_path, monkeypatch):
    """Ctrl-C while the entries are written: no file, no temporary, and a file it would
    replace as it was."""
    from momdp_gen.runtime import atomic
    real = atomic.write_chunks

    def interrupted(target, chunks):
        def some():
            for k, c in enumerate(chunks):
                if k == 3:
                    raise KeyboardInterrupt
                yield c
        real(target, some())
    monkeypatch.setattr(pomdpx_write if fmt == "pomdpx" else pomdp_write, "write_chunks", interrupted)
    out = tmp_path / f"m.{fmt}"
    with pytest.raises(KeyboardInterrupt):
        (pomdpx_write if fmt == "pomdpx" else pomdp_write).write(flat(20_000), out)
    assert not list(tmp_path.iterdir())
    out.write_bytes(b"before")
    with pytest.raises(KeyboardInterrupt):
        (pomdpx_write if fmt == "pomdpx" else pomdp_write).write(flat(20_000), out)
    assert [p.name for p in tmp_path.iterdir()] == [out.name] and out.read_bytes() == b"before"
