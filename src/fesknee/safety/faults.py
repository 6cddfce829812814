"""Fault injection: fault specs and the wrappers that inject them (sensor, controller, link).

A fault is written ``KIND@T[:DURATION]`` (seconds; without a duration the fault
lasts to the end of the run), for instance ``sensor-nan@2.0:0.3``. The kinds:

==========================  ==========================================================
``sensor-nan``              the angle reads NaN
``sensor-stuck``            the sensor repeats its last sample (value and time stamp)
``sensor-spike``            the angle reads ``SPIKE_DEG`` too high
``sensor-dropout``          no sample arrives
``sensor-noise``            Gaussian noise of ``NOISE_DEG`` sd on the angle
``controller-exception``    the controller's step raises
``solver-failure``          the controller reports a failed solve with a huge command
``overrun``                 the controller's step takes ``OVERRUN_FACTOR`` periods
``controller-hang``         the controller's step does not return until the fault ends
                            (real-time loop only: its dead-man stops stimulation)
``device-disconnect``       commands no longer reach the stimulator; it keeps the last
                            one for ``DEVICE_WATCHDOG_S`` and then stops by itself
==========================  ==========================================================

:func:`fesknee.studies.fault_matrix.fault_report` gives per fault its detection latency and
whether the envelope held; :func:`fesknee.studies.fault_matrix.fault_matrix` runs every kind against
every controller.

Examples
--------
>>> parse_fault("sensor-nan@2.0:0.3")
Fault(kind='sensor-nan', start=2.0, duration=0.3)
>>> parse_fault("overrun@1").duration
inf
>>> parse_fault("sensor-fire@1")  # doctest: +ELLIPSIS
Traceback (most recent call last):
...
ValueError: unknown fault kind 'sensor-fire' in 'sensor-fire@1': use one of sensor-nan, ..., controller-hang
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..control.base import Observation
from ..model.stimulation import Stim
from .sensor import Measurement

FAULT_KINDS = (
    "sensor-nan",
    "sensor-stuck",
    "sensor-spike",
    "sensor-dropout",
    "sensor-noise",
    "controller-exception",
    "solver-failure",
    "overrun",
    "device-disconnect",
    "controller-hang",
)
"""Every fault kind (the simulated ones in the order of the fault matrix, then the real-time ones)."""

REALTIME_ONLY = ("controller-hang",)
"""Kinds that only the real-time loop can inject: a simulation has no wall clock to hang on and no
dead-man to catch it; :func:`as_faults` refuses them unless ``realtime=True``."""

SPIKE_DEG = 40.0
"""Offset of a ``sensor-spike`` [deg]."""
NOISE_DEG = 10.0
"""Standard deviation of ``sensor-noise`` [deg]."""
OVERRUN_FACTOR = 2.0
"""An ``overrun`` step computes (CPU time) for this many control periods."""
DEVICE_WATCHDOG_S = 1.0
"""Assumed: a stimulator that stops hearing from the PC stops stimulating after this long [s]."""

DETECTED_BY = {
    "sensor-nan": ("sensor:non_finite",),
    "sensor-stuck": ("sensor:stale_timestamp", "sensor:frozen"),
    "sensor-spike": ("sensor:jump", "sensor:out_of_range"),
    "sensor-dropout": ("sensor:dropout",),
    "sensor-noise": ("sensor:jump", "sensor:out_of_range"),
    "controller-exception": ("controller:exception",),
    "solver-failure": ("controller:solver_failure", "controller:non_finite"),
    "overrun": ("controller:overrun",),
    "device-disconnect": ("device:disconnect",),
    "controller-hang": ("loop:deadman",),
}
"""The events that count as detecting each fault kind."""


class InjectedFault(RuntimeError):
    """Raised by a controller under a ``controller-exception`` fault."""


@dataclass(frozen=True)
class Fault:
    """One injected fault: its kind, start [s] and duration [s] (``inf``: to the end)."""

    kind: str
    start: float
    duration: float = math.inf

    def active(self, t: float) -> bool:
        """True while the fault acts (``start <= t < start + duration``, to within 1 us)."""
        return self.start - 1e-6 <= t < self.start + self.duration - 1e-6

    @property
    def spec(self) -> str:
        """The fault written back as ``KIND@T[:DURATION]``."""
        return f"{self.kind}@{self.start:g}" + (f":{self.duration:g}" if math.isfinite(self.duration) else "")


def parse_fault(spec: str) -> Fault:
    """Read ``KIND@T[:DURATION]`` (see the module docstring); a bad spec raises :class:`ValueError`."""
    if not isinstance(spec, str) or "@" not in spec:
        raise ValueError(f"fault '{spec}' must be written KIND@T[:DURATION], e.g. sensor-nan@2.0:0.5")
    kind, _, when = spec.strip().partition("@")
    kind = kind.strip().lower()
    if kind not in FAULT_KINDS:
        raise ValueError(f"unknown fault kind '{kind}' in '{spec}': use one of {', '.join(FAULT_KINDS)}")
    start_s, _, dur_s = when.partition(":")
    try:
        start = float(start_s)
        duration = float(dur_s) if dur_s else math.inf
    except ValueError:
        raise ValueError(
            f"fault '{spec}': time and duration must be numbers of seconds, e.g. sensor-nan@2.0:0.5"
        ) from None
    if not (math.isfinite(start) and start >= 0):
        raise ValueError(f"fault '{spec}': the start time must be a finite number >= 0 s")
    if math.isnan(duration) or not duration > 0:
        raise ValueError(f"fault '{spec}': the duration must be > 0 s")
    return Fault(kind, start, duration)


def as_faults(faults: Iterable[Fault | str], realtime: bool = False) -> tuple[Fault, ...]:
    """Faults from :class:`Fault` objects or spec strings; a kind of :data:`REALTIME_ONLY` raises
    :class:`ValueError` unless ``realtime``."""
    out = tuple(f if isinstance(f, Fault) else parse_fault(f) for f in faults)
    if not realtime:
        for f in out:
            if f.kind in REALTIME_ONLY:
                raise ValueError(
                    f"fault '{f.spec}': {f.kind} is a fault of the real-time loop (fesknee run), "
                    "whose dead-man catches it; a simulation cannot hang"
                )
    return out


def _active(faults: Iterable[Fault], kind: str, t: float) -> bool:
    return any(f.kind == kind and f.active(t) for f in faults)


@dataclass(frozen=True)
class FaultyController:
    """``controller`` with the controller faults of ``faults`` injected at their times (``obs.t``).

    A ``controller-hang`` blocks the step on the wall clock until the fault's end (for ever without
    a duration): the real-time loop's schedule has moved on by then, so a single step hangs.
    """

    controller: Any
    faults: tuple[Fault, ...]

    @property
    def name(self) -> str:
        """The wrapped controller's name."""
        return getattr(self.controller, "name", "controller")

    def reset(self, obs: Observation) -> Any:
        """The wrapped controller's reset."""
        return self.controller.reset(obs)

    def step(self, state: Any, obs: Observation) -> tuple[Any, Any, dict[str, Any]]:
        """The wrapped step, corrupted while a controller fault is active."""
        if _active(self.faults, "controller-exception", obs.t):
            raise InjectedFault(f"injected controller exception at t = {obs.t:.3f} s")
        for f in self.faults:
            if f.kind == "controller-hang" and f.active(obs.t):
                _hang(f.start + f.duration - obs.t)
        cmd, new, info = self.controller.step(state, obs)
        if _active(self.faults, "solver-failure", obs.t):
            huge = Stim(1e6, 1e6, 1e6)
            return (huge, huge), new, {**info, "solver_ok": 0.0, "u": math.nan}
        if _active(self.faults, "overrun", obs.t):
            end = time.thread_time() + OVERRUN_FACTOR * obs.period
            while time.thread_time() < end:  # a real overrun: the step computes past its deadline
                pass
        return cmd, new, info


