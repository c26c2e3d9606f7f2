"""Contract tests of the pomdpsol adapter: a fake binary replays real APPL output."""
import os
import stat
import subprocess
import sys

import pytest

from momdp_gen.errors import SolverError
from momdp_gen.external import appl
from momdp_gen.formats.policy import appl as appl_policy

from tests.helpers import APPL_MODELS, APPL_OUT, MODELS, needs_appl, real_pomdpsol

FAKE = """#!{python}
import shutil, sys
args = sys.argv[1:]
out = args[args.index("-o") + 1] if "-o" in args else "out.policy"
sys.stdout.write(open({log!r}).read())
if {policy!r}:
    shutil.copy({policy!r}, out)
sys.stderr.write({err!r})
sys.exit({code})
"""


def fake(tmp_path, log, policy=None, code=0, err=""):
    path = tmp_path / "pomdpsol"
    path.write_text(FAKE.format(python=sys.executable, log=str(log), policy=str(policy) if policy else "",
                                code=code, err=err))
    path.chmod(path.stat().st_mode | stat.S_IEXEC)
    return str(path)


@pytest.mark.shared
def test_parses_recorded_tables():
    run = appl.parse_output((APPL_OUT / "tiger.sol.out").read_text())
    assert run.reason == "target precision reached"
    assert abs(run.lower - 19.3711) < 1e-4 and abs(run.upper - 19.3721) < 1e-4
    assert run.rows[0].lower == -20 and run.load_seconds == 0.0
    run = appl.parse_output((APPL_OUT / "tag_sigint.out").read_text())
    assert run.interrupted and run.reason == "interrupted (SIGINT)"
    assert abs(run.lower - -6.0022) < 1e-4
    run = appl.parse_output((APPL_OUT / "hallway.sol.out").read_text())
    assert run.rows[-1].time == 30.02


@pytest.mark.shared
def test_solve_with_fake_binary_moves_policy(tmp_path):
    binary = fake(tmp_path, APPL_OUT / "tiger.sol.out", APPL_OUT / "tiger.policy")
    rows = []
    out = tmp_path / "res" / "t.policy"
    run = appl.solve(binary, APPL_MODELS / "Tiger.pomdpx", out, precision=1e-3, on_row=rows.append)
    assert out.exists() and len(rows) == len(run.rows) == 21
    p = appl_policy.read(out)
    assert len(p.actions) == 5
    assert [f.name for f in out.parent.iterdir()] == ["t.policy"]  # nothing stale or temporary


@pytest.mark.shared
@pytest.mark.parametrize("code, err, text", [
    (1, "ERROR\n  Could not load pomdpX file\n  Line2:Error reading end tag.\n", "malformed XML"),
    (255, "ERROR: line 12 instance 'a b' missing transitions\n", "exit code 255"),
])
def test_errors_map_to_one_line_and_no_policy(tmp_path, code, err, text):
    binary = fake(tmp_path, APPL_OUT / "tiger.sol.out", None, code, err)
    out = tmp_path / "t.policy"
    out.write_text("old")  # a previous policy must not be replaced by a partial one
    with pytest.raises(SolverError) as e:
        appl.solve(binary, APPL_MODELS / "Tiger.pomdpx", out)
    assert text in str(e.value) and "\n" not in str(e.value)
    assert out.read_text() == "old"


@pytest.mark.shared
def test_find_pomdpsol_order(tmp_path, monkeypatch):
    binary = fake(tmp_path, APPL_OUT / "tiger.sol.out")
    monkeypatch.setenv("MOMDP_POMDPSOL", binary)
    assert appl.find_pomdpsol() == binary
    with pytest.raises(SolverError, match="--pomdpsol"):
        appl.find_pomdpsol(str(tmp_path / "missing"))
    monkeypatch.delenv("MOMDP_POMDPSOL")
    monkeypatch.setenv("PATH", str(tmp_path))
    assert appl.find_pomdpsol() == binary


