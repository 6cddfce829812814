"""What a plant is to the loop: fesknee's own model (a :class:`~fesknee.model.params.Subject`) or an
external plant -- one fesknee does not integrate itself (an OpenSim model, :mod:`fesknee.simulation.opensim`).

An :class:`ExternalPlant` is stepped one period at a time, state in, state out, one plant per loop
(N = 1: a sweep runs its plants in separate processes). It records the same 6-vector as fesknee's
plant (:class:`~fesknee.simulation.result.SimulationResult`), maps stimulation to recruitment with the
muscles of its ``stimulation`` subject, whose current limits, with the knee's range, make its envelope
(:meth:`~fesknee.safety.envelope.Envelope.from_plant`). What it cannot do is
refused where it is asked for, not approximated (``docs/opensim.md``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol, TypeGuard, runtime_checkable

import numpy as np

from ..model.params import Muscle, ParameterError, Subject, load_subject, subject_path
from .plant import ClampedPlant

__all__ = ["ExternalPlant", "Plant", "is_external", "load_plant", "opensim_plant"]


@runtime_checkable
class ExternalPlant(ClampedPlant, Protocol):
    """A plant the loop steps through :meth:`advance` (see the module docstring), with its own dynamometer."""

    name: str
    fatigues: bool
    stimulation: Subject
    muscles: tuple[Muscle, Muscle]
    max_force: tuple[float, float]
    theta_range_deg: tuple[float, float]

    def initial(self, theta: float, omega: float = 0.0, t: float = 0.0) -> Any:
        """The state at rest-or-moving ``theta`` [rad], ``omega`` [rad/s], time ``t`` [s]; it has ``.t`` and ``.x``."""

    def advance(self, state: Any, command: np.ndarray, t_next: float, tau_ext: float = 0.0) -> Any:
        """The state at ``t_next`` with ``command`` (2, 3) and ``tau_ext`` [N m] held since ``state.t``."""

    def alphas(self, stim: np.ndarray) -> np.ndarray:
        """(N, 2) recruitment of (N, 2, 3) commands."""

    def rest_angle(self) -> float:
        """The relaxed knee's equilibrium [rad]."""

    def close(self) -> None:
        """Release what the plant holds (an OpenSim plant's worker process)."""


Plant = Subject | ExternalPlant
"""Anything the loop can run: fesknee's model or an external plant."""


def is_external(plant: Any) -> TypeGuard[ExternalPlant]:
    """Whether ``plant`` is an external plant (not a fesknee :class:`Subject`)."""
    return not isinstance(plant, Subject) and isinstance(plant, ExternalPlant)


def _opensim_file(name_or_file: str | Path) -> Path | None:
    try:
        path = subject_path(name_or_file)
    except ParameterError:
        return None
    from .opensim.subject import is_opensim_file

    return path if is_opensim_file(path) else None


def opensim_plant(name_or_file: str | Path) -> ExternalPlant | None:
    """The OpenSim plant of a ``--subject`` argument that names an OpenSim subject file (a TOML with an
    ``[opensim]`` table; its model is built, which takes a second or two), else None."""
    path = _opensim_file(name_or_file)
    if path is None:
        return None
    from .opensim.plant import load_opensim_plant

    return load_opensim_plant(path)


def load_plant(name_or_file: str | Path) -> Plant:
    """A plant by ``--subject`` argument: an OpenSim subject file's plant (:func:`opensim_plant`), or a
    shipped or user's fesknee subject."""
    return opensim_plant(name_or_file) or load_subject(name_or_file)
