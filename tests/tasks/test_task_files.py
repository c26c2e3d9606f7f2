"""Tasks beyond the table (TASKS.md): task files, the general generator over n modes,
the table written as a task file, the shipped examples, broken task files."""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from momdp_gen import sarsop
from momdp_gen.errors import ConfigError
from momdp_gen.formats.pomdpx import write as pomdpx_write
from momdp_gen.load import load_model
from momdp_gen.tasks import build_model
from momdp_gen.tasks.config import build_config

from tests.helpers import BROKEN_TASKS, EXAMPLES, EXPECTED, ROOT, VARIANTS, needs_appl, real_pomdpsol


def line_task(tmp_path, positions=10, start=5, rewards=(20.0, 15.0), p_ccw=0.5) -> Path:
    """The table as a task file, states p0 .. p{positions-1} written out one by one."""
    last = positions - 1
    moves = "\n".join(f'p{i} = {{ cw = "p{i - 1}", ccw = "p{i + 1}" }}' for i in range(1, last))
    text = (f'[task]\nname = "table"\nmodes = ["cw", "ccw"]\nstart = "p{start}"\n'
            f'goals = {{ p0 = {rewards[0]}, p{last} = {rewards[1]} }}\n'
            'actions = { cw = "rotate_cw", ccw = "rotate_ccw" }\n'
            f'p_start = {{ cw = {1 - p_ccw}, ccw = {p_ccw} }}\n\n[task.move]\n{moves}\n')
    path = tmp_path / f"line{positions}.toml"
    path.write_text(text)
    return path


def in_process(module, *args, stdin=None):
    """A command of `momdp-gen` (cli.gen) or `momdp-run` (cli.run) run by click in this process."""
    import importlib

    from click.testing import CliRunner
    return CliRunner().invoke(importlib.import_module(module).main, list(args), input=stdin)


def same_model(a, b, rename):
    """Two models equal but for the observable states' names (mapped by `rename`)."""
    assert (a.n_x, a.n_y, a.n_a) == (b.n_x, b.n_y, b.n_a)
    assert a.action_names == b.action_names and a.y_names == b.y_names
    assert [rename(n) for n in a.x_names] == b.x_names
    assert np.array_equal(a.initial, b.initial) and np.array_equal(a.reward, b.reward)
    for ta, tb in zip(a.transitions, b.transitions):
        for f in ("x", "y", "x2", "y2", "p"):
            assert np.array_equal(getattr(ta, f), getattr(tb, f))


def table_names(positions):
    def rename(name):
        head = name.split("_", 1)
        if head[0] == "p0":
            return "goal1"
        if head[0] == f"p{positions - 1}":
            return "goal2"
        return "t" + name[1:] if name.startswith("p") else name
    return rename


# --- the table as a task file ------------------------------------------------------

@pytest.mark.parametrize("variant", VARIANTS)
def test_table_task_file_gives_model_md_values(variant, paper_models):
    """TASKS.md's file of the table: MODEL.md's counts and value, for every variant."""
    m = build_model(build_config(files=[EXAMPLES / "table.toml"], variant=variant))
    same_model(m, paper_models[variant], table_names(10))
    n_x, n_y, value = EXPECTED[variant]
    assert (m.n_x, m.n_y) == (n_x, n_y)
    res = sarsop.solve(m, 1e-3)
    assert abs(res.lower - value) < 1.5e-3