def _hang(seconds: float) -> None:
    """Block the calling thread for ``seconds`` of wall time (for ever when infinite); signals
    interrupt it (a signal handler that raises ends the hang)."""
    end = time.monotonic() + seconds
    while True:
        left = end - time.monotonic()
        if left <= 0:
            return
        time.sleep(min(left, 0.05))


@dataclass
class SensorFaults:
    """Corrupts each measurement by the sensor faults active at its time (one per run; it keeps the stuck sample)."""

    faults: tuple[Fault, ...]
    seed: int = 0
    _rng: Any = field(default=None, repr=False)
    _last: tuple[float, float] | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.seed + 7919)

    def measure(self, t: float, theta: float, **obs: Any) -> Measurement:
        """The measurement of ``theta`` [rad] taken at ``t`` [s] as the faulty sensor reports it."""
        f = self.faults
        if _active(f, "sensor-stuck", t) and self._last is not None:
            ts, value = self._last
            return Measurement(t=t, theta=value, sample_time=ts, **obs)
        self._last = (t, theta)
        if _active(f, "sensor-dropout", t):
            return Measurement(t=t, theta=math.nan, sample_time=None, **obs)
        if _active(f, "sensor-nan", t):
            theta = math.nan
        if _active(f, "sensor-spike", t):
            theta = theta + math.radians(SPIKE_DEG)
        if _active(f, "sensor-noise", t):
            theta = theta + math.radians(NOISE_DEG) * float(self._rng.standard_normal())
        return Measurement(t=t, theta=float(theta), sample_time=t, **obs)


