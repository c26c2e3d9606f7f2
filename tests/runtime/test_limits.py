"""Memory stays bounded whatever a file declares: declared-huge models are refused
before allocation (checked here under a real memory limit), identity and uniform
tables stay sparse, inputs that are not regular files or are too large are refused;
values whose bound overflows are refused and no solver prints inf or nan."""
import os
import re
import subprocess
import sys

import pytest

from tests.helpers import POLICIES, ROOT

LIMIT = 1 << 30  # address space for the child: 1 GiB


def run_limited(*args, env=None, limit=LIMIT):
    """A momdp-gen command in a child whose address space is capped (RLIMIT_AS)."""
    code = ("import resource, sys; resource.setrlimit(resource.RLIMIT_AS, ({0}, {0})); "
            "sys.argv = ['momdp-gen'] + sys.argv[1:]; from momdp_gen.cli.gen import main; main()").format(limit)
    e = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", **(env or {}))
    return subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True, text=True,
                          cwd=ROOT, env=e, timeout=60)


def pomdp(states, obs, t="T: * identity", o="O: * uniform", r="R: * : * : * : * 1", actions=2):
    return (f"discount: 0.9\nvalues: reward\nstates: {states}\nactions: {actions}\nobservations: {obs}\n"
            f"{t}\n{o}\n{r}\n")


POMDPX = """<?xml version="1.0"?>
<pomdpx version="0.1" id="t"><Discount>0.9</Discount>
<Variable>
<StateVar vnamePrev="s_0" vnameCurr="s_1" fullyObs="false"><NumValues>{n}</NumValues></StateVar>
<ObsVar vname="o"><NumValues>{o}</NumValues></ObsVar>
<ActionVar vname="a"><NumValues>2</NumValues></ActionVar>
<RewardVar vname="r"/>
</Variable>
<InitialStateBelief><CondProb><Var>s_0</Var><Parent>null</Parent><Parameter type="TBL">
<Entry><Instance>-</Instance><ProbTable>uniform</ProbTable></Entry></Parameter></CondProb></InitialStateBelief>
<StateTransitionFunction><CondProb><Var>s_1</Var><Parent>a s_0</Parent><Parameter type="TBL">
<Entry><Instance>* - -</Instance><ProbTable>{t}</ProbTable></Entry></Parameter></CondProb></StateTransitionFunction>
<ObsFunction><CondProb><Var>o</Var><Parent>a s_1</Parent><Parameter type="TBL">
<Entry><Instance>* * -</Instance><ProbTable>uniform</ProbTable></Entry></Parameter></CondProb></ObsFunction>
<RewardFunction><Func><Var>r</Var><Parent>a s_0</Parent><Parameter type="TBL">
<Entry><Instance>* *</Instance><ValueTable>{r}</ValueTable></Entry></Parameter></Func></RewardFunction>
</pomdpx>
"""


HUGE = [
    ("obs.pomdp", pomdp(1_000_000, 1000), r"1,000,000 states x 2 actions x 1,000 observations needs about "
                                            r"\S+ TiB|GiB, beyond the memory cap"),
    ("states.pomdp", pomdp(10 ** 9, 1), "states: 1,000,000,000 states, beyond the cap of 8,000,000"),
    ("actions.pomdp", pomdp(10, 1, actions=10 ** 12), "actions: 1,000,000,000,000 actions, beyond the cap"),
    ("uniform.pomdp", pomdp(20_000, 2, t="T: * uniform"), r"this T statement \(800,000,000 cells\) needs about"),
    ("wild.pomdp", pomdp(30_000, 2, t="T: * : * : * 0.5"), r"this T statement \(1,800,000,000 cells\)"),
    ("many.pomdpx", POMDPX.format(n=20_000_000, o=2, t="identity", r=1), "NumValues: 20,000,000 values, "
                                                                          "beyond the cap"),
    ("uniform.pomdpx", POMDPX.format(n=20_000, o=2, t="uniform", r=1), r"this Entry of s_1 \(800,000,000 cells\)"),
    ("obs.pomdpx", POMDPX.format(n=2_000_000, o=1000, t="identity", r=1),
     "2,000,000 states x 2 actions x 1,000 observations needs about"),
]


