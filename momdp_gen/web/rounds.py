"""The rules of a session, shared by the pages and the JSON API: the rounds in
play (kept in memory, replayed from the database when not), a step, the goal
choice, the answers, and what a participant is shown about their own session.
A request the rules refuse raises Bad with the status and the message to show."""
from __future__ import annotations

import re
import threading
import time
import unicodedata
import weakref
from collections import OrderedDict

from ..tasks.config import build_config
from ..tasks.table import TableTask
from .conditions import Study
from .db import Store

TABLE = TableTask(build_config())  # the study is the paper's: the table's moves, goals and words
MOVES, GOALS = TABLE.modes, TABLE.goals


class Bad(Exception):
    """A request the participant's client got wrong: status and a message safe to show."""

    def __init__(self, status: int, message: str):
        super().__init__(message)
        self.status, self.message = status, message


class Live:
    """The rounds in play, one lock per participant; the database is the truth. A round
    not used for `idle` seconds (or beyond the `cache` used last) leaves memory and is
    replayed from the database when its participant comes back; a participant's lock
    lives while a request holds it."""

    def __init__(self, store: Store, study: Study, robots: dict, cache: int = 20000, idle: float = 1800.0,
                 clock=time.monotonic):
        self.store, self.study, self.robots, self.cache, self.idle, self.clock = (
            store, study, robots, cache, idle, clock)
        self.rounds: OrderedDict = OrderedDict()  # (participant, round) -> [Round, last used], oldest first
        self.guard = threading.Lock()
        self.locks: weakref.WeakValueDictionary = weakref.WeakValueDictionary()

    def lock(self, pid: int) -> threading.Lock:
        with self.guard:
            lock = self.locks.get(pid)
            if lock is None:
                lock = self.locks[pid] = threading.Lock()
            return lock

    def _evict(self, now: float) -> None:
        """Under the guard: the rounds idle too long, and the oldest beyond the cache."""
        while self.rounds:
            key, (_, used) = next(iter(self.rounds.items()))
            if len(self.rounds) <= self.cache and used > now - self.idle:
                break
            del self.rounds[key]

    def round(self, p: dict):
        """The participant's current round, replayed from its committed steps when not cached.
        A replay that ends the round (the study's max_steps was lowered, and the server
        restarted) records its end: the round returned is over (its `outcome` set)."""
        key = (p["id"], p["round"])
        with self.guard:
            now = self.clock()
            entry = self.rounds.get(key)
            if entry is not None:
                entry[1] = now
                self.rounds.move_to_end(key)
            self._evict(now)
            if entry is not None:
                return entry[0]
        prev = self.store.outcomes(p["id"]).get(p["round"] - 1)
        r = self.robots[p["condition"]].new_round(p["round"], prev)
        for st in self.store.steps(p["id"], p["round"]):
            if r.outcome is not None:  # more steps than the study's max_steps, lowered since
                break
            try:
                r.play(st["human"], st["action"])
            except ValueError:  # the condition's model changed under its recorded steps
                raise Bad(410, "your round cannot go on: the study's robot has changed since it began; "
                               "thank you for taking part") from None
            r.last = st | {"agreed": None}
        if r.outcome is not None:
            # the round is over by the study's present step limit: it ends as the limit
            # ends one (outcome none), and the participant goes on to what follows it
            self.store.end_round(p["id"], p["round"], r.outcome, r.steps, self.after_round(p["round"]))
            return r
        with self.guard:
            self.rounds[key] = [r, self.clock()]
            self._evict(self.clock())
        return r

    def settle(self, p: dict) -> dict:
        """The participant as they are now, moved on past what the study file no longer has
        (it changed, and the server restarted): a round beyond its `rounds` ends as the
        step limit ends one (outcome none, its steps kept) and its questions are not asked,
        so the participant goes on to the end questions, or is done; a questionnaire with
        no items left is passed."""
        rounds, rnd = self.study.rounds, p["round"]
        if p["phase"] == "play" and rnd > rounds:  # the rounds' key makes a second end (another request's) a no-op
            self.store.end_round(p["id"], rnd, "none", len(self.store.steps(p["id"], rnd)),
                                 self.after_questions(rounds))
        elif p["phase"] == "questions" and (rnd > rounds or not self.study.questions_after("round")):
            self.store.set_participant(p["id"], **self.after_questions(min(rnd, rounds)))
        elif p["phase"] == "final" and not self.study.questions_after("end"):
            self.store.set_participant(p["id"], phase="done", finished_at=time.time())
        else:
            return p
        self.forget(p)
        return self.store.participant_by_id(p["id"])

    def forget(self, p: dict):
        with self.guard:
            self.rounds.pop((p["id"], p["round"]), None)

    # --- the rules, shared by the pages and the API -----------------------------
    def after_round(self, rnd: int) -> dict:
        if self.study.questions_after("round"):
            return {"phase": "questions"}
        return self.after_questions(rnd)

    def after_questions(self, rnd: int) -> dict:
        if rnd < self.study.rounds:
            return {"phase": "play", "round": rnd + 1}
        if self.study.questions_after("end"):
            return {"phase": "final"}
        return {"phase": "done", "finished_at": time.time()}

    def goal(self, p: dict, goal) -> None:
        need_phase(p, "instructions")
        if goal not in GOALS:
            raise Bad(400, f"choose {' or '.join(GOALS)}")
        self.store.set_participant(p["id"], goal_pref=goal, phase="play")

    def step(self, p: dict, rnd, step, move) -> dict:
        for name, v in (("round", rnd), ("step", step)):
            if isinstance(v, bool) or not isinstance(v, int):
                raise Bad(400, f"{name} must be a whole number")
        if move not in MOVES:
            raise Bad(400, f"move must be {' or '.join(MOVES)}")
        with self.lock(p["id"]):
            p = self.settle(self.store.participant_by_id(p["id"]))
            if p["phase"] != "play" or rnd != p["round"]:
                raise Bad(409, "that round is not being played")
            r = self.round(p)
            if r.outcome is not None:
                raise Bad(409, "that round is over")
            if step <= r.steps:  # a retried or repeated request: what was recorded stands
                raise Bad(409, f"step {step} was already played")
            if step != r.steps + 1:
                raise Bad(409, f"the next step is {r.steps + 1}")
            try:
                rec = r.play(move)
                after = self.after_round(rnd) if rec["outcome"] else None
                stored = self.store.add_step(p["id"], rnd, rec, after)
            except BaseException:
                self.forget(p)  # the round in memory moved on; the database did not
                raise
            if not stored:
                self.forget(p)
                raise Bad(409, f"step {step} was already played")
            r.last = rec
            if rec["outcome"]:
                self.forget(p)
        return rec

    def answer(self, p: dict, rnd, values) -> None:
        if isinstance(rnd, bool) or not isinstance(rnd, int):
            raise Bad(400, "round must be a whole number")
        p = self.settle(p)
        if p["phase"] not in ("questions", "final"):
            raise Bad(409, "no questions are open")
        want = p["round"] if p["phase"] == "questions" else 0
        if rnd != want:
            raise Bad(409, "those questions are not open")
        if not isinstance(values, dict):
            raise Bad(400, "answers must be an object of item: value")
        items = self.study.questions_after("round" if p["phase"] == "questions" else "end")
        known = {q.id for q in items}
        extra = sorted(set(values) - known)
        if extra:
            raise Bad(400, f"unknown question {str(extra[0])[:40]!r}")
        clean = {}
        for q in items:
            v = values.get(q.id)
            if v is None or v == "":
                if q.required:
                    raise Bad(400, f"please answer: {q.text}")
                continue
            clean[q.id] = check_answer(q, v)
        fields = (self.after_questions(p["round"]) if p["phase"] == "questions"
                  else {"phase": "done", "finished_at": time.time()})
        with self.lock(p["id"]):
            cur = self.store.participant_by_id(p["id"])
            if (cur["phase"], cur["round"]) != (p["phase"], p["round"]):
                raise Bad(409, "those questions were already answered")
            self.store.add_answers(p["id"], want, clean, fields)

    def view(self, p: dict) -> dict:
        """Everything a page or the API shows a participant about their own session."""
        p = self.settle(p)
        out = {"phase": p["phase"], "round": p["round"], "rounds": self.study.rounds}
        if p["phase"] == "play":
            r = self.round(p)
            if r.outcome is not None:  # ended just now, on replay: show what follows it
                return self.view(self.store.participant_by_id(p["id"]))
            out.update(step=r.steps, next_step=r.steps + 1, angle=r.angle, max_steps=self.study.max_steps)
            last = getattr(r, "last", None)
            out["last"] = describe(last) if last else None
            if r.steps == 0 and r.opening == "say_state":
                out["bubble"] = TABLE.utterance("say_state")
            elif last and last["action"].startswith("say"):
                out["bubble"] = TABLE.utterance(last["action"])
            if r.steps == 0 and p["round"] > 1:
                out["previous"] = self.store.outcomes(p["id"]).get(p["round"] - 1)
        elif p["phase"] in ("questions", "final"):
            if p["phase"] == "questions":
                out["outcome"] = self.store.outcomes(p["id"]).get(p["round"])
            out["questions"] = [q.__dict__ for q in self.study.questions_after(
                "round" if p["phase"] == "questions" else "end")]
        elif p["phase"] == "done":
            out["completion_code"] = p["completion_code"]
        return out


