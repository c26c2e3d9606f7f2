"""CONDITIONS.toml: the study a `momdp-run web` server runs (conditions, rounds,
questionnaire). Every error names the file and the key."""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import ConfigError
from ..learn import CONDITIONS as LOG_CONDITIONS
from ..tasks.config import parse_toml

NAME = re.compile(r"[A-Za-z][A-Za-z0-9_-]{0,31}")  # fullmatch only
# learn's condition label for a policy's variant (the paper's three conditions)
LOG_OF_VARIANT = {"baseline": "action", "compliance": "verbal", "state_conveying": "state"}
KINDS = ("likert", "choice", "text")
TOP_KEYS = {"title", "rounds", "max_steps", "condition", "question", "consent", "completion_code"}
COND_KEYS = {"name", "robot", "model", "policy", "log", "opening", "lookahead"}
QUESTION_KEYS = {"id", "text", "kind", "after", "scale", "low", "high", "choices", "required", "max_length"}
# web-export's participants table: these columns, round<N>_goal and round<N>_steps per round,
# then one per question (<id>_round<N> per round for an item asked after each round)
PARTICIPANT_COLUMNS = ("user", "condition", "log_condition", "external_id", "completion_code", "goal_preferred",
                       "phase", "complete")
FORM_FIELDS = ("csrf", "round")  # the questionnaire form's own fields, beside one per question

DEFAULT_QUESTIONS = [
    {"id": "trust", "kind": "likert", "after": "round", "scale": 5,
     "text": "The robot is trustworthy.", "low": "Strongly disagree", "high": "Strongly agree"},
    {"id": "comments", "kind": "text", "after": "end", "required": False,
     "text": "Please comment on the robot's behaviour."},
]
DEFAULT_CONSENT = ("You are invited to take part in a research study on how people and robots work "
                   "together. You will play a short online game with a simulated robot, twice, and "
                   "answer a few questions. It takes about five minutes. Taking part is voluntary: you "
                   "may stop at any time by closing the page. We record your moves in the game and your "
                   "answers, with no name or contact details.")


@dataclass
class Condition:
    name: str
    robot: str              # "policy" or "probe"
    model: str              # a model path (or `paper`), resolved against the file's folder
    policy: str | None
    log: str                # learn's condition label: action, verbal, state
    opening: dict = field(default_factory=dict)  # round -> forced first action (say_state)
    lookahead: bool = False


@dataclass
class Question:
    id: str
    text: str
    kind: str
    after: str              # "round" (after every round) or "end"
    scale: int = 5
    low: str = ""
    high: str = ""
    choices: tuple = ()
    required: bool = True
    max_length: int = 2000


@dataclass
class Study:
    title: str
    rounds: int
    max_steps: int
    conditions: list[Condition]
    questions: list[Question]
    consent: str
    completion_code: str | None
    path: Path | None = None

    def condition(self, name: str) -> Condition:
        return next(c for c in self.conditions if c.name == name)

    def questions_after(self, when: str) -> list[Question]:
        return [q for q in self.questions if q.after == when]


def _where(path, key):
    return f"{path}: key '{key}'"


def _unknown(path, table: dict, allowed: set, prefix: str):
    extra = sorted(set(table) - allowed)
    if extra:
        raise ConfigError(f"{_where(path, prefix + extra[0])}: unknown key (allowed: {', '.join(sorted(allowed))})")


def _int(path, key, value, lo, hi):
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise ConfigError(f"{_where(path, key)}: {value!r} is not a whole number from {lo} to {hi}")
    return value


def _str(path, key, value, limit=4000):
    if not isinstance(value, str) or not value.strip() or len(value) > limit:
        raise ConfigError(f"{_where(path, key)}: expected a non-empty text of at most {limit} characters")
    return value.strip()


def load(path) -> Study:
    path = Path(path)
    data = parse_toml(path)
    _unknown(path, data, TOP_KEYS, "")
    rounds = _int(path, "rounds", data.get("rounds", 2), 1, 10)
    max_steps = _int(path, "max_steps", data.get("max_steps", 40), 1, 1000)
    raw = data.get("condition")
    if not isinstance(raw, list) or not raw:
        raise ConfigError(f"{_where(path, 'condition')}: a study needs at least one [[condition]] table")
    conds = []
    for pre, name, c in _tables(path, raw, "condition", COND_KEYS, "name"):
        robot = c.get("robot", "policy")
        if robot not in ("policy", "probe"):
            raise ConfigError(f"{_where(path, pre + 'robot')}: {robot!r} is not policy or probe")
        model = c.get("model", "paper" if robot == "probe" else None)
        if model is None:
            raise ConfigError(f"{_where(path, pre + 'model')}: a policy condition needs a model")
        model = _resolve(path, _str(path, pre + "model", model))
        policy = c.get("policy")
        if robot == "policy":
            if policy is None:
                raise ConfigError(f"{_where(path, pre + 'policy')}: a policy condition needs a policy file")
            policy = _resolve(path, _str(path, pre + "policy", policy))
        elif policy is not None:
            raise ConfigError(f"{_where(path, pre + 'policy')}: the probe robot takes no policy")
        log = c.get("log")
        if log is not None and log not in LOG_CONDITIONS:
            raise ConfigError(f"{_where(path, pre + 'log')}: {log!r} is not one of {', '.join(LOG_CONDITIONS)}")
        opening = c.get("opening", {})
        if not isinstance(opening, dict):
            raise ConfigError(f"{_where(path, pre + 'opening')}: expected a table such as {{ round2 = \"say_state\" }}")
        parsed = {}
        for k, v in opening.items():
            m = re.fullmatch(r"round(\d+)", k)
            if not m or not 1 <= int(m.group(1)) <= rounds:
                raise ConfigError(f"{_where(path, pre + 'opening.' + k)}: expected round1 .. round{rounds}")
            if v != "say_state":
                raise ConfigError(f"{_where(path, pre + 'opening.' + k)}: the only opening is \"say_state\"")
            parsed[int(m.group(1))] = v
        look = c.get("lookahead", False)
        if not isinstance(look, bool):
            raise ConfigError(f"{_where(path, pre + 'lookahead')}: expected true or false")
        conds.append(Condition(name, robot, model, policy, log, parsed, look))
    questions = _questions(path, data.get("question", DEFAULT_QUESTIONS))
    code = data.get("completion_code")
    if code is not None and (not isinstance(code, str) or not re.fullmatch(r"[A-Za-z0-9_-]{4,64}", code)):
        raise ConfigError(f"{_where(path, 'completion_code')}: 4 to 64 letters, digits, _ or -")
    title = _str(path, "title", data.get("title", "Carrying a table with a robot"), 200)
    consent = _str(path, "consent", data.get("consent", DEFAULT_CONSENT))
    return Study(title, rounds, max_steps, conds, questions, consent, code, path)