@pytest.mark.parametrize("variant, overrides, positions", [
    ("compliance", ["history=2"], 10),
    ("full", ["history=2", "verbal_cost=-0.5"], 10),
    ("full", ["noise=0.1"], 10),
    ("state_conveying", ["noise=0.05", "history=2"], 10),
    ("compliance", [], 14),
    ("full", [], 14),
])
def test_table_task_file_equals_table_preset(tmp_path, variant, overrides, positions):
    """The same counts and value as the table preset, off the paper's configuration too."""
    start = positions // 2
    task = build_model(build_config(files=[line_task(tmp_path, positions, start)], overrides=overrides,
                                    variant=variant))
    table = build_model(build_config(overrides=overrides + [f"positions={positions}", f"start={start}"],
                                     variant=variant))
    same_model(task, table, table_names(positions))
    a, b = sarsop.solve(task, 1e-3), sarsop.solve(table, 1e-3)
    assert abs(a.lower - b.lower) < 1e-9 and abs(a.upper - b.upper) < 1e-9


def test_line_family_is_the_table_preset():
    """`family = "line"` builds the table from the configuration's keys: the same file as
    the preset, but for the Description, which names the task."""
    import tomllib
    keys = ["positions=14", "start=6"]
    a = pomdpx_write.to_bytes(build_model(build_config(overrides=keys, variant="full")))
    b = pomdpx_write.to_bytes(build_model(build_config(files=[EXAMPLES / "line.toml"], overrides=keys,
                                                       variant="full")))

    def body(data):
        return data.split(b"<Description>")[0] + data.split(b"</Description>")[1]
    assert body(a) == body(b)
    desc = b.split(b"[momdp-gen configuration]\n")[1].split(b"</Description>")[0]
    assert tomllib.loads(desc.decode())["task"]["family"] == "line"


def test_a_task_keeps_its_names_through_pomdpx(tmp_path):
    """The Description carries the task; reading the file restores it, names and all."""
    cfg = build_config(files=[EXAMPLES / "doors.toml"], variant="full")
    m = build_model(cfg)
    out = tmp_path / "doors.pomdpx"
    pomdpx_write.write(m, out)
    assert b"[task.move]" in out.read_bytes() and b"door_ahead = 20.0" in out.read_bytes()
    back = load_model(out)
    assert back.x_names == m.x_names and back.action_names == m.action_names
    assert back.task is not None and back.task.cfg["task"] == cfg["task"] and back.task.name == "doors"
    assert pomdpx_write.to_bytes(back) == out.read_bytes()


# --- the human model over n modes ------------------------------------------------------

def doors(variant="full", overrides=()):
    return build_model(build_config(files=[EXAMPLES / "doors.toml"], variant=variant, overrides=list(overrides)))


def next_dist(m, x, action, y):
    """P(x' | x, action, y) as {name: p}, summed over y'."""
    t = m.transitions[m.action_names.index(action)]
    xi = m.x_names.index(x)
    sel = (t.x == xi) & (t.y == y)
    out = {}
    for x2, p in zip(t.x2[sel], t.p[sel]):
        out[m.x_names[x2]] = out.get(m.x_names[x2], 0.0) + float(p)
    return out


def test_n_modes_actions_and_first_move():
    m = doors()
    assert m.action_names == ["carry_left", "carry_ahead", "carry_right", "say_left", "say_ahead",
                              "say_right", "say_state"]
    assert m.x_names[0] == "hall_h-none_r-none_b0" and m.x_names[-4:] == ["door_left", "door_ahead",
                                                                           "door_right", "done"]
    # the first move follows p_start (left 0.6, ahead 0.2, right 0.2) whatever y is
    for y in (0, 7, 24):
        assert next_dist(m, "hall_h-none_r-none_b0", "carry_ahead", y) == pytest.approx(
            {"hall_h-left_r-ahead_b0": 0.6, "ahead1_h-ahead_r-ahead_b0": 0.2, "hall_h-right_r-ahead_b0": 0.2})