def device_connected(faults: Iterable[Fault], t: float) -> bool:
    """False while a ``device-disconnect`` fault is active at ``t``."""
    return not _active(faults, "device-disconnect", t)


@dataclass(frozen=True)
class FaultySensor:
    """A sensor hook of :func:`fesknee.simulation.loop.run_loop` with the sensor faults of ``faults``.

    Each plant's measurement (``base``'s: a sensor hook such as
    :class:`fesknee.simulation.loop.NoisySensor`) is corrupted by its own :class:`SensorFaults`,
    seeded by the plant's seed.
    """

    faults: tuple[Fault, ...]
    base: Any

    def start(self, seeds: Sequence[int]) -> _FaultySensorRun:
        """The sensor of one run of ``len(seeds)`` plants."""
        return _FaultySensorRun(self.base.start(seeds), [SensorFaults(self.faults, int(s)) for s in seeds])


@dataclass
class _FaultySensorRun:
    base: Any
    sensors: list[SensorFaults]

    def measure(self, t: float, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        meas, _ = self.base.measure(t, theta)
        values, stamps = np.empty(len(self.sensors)), np.empty(len(self.sensors))
        for i, sf in enumerate(self.sensors):
            m = sf.measure(t, float(meas[i]), theta_ref=math.nan)
            values[i] = m.theta
            stamps[i] = math.nan if m.sample_time is None else m.sample_time
        return values, stamps


@dataclass(frozen=True)
class DeviceLink:
    """A link hook of :func:`fesknee.simulation.loop.run_loop` with the ``device-disconnect`` faults.

    While the link is down the stimulator keeps its last command for :data:`DEVICE_WATCHDOG_S`, then
    its own watchdog stops it; once it has stopped it stays off for the rest of the run.
    """

    faults: tuple[Fault, ...]

    def start(self, n: int) -> _DeviceLinkRun:
        """The link of one run of ``n`` plants."""
        return _DeviceLinkRun(self.faults, [None] * n, np.zeros((n, 2, 3)))


@dataclass
class _DeviceLinkRun:
    faults: tuple[Fault, ...]
    lost_at: list[float | None]
    delivered: np.ndarray

    def deliver(self, t: float, commands: np.ndarray) -> tuple[np.ndarray, list[tuple[int, str]]]:
        out = np.array(commands, dtype=float)
        events: list[tuple[int, str]] = []
        connected = device_connected(self.faults, t)
        for i in range(len(out)):
            if self.lost_at[i] is None and not connected:
                self.lost_at[i] = float(t)
                events.append((i, "device:disconnect"))
            lost = self.lost_at[i]
            if lost is not None:  # the device holds, then its watchdog stops it
                held = not connected and t - lost < DEVICE_WATCHDOG_S - 1e-9
                out[i] = self.delivered[i] if held else 0.0
        self.delivered = out.copy()
        return out, events
