"""What the wall-clock loop needs of a stimulator, what a stimulator may add, and the error of a driver.

A stimulator **must** provide :class:`Stimulator` (``send``, ``stop``, ``close``) and its driver class
declares ``limits``, its :class:`~fesknee.safety.envelope.DeviceLimits` (what it can deliver: a run's
frequency is made deliverable or refused there before anything opens,
:meth:`~fesknee.safety.envelope.DeviceLimits.deliverable_frequency`); it **may** provide
:class:`StopsAtOnce` (the dead-man's ``emergency_stop``, else ``stop`` is called from the monitor's
thread) and :class:`AcknowledgesWithin` (the driver's deadline for the device's acknowledgement: the
dead-man's grace while a command is on its way). Each shipped device keeps what it delivered in
``delivered`` (:class:`RecordsDelivered`): ``(run time [s] or None for the final stop, command)``.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from ...model.stimulation import Stim

__all__ = ["StimulatorError", "Stimulator", "StopsAtOnce", "AcknowledgesWithin", "RecordsDelivered"]

Command = tuple[Stim, Stim]


class StimulatorError(RuntimeError):
    """The stimulator failed or stopped answering (a disconnect)."""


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
