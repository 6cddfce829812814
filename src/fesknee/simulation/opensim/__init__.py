"""OpenSim plants: a musculoskeletal model fesknee did not write, as a plant (``docs/opensim.md``).

Needs the ``opensim`` extra (``pip install 'fesknee[opensim]'``); everything else in fesknee works
without it, and asking for an OpenSim plant without it is refused with :class:`OpenSimUnavailable`.
OpenSim itself is only ever imported in the plant's worker process (:mod:`.worker` says why).
"""

from __future__ import annotations

import importlib.util

__all__ = ["OpenSimUnavailable", "require", "available"]


class OpenSimUnavailable(ValueError):
    """The OpenSim bindings are not installed (a user error: exit code 2 on the command line)."""


def available() -> bool:
    """Whether the OpenSim bindings are installed (found, not imported: see :mod:`.worker`)."""
    return importlib.util.find_spec("opensim") is not None


def require() -> None:
    """Refuse with :class:`OpenSimUnavailable` when the OpenSim bindings are not installed."""
    if not available():
        raise OpenSimUnavailable("an OpenSim plant needs the OpenSim bindings: pip install 'fesknee[opensim]'")
