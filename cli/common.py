"""What both commands share: one-line errors, warnings on stderr, model options."""
from __future__ import annotations

import functools
import sys
import warnings

import click

from momdp_gen.errors import MomdpError


def friendly(fn):
    """Turn library errors into `error: ...` on stderr and exit status 2, never a traceback."""
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        def show(message, category, filename, lineno, file=None, line=None):
            click.echo(f"warning: {message}", err=True)
        warnings.showwarning = show
        try:
            return fn(*args, **kwargs)
        except MomdpError as err:
            click.echo(f"error: {err}", err=True)
            sys.exit(err.exit_code)
        except BrokenPipeError:
            sys.exit(0)
        except OSError as err:
            click.echo(f"error: {err.filename or ''}: {err.strerror}", err=True)
            sys.exit(2)
        except KeyboardInterrupt:
            click.echo("interrupted", err=True)
            sys.exit(130)
    return wrapper


def model_options(fn):
    fn = click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
                      help="Override a configuration key (TOML value).")(fn)
    fn = click.option("--variant", type=click.Choice(["baseline", "compliance", "state_conveying", "full"]),
                      help="Model variant (configurations only).")(fn)
    return fn
