"""Our .pomdp exports as ZMDP and pomdp-solve read them (issue 28): the real binaries,
built by hand outside the repository and found through MOMDP_ZMDP / MOMDP_POMDP_SOLVE or
PATH (skipped, with the reason, without them), give on our files what they gave on the
originals, and what they wrote in ../shared/corpus/outputs. The spelling of large
exports (numbers, no blanks around `:`) is checked against the spelled-out one."""
import re
import subprocess
import warnings

import numpy as np
import pytest
from click.testing import CliRunner

from momdp_gen.cli.gen import main as gen
from momdp_gen.formats import numtext
from momdp_gen.formats.cassandra import read as pomdp_read, write as pomdp_write
from momdp_gen.formats.pomdpx import read as pomdpx_read, write as pomdpx_write
from momdp_gen.formats.policy import imported as policy_import

from tests.formats.test_readers import assert_same_flat
from tests.formats.test_wild import _rocks
from tests.helpers import SHARED, needs_appl, needs_pomdp_solve, needs_zmdp, real_pomdpsol, real_tool

OUT = SHARED / "corpus" / "outputs"
TIGER = SHARED / "corpus" / "pomdp-solve" / "tiger.95.POMDP"
ROW = re.compile(r"(\d+) calls to solver, bounds \[\s*(\S+) \.\.\s+(\S+)\]")


