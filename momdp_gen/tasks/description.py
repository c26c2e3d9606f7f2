"""What a generated POMDPX says of its task in its <Description>: a sentence, then
`CONFIG_MARK` and the configuration as TOML (with its [task] for a task file's model),
so that `load_model` can restore the task behind the file."""
from __future__ import annotations

import tomllib

from .config import PAPER, bounded_ints, validate

CONFIG_MARK = "[momdp-gen configuration]"


def config_from_description(text: str | None) -> dict | None:
    """The configuration a Description embeds, validated; None when it embeds none. A
    ConfigError says why one that is there cannot be read (the caller decides)."""
    from ..errors import ConfigError
    if not text or CONFIG_MARK not in text:
        return None
    try:
        data = tomllib.loads(text.split(CONFIG_MARK, 1)[1])
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"not valid TOML: {err}") from None
    except RecursionError:
        raise ConfigError("not valid TOML here: nested more deeply than Python's parser can follow") from None
    except ValueError:  # a 4,300-digit integer
        raise ConfigError("not valid TOML here: an integer of thousands of digits") from None
    bounded_ints(data, "the configuration")
    cfg = dict(PAPER)
    cfg.update({k: v for k, v in data.items() if k in PAPER})
    cfg.setdefault("t_compliance", None)
    return validate(cfg)
