"""The sensor interface and the machinery its stream adapters share.

A sensor is anything with ``open()``, ``read(t) -> Measurement`` and ``close()``: ``read`` returns the
newest sample since the last read, its angle in radians in fesknee's flexion convention (after the
:class:`~fesknee.lab.calibration.Calibration`) and its ``sample_time`` -- the sensor's own time
stamp mapped to the run's clock; ``sample_time`` is ``None`` when no new sample arrived (a dropout,
which the supervisor's checks of :func:`fesknee.safety.sensor.check_sample` turn into a fallback).
The loop calls ``sync(epoch)`` with the monotonic clock value of run time 0, ``peek()`` (the newest
sample, not consumed) before the run, and ``drain_events()`` each period.

:class:`StreamSensor` is the base of the adapters: a subclass's :meth:`~StreamSensor.poll` returns
the :class:`Sample` objects that arrived since the last call; :class:`LineFormat` reads a line or
a datagram of numbers (serial, UDP).

Examples
--------
>>> fmt = LineFormat.from_options({"column": "1", "sep": ",", "time_column": "0", "time_scale": "1e-3"})
>>> fmt.parse("1500, 87.5, 3")
(1.5, 87.5)
>>> LineFormat().parse("42.0")
(None, 42.0)
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass

from ...control.base import Measurement

__all__ = ["Sample", "SensorError", "StreamSensor", "LineFormat"]


class SensorError(ValueError):
    """A sensor cannot be opened or read (the message says which and why)."""


@dataclass(frozen=True)
class Sample:
    """One raw sample.

    Attributes
    ----------
    time : when it was taken, on the loop's monotonic clock [s]
    value : the raw value, in the sensor's own unit
    sensor_time : the sensor's own time stamp, on its clock [s] (NaN when it sends none)
    """

    time: float
    value: float
    sensor_time: float = math.nan


class StreamSensor:
    """Base of the stream adapters (see the module docstring).

    Parameters
    ----------
    calibration : raw value -> fesknee degrees (a :class:`~fesknee.lab.calibration.Calibration`);
        ``None``: the raw values are already fesknee flexion degrees
    spec : the sensor spec it was made from (for messages and the recording)

    Attributes
    ----------
    last_sample : the newest raw :class:`Sample` returned by :meth:`read` (``None`` before one)
    """

    name = "stream"

    def __init__(self, calibration=None, spec: str = ""):
        self.calibration = calibration
        self.spec = spec or self.name
        self.epoch = time.monotonic()
        self.last_sample: Sample | None = None
        self._newest: Sample | None = None
        self._returned = True
        self._events: deque[str] = deque()

    # -- for subclasses --------------------------------------------------------------------------

    def poll(self) -> list[Sample]:
        """The samples that arrived since the last call, oldest first (never blocks)."""
        raise NotImplementedError

    def event(self, name: str) -> None:
        """Note an event (``sensor:...``) for the loop's recording."""
        self._events.append(name)

    # -- the sensor interface ---------------------------------------------------------------------

    def open(self) -> None:
        """Connect (nothing by default)."""

    def close(self) -> None:
        """Disconnect (nothing by default)."""

    def sync(self, epoch: float) -> None:
        """Run time 0 is ``epoch`` on the monotonic clock [s]."""
        self.epoch = float(epoch)

    def drain_events(self) -> list[str]:
        """The events noted since the last call."""
        out = []
        while self._events:
            out.append(self._events.popleft())
        return out

    def degrees(self, value: float) -> float:
        """A raw value in fesknee flexion degrees."""
        return float(value) if self.calibration is None else self.calibration.to_deg(value)

    def _update(self) -> None:
        samples = self.poll()
        if samples:
            self._newest, self._returned = samples[-1], False

    def _measure(self, t: float, s: Sample) -> Measurement:
        try:
            theta = math.radians(self.degrees(s.value))
        except (TypeError, ValueError, OverflowError):
            theta = math.nan
        return Measurement(t=t, theta=theta, theta_ref=math.nan, sample_time=s.time - self.epoch)

    def peek(self) -> Measurement:
        """The newest sample, not consumed (NaN angle and no time stamp before any sample)."""
        self._update()
        if self._newest is None:
            return Measurement(t=0.0, theta=math.nan, theta_ref=math.nan, sample_time=None)
        return self._measure(0.0, self._newest)

    def read(self, t: float) -> Measurement:
        """The newest sample since the last read, or a dropout (``sample_time=None``)."""
        self._update()
        if self._newest is None or self._returned:
            return Measurement(t=t, theta=math.nan, theta_ref=math.nan, sample_time=None)
        self._returned = True
        self.last_sample = self._newest
        return self._measure(t, self._newest)

    def wait_for_sample(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s for a first sample (before the run); True if one came."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self._update()
            if self._newest is not None:
                return True
            time.sleep(0.005)
        return False


@dataclass(frozen=True)
class LineFormat:
    """How to read one sample from a line or a datagram of numbers.

    Attributes
    ----------
    column : index of the angle among the fields (0-based)
    sep : field separator (``None``: any whitespace)
    time_column : index of the sensor's time stamp, or ``None`` (then the arrival time is used)
    time_scale : sensor time unit in seconds (1e-3 for milliseconds)
    """

    column: int = 0
    sep: str | None = None
    time_column: int | None = None
    time_scale: float = 1.0

    OPTIONS = ("column", "sep", "time_column", "time_scale")

    @classmethod
    def from_options(cls, options: dict) -> LineFormat:
        """From spec options (strings): ``column``, ``sep`` (``tab``, ``space`` or a character),
        ``time_column``, ``time_scale``."""
        try:
            column = int(options.get("column", 0))
            tc = options.get("time_column")
            time_column = None if tc in (None, "", "none") else int(tc)
            time_scale = float(options.get("time_scale", 1.0))
        except ValueError as exc:
            raise ValueError(
                f"sensor format: column, time_column must be integers, time_scale a number ({exc})"
            ) from None
        sep = options.get("sep")
        sep = {"tab": "\t", "space": " ", "comma": ",", "semicolon": ";", None: None, "": None}.get(sep, sep)
        if column < 0 or (time_column is not None and time_column < 0):
            raise ValueError("sensor format: column and time_column must be >= 0")
        if not (math.isfinite(time_scale) and time_scale > 0):
            raise ValueError(f"sensor format: time_scale must be > 0 s, got {time_scale}")
        return cls(column, sep, time_column, time_scale)

    def parse(self, line: str | bytes) -> tuple[float | None, float]:
        """(sensor time [s] or ``None``, value) of one line; :class:`ValueError` when malformed."""
        if isinstance(line, bytes):
            line = line.decode("ascii", errors="replace")
        fields = [f.strip() for f in line.strip().split(self.sep)]
        need = max(self.column, self.time_column if self.time_column is not None else 0)
        if len(fields) <= need:
            raise ValueError(f"{len(fields)} field(s), need at least {need + 1}")
        value = float(fields[self.column])
        ts = None if self.time_column is None else float(fields[self.time_column]) * self.time_scale
        return ts, value


class ClockMap:
    """Maps a sensor's time stamps to the loop's clock: offset = the smallest (arrival - stamp)
    seen, i.e. the least-delayed sample (drift between the clocks is not modelled).

    :meth:`samples` first learns from every sample of a batch, then maps them all with the one
    offset: the gaps between the samples of a batch are the sensor's own, whatever the delays of
    their arrivals, and no sample is mapped later than it arrived.

    Examples
    --------
    >>> cm = ClockMap()
    >>> [round(s.time, 3) for s in cm.samples([(1.00, 10.05, 0.0), (1.01, 10.03, 0.0)])]
    [10.02, 10.03]
    """

    def __init__(self):
        self.offset: float | None = None

    def learn(self, stamp: float | None, arrival: float) -> None:
        """Take a sample stamped ``stamp`` (sensor clock) that arrived at ``arrival`` into account."""
        if stamp is None or not math.isfinite(stamp):
            return
        d = arrival - stamp
        if self.offset is None or d < self.offset:
            self.offset = d

    def __call__(self, stamp: float | None, arrival: float) -> float:
        """The loop-clock time of a sample (its arrival when it has no stamp or nothing is learnt)."""
        if stamp is None or not math.isfinite(stamp) or self.offset is None:
            return arrival
        return stamp + self.offset

    def samples(self, raw) -> list[Sample]:
        """(stamp or ``None``, arrival, value) triples as :class:`Sample` objects, oldest first."""
        for stamp, arrival, _ in raw:
            self.learn(stamp, arrival)
        return [Sample(self(st, a), v, math.nan if st is None else st) for st, a, v in raw]
