"""The result of one closed-loop run: the signals, the controller's logged values, the events.

Runs are made by the one loop, :func:`fesknee.simulation.loop.run_loop` (N plants in lockstep);
:func:`fesknee.simulate_closed_loop` runs one plant behind the safety chain.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from .result import SimulationResult

__all__ = ["ClosedLoopRun"]


@dataclass(frozen=True)
class ClosedLoopRun:
    """A closed-loop run.

    Attributes
    ----------
    result : the plant's signals (states, delivered stimulation, reference, external torque)
    info : the controller chain's ``info`` values, each (n,) (see :data:`fesknee.control.base.INFO_KEYS`)
    events : ``(t [s], 'source:reason')`` of the envelope, the supervisor, the sensor checks and the link
    theta_meas : (n,) the measured angle the controller saw [rad] (NaN: no sample), if recorded
    """

    result: SimulationResult
    info: dict[str, np.ndarray]
    events: list[tuple[float, str]] = field(default_factory=list)
    theta_meas: np.ndarray | None = None

    @property
    def envelope_clamps(self) -> dict[str, int]:
        """Number of events, by kind (``'channel:reason'``)."""
        return dict(Counter(e for _, e in self.events))
