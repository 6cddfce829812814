"""The ``fesknee`` application object and what every command shares: the error rule (exit code 2 with a
one-line reason), the controllers' help, the angle-or-rest option and the ``--raw`` help.

Command modules import from here; :mod:`fesknee.cli` imports the command modules (no cycle).
"""

from __future__ import annotations

from typing import Literal, overload

import typer

from ..model.params import ParameterError

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Closed-loop FES control of the knee: model, identification, controllers, studies.",
)


class UserError(Exception):
    """An input error to report in one line with exit code 2."""


def fail(message: str) -> None:
    """Print ``message`` on stderr and exit with code 2."""
    typer.echo(f"fesknee: error: {message}", err=True)
    raise typer.Exit(code=2)


def guarded(fn):
    """Run a command body, turning user errors into exit code 2 with a one-line reason."""
    import functools

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except (ParameterError, UserError, ValueError, FileNotFoundError) as exc:
            fail(str(exc).replace("\n", "; "))
        except OSError as exc:  # not the user's input: the system failed under the work
            typer.echo(f"fesknee: error: {exc}".replace("\n", "; "), err=True)
            raise typer.Exit(code=1) from None

    return wrapper


def controllers_help(text: str) -> str:
    """``text`` followed by every registered controller's name (the shipped ones and users' plugins)."""
    from ..control.registry import controller_names

    return f"{text}: {', '.join(controller_names())}"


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
