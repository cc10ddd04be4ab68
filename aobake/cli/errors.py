"""The one exit point of the command line: every way a command ends, in one place.

AobakeError -> one line on stderr, exit 2 (a SettingError names each setting by the flag as
typed); a bug -> one line naming its type, exit 2; Ctrl-C -> 130; SIGTERM -> 143, after the
same clean-up. Usage errors are one line naming the flag as typed. Logging and progress are set
up once per command, by the Command class every command is made with.
"""

from __future__ import annotations

import functools
import logging
import os
import sys
from contextvars import ContextVar

import click

from ..config import declared
from ..errors import AobakeError, SettingError
from ..progress import Progress
from . import signals
from .signals import Terminated


class UserError(click.ClickException):
    exit_code = 2


_ARGV: ContextVar[tuple[str, ...]] = ContextVar("aobake_argv", default=())  # the arguments as typed


def typed_flag(opts, argv=None) -> str | None:
    """Which of a parameter's spellings (`opts`: '--resolution', '-r') the command line used."""
    argv = _ARGV.get() if argv is None else argv
    for token in argv:
        if token == "--":
            break
        for opt in opts:
            if token == opt or token.startswith(opt + "="):
                return opt
            if not opt.startswith("--") and not token.startswith("--") and token.startswith(opt):
                return opt  # '-r512
    return None


def setting_message(exc: SettingError, argv=None) -> str:
    """A SettingError as the command line says it: each setting by its flag, as the user typed it
    (-r when they typed -r), else its declared flag (max_distance -> --max-distance)."""
    if exc.owner is None:
        return str(exc)
    spec = declared(exc.owner)

    def spell(name: str) -> str:
        flags = spec[name].flags(name)
        return typed_flag(flags, argv) or flags[0]

    return exc.render(spell)


def one_line(text: str) -> str:
    """A message as one line (a library's multi-line error text joined)."""
    return " ".join(part.strip() for part in str(text).splitlines() if part.strip()) or "error"


def report_errors(func, preload=()):
    """Every way a command can fail ends in one line on stderr and an exit code, never a traceback:
    AobakeError (bad input, settings, output) -> 2; anything else -> 2 with its type named (a
    bug: AOBAKE_DEBUG=1 shows the traceback); Ctrl-C -> 130, SIGTERM -> 143, after the clean-up,
    a signal that came while modules loaded included. `preload`: modules that swallow a signal
    raised during their import, loaded first (signals.preload)."""

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        previous = signals.honour()
        try:
            signals.raise_pending()
            signals.preload(preload)
            return func(*args, **kwargs)
        except (click.exceptions.ClickException, click.exceptions.Exit, click.exceptions.Abort):
            raise
        except SettingError as exc:
            raise UserError(one_line(setting_message(exc))) from None
        except AobakeError as exc:
            raise UserError(one_line(str(exc))) from None
        except Terminated:
            click.echo("aobake: terminated", err=True)
            sys.exit(143)
        except KeyboardInterrupt:
            click.echo("aobake: interrupted", err=True)
            sys.exit(130)
        except (SystemExit, GeneratorExit):
            raise
        except RecursionError:
            raise UserError("input nested too deeply (recursion limit)") from None
        except MemoryError:
            raise UserError("out of memory (the input or the settings ask for more than this machine has)") from None
        except Exception as exc:
            if os.environ.get("AOBAKE_DEBUG"):
                raise
            raise UserError(one_line(f"unexpected {type(exc).__name__}: {exc} (AOBAKE_DEBUG=1 shows where)")) \
                from None
        finally:
            signals.restore(previous)

    return wrapper


class _WarningFormatter(logging.Formatter):
    def format(self, record):
        level = "warning: " if record.levelno >= logging.WARNING else ""
        return f"aobake: {level}{record.getMessage()}"


