"""Configuration of the table-carrying MOMDP: the `paper` preset, TOML files,
`--set KEY=VALUE` overrides and their validation (MODEL.md is the contract)."""
from __future__ import annotations

import copy
import math
import tomllib
from pathlib import Path

from ..errors import ConfigError
from .spec import LINE_CONFIG_KEYS, check_task, to_toml as task_toml

VARIANTS = ("baseline", "compliance", "state_conveying", "full")

PAPER = {
    "variant": "compliance",
    "positions": 10,
    "start": 5,
    "history": 1,
    "levels": [0.0, 0.25, 0.5, 0.75, 1.0],
    "prior_alpha": [0.4, 0.1, 0.1, 0.1, 0.3],
    "prior_compliance": [0.1, 0.05, 0.05, 0.1, 0.7],
    "t_alpha": [[0.3, 0.1, 0.0, 0.0, 0.6],
                [0.2, 0.1, 0.0, 0.0, 0.7],
                [0.0, 0.0, 0.0, 0.0, 1.0],
                [0.0, 0.0, 0.0, 0.0, 1.0],
                [0.0, 0.0, 0.0, 0.0, 1.0]],
    "t_compliance": None,  # identity when absent
    "reward_optimal": 20.0,
    "reward_suboptimal": 15.0,
    "discount": 0.9,
    "noise": 0.0,
    "p_start_suboptimal": 0.5,
    "verbal_cost": 0.0,
    "task": None,  # the table; a [task] table (TASKS.md) makes another task's model
}
PRESETS = {"paper": PAPER}
KEYS = tuple(PAPER)
TOL = 1e-9


def uses_compliance(variant: str) -> bool:
    return variant in ("compliance", "full")


def uses_say_state(variant: str) -> bool:
    return variant in ("state_conveying", "full")


def parse_toml(path) -> dict:
    """Read a TOML file, naming the file and the parser's position on error."""
    from ..errors import ParseError
    from ..runtime.limits import check_input
    path = Path(path)
    try:
        check_input(path)  # a regular file within the size cap
    except ParseError as err:  # a configuration's errors are ConfigErrors, as callers expect
        raise ConfigError(str(err)) from None
    try:
        with open(path, "rb") as fh:
            text = fh.read().decode("utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except UnicodeDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: not UTF-8 (byte {err.start})") from None
    return loads_toml(text, str(path), f"{path}: ")