@pytest.fixture(scope="module")
def huge_results(tmp_path_factory):
    """All the declared-huge files read in one child under the memory limit: each line of
    its output is what reading one file gave (the library's one-line error, or ok)."""
    d = tmp_path_factory.mktemp("huge")
    paths = []
    for name, text, _ in HUGE:
        (d / name).write_text(text)
        assert (d / name).stat().st_size < 3000
        paths.append(str(d / name))
    code = ("import resource, sys; resource.setrlimit(resource.RLIMIT_AS, ({0}, {0}))\n"
            "from momdp_gen import load_model\nfrom momdp_gen.errors import MomdpError\n"
            "for p in sys.argv[1:]:\n"
            "    try:\n        load_model(p).check(); print('ok')\n"
            "    except MomdpError as e:\n        print(f'error: {{e}}')\n").format(LIMIT)
    r = subprocess.run([sys.executable, "-c", code, *paths], capture_output=True, text=True, cwd=ROOT, timeout=120,
                       env=dict(os.environ, OPENBLAS_NUM_THREADS="1"))
    assert r.returncode == 0 and r.stderr == "", r.stderr
    return dict(zip(paths, r.stdout.splitlines()))


@pytest.mark.parametrize("name, text, message", HUGE)
def test_declared_huge_models_are_refused_under_a_memory_limit(huge_results, name, text, message):
    import re
    path, line = next((p, v) for p, v in huge_results.items() if p.endswith("/" + name))
    assert line.startswith(f"error: {path}:"), line
    assert re.search(message, line), line
    assert "MOMDP_MAX_STATES" in line