@pytest.mark.shared
def test_cli_auto_says_which_solver(tmp_path):
    binary = fake(tmp_path, APPL_OUT / "tiger.sol.out", APPL_OUT / "tiger.policy")
    env = dict(os.environ, MOMDP_POMDPSOL=binary)
    r = subprocess.run([sys.executable, "-m", "momdp_gen.cli.gen", "solve", str(APPL_MODELS / "Tiger.pomdpx"),
                        "-o", str(tmp_path / "a.policy")], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr
    assert "solver: APPL pomdpsol" in r.stderr and "19.3711" in r.stdout
    env.pop("MOMDP_POMDPSOL")
    env["PATH"] = os.path.dirname(sys.executable)
    r = subprocess.run([sys.executable, "-m", "momdp_gen.cli.gen", "solve", str(APPL_MODELS / "Tiger.pomdpx"),
                        "-o", str(tmp_path / "b.policy")], capture_output=True, text=True, env=env)
    assert r.returncode == 0 and "solver: native SARSOP" in r.stderr
    r = subprocess.run([sys.executable, "-m", "momdp_gen.cli.gen", "solve", "--solver", "appl", str(APPL_MODELS / "Tiger.pomdpx"),
                        "-o", str(tmp_path / "c.policy")], capture_output=True, text=True, env=env)
    assert r.returncode == 2 and "pomdpsol not found" in r.stderr


@pytest.mark.shared
def test_both_solvers_show_the_same_progress_display(tmp_path):
    """Progress lines of `momdp-gen solve` have one form whichever solver runs, and the
    last one is the bound the summary reports."""
    import re
    line = re.compile(r"^ +[\d.]+s  backups \d+ +LB \S+ +UB \S+ +gap \S+ +vectors \d+$")
    env = dict(os.environ, MOMDP_POMDPSOL=fake(tmp_path, APPL_OUT / "tiger.sol.out", APPL_OUT / "tiger.policy"))
    for solver in ("appl", "native"):
        r = subprocess.run([sys.executable, "-m", "momdp_gen.cli.gen", "solve", str(APPL_MODELS / "Tiger.pomdpx"),
                            "--solver", solver, "-o", str(tmp_path / f"{solver}.policy")],
                           capture_output=True, text=True, env=env)
        assert r.returncode == 0, r.stderr
        rows = [ln for ln in r.stderr.splitlines() if "LB" in ln]
        assert len(rows) >= 2 and all(line.match(ln) for ln in rows), r.stderr
        assert f"[{rows[-1].split()[4]}," in r.stdout  # the final LB, as the summary says


@pytest.mark.shared
@needs_appl
def test_real_pomdpsol_through_adapter(tmp_path):
    run = appl.solve(real_pomdpsol(), APPL_MODELS / "Tiger.pomdpx", tmp_path / "t.policy", precision=1e-3)
    assert abs(run.lower - 19.3711) < 2e-3
    assert appl_policy.read(tmp_path / "t.policy").n_y == 2


MDP = MODELS / "mdp.pomdpx"  # no hidden variable


def test_native_solves_a_fully_observable_model(tmp_path):
    """From the start state the best is to go and then stay: 0.9 / (1 - 0.9) = 9."""
    r = subprocess.run([sys.executable, "-m", "momdp_gen.cli.gen", "solve", str(MDP), "--solver", "native", "--quiet",
                        "-o", str(tmp_path / "n.policy")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert abs(float(r.stdout.split("[")[1].split(",")[0]) - 9) < 1e-3


@needs_appl
def test_appl_on_a_fully_observable_model(tmp_path):
    """APPL solves it as an MDP and prints no table; the adapter says so."""
    r = subprocess.run([sys.executable, "-m", "momdp_gen.cli.gen", "solve", str(MDP), "--solver", "appl",
                        "--pomdpsol", real_pomdpsol(), "-o", str(tmp_path / "a.policy")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "MDP policy (the model is fully observable), no bounds in its output" in r.stdout
    assert appl_policy.read(tmp_path / "a.policy").n_x == 2


@pytest.mark.shared
def test_native_progress_shows_loading_and_set_up(tmp_path):
    """Before the first row: a line when loading ends, and one per step of set-up."""
    r = subprocess.run([sys.executable, "-m", "momdp_gen.cli.gen", "solve", str(APPL_MODELS / "Tiger.pomdpx"),
                        "--solver", "native", "-o", str(tmp_path / "n.policy")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    lines = r.stderr.splitlines()
    first_row = next(i for i, ln in enumerate(lines) if "LB" in ln)
    assert any(ln.startswith("loaded ") and "2 states" in ln for ln in lines[:first_row])
    assert any(ln.startswith("set-up: ") for ln in lines[:first_row])
    steps = [ln for ln in lines[:first_row] if ln.endswith("s") and ": done at " in ln]
    assert [s.split(": done at ")[0].strip() for s in steps] == [
        "lower bound (blind policies)", "upper bound (fully observable MDP)", "upper bound (fast informed bound)"]


WRAPPER = "#!/bin/sh\n# a module or env wrapper: pomdpsol is its child, not the process itself\nsleep {marker}\n"


def _left(marker):
    import psutil
    return [p for p in psutil.process_iter(["cmdline"]) if marker in " ".join(p.info["cmdline"] or [])]


def _gone(marker, within=10.0):
    import time
    end = time.monotonic() + within
    while _left(marker) and time.monotonic() < end:
        time.sleep(0.2)
    return not _left(marker)


def test_a_wrapper_script_is_stopped_with_all_it_started(tmp_path):
    """--timeout and the signals reach the wrapper's whole process group; the output reader
    does not wait on the grandchild that holds the pipe."""
    marker = "1000.4242"
    binary = tmp_path / "pomdpsol"
    binary.write_text(WRAPPER.format(marker=marker))
    binary.chmod(0o755)
    r = subprocess.run([sys.executable, "-m", "momdp_gen.cli.gen", "solve", "paper", "--solver", "appl",
                        "--pomdpsol", str(binary), "--timeout", "1", "-o", str(tmp_path / "p.policy")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--timeout 1 reached before pomdpsol had a policy" in r.stderr, r.stderr
    assert r.stderr.startswith("solver: APPL") and "paper: --timeout" in r.stderr  # the user's name, not a temp file
    assert _gone(marker) and not (tmp_path / "p.policy").exists()


def test_a_wrapper_script_dies_with_momdp_gen_even_by_sigkill(tmp_path):
    import signal
    import time
    marker = "1000.4343"
    binary = tmp_path / "pomdpsol"
    binary.write_text(WRAPPER.format(marker=marker))
    binary.chmod(0o755)
    proc = subprocess.Popen([sys.executable, "-m", "momdp_gen.cli.gen", "solve", "paper", "--solver", "appl",
                             "--pomdpsol", str(binary), "-o", str(tmp_path / "p.policy")],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    end = time.monotonic() + 30
    while not _left(marker) and time.monotonic() < end:
        time.sleep(0.1)
    assert _left(marker), "the wrapper never started"
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    assert _gone(marker)


@pytest.mark.parametrize("flood", ['exec tr -d "\\n" < /dev/zero', "exec yes ERRORS", "exec yes >&2"])
def test_a_pomdpsol_that_floods_its_output_is_read_in_bounded_memory(tmp_path, flood):
    """One endless line took 1.6 GB in 3 s and a MemoryError in the reader thread; endless
    lines, on stdout or stderr, are now read line by line, cut, and only their ends kept."""
    binary = tmp_path / "pomdpsol"
    binary.write_text(f"#!/bin/sh\n{flood}\n")
    binary.chmod(0o755)
    probe = ("import resource, subprocess, sys; subprocess.run(sys.argv[1:]); "
             "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)")
    r = subprocess.run([sys.executable, "-c", probe, sys.executable, "-m", "momdp_gen.cli.gen", "solve", "paper",
                        "--solver", "appl", "--pomdpsol", str(binary), "--timeout", "2", "-o", str(tmp_path / "p.policy")],
                       capture_output=True, text=True, timeout=120)
    peak_kb = int(r.stdout.split()[-1])
    assert peak_kb < 300_000, f"{peak_kb} KB"  # the interpreter with numpy is about 60 MB
    assert "Traceback" not in r.stderr and "MemoryError" not in r.stderr and len(r.stderr) < 10_000, r.stderr[-500:]
    assert not (tmp_path / "p.policy").exists()


# APPL's output on gym-pomdps' 4x4.pomdp (its start sums to 1.000005): the ERROR line, then a dump
MIN_RATIO = """Loading the model ...
  input file   : 4x4.pomdp
  loading time : 0.00s
SARSOP initializing ...
  initialization time : 0.00s
-------------------------------------------------------------------------------
 Time   |#Trial |#Backup |LBound    |UBound    |Precision  |#Alphas |#Beliefs
-------------------------------------------------------------------------------
 0       0       0        0.229566   4.47307    4.24351     4        1
ERROR: min_ratio > 1 in upperBoundInternal!
  (min_ratio-1)=5e-06
  normb=1.00001
  b=size: 16,
 data: [0= 0.066667, 1= 0.066667, 2= 0.066667, 3= 0.066667]
  normc=1
  c=size: 16,
 data: [0= 0.0666667, 1= 0.0666667, 2= 0.0666667, 3= 0.0666667]
"""


def test_error_is_appls_error_line_not_its_dump(tmp_path):
    msg = appl.error_message(1, MIN_RATIO, "", "4x4.pomdp")
    assert msg == "4x4.pomdp: pomdpsol failed with exit code 1: ERROR: min_ratio > 1 in upperBoundInternal!"
    # the POMDPX parser's bare ERROR: the lines under it; the Cassandra parser's: the one naming a line
    err = ("ERROR\n  m.pomdpx:Line 42:\n  In State Function state_1 : there are missing transitions\n"
           "  Transition not specified for instance open-right tiger-left \n\n")
    assert appl.error_message(255, "Loading the model ...\n", err, "m").endswith(
        "m.pomdpx:Line 42: In State Function state_1 : there are missing transitions "
        "Transition not specified for instance open-right tiger-left")
    out = ("ERROR: POMDP model file contains syntax errors!\n(Parser<checkProbs>:) ERROR: Bad probability sum\n"
           "(Parser<verifyPreamble>:) ERROR:   line 6: Missing 'actions:' specification\n3 errors and 0 warnings found.\n")
    assert appl.error_message(1, out, "", "m").endswith("ERROR:   line 6: Missing 'actions:' specification")


@needs_appl
@pytest.mark.parametrize("name, line", [
    ("missing_transition.pomdpx", "missing_transition.pomdpx:Line 42: In State Function state_1 : there are missing transitions"),
    ("unknown_action.pomdp", "(Parser<ytab>:) ERROR:   line 13: No action with name open-up found."),
])
def test_real_pomdpsol_error_line(tmp_path, name, line):
    from tests.helpers import BROKEN
    with pytest.raises(SolverError) as e:
        appl.solve(real_pomdpsol(), BROKEN / name, tmp_path / "t.policy", timeout=5)
    assert line in str(e.value) and "\n" not in str(e.value)
