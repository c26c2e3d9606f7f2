"""A model from any of the forms the tools accept: `paper` (the preset), a TOML
configuration, or a model file (POMDPX or Cassandra .pomdp, under any name). A file
momdp-gen generated carries its configuration in its Description; the task behind it
is restored here, above both the formats and the tasks, which never import each other."""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from .errors import MomdpError

if TYPE_CHECKING:  # the model (and numpy) load with the first model, not with `--help`
    from .model import Model


def is_config(path) -> bool:
    return str(path) == "paper" or Path(str(path)).suffix.lower() == ".toml"


def load_model(path, overrides=(), variant=None) -> Model:
    """A POMDPX, a Cassandra .pomdp (either under any name), a TOML configuration, or
    `paper` (the preset).

    Args:
        path: a model file, a `.toml` configuration, or `"paper"`.
        overrides: `KEY=VALUE` settings (configurations only), as `--set` takes them.
        variant: the paper's variant (configurations only).

    Returns:
        The `Model`; its `task` is the task behind it when it has one (a configuration,
        or a file momdp-gen generated whose states and actions are still the task's).
    """
    if is_config(path):
        from .tasks import build_model
        from .tasks.config import build_config
        files = () if str(path) == "paper" else (Path(str(path)),)
        return build_model(build_config("paper", files, overrides, variant))
    if overrides or variant:
        raise MomdpError(f"{path}: --set and --variant apply to configurations, not to model files")
    from .formats import read_model
    model = read_model(Path(str(path)))
    if model.description is not None:
        from .tasks import restore
        model.task = restore(model)
    return model