def zmdp(path, tmp_path, *extra) -> list[tuple[str, str, str]]:
    """ZMDP's progress rows (calls, lower, upper); it takes a model by its `.pomdp` name."""
    copy = tmp_path / f"{path.stem}-z.pomdp"
    copy.write_bytes(path.read_bytes())
    r = subprocess.run([real_tool("MOMDP_ZMDP", "zmdp"), "solve", *extra, "-o", str(tmp_path / "z.policy"),
                        copy.name], capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert r.returncode == 0, r.stdout[-500:] + r.stderr[-500:]
    return ROW.findall(r.stdout)


def pomdp_solve(path, tmp_path, *extra) -> str:
    """The .alpha that pomdp-solve writes."""
    out = tmp_path / f"{path.name.replace('.', '_')}-ps"
    r = subprocess.run([real_tool("MOMDP_POMDP_SOLVE", "pomdp-solve"), "-pomdp", str(path), *extra,
                        "-o", str(out)], capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert r.returncode == 0, r.stdout[-500:] + r.stderr[-500:]
    return (tmp_path / f"{out.name}.alpha").read_text()


def alphas(text: str) -> np.ndarray:
    return np.array([[float(v) for v in block.split()[1:]] for block in text.split("\n\n") if block.strip()])


@pytest.fixture(scope="module")
def spellings(tmp_path_factory):
    """One model of 264 states (beyond NAMED: numbered, compact) in both spellings, the
    second with Python's repr of each number; the place of the reward pays only for some
    y, so that checking pays (pomdp-solve at horizon 3: 18 vectors), and numbers whose
    shortest text has an exponent (`25e-5`, `15e-8`)."""
    d = tmp_path_factory.mktemp("spell")
    m = _rocks(n_x=33, n_y=8)
    m.reward[0, 7] = np.where(np.arange(8) % 2 == 0, 10, -10)
    m.reward[2] = 1.5e-7
    m.obs[1, :, ::2] = [0.99975, 0.00025]
    compact, named = d / "compact.pomdp", d / "named.pomdp"
    pomdp_write.write(m, compact)
    saved = pomdp_write.NAMED, pomdp_write.num
    pomdp_write.NAMED, pomdp_write.num = 10 ** 9, numtext.fmt  # names, ` : `, repr's numbers
    try:
        pomdp_write.write(m, named)
    finally:
        pomdp_write.NAMED, pomdp_write.num = saved
    c, n = compact.read_text(), named.read_text()
    assert "T:0:" in c and " 25e-5\n" in c and " 15e-8\n" in c
    assert "T: move : p0__r0 : " in n and " 0.00025\n" in n and " 1.5e-07\n" in n
    assert_same_flat(pomdp_read.read(compact), pomdp_read.read(named))
    return compact, named


@needs_zmdp
def test_zmdp_reads_the_compact_spelling_as_the_spelled_out_one(spellings, tmp_path):
    rows = [zmdp(f, tmp_path, "--terminateNumBackups", "300") for f in spellings]
    assert rows[0] and rows[0] == rows[1]


@needs_pomdp_solve
def test_pomdp_solve_reads_the_compact_spelling_as_the_spelled_out_one(spellings, tmp_path):
    a, b = (pomdp_solve(f, tmp_path, "-horizon", "3") for f in spellings)
    assert a == b and len(alphas(a)) > 10


@needs_appl
def test_appl_reads_the_compact_spelling_as_the_spelled_out_one(spellings, tmp_path):
    rows = []
    for f in spellings:
        r = subprocess.run([real_pomdpsol(), "--timeout", "0.5", str(f), "-o", str(tmp_path / "o.policy")],
                           capture_output=True, text=True, cwd=tmp_path)
        rows.append(next(ln.split()[3:5] for ln in r.stdout.splitlines() if re.match(r"\s*[\d.]+\s+0\s+\d+\s", ln)))
    assert rows[0] == rows[1]


def _tiger_conversions(tmp_path):
    """tiger.95 as we write it: straight to .pomdp, and through POMDPX and back."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m = pomdp_read.read(TIGER)
        pomdpx_write.write(m, tmp_path / "t.pomdpx")
        pomdp_write.write(m, tmp_path / "direct.pomdp")
        pomdp_write.write(pomdpx_read.read(tmp_path / "t.pomdpx"), tmp_path / "back.pomdp")
    return tmp_path / "direct.pomdp", tmp_path / "back.pomdp"


@pytest.mark.shared
@needs_pomdp_solve
def test_pomdp_solve_on_our_tiger_as_on_the_original(tmp_path):
    """The same vectors, digit for digit, at horizon 15 (its saved tiger.95.alpha, solved to
    convergence, takes it 10-20 s)."""
    original = pomdp_solve(TIGER, tmp_path, "-horizon", "15")
    assert len(alphas(original)) > 5
    for f in _tiger_conversions(tmp_path):
        assert pomdp_solve(f, tmp_path, "-horizon", "15") == original


@pytest.mark.shared
@needs_zmdp
def test_zmdp_on_our_exports_gives_its_saved_bounds(tmp_path):
    """ZMDP's logged bounds, [19.3711, 19.3719] on tiger.95 and [10.4848, 10.4848] on the
    baseline, on our conversions of tiger.95 and on the baseline generated now."""
    def last_row(log):
        return ROW.findall(log.read_text())[-1]
    for f in _tiger_conversions(tmp_path):
        assert zmdp(f, tmp_path)[-1] == last_row(OUT / "zmdp" / "tiger.95.zmdp.log")
    base = tmp_path / "baseline.pomdp"
    assert CliRunner().invoke(gen, ["generate", "--variant", "baseline", "--format", "pomdp", "-o", str(base)]).exit_code == 0
    assert zmdp(base, tmp_path)[-1] == last_row(OUT / "zmdp" / "baseline.zmdp.log")


@pytest.mark.shared
def test_the_saved_outputs_apply_to_the_baseline_exported_now(tmp_path):
    """The baseline exported today is the model ZMDP and pomdp-solve solved in
    ../shared/corpus/outputs: the same flat tables in the same state order, so their
    policies keep their values on it."""
    base = tmp_path / "baseline.pomdp"
    assert CliRunner().invoke(gen, ["generate", "--variant", "baseline", "--format", "pomdp", "-o", str(base)]).exit_code == 0
    now, then = pomdp_read.read(base), pomdp_read.read(OUT / "baseline.pomdp")
    assert now.y_names == then.y_names and now.obs_names == then.obs_names
    assert_same_flat(now, then)
    for policy, value in (("pomdp-solve/baseline.grid.alpha", 10.4848), ("zmdp/baseline.zmdp.policy", 10.4848)):
        pol = policy_import.load(OUT / policy, now).policy
        assert round(float(pol.value(0, now.initial[0])), 4) == value
