"""What a generated POMDPX says of its task in its <Description>: a sentence, then
`CONFIG_MARK` and the configuration as TOML (with its [task] for a task file's model),
so that `load_model` can restore the task behind the file."""
from __future__ import annotations

import tomllib

from .config import PAPER, validate

CONFIG_MARK = "[momdp-gen configuration]"


def config_from_description(text: str | None) -> dict | None:
    """The configuration a Description embeds, validated, or None."""
    if not text or CONFIG_MARK not in text:
        return None
    try:
        data = tomllib.loads(text.split(CONFIG_MARK, 1)[1])
    except (tomllib.TOMLDecodeError, RecursionError):  # a file from elsewhere: no task, not a crash
        return None
    cfg = dict(PAPER)
    cfg.update({k: v for k, v in data.items() if k in PAPER})
    cfg.setdefault("t_compliance", None)
    return validate(cfg)
