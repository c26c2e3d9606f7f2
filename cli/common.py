"""What both commands share: one-line errors, warnings on stderr, model options."""
from __future__ import annotations

import functools
import sys
import warnings

import click

from momdp_gen.errors import MomdpError, one_line


class Finite(click.FloatRange):
    """A number option: click's float takes nan and inf, and nan passes every range
    check (`--min-prob nan`, `--delta nan` were taken)."""

    name = "number"

    def convert(self, value, param, ctx):
        import math
        v = super().convert(value, param, ctx)
        if not math.isfinite(v):
            self.fail(f"{value!r} is not a finite number", param, ctx)
        return v


class Commands(click.Group):
    """A command group whose usage errors (a missing option, a bad value) are one line,
    `error: ...`, as every other error of the tools, with exit status 2."""

    def main(self, args=None, prog_name=None, **extra):
        extra.pop("standalone_mode", None)
        from momdp_gen.runtime.signals import terminate_as_interrupt
        terminate_as_interrupt()  # SIGTERM (timeout, schedulers, service managers) acts as Ctrl-C
        if not (sys.argv[1:] if args is None else list(args)):  # a bare command: its help, exit 0
            from click.utils import _detect_program_name  # the name click itself would show
            with self.make_context(prog_name or _detect_program_name(), ["--help"], resilient_parsing=True) as ctx:
                click.echo(self.get_help(ctx))
            sys.exit(0)
        try:
            return super().main(args, prog_name, standalone_mode=False, **extra)
        except click.ClickException as err:
            ctx = getattr(err, "ctx", None)
            hint = f" (see {ctx.command_path} --help)" if isinstance(err, click.UsageError) and ctx else ""
            click.echo(f"error: {one_line(err.format_message())}{hint}", err=True)
            sys.exit(err.exit_code)
        except click.Abort:
            click.echo("interrupted", err=True)
            sys.exit(130)


def friendly(fn):
    """Turn library errors into `error: ...` on stderr and exit status 2, never a traceback."""
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        def show(message, category, filename, lineno, file=None, line=None):
            click.echo(f"warning: {one_line(message)}", err=True)
        warnings.showwarning = show
        try:
            return fn(*args, **kwargs)
        except MomdpError as err:
            click.echo(f"error: {one_line(err)}", err=True)
            sys.exit(err.exit_code)
        except BrokenPipeError:
            sys.exit(0)
        except MemoryError:  # beyond what the caps foresee: still one line, nothing written
            click.echo("error: out of memory (the model or its solve needs more than this machine has; "
                       "see MOMDP_MAX_STATES in the README)", err=True)
            sys.exit(2)
        except OSError as err:
            click.echo(f"error: {err.filename or ''}: {err.strerror}", err=True)
            sys.exit(2)
        except KeyboardInterrupt:
            click.echo("interrupted", err=True)
            sys.exit(130)
        except Exception as err:  # a bug: still one line (MOMDP_DEBUG=1 shows the traceback)
            import os
            if os.environ.get("MOMDP_DEBUG"):
                raise
            click.echo(f"error: unexpected {type(err).__name__}: {one_line(str(err).splitlines()[0]) if str(err) else ''} "
                       "(a bug: please report it; MOMDP_DEBUG=1 shows where)", err=True)
            sys.exit(3)
    return wrapper


def quiet_option(fn):
    """--quiet: no progress display (it is shown on a terminal only, on stderr)."""
    def set_quiet(ctx, param, value):
        from momdp_gen.runtime.progress import set_quiet as quiet
        quiet(bool(value))
    return click.option("--quiet", is_flag=True, expose_value=False, is_eager=True, callback=set_quiet,
                        help="No progress display.")(fn)


def version_option(fn):
    """--version: the installed package's version, looked up only when asked; from a clone
    that is not installed, a line that says so (click's own option is a traceback there)."""
    def show(ctx, param, value):
        if not value or ctx.resilient_parsing:
            return
        from importlib.metadata import PackageNotFoundError, version
        try:
            text = version("momdp-gen")
        except PackageNotFoundError:
            text = "unknown (not installed: pip install .)"
        click.echo(f"{ctx.find_root().info_name}, version {text}")
        ctx.exit()
    return click.option("--version", is_flag=True, expose_value=False, is_eager=True, callback=show,
                        help="Show the version and exit.")(fn)


def done(output, text: str) -> None:
    """A command's summary line: on stderr when the output itself went to stdout (`-`)."""
    click.echo(text, err=str(output) == "-")


def config_sources(model: str, preset: str | None, configs) -> tuple[str, tuple]:
    """(preset, configuration files) of a command that builds a model: MODEL spelled as
    everywhere (`paper`, or a TOML file) or, as an alias, `--preset NAME`."""
    from momdp_gen.load import is_config
    from momdp_gen.tasks.config import PRESETS
    if preset is not None:
        if model != "paper":
            raise MomdpError(f"give MODEL or --preset, not both ({model!r} and --preset {preset})")
        return preset, tuple(configs)
    if model in PRESETS:
        return model, tuple(configs)
    if not is_config(model):
        raise MomdpError(f"{model}: MODEL is a preset ({', '.join(PRESETS)}) or a .toml configuration here; "
                         "a model file is converted with `momdp-gen convert`")
    return "paper", (model, *configs)


def model_options(fn):
    fn = click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
                      help="Override a configuration key (TOML value).")(fn)
    from momdp_gen.tasks.config import VARIANTS
    fn = click.option("--variant", type=click.Choice(VARIANTS),
                      help="Model variant (configurations only).")(fn)
    return fn
