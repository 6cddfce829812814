"""What the wall-clock loop needs of a sensor, what a sensor may add, and the port the loop calls.

A sensor **must** give :meth:`Sensor.read`: the newest sample since the last read, as a
:class:`~fesknee.control.base.Measurement` -- the angle in radians in fesknee's flexion convention
and ``sample_time``, its time stamp on the run's clock (``None`` when no new sample arrived). It
**may** provide :class:`Peeks` (the newest sample without consuming it, before the run),
:class:`~fesknee.lab.period.Syncs` (the clock value of run time 0), :class:`ReportsEvents` (its own
events each period), :class:`KeepsSamples` (the raw newest sample, for the recording),
:class:`ReceivesCommands` (a simulated knee beside a real stimulator gets the commands too) and
:class:`Stops`. :meth:`SensorPort.of` binds each of them once, so that the loop calls one object.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

from ...control.base import Measurement
from ..period import Syncs
from .base import Sample

__all__ = ["Sensor", "Peeks", "ReportsEvents", "KeepsSamples", "ReceivesCommands", "Stops", "SensorPort"]


@runtime_checkable
class Sensor(Protocol):
    """Must: the newest sample since the last read (``sample_time`` ``None``: none arrived)."""

    def read(self, t: float) -> Measurement: ...


@runtime_checkable
class Peeks(Protocol):
    """May: the newest sample, not consumed (the loop's start; else a ``read(0.0)``)."""

    def peek(self) -> Measurement: ...


@runtime_checkable
class ReportsEvents(Protocol):
    """May: the sensor's own events since the last call (``sensor:...`` names)."""

    def drain_events(self) -> Iterable[str]: ...


@runtime_checkable
class KeepsSamples(Protocol):
    """May: the newest raw sample :meth:`Sensor.read` returned (``None`` before one)."""

    last_sample: Sample | None


@runtime_checkable
class ReceivesCommands(Protocol):
    """May: each period's command too (a simulated knee beside a real stimulator)."""

    def send(self, command: Any, t: float) -> None: ...


@runtime_checkable
class Stops(Protocol):
    """May: told when the run ends (after the stimulator's stop)."""

    def stop(self) -> None: ...


def _nothing(*args: Any) -> None:
    return None


def _no_events() -> tuple[str, ...]:
    return ()


@dataclass(frozen=True)
class SensorPort:
    """A sensor as the loop calls it: each optional member bound once, to the sensor's own or to what
    the loop does without it (peek: a ``read(0.0)``; the others: nothing)."""

    read: Callable[[float], Measurement]
    peek: Callable[[], Measurement]
    sync: Callable[[float], None]
    drain_events: Callable[[], Iterable[str]]
    send: Callable[[Any, float], None]
    stop: Callable[[], None]
    last_sample: Callable[[], Sample | None]

    @classmethod
    def of(cls, sensor: Sensor, shared: bool = False) -> SensorPort:
        """The port of ``sensor``; ``shared``: it is the stimulator too, which gets the commands and the
        stop as the stimulator."""

        def last() -> Sample | None:
            return sensor.last_sample if isinstance(sensor, KeepsSamples) else None

        return cls(
            read=sensor.read,
            peek=sensor.peek if isinstance(sensor, Peeks) else lambda: sensor.read(0.0),
            sync=sensor.sync if isinstance(sensor, Syncs) else _nothing,
            drain_events=sensor.drain_events if isinstance(sensor, ReportsEvents) else _no_events,
            send=sensor.send if isinstance(sensor, ReceivesCommands) and not shared else _nothing,
            stop=sensor.stop if isinstance(sensor, Stops) and not shared else _nothing,
            last_sample=last,
        )
