"""The robots a participant plays with: a solved policy run by the Executor (the
belief update `serve` uses), or the probing data-collection robot of `collect`.
A round is rebuilt after a restart by replaying its recorded moves."""
from __future__ import annotations

from ..errors import MomdpError
from ..learn import PAPER_VOCABULARY
from ..tasks.config import build_config
from ..tasks.table import CCW, CW, TableTask
from .conditions import LOG_OF_VARIANT

MODE = PAPER_VOCABULARY.mode_of          # robot action -> the mode it stands for (None: say_state)
TASK = frozenset(PAPER_VOCABULARY.task)  # the rotations
COMMAND = frozenset(PAPER_VOCABULARY.command)


def table_task(model) -> TableTask | None:
    """The table task behind a model, or None."""
    task = getattr(model, "task", None)
    return task if isinstance(task, TableTask) else None


class Robot:
    """What a condition shares between its participants: the model, policy and task."""

    def __init__(self, cond, max_steps: int = 40):
        from ..formats.policy import imported as policy_import
        from ..load import load_model
        self.cond, self.max_steps = cond, max_steps
        self.model = self.policy = self.dyn = None
        if cond.robot == "probe":
            task = (TableTask(build_config(variant="full")) if cond.model == "paper"
                    else table_task(load_model(cond.model)))
        else:
            from ..belief import Dynamics
            self.model = load_model(cond.model)
            self.policy = policy_import.load(cond.policy, self.model).policy  # APPL, pomdp-solve or ZMDP
            task = table_task(self.model)
            self.dyn = Dynamics(self.model)
        if task is None:
            raise MomdpError(f"condition {cond.name!r}: {cond.model} is not a table-carrying model "
                             "(a POMDPX momdp-gen generated, a TOML configuration, or paper)")
        self.task = task
        cfg = task.cfg
        if cond.robot == "policy":
            acts = self.task.actions
            if cond.opening and "say_state" not in acts:
                raise MomdpError(f"condition {cond.name!r}: opening say_state, but the {cfg['variant']} "
                                 "model has no say_state action")
            if cond.log is None:
                cond.log = LOG_OF_VARIANT.get(cfg["variant"])
                if cond.log is None:
                    raise MomdpError(f"condition {cond.name!r}: set log = \"action\", \"verbal\" or \"state\" "
                                     f"(learn's label for the {cfg['variant']} model's steps)")
        elif cond.log is None:
            cond.log = "state" if cond.opening else "action"

    def new_round(self, rnd: int, previous_goal: str | None = None) -> "Round":
        return Round(self, rnd, previous_goal)


class Round:
    """One round: the table's state, the robot's belief (policy) or probing mode."""

    def __init__(self, robot: Robot, rnd: int, previous_goal: str | None):
        self.robot, self.rnd = robot, rnd
        self.task = robot.task
        self.opening = robot.cond.opening.get(rnd)
        self.steps = 0
        self.outcome = None
        if robot.model is not None:
            from ..online.executor import Executor
            self.ex = Executor(robot.model, robot.policy, robot.cond.lookahead, robot.dyn)
            self.s = self.task.states[self.ex.x]
        else:
            self.ex = None
            self.s = self.task.start_state
            # the paper's round 2: toward the goal other than the one reached before
            self.mode = CCW if (self.opening and previous_goal == self.task.goals[0]) else CW
            self.agreed = False
            self.h_prev = None

    @property
    def angle(self) -> float:
        return self.task.angle_of(self.s)

    def _probe_action(self) -> str:
        if self.steps == 0 and self.opening:
            return "say_state"
        if self.agreed:
            self.mode = CCW if self.mode == CW else CW
        command = self.robot.cond.log == "verbal" and (self.h_prev is None or self.h_prev != self.mode)
        return ("say_" if command else "rotate_") + self.mode

    def play(self, move: str, action: str | None = None) -> dict:
        """The robot's action for this step (or the recorded one, on replay) with the
        human's move; returns the step's record."""
        if self.outcome is not None:
            raise ValueError("the round is over")
        if move not in (CW, CCW):
            raise ValueError("a move is cw or ccw")
        x = self.s
        if self.ex is not None:
            acts = self.task.actions
            if action is None:
                a = acts.index("say_state") if self.steps == 0 and self.opening else self.ex.act()
            elif action in acts:
                a = acts.index(action)
            else:
                raise ValueError(f"recorded action {action!r} is not one of the model's")
            action = acts[a]
            s2 = self.task.step(x, action, move)
            p = self.ex.observe(self.task.index[s2], action=a)
            belief = {k: [round(float(v), 6) for v in b]
                      for k, b in self.robot.model.hidden_marginals(self.ex.b).items()}
        else:
            if action is None:
                action = self._probe_action()
            elif action not in MODE:
                raise ValueError(f"recorded action {action!r} is not a robot action")
            s2 = self.task.step(x, action, move)
            entry = MODE[action] if action != "say_state" else (x[2][-1] if not isinstance(x, str) else None)
            if action != "say_state":
                self.mode = MODE[action]
            self.agreed = action in TASK and move == entry
            self.h_prev = move
            p, belief = None, None
        self.steps += 1
        self.s = s2
        if isinstance(s2, str):
            self.outcome = s2
        elif self.steps >= self.robot.max_steps:
            self.outcome = "none"
        return {"step": self.steps, "x": self.task.state_name(x), "action": action, "human": move, "next_x": self.task.state_name(s2),
                "probability": p, "belief": belief, "outcome": self.outcome,
                "agreed": action in TASK and move == MODE[action],
                "command": action in COMMAND}
