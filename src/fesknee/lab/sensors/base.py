"""The sensor interface and the machinery its stream adapters share.

A sensor is anything with ``open()``, ``read(t) -> Measurement`` and ``close()``: ``read`` returns
every sample that arrived since the last read -- a chunk read whole: the newest as the measurement's
angle (radians, fesknee's flexion convention, after the
:class:`~fesknee.lab.calibration.Calibration`) at its ``sample_time`` (the sensor's own time stamp
mapped to the run's clock), the others in ``earlier``; ``sample_time`` is ``None`` when no new sample
arrived (the supervisor holds the last one while it is fresh,
:func:`fesknee.safety.sensor.check_period`). ``last_samples`` keeps the raw :class:`Sample` objects
of the last read, for the recording's samples table. The loop calls ``sync(epoch)`` with the
monotonic clock value of run time 0, ``peek()`` (the newest sample, not consumed) before the run,
and ``drain_events()`` each period.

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
import threading
import time
from collections import deque
from dataclasses import dataclass

from ...control.base import Measurement

__all__ = [
    "Sample",
    "SensorError",
    "StreamSensor",
    "LineFormat",
    "ThreadedSensor",
    "ClockMap",
    "SourceGuard",
    "check_format_options",
    "PENDING_MAX",
]

PENDING_MAX = 100_000
"""Samples a stream sensor keeps between two reads (about 100 s at 1 kHz); older ones are dropped
and counted (``StreamSensor.overflowed``)."""

EVENTS_MAX = 1000
"""Events a sensor keeps between two reads (the oldest are dropped: a flood of bad lines stays bounded)."""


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
    last_samples : every raw :class:`Sample` of the last :meth:`read`, oldest first
    overflowed : samples dropped because more than :data:`PENDING_MAX` waited between two reads
    """

    name = "stream"

    def __init__(self, calibration=None, spec: str = ""):
        self.calibration = calibration
        self.spec = spec or self.name
        self.epoch = time.monotonic()
        self.last_sample: Sample | None = None
        self.last_samples: list[Sample] = []
        self.overflowed = 0
        self._newest: Sample | None = None
        self._pending: deque[Sample] = deque()
        self._events: deque[str] = deque(maxlen=EVENTS_MAX)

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
        """Run time 0 is ``epoch`` on the monotonic clock [s]; what arrived before is not the run's:
        of the samples waiting, only the newest stays (the first period's)."""
        self.epoch = float(epoch)
        self._update()
        while len(self._pending) > 1:
            self._pending.popleft()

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
            self._newest = samples[-1]
            self._pending.extend(samples)
            extra = len(self._pending) - PENDING_MAX
            if extra > 0:
                self.overflowed += extra
                for _ in range(extra):
                    self._pending.popleft()

    def _theta(self, s: Sample) -> float:
        try:
            return math.radians(self.degrees(s.value))
        except (TypeError, ValueError, OverflowError):
            return math.nan

    def _measure(self, t: float, s: Sample, earlier: tuple[tuple[float, float], ...] = ()) -> Measurement:
        return Measurement(
            t=t, theta=self._theta(s), theta_ref=math.nan, sample_time=s.time - self.epoch, earlier=earlier
        )

    def peek(self) -> Measurement:
        """The newest sample, not consumed (NaN angle and no time stamp before any sample)."""
        self._update()
        if self._newest is None:
            return Measurement(t=0.0, theta=math.nan, theta_ref=math.nan, sample_time=None)
        return self._measure(0.0, self._newest)

    def read(self, t: float) -> Measurement:
        """Every sample since the last read (the newest, and the others in ``earlier``), or none
        (``sample_time=None``)."""
        self._update()
        if not self._pending:
            self.last_samples = []
            return Measurement(t=t, theta=math.nan, theta_ref=math.nan, sample_time=None)
        got = list(self._pending)
        self._pending.clear()
        self.last_samples = got
        self.last_sample = got[-1]
        earlier = tuple((s.time - self.epoch, self._theta(s)) for s in got[:-1])
        return self._measure(t, got[-1], earlier)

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
    id_column : index of a field naming the source (a board's serial number), or ``None``; the
        first value heard is the sensor's identity, lines with another are refused
        (:class:`SourceGuard`)
    """

    column: int = 0
    sep: str | None = None
    time_column: int | None = None
    time_scale: float = 1.0
    id_column: int | None = None

    OPTIONS = ("column", "sep", "time_column", "time_scale", "id_column")

    @classmethod
    def from_options(cls, options: dict) -> LineFormat:
        """From spec options (strings): ``column``, ``sep`` (``tab``, ``space`` or a character),
        ``time_column``, ``time_scale``, ``id_column``."""
        try:
            column = int(options.get("column", 0))
            tc = options.get("time_column")
            time_column = None if tc in (None, "", "none") else int(tc)
            time_scale = float(options.get("time_scale", 1.0))
            ic = options.get("id_column")
            id_column = None if ic in (None, "", "none") else int(ic)
        except ValueError as exc:
            raise ValueError(
                f"sensor format: column, time_column, id_column must be integers, time_scale a number ({exc})"
            ) from None
        sep = options.get("sep")
        sep = {"tab": "\t", "space": " ", "comma": ",", "semicolon": ";", None: None, "": None}.get(sep, sep)
        if min(c for c in (column, time_column, id_column, 0) if c is not None) < 0:
            raise ValueError("sensor format: column, time_column and id_column must be >= 0")
        if not (math.isfinite(time_scale) and time_scale > 0):
            raise ValueError(f"sensor format: time_scale must be > 0 s, got {time_scale}")
        return cls(column, sep, time_column, time_scale, id_column)

    def parse(self, line: str | bytes) -> tuple[float | None, float]:
        """(sensor time [s] or ``None``, value) of one line; :class:`ValueError` when malformed."""
        ts, value, _ = self.parse_full(line)
        return ts, value

    def parse_full(self, line: str | bytes) -> tuple[float | None, float, str | None]:
        """(sensor time [s] or ``None``, value, source id or ``None``) of one line."""
        if isinstance(line, bytes):
            line = line.decode("ascii", errors="replace")
        fields = [f.strip() for f in line.strip().split(self.sep)]
        need = max(c for c in (self.column, self.time_column, self.id_column) if c is not None)
        if len(fields) <= need:
            raise ValueError(f"{len(fields)} field(s), need at least {need + 1}")
        value = float(fields[self.column])
        ts = None if self.time_column is None else float(fields[self.time_column]) * self.time_scale
        return ts, value, None if self.id_column is None else fields[self.id_column][:64]


class SourceGuard:
    """A stream is who it was: the identity first heard is the sensor's; any other is refused.

    :meth:`admit` takes each sample's source identity (an LSL stream's source id or uid, a UDP
    sender's address, a board's id field; ``None`` when the source names none) and says whether the
    sample is the sensor's. The first refusal of each other identity notes ``sensor:impostor``.

    Examples
    --------
    >>> g = SourceGuard()
    >>> g.admit("knee-A"), g.admit("knee-B"), g.admit("knee-A"), g.refused, g.drain_events()
    (True, False, True, 1, ['sensor:impostor'])
    """

    def __init__(self) -> None:
        self.identity: str | None = None
        self.refused = 0
        self.others: list[str] = []
        self._events: deque[str] = deque()

    def admit(self, identity: str | None) -> bool:
        """True when ``identity`` is the sensor's source (the first one heard, or no identity)."""
        if identity is None or identity == self.identity:
            return True
        if self.identity is None:
            self.identity = identity
            return True
        self.refused += 1
        if identity not in self.others and len(self.others) < 100:
            self.others.append(identity)
            self._events.append("sensor:impostor")
        return False

    def drain_events(self) -> list[str]:
        """The events noted since the last call."""
        out = []
        while self._events:
            out.append(self._events.popleft())
        return out