def loads_toml(text: str, where: str, prefix: str = "") -> dict:
    """TOML text read, or a ConfigError that says why (after `prefix`, the file's name):
    a file's, or the configuration a POMDPX Description embeds."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{prefix}not valid TOML: {err}") from None
    except RecursionError:  # tomllib recurses once per level of nesting
        raise ConfigError(f"{prefix}not valid TOML here: nested more deeply than Python's parser can follow") from None
    except ValueError:  # Python's int() of a 4,300-digit integer, which tomllib lets through
        raise ConfigError(f"{prefix}not valid TOML here: {HUGE_INT}") from None
    return bounded_ints(data, where)


HUGE_INT = "an integer of thousands of digits (no setting takes one)"
INT_BOUND = 2 ** 63  # beyond it no setting means anything, and float() of it may overflow


def bounded_ints(data, where: str, key: str = ""):
    """`data`, once no integer in it is past INT_BOUND (a 4,000-digit one parses, then
    overflows where a check compares it with a float)."""
    items = data.items() if isinstance(data, dict) else enumerate(data) if isinstance(data, list) else ()
    for k, v in items:
        name = f"{key}.{k}" if key and isinstance(k, str) else f"{key}[{k}]" if key else str(k)
        if isinstance(v, int) and not isinstance(v, bool) and abs(v) >= INT_BOUND:
            raise ConfigError(f"{where}: key {name[:80]!r}: an integer of {len(str(abs(v)))} digits, beyond "
                              "what any setting takes")
        if isinstance(v, (dict, list)):
            bounded_ints(v, where, name)
    return data


def parse_set(item: str) -> tuple[str, object]:
    """`KEY=VALUE` with VALUE read as a TOML value (a bare word is a string)."""
    if "=" not in item:
        raise ConfigError(f"--set {item!r}: expected KEY=VALUE")
    key, raw = (s.strip() for s in item.split("=", 1))
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except (tomllib.TOMLDecodeError, RecursionError):
        value = raw
    except ValueError:
        raise ConfigError(f"--set {key[:40]}: {HUGE_INT}") from None
    bounded_ints({key: value}, "--set")
    return key, value


def build_config(preset: str = "paper", files=(), overrides=(), variant=None) -> dict:
    """Preset, then each file, then each override, then --variant; validated."""
    if preset not in PRESETS:
        raise ConfigError(f"preset {preset!r}: unknown (known: {', '.join(PRESETS)})")
    sources = [(str(f), parse_toml(f)) for f in files]
    sources += [("--set", dict([parse_set(o)])) for o in overrides]
    if variant is not None:
        sources.append(("--variant", {"variant": variant}))
    return from_sources(preset, sources)


def from_sources(preset: str, sources) -> dict:
    """The preset with each (where, keys) source over it in turn; validated. Errors name
    the source (`where`) and the key."""
    cfg = copy.deepcopy(PRESETS[preset])
    explicit = {}  # key -> where it was last set
    for where, data in sources:
        for key, value in data.items():
            if key not in PAPER:
                raise ConfigError(f"{where}: unknown key {key!r} (known: {', '.join(KEYS)})")
            if key == "task":
                try:
                    value = check_task(value)
                except ConfigError as err:
                    raise ConfigError(f"{where}: {err}") from None
            cfg[key] = value
            explicit[key] = where
    task = cfg["task"]
    if task is not None and task.get("family") is None:
        for key in LINE_CONFIG_KEYS:
            if key in explicit:
                raise ConfigError(f"{explicit[key]}: key {key!r}: the task {task['name']!r} lists its own "
                                  f"states; {', '.join(LINE_CONFIG_KEYS)} apply to the table (the line family) "
                                  "only")
    return validate(cfg)


def has_own_states(cfg: dict) -> bool:
    """Whether the configuration's task lists its states (not the table, not a line)."""
    return cfg.get("task") is not None and cfg["task"].get("family") is None


def _number(cfg, key, lo=-math.inf, hi=math.inf, integer=False):
    v = cfg[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or (integer and not isinstance(v, int)):
        kind = "an integer" if integer else "a number"
        raise ConfigError(f"key {key!r}: {v!r} is not {kind}")
    if not math.isfinite(v):
        raise ConfigError(f"key {key!r}: {v!r} is not a finite number")
    if not lo <= v <= hi:
        raise ConfigError(f"key {key!r}: {v!r} is outside [{lo}, {hi}]")
    return v


def _distribution(key, row, n, what="") -> list[float]:
    if not isinstance(row, list) or not all(
            isinstance(p, (int, float)) and not isinstance(p, bool) for p in row):
        raise ConfigError(f"key {key!r}{what}: expected a list of numbers, got {row!r}")
    if len(row) != n:
        raise ConfigError(f"key {key!r}{what}: has {len(row)} entries, expected {n} (one per level)")
    if not all(math.isfinite(p) for p in row):
        raise ConfigError(f"key {key!r}{what}: has an entry that is not a finite number")
    if any(p < 0 for p in row):
        raise ConfigError(f"key {key!r}{what}: has a negative probability")
    if abs(sum(row) - 1.0) > TOL:
        raise ConfigError(f"key {key!r}{what}: sums to {sum(row):.12g}, not 1")
    return [float(p) for p in row]


def _matrix(key, m, n) -> list[list[float]]:
    if not isinstance(m, list) or len(m) != n:
        raise ConfigError(f"key {key!r}: expected {n} rows (one per level)")
    return [_distribution(key, row, n, f" row {i}") for i, row in enumerate(m)]


def check_levels(levels, where="key 'levels'") -> list[float]:
    """The grid of alpha and c values: numbers in [0, 1], strictly increasing (also what
    `learn --levels` must give, so that its output is a configuration `generate` takes)."""
    if not isinstance(levels, list) or len(levels) < 1 or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and 0 <= v <= 1 for v in levels):
        raise ConfigError(f"{where}: expected a list of numbers in [0, 1], got {levels!r}")
    if sorted(set(levels)) != list(levels):
        raise ConfigError(f"{where}: must be strictly increasing")
    return [float(v) for v in levels]


