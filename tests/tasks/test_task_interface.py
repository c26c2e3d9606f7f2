"""The task interface: the table is one task, a task of another shape (three modes, a
line of five states) is another, and every part that simulates a human uses the task's
one human model."""
import numpy as np
import pytest

from momdp_gen import formats, learn, sarsop
from momdp_gen.load import load_model
from momdp_gen.policygraph import export, graph
from momdp_gen.tasks.base import Task
from momdp_gen.tasks.config import PAPER, build_config
from momdp_gen.tasks.human import draw
from momdp_gen.tasks.spec import DONE, NONE


class Line(Task):
    """Five states in a line, goals at both ends; modes left, wait, right (wait stays)."""

    name = "line"
    modes = ("left", "wait", "right")
    actions = ("go_left", "go_wait", "go_right")
    verbal = frozenset()
    goals = ("far", "near")

    @property
    def start_state(self):
        return (2, (NONE,), (NONE,), 0)

    @property
    def p_start(self):
        return np.array([0.2, 0.3, 0.5])

    def step(self, s, action, mode):
        if isinstance(s, str):
            return DONE
        pos, h, r, _ = s
        robot = action[3:]
        if robot == mode:
            pos += {"left": -1, "wait": 0, "right": 1}[mode]
        if pos == 0:
            return "far"
        if pos == 4:
            return "near"
        return (pos, h[1:] + (mode,), r[1:] + (robot,), 0)

    def goal_reward(self, goal):
        return 10.0 if goal == "far" else 5.0

    def state_name(self, s):
        return s if isinstance(s, str) else f"p{s[0]}_{s[1][0]}_{s[2][0]}"

    def state_label(self, x):
        s = self.states[x]
        return s if isinstance(s, str) else f"at {s[0]}"

    def utterance(self, action):
        return action

    def description(self):
        return "a line"


def line_task():
    return Line(dict(PAPER, variant="baseline"))


def test_another_task_builds_a_valid_model_that_solves():
    task = line_task()
    m = task.build_model()
    m.check()
    assert m.task is task and m.factors is not None
    assert m.x_names[-3:] == ["far", "near", "done"]
    # the first move follows p_start, whatever the hidden values
    x0 = int(np.argmax(m.initial.sum(axis=1)))
    assert np.allclose(task.move_distribution(x0), np.array([[0.2], [0.3], [0.5]]))
    res = sarsop.solve(m, 1e-3)
    assert res.upper - res.lower <= 1e-3
    g = graph.build(m, res.policy)
    assert export.label(m, g.nodes[g.graph["roots"][0]]).startswith("at 2")


def test_human_step_draws_the_move_distribution():
    task = line_task()
    rng = np.random.default_rng(0)
    x0 = task.index[task.start_state]
    counts = np.bincount([task.human_step(x0, 0, rng) for _ in range(20000)], minlength=3) / 20000
    assert np.allclose(counts, [0.2, 0.3, 0.5], atol=0.015)
    assert [draw([0.2, 0.3, 0.5], u) for u in (0.1, 0.49, 0.5, 0.79, 0.8, 0.999)] == [2, 2, 1, 1, 0, 0]
    assert draw([0.5, 0.5], 0.49) == 1 and draw([0.5, 0.5], 0.5) == 0  # ccw iff u < P(ccw)


def test_the_task_is_set_once_by_the_generator_and_the_reader(tmp_path):
    m = load_model("paper")
    assert m.task is not None and m.task.cfg["variant"] == "compliance"
    formats.write_model(m, tmp_path / "c.pomdpx")
    r = load_model(tmp_path / "c.pomdpx")
    assert r.task is not None and r.task.cfg == m.task.cfg and r.factors is not None
    formats.write_model(m, tmp_path / "c.pomdp")
    assert load_model(tmp_path / "c.pomdp").task is None  # the flat export names no task


def test_next_x_follows_the_move_rule():
    m = load_model("paper")
    task = m.task
    x0 = task.index[task.start_state]
    cw = task.modes.index("cw")
    x = task.next_x(x0, task.actions.index("rotate_cw"), cw)
    assert task.states[x] == (4, ("cw",), ("cw",), 0)
    assert task.next_x(task.index["goal1"], 0, cw) == task.index["done"]


@pytest.mark.parametrize("p_start", [0.0, 0.8])
def test_simulated_logs_honour_p_start_suboptimal(p_start):
    cfg = build_config(overrides=[f"p_start_suboptimal={p_start}"])
    df = learn.simulate_logs(400, cfg["prior_alpha"], cfg["prior_compliance"], cfg["t_alpha"], cfg["levels"],
                             steps=3, seed=1, conditions=("action",), p_start_suboptimal=p_start)
    first = df[df["step"] == 1]["human"]
    assert abs((first == "ccw").mean() - p_start) < 0.06
