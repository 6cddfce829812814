"""The ``fesknee`` command: a thin typer layer over the Python API.

User errors (bad file, unknown name, value out of range, an output that cannot be
written, a run whose result would be non-finite) end with exit code 2 and a
one-line reason, no traceback, and nothing written. An operating-system failure
during the work (a full disk) ends with exit code 1 and its reason.
"""

from __future__ import annotations

import sys

# Each command module registers its commands on the one app, one line each.
from . import (
    calibrate,  # noqa: F401
    commands,  # noqa: F401  (registers the core commands)
    emulate,  # noqa: F401
    export,  # noqa: F401
    identify,  # noqa: F401
    physiology,  # noqa: F401
    robustness,  # noqa: F401
    run,  # noqa: F401
    validate,  # noqa: F401
)
from .app import app

__all__ = ["app", "main"]


def main() -> None:
    """Entry point of the ``fesknee`` console script."""
    try:
        app()
    except KeyboardInterrupt:  # pragma: no cover
        sys.exit(130)