class ClockMap:
    """Maps a sensor's time stamps to the loop's clock: offset = the smallest (arrival - stamp)
    over the last ``window`` seconds of arrivals, i.e. the least-delayed recent sample.

    The window lets the offset follow a sensor clock that drifts (a crystal's 20-100 ppm: 2-10 ms in
    100 s), to within ``window`` x drift (0.5 ms at 100 ppm); a clock running fast lowers the offset
    at once. :meth:`samples` first learns from every sample of a batch, then maps them all with the
    one offset: the gaps between the samples of a batch are the sensor's own, whatever the delays of
    their arrivals, and no sample is mapped later than it arrived.

    Examples
    --------
    >>> cm = ClockMap()
    >>> [round(s.time, 3) for s in cm.samples([(1.00, 10.05, 0.0), (1.01, 10.03, 0.0)])]
    [10.02, 10.03]
    """

    def __init__(self, window: float = 5.0):
        self.offset: float | None = None
        self.window = float(window)
        self._recent: deque[tuple[float, float]] = deque()  # (arrival, arrival - stamp), increasing offsets

    def learn(self, stamp: float | None, arrival: float) -> None:
        """Take a sample stamped ``stamp`` (sensor clock) that arrived at ``arrival`` into account."""
        if stamp is None or not math.isfinite(stamp):
            return
        d = arrival - stamp
        q = self._recent
        while q and q[-1][1] >= d:  # a sliding-window minimum: keep only what can still be the least
            q.pop()
        q.append((arrival, d))
        while q[0][0] < arrival - self.window:
            q.popleft()
        self.offset = q[0][1]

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