class _StderrHandler(logging.StreamHandler):
    """Writes to sys.stderr as it is at each message: while progress bars are drawn, rich's
    stand-in, which prints the line above the bars instead of through them."""

    def __init__(self) -> None:
        super().__init__(sys.stderr)

    def emit(self, record) -> None:
        self.stream = sys.stderr
        super().emit(record)


def setup_logging(quiet: bool) -> None:
    """aobake's log as 'aobake: ...' lines on stderr: info and warnings, or with `quiet` warnings."""
    log = logging.getLogger("aobake")
    log.handlers.clear()
    handler = _StderrHandler()
    handler.setFormatter(_WarningFormatter())
    log.addHandler(handler)
    log.setLevel(logging.WARNING if quiet else logging.INFO)
    log.propagate = False


class Session:
    """What a run of one command shares: whether it is quiet, and its one progress reporter
    (built on first use; off with --quiet). The group's context object."""

    def __init__(self) -> None:
        self.quiet = False
        self._progress: Progress | None = None

    def begin(self, quiet: bool) -> None:
        self.quiet = quiet
        setup_logging(quiet)

    @property
    def progress(self) -> Progress:
        if self._progress is None:
            self._progress = Progress(enabled=None if not self.quiet else False)
        return self._progress


def session() -> Session:
    """The running command's Session."""
    return click.get_current_context().ensure_object(Session)


class Command(click.Command):
    """Every aobake command: logging set up from its --quiet, then its callback under
    report_errors (the one exit point). `preload`: the modules it loads first, signals deferred
    (trimesh, for the commands that read meshes)."""

    preload: tuple[str, ...] = ("trimesh",)

    def invoke(self, ctx: click.Context):
        ctx.ensure_object(Session).begin(bool(ctx.params.get("quiet", False)))
        return report_errors(super().invoke, self.preload)(ctx)


class ImageCommand(Command):
    """A command that reads no mesh through trimesh (compare, interpolate, shade)."""

    preload = ()


def usage_line(exc: click.UsageError, argv) -> str:
    """A click usage error as one line: 'aobake bake: --resolution: 'x' is not a valid integer (...)'."""
    ctx = exc.ctx
    where = ctx.command_path if ctx is not None else "aobake"
    if isinstance(exc, click.BadParameter) and exc.param is not None and not isinstance(exc, click.MissingParameter):
        param = exc.param
        flag = typed_flag([*param.opts, *param.secondary_opts], argv) or (
            param.opts[0] if isinstance(param, click.Option) else (param.human_readable_name or "argument"))
        message = f"{flag}: {exc.message}"
    else:
        message = exc.format_message()
    message = " ".join(message.split()).rstrip(".")
    return f"{where}: {message} (see {where} --help)"


class Group(click.Group):
    """The `aobake` group: usage errors are one line on stderr naming the flag as typed, exit 2."""

    command_class = Command

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        argv = tuple(sys.argv[1:] if args is None else args)
        token = _ARGV.set(argv)
        previous = signals.honour()
        try:
            signals.raise_pending()  # one that came while aobake.cli loaded
            rv = super().main(list(argv), prog_name or "aobake", complete_var, standalone_mode=False, **extra)
        except click.UsageError as exc:
            click.echo(usage_line(exc, argv), err=True)
            sys.exit(exc.exit_code)
        except click.ClickException as exc:
            exc.show()
            sys.exit(exc.exit_code)
        except (click.Abort, KeyboardInterrupt) as exc:
            cause = exc.__cause__ if isinstance(exc, click.Abort) else exc
            if isinstance(cause, KeyboardInterrupt):  # a signal outside a command (while parsing)
                terminated = isinstance(cause, Terminated)
                click.echo(f"aobake: {'terminated' if terminated else 'interrupted'}", err=True)
                sys.exit(143 if terminated else 130)
            click.echo("aborted", err=True)
            sys.exit(1)
        finally:
            signals.restore(previous)
            _ARGV.reset(token)
        sys.exit(rv if isinstance(rv, int) else 0)