def test_n_modes_adaptation_compliance_and_noise():
    m = doors()
    levels = [0.0, 0.25, 0.5, 0.75, 1.0]
    for ai, alpha in enumerate(levels):
        for ci, c in enumerate(levels):
            y = ai * 5 + ci
            # step 4: the robot's mode with probability alpha, else the human's own
            d = next_dist(m, "hall_h-left_r-ahead_b0", "carry_right", y)
            assert d.get("hall_h-ahead_r-right_b0", 0) == pytest.approx(alpha)
            assert d.get("hall_h-left_r-right_b0", 0) == pytest.approx(1 - alpha)
            assert "right1_h-right_r-right_b0" not in d  # the third mode never comes up
            # step 2: after a command, the commanded mode with probability c
            d = next_dist(m, "hall_h-left_r-right_b1", "carry_ahead", y)
            assert d.get("hall_h-right_r-ahead_b0", 0) == pytest.approx(c)
    noisy = doors(overrides=["noise=0.3"])
    d = next_dist(noisy, "hall_h-left_r-ahead_b0", "carry_left", 4 * 5)  # alpha = 1
    assert d == pytest.approx({"left1_h-left_r-left_b0": 0.1, "hall_h-ahead_r-left_b0": 0.8,
                               "hall_h-right_r-left_b0": 0.1})


def test_majority_over_three_modes_ties_to_the_most_recent():
    """With alpha = 0 a say_state leaves the human on maj(h): at every three-way tie of
    history 3, the newest entry."""
    m = doors("state_conveying", ["history=3"])
    ties = 0
    for name in m.x_names:
        if "_h-" not in name or not name.endswith("_b0"):
            continue
        s, rest = name.split("_h-")
        h, r = (part.split("-") for part in rest[:-3].split("_r-"))
        if "none" in h:
            continue
        counts = {mode: h.count(mode) for mode in h}
        top = max(counts.values())
        expected = next(mode for mode in reversed(h) if counts[mode] == top)
        ties += len(set(h)) == 3
        x2 = f"{s}_h-{'-'.join(h[1:] + [expected])}_r-{'-'.join(r[1:] + [r[-1]])}_b0"
        assert next_dist(m, name, "say_state", 0) == {x2: 1.0}
    assert ties > 0


def test_disagree_rule_moves_the_task():
    m = build_model(build_config(files=[EXAMPLES / "ramp.toml"]))
    # alpha = 0, c = 0: the human keeps heading down while the robot pulls up
    assert next_dist(m, "r3_h-down_r-up_b0", "carry_up", 0) == {"r2_h-down_r-up_b0": 1.0}
    assert next_dist(m, "r1_h-down_r-up_b0", "carry_up", 0) == {"floor": 1.0}
    # the other disagreement (human up, robot down) has no rule: the box stays
    x = next(n for n in m.x_names if n.startswith("r3_h-up_r-down"))
    assert next_dist(m, x, "carry_down", 0) == {"r3_h-up_r-down_b0": 1.0}


def test_goal_rewards_terminal_states_and_verbal_cost():
    m = doors(overrides=["verbal_cost=-0.5"])
    for goal, value in (("door_left", 15.0), ("door_ahead", 20.0), ("door_right", 10.0), ("done", 0.0)):
        xi = m.x_names.index(goal)
        assert np.all(m.reward[:, xi, :] == value)
        for t in m.transitions:  # every action leads on to done
            assert set(t.x2[t.x == xi]) == {m.x_names.index("done")}
    hall = m.x_names.index("hall_h-none_r-none_b0")
    assert [m.reward[a, hall, 0] for a in range(m.n_a)] == [0, 0, 0, -0.5, -0.5, -0.5, -0.5]