def test_identity_and_uniform_tables_stay_sparse(tmp_path):
    """20,000 states with T: identity took 9.4 GB; now its tables hold 20,000 cells per action."""
    f = tmp_path / "id.pomdp"
    f.write_text(pomdp(20_000, 1))
    r = run_limited("validate", f, limit=LIMIT // 2)
    assert r.returncode == 0, r.stderr
    assert "valid (1 observable x 20000 hidden states, 2 actions)" in r.stdout
    g = tmp_path / "id.pomdpx"
    g.write_text(POMDPX.format(n=20_000, o=2, t="identity", r=1))
    r = run_limited("validate", g, limit=LIMIT // 2)
    assert r.returncode == 0, r.stderr
    from momdp_gen.formats.cassandra import read as pomdp_read
    from momdp_gen.formats.pomdpx import read as pomdpx_read
    for m in (pomdp_read.read(f), pomdpx_read.read(g)):
        assert [len(t.p) for t in m.transitions] == [20_000, 20_000]
        assert all((t.y == t.y2).all() for t in m.transitions)


def test_the_cap_is_raised_by_the_same_setting(tmp_path):
    f = tmp_path / "uniform.pomdp"
    f.write_text(pomdp(300, 2, t="T: * uniform"))  # 180,000 cells: 11.5 MB by the estimate
    r = run_limited("validate", f, env={"MOMDP_MAX_STATES": "1000"})
    assert r.returncode == 2 and "beyond the memory cap of 1.02 MB" in r.stderr and "MOMDP_MAX_STATES=1,000" in r.stderr
    r = run_limited("validate", f, env={"MOMDP_MAX_STATES": "100000"})
    assert r.returncode == 0, r.stderr


def test_validate_dev_zero_is_refused_at_once():
    r = run_limited("validate", "/dev/zero")
    assert r.returncode == 2 and r.stderr == "error: /dev/zero: is a character device, not a regular file; only files are read\n"


@pytest.mark.parametrize("path", ["/dev/zero", "/dev/urandom", "/tmp"])
def test_inputs_that_are_not_regular_files_are_refused(path, tmp_path):
    from click.testing import CliRunner

    from momdp_gen.cli.gen import main
    for args in (["validate", path], ["learn", path, "-o", tmp_path / "p.toml"],
                 ["generate", "--config", path, "-o", tmp_path / "m.pomdpx"],
                 ["audit", POLICIES / "compliance.pomdpx", path], ["polgraph-import", path]):
        r = CliRunner().invoke(main, [str(a) for a in args])
        assert r.exit_code == 2 and r.stderr.startswith(f"error: {path}: is a ") and "not a regular file" in r.stderr
    assert list(tmp_path.iterdir()) == []


def test_fifo_input_is_refused_without_blocking(tmp_path):
    fifo = tmp_path / "m.pomdp"
    os.mkfifo(fifo)
    r = run_limited("validate", fifo)
    assert r.returncode == 2 and "is a fifo or pipe, not a regular file" in r.stderr


def test_inputs_beyond_the_size_cap_are_refused_unread(tmp_path):
    f = tmp_path / "big.pomdp"
    with open(f, "wb") as fh:  # sparse: 600 MB that take no disk
        fh.truncate(600_000_000)
    r = run_limited("validate", f)
    assert r.returncode == 2 and "is 600 MB, beyond the input size cap of 512 MB" in r.stderr
    r = run_limited("audit", POLICIES / "compliance.pomdpx", f)
    assert r.returncode == 2 and "beyond the input size cap" in r.stderr


def test_policy_declaring_huge_vectors_is_refused(tmp_path):
    p = tmp_path / "p.policy"
    p.write_text('<?xml version="1.0"?><Policy><AlphaVector vectorLength="1000000000" numObsValue="1" '
                 'numVectors="1"><Vector action="0" obsValue="0">1</Vector></AlphaVector></Policy>')
    r = run_limited("audit", POLICIES / "compliance.pomdpx", p)
    assert r.returncode == 2 and "vectorLength 1,000,000,000: 1,000,000,000 states, beyond the cap" in r.stderr


@pytest.mark.parametrize("name, text", [
    ("r.pomdp", pomdp(2, 2, r="R: * : * : * : * 1e308")),
    ("r.pomdpx", POMDPX.format(n=3, o=2, t="identity", r="1e308")),
    ("neg.pomdp", pomdp(2, 2, r="R: * : * : * : * -1e307")),
])
def test_overflowing_value_bound_is_refused(tmp_path, name, text):
    f = tmp_path / name
    f.write_text(text)
    r = run_limited("solve", f, "--quiet", "-o", tmp_path / "p.policy")
    assert r.returncode == 2 and "bound the value by" in r.stderr and "rescale the rewards" in r.stderr
    assert r.stderr.count("\n") == 1 and not (tmp_path / "p.policy").exists()


def test_large_finite_rewards_solve_without_inf_or_nan(tmp_path):
    f = tmp_path / "r.pomdp"
    f.write_text(pomdp(2, 2, r="R: * : * : * : * 1e300"))
    r = run_limited("solve", f, "-o", tmp_path / "p.policy")
    assert r.returncode == 0, r.stderr
    text = r.stdout + r.stderr + (tmp_path / "p.policy").read_text()
    # as numbers: "inf"/"nan" tokens, not words such as "fast informed bound"
    assert not re.search(r"(?<![a-z])[-+]?(inf|infinity|nan)(?![a-z])", text.lower()), text


def test_configuration_rewards_that_overflow_are_refused():
    from momdp_gen.errors import MomdpError
    from momdp_gen.tasks.config import build_config
    with pytest.raises(MomdpError, match="bound the value by"):
        build_config(overrides=["reward_optimal=1e308"])


def test_a_policy_graph_stops_at_the_node_cap(monkeypatch):
    """A deep graph of a large policy (RockSample's took 6.7 GB) stops at a cap derived
    from the memory cap, in one line; here the cap is lowered to show it."""
    from momdp_gen.errors import MomdpError
    from momdp_gen.formats.policy import appl as appl_policy
    from momdp_gen.load import load_model
    from momdp_gen.policygraph import graph as gr
    from momdp_gen.runtime import limits
    m = load_model(POLICIES / "compliance.pomdpx")
    p = appl_policy.read(POLICIES / "compliance.policy")
    assert limits.graph_node_cap(m.n_y) > 100_000
    monkeypatch.setattr(limits, "graph_node_cap", lambda n_y: 50)
    with pytest.raises(MomdpError, match="the policy graph passes 50 nodes .* lower --max-depth"):
        gr.build(m, p, max_depth=60)
    assert gr.build(m, p, max_depth=2).number_of_nodes() < 50


def test_repeated_wildcard_reward_statements_count_against_the_cap(tmp_path, monkeypatch):
    """`R: * : * : * : * v` is kept compact over (a, s), but 60,000 of them took 2.6 GB
    uncounted; each now counts its cells, and the refusal says what came before it."""
    from momdp_gen.errors import ParseError
    from momdp_gen.formats.cassandra import read as pomdp_read
    monkeypatch.setenv("MOMDP_MAX_STATES", "1000")  # a cap of about 1 MB
    f = tmp_path / "r.pomdp"
    f.write_text("discount: 0.9\nvalues: reward\nstates: 10\nactions: 2\nobservations: 2\nstart: uniform\n"
                 "T: * : * : * 0.1\nO: * : * : * 0.5\n" + "R: * : * : * : * 1\n" * 1000)
    with pytest.raises(ParseError, match=r"r.pomdp:\d+: this R statement \(20 cells\) needs about .* more, after "):
        pomdp_read.read(f)


def test_the_default_cap_is_what_8_gb_hold_at_a_state_s_cost(monkeypatch):
    """Issue 25: generating and solving peaks at 0.7-1.0 kB a state (`make
    bench-scale`); at STATE_BYTES (1 kB) each, the default cap needs 8 GB, and the
    generator's refusal says what it would need and what this machine's memory holds."""
    from momdp_gen.runtime import limits
    monkeypatch.delenv("MOMDP_MAX_STATES", raising=False)
    assert limits.max_states() == 8_000_000 == 8 * 10 ** 9 // limits.STATE_BYTES
    assert limits.memory_cap() == 8_000_000 * 1024 and limits.input_cap() == 512_000_000
    monkeypatch.setattr(limits, "machine_memory", lambda: 16 * 2 ** 30)
    assert limits.machine_states() == 12_884_901  # three quarters of 16 GiB at 1,000 bytes a state
    assert limits.too_many_states(8_000_000) == ("over 7.45 GiB to generate and solve; this machine's "
                                                 "16 GiB would hold about 12,800,000")
    monkeypatch.setattr(limits, "machine_memory", lambda: None)  # a system that does not say
    assert limits.machine_states() is None
    assert limits.too_many_states(1000) == "over 1 MB to generate and solve"


def test_the_generator_s_refusal_names_the_memory_and_the_machine(monkeypatch):
    from momdp_gen.errors import ConfigError
    from momdp_gen.runtime import limits
    from momdp_gen.tasks import build_model
    from momdp_gen.tasks.config import build_config
    monkeypatch.setenv("MOMDP_MAX_STATES", "1000")  # the compliance model has 1,650 states
    monkeypatch.setattr(limits, "machine_memory", lambda: 4 * 2 ** 30)
    with pytest.raises(ConfigError) as err:
        build_model(build_config(variant="compliance"))
    assert str(err.value) == ("key 'history': history=1 with positions=10 gives more than 1,000 states "
                              "(observable x hidden), over 1 MB to generate and solve; this machine's 4 GiB "
                              "would hold about 3,200,000; lower history or positions (or raise MOMDP_MAX_STATES)")