def need_phase(p, phase):
    if p["phase"] != phase:
        raise Bad(409, f"this session is at {p['phase']}, not {phase}")


def describe(rec: dict) -> dict:
    """The last step in words, the table's own (`TableTask.step_words`)."""
    text, robot = TABLE.step_words(rec["human"], rec["action"])
    return {"action": rec["action"], "human": rec["human"], "text": text, "robot": robot, "step": rec["step"]}


def check_answer(q, v):
    if q.kind == "likert":
        if isinstance(v, str):  # ASCII digits only: "²".isdigit() and "٣".isdecimal() are true too
            if not re.fullmatch(r"[0-9]{1,3}", v):
                raise Bad(400, f"{q.id}: a rating from 1 to {q.scale}")
            v = int(v)
        if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= q.scale:
            raise Bad(400, f"{q.id}: a rating from 1 to {q.scale}")
        return str(v)
    if q.kind == "choice":
        if v not in q.choices:
            raise Bad(400, f"{q.id}: not one of the choices")
        return v
    if not isinstance(v, str):
        raise Bad(400, f"{q.id}: text expected")
    v = unicodedata.normalize("NFC", v)
    v = "".join(ch for ch in v if ch in "\n\t" or unicodedata.category(ch)[0] != "C").strip()
    if len(v) > q.max_length:
        raise Bad(400, f"{q.id}: at most {q.max_length} characters")
    return v
