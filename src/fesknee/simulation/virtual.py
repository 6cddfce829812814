"""The virtual device: the simulated knee stepping against the loop's clock (stimulator and sensor in one).

:class:`VirtualDevice` is what ``fesknee run --device virtual`` drives: :meth:`~VirtualDevice.send`
holds a command (zero-order hold), :meth:`~VirtualDevice.read` advances the plant -- the full model
of :func:`fesknee.simulation.plant.advance` (Eq. 5, 9-10 with the pulse trains) -- to the run time
``t`` with the held command and returns the knee angle, time-stamped at ``t``. It is a rehearsal
plant: the same transition the simulator integrates, paced by the real-time loop.

:meth:`~VirtualDevice.emergency_stop` (the loop's dead-man) may be called from another thread: it
switches stimulation off and keeps it off, whatever the loop sends afterwards.

Examples
--------
>>> from fesknee.model.params import load_subject
>>> from fesknee.model.stimulation import Stim
>>> dev = VirtualDevice(load_subject("healthy"))
>>> m0 = dev.read(0.0)
>>> dev.send((Stim(60.0, 300.0, 40.0), OFF), 0.0)
>>> bool(dev.read(0.5).theta < m0.theta)          # the quadriceps extends the knee
True
>>> dev.emergency_stop(0.5); dev.send((Stim(60.0, 300.0, 40.0), OFF), 0.51)
>>> dev.delivered[-1]
(0.51, (Stim(current=0.0, pulse_width=0.0, frequency=0.0), Stim(current=0.0, pulse_width=0.0, frequency=0.0)))
"""

from __future__ import annotations

import math
import threading

from ..control.base import DEFAULT_PERIOD_S, Command, Measurement
from ..model.params import Subject
from ..model.state import THETA
from ..model.stimulation import OFF
from .plant import advance, initial_state

__all__ = ["VirtualDevice"]


class VirtualDevice:
    """The simulated plant in real time (see the module docstring).

    Parameters
    ----------
    plant : the plant's parameters
    theta0_deg : initial knee angle, at rest [deg]

    Attributes
    ----------
    delivered : every command held, as (t [s], command), stops included (after an emergency stop,
        what was asked is replaced by the off command actually held)
    tripped_at : run time [s] of the emergency stop, or ``None``
    """

    name = "virtual"

    def __init__(self, plant: Subject, theta0_deg: float = 90.0):
        advance(initial_state(0.0), (OFF, OFF), DEFAULT_PERIOD_S, plant)  # warm the integrator up
        self.plant = plant
        self._state = initial_state(math.radians(theta0_deg))
        self._held: Command = (OFF, OFF)
        self._t = 0.0
        self._lock = threading.Lock()
        self.tripped_at: float | None = None
        self.delivered: list[tuple[float, Command]] = []

    @property
    def theta(self) -> float:
        """The plant's knee angle now [rad] (the truth, not a measurement)."""
        return float(self._state.x[THETA])

    @property
    def held(self) -> Command:
        """The command held now."""
        return self._held

    def open(self) -> None:
        """Nothing to open."""

    def read(self, t: float) -> Measurement:
        """The plant advanced to ``t`` [s] (run time) with the held command, measured at ``t``."""
        if t > self._state.t:
            self._state = advance(self._state, self._held, t, self.plant)
        self._t = t
        return Measurement(t=t, theta=float(self._state.x[THETA]), theta_ref=math.nan, sample_time=t)

    def send(self, command: Command, t: float | None = None) -> None:
        """Hold ``command`` from now on (off for good after :meth:`emergency_stop`)."""
        with self._lock:
            if self.tripped_at is not None:
                command = (OFF, OFF)
            self._held = command
            self.delivered.append((self._t if t is None else t, command))

    def stop(self) -> None:
        """Stimulation off."""
        self.send((OFF, OFF))

    def emergency_stop(self, t: float | None = None) -> None:
        """Stimulation off now and for the rest of the run (safe to call from another thread)."""
        with self._lock:
            if self.tripped_at is None:
                self.tripped_at = self._t if t is None else t
            self._held = (OFF, OFF)
            self.delivered.append((self.tripped_at if t is None else t, (OFF, OFF)))

    def close(self) -> None:
        """Nothing to close."""