def validate(cfg: dict) -> dict:
    """Check every key the variant uses; return a normalised copy."""
    cfg = dict(cfg)
    if cfg["variant"] not in VARIANTS:
        raise ConfigError(f"key 'variant': {cfg['variant']!r} is not one of {', '.join(VARIANTS)}")
    cfg.setdefault("task", None)
    if cfg["task"] is not None:
        cfg["task"] = check_task(cfg["task"])
    own = has_own_states(cfg)
    if not own:
        positions = _number(cfg, "positions", 3, 10_000, integer=True)
        _number(cfg, "start", 1, positions - 2, integer=True)
    _number(cfg, "history", 1, 64, integer=True)
    levels = cfg["levels"] = check_levels(cfg["levels"])
    n = len(levels)
    variant = cfg["variant"]
    cfg["prior_alpha"] = _distribution("prior_alpha", cfg["prior_alpha"], n)
    if uses_compliance(variant):
        cfg["prior_compliance"] = _distribution("prior_compliance", cfg["prior_compliance"], n)
    if uses_say_state(variant):
        cfg["t_alpha"] = _matrix("t_alpha", cfg["t_alpha"], n)
        if cfg["t_compliance"] is not None:
            cfg["t_compliance"] = _matrix("t_compliance", cfg["t_compliance"], n)
    if not own:
        for key in ("reward_optimal", "reward_suboptimal"):
            cfg[key] = float(_number(cfg, key))
        cfg["p_start_suboptimal"] = float(_number(cfg, "p_start_suboptimal", 0.0, 1.0))
    cfg["discount"] = float(_number(cfg, "discount", 0.0, 1.0))
    if cfg["discount"] >= 1.0:
        raise ConfigError("key 'discount': must be < 1 (APPL aborts on 1.0)")
    cfg["noise"] = float(_number(cfg, "noise", 0.0, 1.0))
    cfg["verbal_cost"] = float(_number(cfg, "verbal_cost", -math.inf, 0.0))
    from ..runtime.limits import check_value_bound
    check_value_bound("keys 'reward_optimal', 'reward_suboptimal', 'verbal_cost', 'discount'",
                      [cfg["reward_optimal"], cfg["reward_suboptimal"], cfg["verbal_cost"]], cfg["discount"])
    return cfg


def to_toml(cfg: dict) -> str:
    """The configuration as TOML (deterministic; `None` keys left out, and the table's keys
    when the task lists its own states); the task last, as its `[task]` table."""
    lines = []
    skip = LINE_CONFIG_KEYS if has_own_states(cfg) else ()
    for key in KEYS:
        v = cfg.get(key)
        if v is None or key == "task" or key in skip:
            continue
        lines.append(f"{key} = {_toml_value(v)}")
    text = "\n".join(lines) + "\n"
    if cfg.get("task") is not None:
        text += "\n" + task_toml(cfg["task"], _toml_value)
    return text


def _toml_value(v) -> str:
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, list):
        if v and isinstance(v[0], list):
            return "[" + ",\n  ".join(_toml_value(r) for r in v) + "]"
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, float):
        return repr(v)
    return str(v)
