"""What a generated POMDPX says of its task in its <Description>: a sentence, then
`CONFIG_MARK` and the configuration as TOML (with its [task] for a task file's model),
so that `load_model` can restore the task behind the file."""
from __future__ import annotations

CONFIG_MARK = "[momdp-gen configuration]"


def config_from_description(text: str | None) -> dict | None:
    """The configuration a Description embeds, validated; None when it embeds none. A
    ConfigError says why one that is there cannot be read (the caller decides)."""
    if not text or CONFIG_MARK not in text:
        return None
    from .config import PAPER, loads_toml, validate  # not for every other tool's Description (tomllib, the task specs)
    data = loads_toml(text.split(CONFIG_MARK, 1)[1], "the configuration")
    cfg = dict(PAPER)
    cfg.update({k: v for k, v in data.items() if k in PAPER})
    cfg.setdefault("t_compliance", None)
    return validate(cfg)
