"""What the wall-clock loop needs of a stimulator, what a stimulator may add, and the error of a driver.

A stimulator **must** provide :class:`Stimulator` (``send``, ``stop``, ``close``) and declare its
:class:`Capabilities` (what it can deliver: a run's frequency is checked against them before anything
opens, :meth:`Capabilities.frequency`); it **may** provide
:class:`StopsAtOnce` (the dead-man's ``emergency_stop``, else ``stop`` is called from the monitor's
thread) and :class:`AcknowledgesWithin` (the driver's deadline for the device's acknowledgement: the
dead-man's grace while a command is on its way). Each shipped device keeps what it delivered in
``delivered`` (:class:`RecordsDelivered`): ``(run time [s] or None for the final stop, command)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from ...model.stimulation import Stim

__all__ = ["StimulatorError", "Stimulator", "Capabilities", "StopsAtOnce", "AcknowledgesWithin", "RecordsDelivered"]

Command = tuple[Stim, Stim]


class StimulatorError(RuntimeError):
    """The stimulator failed or stopped answering (a disconnect)."""


@dataclass(frozen=True)
class Capabilities:
    """What a stimulator can deliver, as its driver declares it.

    Attributes
    ----------
    device : the device's name (for messages)
    min_frequency_hz, max_frequency_hz : its stimulation frequencies [Hz]
    interval_step_ms : the pulses come at whole multiples of this interval [ms] (the RehaStim2's main
        stimulation interval: 1 ms); None: any frequency in the range
    per_command_frequency : each command may carry its own frequency (False: one frequency for the
        session, set when the device opens)
    tolerance : the largest relative difference between a requested frequency and the one delivered
        that a run accepts (the run then uses the delivered one, and says so)
    """

    device: str
    min_frequency_hz: float
    max_frequency_hz: float
    interval_step_ms: float | None = None
    per_command_frequency: bool = True
    tolerance: float = 0.02

    def frequency(self, requested: float) -> float:
        """The frequency [Hz] the device delivers when asked for ``requested``, or ValueError when it cannot
        honour it (out of its range, or its nearest interval further than :attr:`tolerance`)."""
        if not (math.isfinite(requested) and self.min_frequency_hz <= requested <= self.max_frequency_hz):
            raise ValueError(
                f"--frequency {requested:g} Hz: the {self.device} delivers {self.min_frequency_hz:.4g} to "
                f"{self.max_frequency_hz:.4g} Hz"
            )
        if self.interval_step_ms is None:
            return float(requested)
        step = self.interval_step_ms
        steps = max(1, round(1000.0 / requested / step))
        delivered = 1000.0 / (steps * step)
        if abs(delivered - requested) > self.tolerance * requested:
            near = sorted({1000.0 / (n * step) for n in (steps - 1, steps, steps + 1) if n >= 1})
            raise ValueError(
                f"--frequency {requested:g} Hz: the {self.device} pulses every whole {step:g} ms; the nearest it "
                f"delivers are {', '.join(f'{f:.4g}' for f in near)} Hz"
            )
        return delivered


@runtime_checkable
class Stimulator(Protocol):
    """Must: a command per period, the stop (stimulation off, the device left safe) and the close."""

    def send(self, command: Command, t: float | None = None) -> None: ...

    def stop(self) -> None: ...

    def close(self) -> None: ...


@runtime_checkable
class StopsAtOnce(Protocol):
    """May: stimulation off at once and for good, from another thread (the dead-man's trip)."""

    def emergency_stop(self, t: float | None = None) -> None: ...


@runtime_checkable
class AcknowledgesWithin(Protocol):
    """May: the driver's deadline [s] for the device's acknowledgement of a command."""

    ack_timeout: float


@runtime_checkable
class RecordsDelivered(Protocol):
    """May (every shipped device does): what it delivered, ``(run time [s] or None, command)``."""

    delivered: list[tuple[float | None, Command]]