def test_a_task_past_the_state_cap_is_refused(monkeypatch, tmp_path):
    monkeypatch.setenv("MOMDP_MAX_STATES", "2000")  # doors/compliance has 89 x 25 = 2,225
    with pytest.raises(ConfigError, match=r"key 'history': history=1 with the task 'doors' \(5 states, "
                                          r"3 modes\) gives more than 2,000 states"):
        doors("compliance")
    out = tmp_path / "big.pomdpx"
    r = subprocess.run([sys.executable, "-m", "momdp_gen.cli.gen", "generate", "--config", str(EXAMPLES / "doors.toml"),
                        "--set", "history=2", "-o", str(out)], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.returncode == 2 and not out.exists()
    assert r.stderr.startswith("error: key 'history': history=2 with the task 'doors'") and r.stderr.count("\n") == 1


# --- broken task files ---------------------------------------------------------------------

CASES = [line.split("\t") for line in (BROKEN_TASKS / "EXPECTED.tsv").read_text().splitlines()[1:]]


@pytest.mark.parametrize("name, message", CASES, ids=[c[0] for c in CASES])
def test_broken_task_file(name, message):
    path = BROKEN_TASKS / name
    with pytest.raises(ConfigError) as err:
        build_config(files=[path])
    text = str(err.value)
    assert text.startswith(f"{path}: ") and message in text and "\n" not in text


def test_cli_broken_task_file_is_one_line_and_writes_nothing(tmp_path):
    out = tmp_path / "m.pomdpx"
    for name in ("missing_move.toml", "unreachable_goal.toml", "one_mode.toml"):
        r = subprocess.run([sys.executable, "-m", "momdp_gen.cli.gen", "generate", "--config", str(BROKEN_TASKS / name),
                            "-o", str(out)], capture_output=True, text=True, cwd=ROOT)
        assert r.returncode == 2 and r.stderr.startswith("error: ") and r.stderr.count("\n") == 1
        assert "key 'task." in r.stderr and "Traceback" not in r.stderr
    assert list(tmp_path.iterdir()) == []


# --- the shipped examples ------------------------------------------------------------------

EXAMPLE_TASKS = ["doors", "ramp"]


@pytest.fixture(scope="module")
def solved_examples():
    out = {}
    for name in EXAMPLE_TASKS:
        m = build_model(build_config(files=[EXAMPLES / f"{name}.toml"], variant="full"))
        out[name] = (m, sarsop.solve(m, 1e-3))
    return out


@pytest.mark.parametrize("name", EXAMPLE_TASKS)
def test_example_solves_and_audits(solved_examples, name):
    from momdp_gen.policygraph import audit as au
    m, res = solved_examples[name]
    m.check(1e-9)
    assert res.upper - res.lower < 1e-3
    report = au.audit(m, res.policy)
    assert report["ok"] and report["nodes_not_reaching_terminal"] == 0
    assert abs(report["controller_value"] - res.lower) < 1e-3


@needs_appl
@pytest.mark.parametrize("name", EXAMPLE_TASKS)
def test_example_appl_agrees_on_the_value(tmp_path, solved_examples, name):
    from momdp_gen.external.appl import parse_output
    m, res = solved_examples[name]
    f = tmp_path / f"{name}.pomdpx"
    pomdpx_write.write(m, f)
    out = subprocess.run([real_pomdpsol(), str(f), "--precision", "1e-3", "-o", str(tmp_path / "a.policy")],
                         capture_output=True, text=True, cwd=tmp_path)
    assert out.returncode == 0, out.stdout[-500:]
    assert abs(parse_output(out.stdout).lower - res.lower) < 1.5e-3


# --- learning for n modes ------------------------------------------------------------------

T_COMPLIANCE = [[0.5, 0, 0, 0, 0.5], [0, 0.5, 0, 0, 0.5], [0, 0, 0.5, 0, 0.5], [0, 0, 0, 0.5, 0.5], [0, 0, 0, 0, 1]]


def within_sampling_error(got, exp, est, key, levels, delta=0.25):
    """Each pooled row within 4 standard errors of its users' count (and 0.04 for the
    rounding of per-user estimates to the nearest level)."""
    lvl = est[est["estimate"] == key]["level"].values
    for i, lv in enumerate(levels):
        n = max(1, int(np.sum(np.abs(lvl - lv) <= delta + 1e-9)))
        tol = 4 * np.sqrt(exp[i] * (1 - exp[i]) / n) + 0.04
        assert np.all(np.abs(np.array(got[i]) - exp[i]) <= tol), (key, i, got[i], exp[i])


def test_three_mode_population_is_learned_back():
    """Logs in the doors task's names, from a known population: priors, t_alpha and
    t_compliance (state rounds with commands in both) come back within sampling error."""
    from momdp_gen import learn
    from momdp_gen.tasks.spec import resolve

    from tests.test_learn import expected_t_alpha
    cfg = build_config(files=[EXAMPLES / "doors.toml"], variant="full")
    words = learn.Vocabulary.of(cfg)
    pa, pc, ta, lv = cfg["prior_alpha"], cfg["prior_compliance"], cfg["t_alpha"], cfg["levels"]
    df = learn.simulate_logs(1200, pa, pc, ta, lv, steps=120, seed=5, vocabulary=words,
                             p_start=resolve(cfg).p_start, t_compliance=T_COMPLIANCE, state_commands=True)
    assert set(df["human"]) == {"left", "ahead", "right"}
    assert set(df["robot"]) == {"carry_left", "carry_ahead", "carry_right", "say_left", "say_ahead", "say_right",
                                "say_state"}
    first = df[df["step"] == 1]
    assert abs((first[first["robot"] != "say_state"]["human"] == "left").mean() - 0.6) < 0.06  # p_start
    res = learn.learn(df.assign(line=np.arange(len(df)) + 2), lv, 0.25, words)
    est = res.estimates
    for got, want, key in ((res.prior_alpha, pa, "alpha"), (res.prior_compliance, pc, "compliance")):
        users = int((est["estimate"] == key).sum())
        sd = np.sqrt(np.array(want) * (1 - np.array(want)) / users)
        assert np.all(np.abs(np.array(got) - want) <= 4 * sd + 0.01), (key, got, want)
    within_sampling_error(res.t_alpha, expected_t_alpha(pa, ta, lv), est, "alpha_round1", lv)
    within_sampling_error(res.t_compliance, expected_t_alpha(pc, T_COMPLIANCE, lv), est, "compliance_round1", lv)
    assert "t_compliance = [" in res.to_toml()


def test_cli_collect_and_learn_a_task(tmp_path):
    logs, pri, pop = tmp_path / "l.csv", tmp_path / "p.toml", tmp_path / "pop.toml"
    pop.write_text(f"t_compliance = {T_COMPLIANCE}\n")
    doors = str(EXAMPLES / "doors.toml")

    def run(*a):
        r = in_process(*a)
        return subprocess.CompletedProcess(a, r.exit_code, r.stdout, r.stderr)
    r = run("momdp_gen.cli.run", "collect", "--task", doors, "--population", str(pop), "--state-commands", "--users", "60",
            "--steps", "40", "-o", str(logs))
    assert r.returncode == 0, r.stderr
    assert "carry_ahead" in logs.read_text()
    r = run("momdp_gen.cli.gen", "learn", str(logs), "--task", doors, "-o", str(pri))
    assert r.returncode == 0, r.stderr
    assert "compliance round 1: " in r.stdout and "t_compliance = [" in pri.read_text()
    # the learned configuration goes with the task file into the generator
    r = run("momdp_gen.cli.gen", "info", "--config", doors, "--config", str(pri), "--variant", "full")
    assert r.returncode == 0 and "actions: 7 (carry_left" in r.stdout
    # logs in other names than the task's: the line and the names
    r = run("momdp_gen.cli.gen", "learn", str(logs), "-o", str(tmp_path / "q.toml"))
    assert r.returncode == 2 and ":2: unknown robot action" in r.stderr and r.stderr.count("\n") == 1


# --- the examples simulated, and the tools on a task -------------------------------------

@pytest.mark.parametrize("name, hidden, script, goal", [
    ("doors", (0.0, 1.0), ["left"], "door_ahead"),    # a compliant human follows the command ahead
    ("doors", (0.0, 0.0), ["left"], "door_left"),     # nothing moves her, say_state neither: the robot gives in
    ("ramp", (1.0, 1.0), ["down"], "dock"),
    ("ramp", (0.0, 0.0), ["down"], "floor"),
])
def test_example_simulated(solved_examples, name, hidden, script, goal):
    from momdp_gen.online.simulate import run_episode, symbols
    from momdp_gen.online.study import run_study
    m, res = solved_examples[name]
    fixed = {"alpha": hidden[0], "compliance": hidden[1]}
    run = run_episode(m, res.policy, *hidden, script=script, rng=np.random.default_rng(1), after_say_state=fixed)
    assert run[-1].next_x == goal, symbols(m.task, run)
    assert all(st.human in m.task.modes and st.action in m.action_names for st in run)
    study = run_study(m, res.policy, 300, seed=2)
    assert study["goal"] == ("door_ahead" if name == "doors" else "dock") and 0 < study["rate"] <= 1
    # the study's mean return estimates the policy's value at the initial belief
    assert abs(study["mean_return"] - res.lower) < 1.0


def test_cli_on_a_task_speaks_its_names(tmp_path):
    doors = str(EXAMPLES / "doors.toml")
    model, policy = tmp_path / "d.pomdpx", tmp_path / "d.policy"

    def run(*a, stdin=None):  # in this process: the same commands, without a start-up each
        r = in_process(*a, stdin=stdin)
        assert r.exit_code == 0, r.output
        return r.stdout
    run("momdp_gen.cli.gen", "generate", "--config", doors, "-o", str(model))
    assert "task: doors (3 modes: left, ahead, right; goals: door_left 15" in run("momdp_gen.cli.gen", "info", str(model))
    run("momdp_gen.cli.gen", "solve", str(model), "--solver", "native", "--quiet", "-o", str(policy))
    out = run("momdp_gen.cli.run", "simulate", str(model), str(policy), "--hidden", "alpha=0,compliance=1",
              "--human-script", "left")
    assert "Let's take the table through the door ahead." in out and "end: door_ahead" in out
    assert "left/say_ahead" in out
    dot = tmp_path / "d.dot"
    run("momdp_gen.cli.gen", "graph", str(model), str(policy), "--max-depth", "2", "-o", str(dot))
    assert "hall\\l" in dot.read_text() and "door ahead" in dot.read_text()
    out = run("momdp_gen.cli.gen", "audit", str(model), str(policy))
    assert "P(door_ahead)" in out and "checks: passed" in out
    out = run("momdp_gen.cli.run", "interactive", str(model), str(policy), stdin="left\nahead\nahead\nahead\nahead\n")
    assert out.startswith("You and the robot do the task 'doors'") and "the task reached door_ahead." in out


def test_task_text_limits_and_short_errors(tmp_path):
    """Issue 24: an utterance or a name past the documented limits is refused, and an error
    that quotes a value from the file stays one short line, whatever the file holds."""
    from momdp_gen.tasks.spec import MAX_NAME, MAX_SAY
    door = (EXAMPLES / "doors.toml").read_text()
    ok = door.replace("Let's take the table through the left door.", "x" * MAX_SAY)
    (tmp_path / "ok.toml").write_text(ok)
    build_config(files=[tmp_path / "ok.toml"])  # at the limit: fine
    bad = door.replace('hall = { left = "left1"', 'hall = { left = "' + "z" * 210_000 + '"')
    (tmp_path / "bad.toml").write_text(bad)
    with pytest.raises(ConfigError) as err:
        build_config(files=[tmp_path / "bad.toml"])
    assert "key 'task.move.hall.left': unknown state 'zzz" in str(err.value) and len(str(err.value)) < 600
    assert MAX_NAME == 64 and MAX_SAY == 300  # the README's numbers
