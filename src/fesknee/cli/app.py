"""The ``fesknee`` application object and what every command shares: the error rule (exit code 2 with a
one-line reason), help that shows what it was written with, the controllers' help, the angle-or-rest
option and the ``--raw`` help.

Command modules import from here; :mod:`fesknee.cli` imports the command modules (no cycle). Nothing
here imports the numerical stack: ``fesknee --help`` and a refused option cost the start-up alone.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, Literal, overload

import typer
from rich.markup import escape
from typer.core import TyperArgument, TyperCommand, TyperGroup

from ..safetext import printable

# click's Context, Command and Parameter are typed Any here: typer >= 0.29 renders with its own copy of
# click (typer._click), older typer with click itself, and the help below works with either.


def _controller_names() -> str:
    from ..control.registry import controller_names

    return ", ".join(controller_names())


_SHOWN_LATER: dict[str, Callable[[], str]] = {"{controllers}": _controller_names}
"""Placeholders of help texts and what fills them when the help is shown (see :func:`shown_later`)."""


def shown_later(name: str, fill: Callable[[], str]) -> str:
    """A placeholder for part of a help text, filled by ``fill()`` when the help is shown.

    What a help text lists from the library (the controllers, the exit codes) is read when a user asks
    for it, so that defining the options imports nothing of the numerical stack."""
    key = "{" + name + "}"
    _SHOWN_LATER[key] = fill
    return key


def _as_text(value: str | None, summary: bool = False) -> str | None:
    """A help text as the screen should show it: its placeholders filled (unless ``summary``: the first
    paragraph alone), single line breaks joined, brackets escaped from rich markup."""
    if not value:
        return value
    paragraphs = [" ".join(p.split()) for p in inspect.cleandoc(value).split("\n\n")]
    if summary:
        paragraphs = paragraphs[:1]
    value = "\n\n".join(paragraphs)
    if not summary:
        for key, fill in _SHOWN_LATER.items():
            if key in value:
                value = value.replace(key, fill())
    return escape(value)


@contextmanager
def _as_written(command: Any, ctx: Any, summaries: list[Any]) -> Iterator[None]:
    """Help texts shown as written while ``command``'s help renders (:func:`_as_text`): a unit in
    brackets (``[s]``, ``[deg]``) is text, not rich markup (``[s]`` would strike the rest of the line
    through); a flag has no type; an argument is named in capitals as on the usage line; the
    ``summaries`` (a group's commands) show their first paragraph."""
    saved: list[tuple[Any, str, Any]] = []

    def put(obj: Any, attr: str, value: Any) -> None:
        saved.append((obj, attr, getattr(obj, attr)))
        setattr(obj, attr, value)

    try:
        for attr in ("help", "short_help", "epilog"):
            put(command, attr, _as_text(getattr(command, attr)))
        for cmd in summaries:
            put(cmd, "help", _as_text(cmd.help, summary=True))
            put(cmd, "short_help", _as_text(cmd.short_help, summary=True))
        for param in command.get_params(ctx):
            put(param, "help", _as_text(getattr(param, "help", None)))
            if getattr(param, "is_flag", False):  # typer's options are not click.Option subclasses
                put(param, "metavar", "")
            if isinstance(param, TyperArgument) and param.metavar is None:
                put(param, "metavar", (param.name or "").upper())
        yield
    finally:
        for obj, attr, value in reversed(saved):
            setattr(obj, attr, value)


def usage_name(param: Any) -> str:
    """An argument on the usage line: ``NAME`` when required, ``[NAME]`` when not, ``...`` when repeated."""
    name = (param.metavar or param.name or "").upper()
    name = name if param.required else f"[{name}]"
    return name + ("..." if param.nargs != 1 else "")


class Command(TyperCommand):
    """A ``fesknee`` command: help as written (:func:`_as_written`), arguments named in capitals."""

    def format_help(self, ctx: Any, formatter: Any) -> None:
        """Render the help with units, flags without a type."""
        with _as_written(self, ctx, []):
            super().format_help(ctx, formatter)

    def collect_usage_pieces(self, ctx: Any) -> list[str]:
        """``[OPTIONS] RUN``: the options, then each argument (:func:`usage_name`)."""
        pieces = [self.options_metavar] if self.options_metavar else []
        return pieces + [usage_name(p) for p in self.get_params(ctx) if isinstance(p, TyperArgument)]


class Group(TyperGroup):
    """A ``fesknee`` command group: its help and its commands' summaries as written."""

    def format_help(self, ctx: Any, formatter: Any) -> None:
        """Render the help with the commands' summaries as written."""
        with _as_written(self, ctx, list(self.commands.values())):
            super().format_help(ctx, formatter)


class Typer(typer.Typer):
    """``typer.Typer`` whose groups and commands are :class:`Group` and :class:`Command`."""

    def __init__(self, **kwargs: Any) -> None:
        kwargs.setdefault("cls", Group)
        super().__init__(**kwargs)

    def command(self, *args: Any, **kwargs: Any) -> Any:  # noqa: D102 (typer's)
        kwargs.setdefault("cls", Command)
        return super().command(*args, **kwargs)


app = Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Closed-loop FES control of the knee: model, identification, controllers, studies.",
)


class UserError(Exception):
    """An input error to report in one line with exit code 2."""


def echo(message: object = "", err: bool = False, nl: bool = True) -> None:
    """``typer.echo`` of text that may hold what a file said: control characters shown escaped
    (:func:`fesknee.safetext.printable`), so no escape sequence in a subject reaches the terminal."""
    typer.echo(printable(message), err=err, nl=nl)


def fail(message: str) -> None:
    """Print ``message`` on stderr and exit with code 2."""
    echo(f"fesknee: error: {message}", err=True)
    raise typer.Exit(code=2)


def guarded(fn):
    """Run a command body, turning user errors into exit code 2 with a one-line reason."""
    import functools

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except (UserError, ValueError, FileNotFoundError) as exc:  # ParameterError is a ValueError
            fail(str(exc).replace("\n", "; "))
        except OSError as exc:  # not the user's input: the system failed under the work
            echo(f"fesknee: error: {exc}".replace("\n", "; "), err=True)
            raise typer.Exit(code=1) from None

    return wrapper


def controllers_help(text: str) -> str:
    """``text`` followed by every registered controller's name (the shipped ones and users' plugins),
    filled in when the help is shown."""
    return f"{text}: {{controllers}}"


@overload
def angle_or_rest(value: str, option: str) -> float | Literal["rest"]: ...
@overload
def angle_or_rest(value: None, option: str) -> None: ...
@overload
def angle_or_rest(value: str | None, option: str) -> float | Literal["rest"] | None: ...


def angle_or_rest(value: str | None, option: str) -> float | Literal["rest"] | None:
    """A command-line angle: a number [deg], or ``rest`` (the subject's passive rest angle)."""
    if value is None or value.strip().lower() == "rest":
        return None if value is None else "rest"
    try:
        return float(value)
    except ValueError:
        raise UserError(f"{option} must be a knee angle in degrees or 'rest', got '{value}'") from None


RAW_HELP = (
    "the stateless stimulation envelope alone, no supervisor (the chapter's unsupervised studies); "
    "default: the supervisor of fesknee run (sensor checks, fallback, slew limit, knee-angle guard)"
)
"""Help of ``--raw`` (simulate, compare, robustness)."""


SET_HELP = (
    "a design option of the controller, KEY=VALUE (repeatable; nested keys dotted: actuation.frequency=20, "
    "horizon=30), checked against its config; docs/extending.md lists every controller's keys"
)
"""Help of ``--set`` (simulate, compare, robustness, run)."""
