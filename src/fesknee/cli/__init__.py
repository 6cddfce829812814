"""The ``fesknee`` command: a thin typer layer over the Python API.

User errors (bad file, unknown name, value out of range) end with exit code 2
and a one-line reason, no traceback, and nothing written.
"""

from __future__ import annotations

import sys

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

    return wrapper


# Sub-command groups register themselves here, one line each.
from . import (
    calibrate,  # noqa: E402,F401
    commands,  # noqa: E402,F401  (registers the core commands)
    emulate,  # noqa: E402,F401
    export,  # noqa: E402,F401
    identify,  # noqa: E402,F401
    robustness,  # noqa: E402,F401
    run,  # noqa: E402,F401
)


def main() -> None:
    """Entry point of the ``fesknee`` console script."""
    try:
        app()
    except KeyboardInterrupt:  # pragma: no cover
        sys.exit(130)