def _tables(path, raw: list, key: str, allowed: set, id_key: str):
    """Each [[key]] table with its key prefix and id: only known keys, ids unique."""
    seen = set()
    for i, t in enumerate(raw):
        pre = f"{key}[{i}]."
        if not isinstance(t, dict):
            raise ConfigError(f"{_where(path, pre[:-1])}: expected a table")
        _unknown(path, t, allowed, pre)
        ident = t.get(id_key)
        if not isinstance(ident, str) or not NAME.fullmatch(ident):
            raise ConfigError(f"{_where(path, pre + id_key)}: a {id_key} of letters, digits, _ or - "
                              "(at most 32, starting with a letter) is required")
        if ident in seen:
            raise ConfigError(f"{_where(path, pre + id_key)}: {key} {ident!r} is given twice")
        seen.add(ident)
        yield pre, ident, t


def _resolve(path: Path, value: str) -> str:
    if value == "paper":
        return value
    p = Path(value)
    return str(p if p.is_absolute() else (path.parent / p))


def _questions(path, raw) -> list[Question]:
    if not isinstance(raw, list):
        raise ConfigError(f"{_where(path, 'question')}: expected [[question]] tables")
    out = []
    for pre, qid, q in _tables(path, raw, "question", QUESTION_KEYS, "id"):
        kind = q.get("kind", "likert")
        if kind not in KINDS:
            raise ConfigError(f"{_where(path, pre + 'kind')}: {kind!r} is not one of {', '.join(KINDS)}")
        after = q.get("after", "round")
        if after not in ("round", "end"):
            raise ConfigError(f"{_where(path, pre + 'after')}: {after!r} is not round or end")
        required = q.get("required", kind != "text")
        if not isinstance(required, bool):
            raise ConfigError(f"{_where(path, pre + 'required')}: expected true or false")
        item = Question(qid, _str(path, pre + "text", q.get("text")), kind, after, required=required)
        if kind == "likert":
            item.scale = _int(path, pre + "scale", q.get("scale", 5), 2, 11)
            item.low = _str(path, pre + "low", q.get("low", "Strongly disagree"), 60)
            item.high = _str(path, pre + "high", q.get("high", "Strongly agree"), 60)
        elif kind == "choice":
            ch = q.get("choices")
            if not isinstance(ch, list) or len(ch) < 2 or len(set(map(str, ch))) != len(ch):
                raise ConfigError(f"{_where(path, pre + 'choices')}: a choice needs two or more distinct texts")
            item.choices = tuple(_str(path, pre + "choices", c, 200) for c in ch)
        else:
            item.max_length = _int(path, pre + "max_length", q.get("max_length", 2000), 1, 10000)
        out.append(item)
    for i, q in enumerate(out):
        why = column_clash(q.id, q.after, out[:i])
        if why:
            raise ConfigError(f"{_where(path, f'question[{i}].id')}: {why}; choose another id")
    return out


def column_clash(qid: str, after: str, others) -> str | None:
    """Why the question `qid` cannot have its own columns in the participants table beside
    `others` (questions: objects or dicts with `id` and `after`): a fixed column's name,
    a column of another question, or a field of the questionnaire's form; else None.
    Names compare in any case of their letters (a spreadsheet, SQL and a case-insensitive
    file system's rating_ID.png do not tell them apart)."""
    low = qid.lower()
    if low in PARTICIPANT_COLUMNS or re.fullmatch(r"round[0-9]+_(goal|steps)", low):
        return f"{qid!r} is a column of web-export's participants table"
    if low in FORM_FIELDS:
        return f"{qid!r} is a field of the questionnaire's own form"
    for o in others:
        oid, oafter = (o["id"], o["after"]) if isinstance(o, dict) else (o.id, o.after)
        if oid.lower() == low:
            return f"{qid!r} and {oid!r} differ only in the case of their letters"
        if {after, oafter} != {"end", "round"}:
            continue
        end, each = (qid, oid) if after == "end" else (oid, qid)
        m = re.fullmatch(r"(.+)_round([0-9]+)", end.lower())
        if m and m.group(1) == each.lower():
            return (f"{end!r} (asked at the end) is also the name of the column of {each!r} (asked after "
                    f"each round) in round {int(m.group(2))}")
    return None
