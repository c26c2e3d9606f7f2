"""SIGTERM does what SIGINT does: during set-up and during the solve the native solver
stops at its next safe point and the policy so far is written (and audited); during
loading the command stops with nothing written; --timeout covers set-up; the APPL
adapter never leaves pomdpsol running."""
import os
import signal
import subprocess
import sys
import threading
import time

import pytest
from click.testing import CliRunner

from momdp_gen import sarsop
from momdp_gen.cli.gen import main as gen
from momdp_gen.formats.policy import appl as appl_policy
from momdp_gen.formats.pomdpx import read as pomdpx_read

from tests.helpers import APPL_MODELS, POLICIES, ROOT, needs_appl, real_pomdpsol, text_file

# Set-up heavy, quick to read: 30,000 observable x 2 hidden states, identity dynamics and a
# discount of 0.999, so that the bounds' value iterations take 5,000 rounds (seconds).
SLOW = """<?xml version="1.0"?>
<pomdpx version="0.1" id="slow_setup"><Discount>0.999</Discount>
<Variable>
<StateVar vnamePrev="x_0" vnameCurr="x_1" fullyObs="true"><NumValues>30000</NumValues></StateVar>
<StateVar vnamePrev="y_0" vnameCurr="y_1" fullyObs="false"><NumValues>2</NumValues></StateVar>
<ActionVar vname="a"><NumValues>2</NumValues></ActionVar>
<RewardVar vname="r"/>
</Variable>
<InitialStateBelief>
<CondProb><Var>x_0</Var><Parent>null</Parent><Parameter type="TBL"><Entry><Instance>s0</Instance>
<ProbTable>1</ProbTable></Entry></Parameter></CondProb>
<CondProb><Var>y_0</Var><Parent>null</Parent><Parameter type="TBL"><Entry><Instance>-</Instance>
<ProbTable>uniform</ProbTable></Entry></Parameter></CondProb>
</InitialStateBelief>
<StateTransitionFunction>
<CondProb><Var>x_1</Var><Parent>a x_0</Parent><Parameter type="TBL"><Entry><Instance>* - -</Instance>
<ProbTable>identity</ProbTable></Entry></Parameter></CondProb>
<CondProb><Var>y_1</Var><Parent>a y_0</Parent><Parameter type="TBL"><Entry><Instance>* - -</Instance>
<ProbTable>identity</ProbTable></Entry></Parameter></CondProb>
</StateTransitionFunction>
<RewardFunction><Func><Var>r</Var><Parent>a y_0</Parent><Parameter type="TBL">
<Entry><Instance>a0 -</Instance><ValueTable>1 0</ValueTable></Entry>
<Entry><Instance>a1 -</Instance><ValueTable>0 1</ValueTable></Entry></Parameter></Func></RewardFunction>
</pomdpx>
"""


@pytest.fixture(scope="module")
def slow(tmp_path_factory):
    return text_file(tmp_path_factory, "slow.pomdpx", SLOW)


@pytest.fixture(scope="module")
def slow_model(slow):
    return pomdpx_read.read(slow)


def kill_soon(sig, delay):
    t = threading.Timer(delay, os.kill, (os.getpid(), sig))
    t.start()
    return t


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_during_set_up_returns_the_bounds_so_far(slow_model, sig):
    m = slow_model
    before = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    kill_soon(sig, 0.3)
    r = sarsop.solve(m, 1e-3)
    assert r.reason == f"interrupted ({sig.name})" and r.trials == 0
    assert r.lower <= r.upper and len(r.policy.actions) > 0
    assert r.seconds < 5  # stopped in set-up: its value iterations alone take longer
    assert (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)) == before


def test_timeout_covers_set_up(slow_model):
    m = slow_model
    r = sarsop.solve(m, 1e-3, timeout=0.3)
    assert r.reason == "Preset timeout reached" and r.trials == 0 and r.seconds < 5


