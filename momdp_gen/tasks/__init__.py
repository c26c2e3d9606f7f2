"""The tasks behind generated models, and the human model they share (MODEL.md;
../shared/TASKS.md generalises it to any task with n modes). Only this package says
"table": everything else asks a model's `task` through `Task` methods.

- `config`: the `paper` preset, TOML files, `--set`, validation;
- `spec`: a task file's `[task]` table checked (the line family; NONE and DONE);
- `human`: MODEL.md's human model as pure functions (majority, P(mode | h, r, B));
- `base`: `Task`, what every task shares (the hidden part, the human-model queries,
  the reachable states, the `Model` built from them);
- `file`: `FileTask`, a task read from a task file;
- `table`: `TableTask`, the paper's table, with its angles and every word of it;
- `description`: the configuration a generated POMDPX carries in its Description.

Here: `for_config` (the one place that names the subclasses), `build_model` and
`restore` (the task of a model file momdp-gen generated).
"""
from __future__ import annotations

from typing import TYPE_CHECKING

from ..errors import ConfigError

if TYPE_CHECKING:  # `import momdp_gen.tasks.config` (every --help) loads no numpy
    from ..model import Model
    from .base import Task


def for_config(cfg: dict) -> Task:
    """The task a validated configuration names: its `[task]` (a task file, TASKS.md), or
    the table when it has none."""
    if cfg.get("task") is None:
        from .table import TableTask
        return TableTask(cfg)
    from .file import FileTask
    return FileTask(cfg)


def build_model(cfg: dict) -> Model:
    """The shared Model of a validated configuration's task.

    Args:
        cfg: a configuration from `tasks.config.build_config` (the preset, TOML, --set).

    Returns:
        The `Model`, its `task` set.
    """
    return for_config(cfg).build_model()


def restore(model: Model) -> Task | None:
    """The task a model file momdp-gen generated names in its Description, when that
    task's states and actions are still the model's; else None (a bad one too)."""
    import warnings

    from .description import config_from_description
    where = model.meta.get("source", model.name)
    try:
        cfg = config_from_description(model.description)
        task = for_config(cfg) if cfg is not None else None
    except ConfigError as err:  # said, not raised: the model itself is still read
        warnings.warn(f"{where}: the momdp-gen configuration in its <Description>: {str(err)[:300]}; "
                      "read as a model without its task", stacklevel=2)
        return None
    if task is not None and not task.matches(model):
        warnings.warn(f"{where}: the task its <Description> names does not match the model's states and "
                      "actions (edited by hand?); read as a model without its task", stacklevel=2)
        return None
    return task