class ThreadedSensor(StreamSensor):
    """Base of the sensors whose samples a background thread reads (serial, UDP).

    A subclass opens its port in :meth:`open`, then calls :meth:`start` with its reader; the reader
    appends ``(stamp, arrival, value)`` with :meth:`push` until :attr:`done` is set. :meth:`poll` maps
    the stamps to the loop's clock (:class:`ClockMap`); :meth:`close` stops the thread, then calls
    :meth:`release` (the subclass closes its port there).

    Parameters
    ----------
    calibration, spec : see :class:`StreamSensor`

    Attributes
    ----------
    received : samples parsed since :meth:`open`
    """

    def __init__(self, calibration=None, spec: str = ""):
        super().__init__(calibration, spec)
        self.received = 0
        self.done = threading.Event()
        self.guard = SourceGuard()
        self._queue: deque[tuple[float | None, float, float]] = deque(maxlen=PENDING_MAX)  # (stamp, arrival, value)
        self._thread: threading.Thread | None = None
        self._clock = ClockMap()

    def start(self, reader, name: str) -> None:
        """Run ``reader()`` in a daemon thread called ``name``."""
        self._thread = threading.Thread(target=reader, name=name, daemon=True)
        self._thread.start()

    def push(self, stamp: float | None, arrival: float, value: float) -> None:
        """One parsed sample (from the reader thread)."""
        self._queue.append((stamp, arrival, value))
        self.received += 1

    def poll(self) -> list[Sample]:
        """The samples read since the last call."""
        out = []
        while self._queue:
            out.append(self._queue.popleft())
        return self._clock.samples(out)

    def drain_events(self) -> list[str]:
        """The events noted since the last call (the source guard's too)."""
        return super().drain_events() + self.guard.drain_events()

    def release(self) -> None:
        """Close the port (nothing by default)."""

    def close(self) -> None:
        """Stop reading and close the port."""
        self.done.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        self.release()


def check_format_options(sensor: str, fmt: dict, extra: tuple[str, ...] = ()) -> LineFormat:
    """The :class:`LineFormat` of a spec's options, or a ValueError naming the unknown ones."""
    unknown = sorted(set(fmt) - set(LineFormat.OPTIONS))
    if unknown:
        raise ValueError(
            f"{sensor} sensor: unknown option(s) {unknown}; options: {', '.join((*extra, *LineFormat.OPTIONS))}"
        )
    return LineFormat.from_options(fmt)