def test_sigterm_during_the_solve_finishes_the_trial():
    m = pomdpx_read.read(POLICIES / "full.pomdpx")
    sent = []

    def progress(rec):  # at the first progress record after some trials, as a scheduler's SIGTERM
        if rec.trials > 0 and not sent:
            sent.append(1)
            os.kill(os.getpid(), signal.SIGTERM)
    r = sarsop.solve(m, 1e-15, progress=progress)
    assert sent and r.reason == "interrupted (SIGTERM)" and r.trials > 0 and r.lower < r.upper


def test_cli_sigterm_during_set_up_writes_a_policy_audit_accepts(slow, tmp_path):
    out = tmp_path / "slow.policy"
    proc = subprocess.Popen([sys.executable, "-m", "momdp_gen.cli.gen", "solve", str(slow), "--solver", "native", "-o", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    for line in proc.stderr:  # the model is read: the solver is setting up
        if line.startswith("set-up:"):
            break
    time.sleep(0.3)
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 0, stderr
    assert "interrupted (SIGTERM)" in stdout
    r = CliRunner().invoke(gen, ["audit", str(slow), str(out)])
    assert r.exit_code == 0 and "checks: passed" in r.stdout, r.output


def test_cli_sigterm_while_loading_writes_nothing(tmp_path):
    big = tmp_path / "big.pomdp"
    n = 150_000  # one T line per state: seconds to read
    with open(big, "w") as fh:
        fh.write(f"discount: 0.9\nvalues: reward\nstates: {n}\nactions: 1\nobservations: 1\n")
        fh.writelines(f"T: a0 : s{i} : s{(i + 1) % n} 1\n" for i in range(n))
        fh.write("O: * uniform\nR: * : * : * : * 1\n")
    out = tmp_path / "big.policy"
    proc = subprocess.Popen([sys.executable, "-m", "momdp_gen.cli.gen", "solve", str(big), "--solver", "native", "-o", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    for line in proc.stderr:
        if line.startswith("solver:"):
            break
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130 and stderr.strip().endswith("interrupted") and "Traceback" not in stderr, \
        (proc.returncode, stderr[-3000:])
    assert list(tmp_path.iterdir()) == [big]


def _solvers_of(pid, binary):
    """The pomdpsol processes started under `pid` (not another's, run beside the suite)."""
    import psutil
    try:
        kids = psutil.Process(pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return []
    out = []
    for k in kids:
        try:
            if k.cmdline()[:1] == [binary]:
                out.append(k)
        except (psutil.NoSuchProcess, psutil.ZombieProcess, psutil.AccessDenied):
            pass
    return out


@pytest.mark.shared
@needs_appl
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM, signal.SIGINT])
def test_no_pomdpsol_outlives_the_adapter(tmp_path, sig):
    import psutil
    binary = os.path.abspath(real_pomdpsol())
    out = tmp_path / "r.policy"
    proc = subprocess.Popen([sys.executable, "-m", "momdp_gen.cli.gen", "solve", str(APPL_MODELS / "RockSample_7_8.pomdpx"),
                             "--solver", "appl", "--pomdpsol", binary, "--precision", "1e-9", "-o", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    deadline = time.time() + 60
    while not (ours := _solvers_of(proc.pid, binary)) and time.time() < deadline:
        time.sleep(0.1)
    assert ours, "pomdpsol did not start"
    if sig != signal.SIGKILL:  # wait until it solves (its output comes in blocks): then it has a policy
        for line in proc.stderr:
            if " LB " in line:
                break
    proc.send_signal(sig)
    proc.communicate(timeout=60)
    gone, alive = psutil.wait_procs(ours, timeout=10)
    assert not [p for p in alive if p.status() != psutil.STATUS_ZOMBIE], "pomdpsol outlived momdp-gen"
    if sig != signal.SIGKILL:  # forwarded as SIGINT: APPL writes the policy so far
        assert proc.returncode == 0 and appl_policy.read(out).n_y == 256
