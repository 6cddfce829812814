"""The real-time loop: sensor -> supervisor -> stimulator every period on the wall clock.

:func:`run_realtime` waits for each period's start on a monotonic clock, reads the sensor, steps the
controller (normally a :class:`~fesknee.safety.supervisor.Supervisor`), sends the command, beats the
dead-man (:mod:`fesknee.lab.deadman`) and hands the period's :class:`~fesknee.lab.period.PeriodRecord`
to the observers (the recording, the live view, an LSL outlet). What the run changes in the process
-- signal handlers, the switch interval, the scheduler, the garbage collector, the dead-man, the
device -- is one context manager each, entered in one :class:`contextlib.ExitStack` and undone in
reverse order whatever ends the run (the device stopped and closed first). The timing rules, the
stop reasons and the dead-man are in ``docs/lab.md``; the devices' and sensors' protocols in
:mod:`fesknee.lab.stimulators.base` and :mod:`fesknee.lab.sensors.protocol`.

Examples
--------
>>> from fesknee.model.params import load_subject
>>> from fesknee.control.registry import make_controller
>>> from fesknee.safety.envelope import Envelope
>>> from fesknee.safety.supervisor import Supervisor
>>> from fesknee.simulation.virtual import VirtualDevice
>>> from fesknee.model.stimulation import OFF
>>> s = load_subject("healthy")
>>> dev = VirtualDevice(s)
>>> sup = Supervisor(make_controller("pid", s), Envelope.from_subject(s))
>>> rep = run_realtime(sup, dev, lambda t: 0.8, duration=0.1, handle_signals=False)
>>> rep.stop_reason, dev.delivered[-1][1] == (OFF, OFF), 0 < rep.periods <= 10
('completed', True, True)
"""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import math
import os
import signal
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from ..control.base import DEFAULT_PERIOD_S, Measurement
from ..safety.faults import Fault, SensorFaults, as_faults
from ..safety.supervisor import Supervisor
from ..simulation.chain import Chain, build_chain
from . import sched
from .deadman import DeadMan
from .period import INFO_COLUMNS, Observer, PeriodRecord, Prepares, Syncs
from .prefetch import prefetch_designs
from .sensors.protocol import SensorPort
from .signals import Backstop, handling, signal_name
from .stimulators.base import AcknowledgesWithin, Stimulator, StimulatorError

__all__ = [
    "run_chain",
    "LoopHung",
    "RealtimeReport",
    "run_realtime",
    "INFO_COLUMNS",
    "PeriodRecord",
    "StartableReference",
    "RatedReference",
]

WARMUP_S = 60.0
"""Longest warm-up before the clock starts [s]: the controller's ``reset`` and first step, the designs
prefetched, the observers prepared (a plugin that blocks there is ended:
:class:`~fesknee.lab.signals.Backstop`)."""

SWITCH_INTERVAL_S = 0.0005
"""The interpreter's thread switch interval during a run [s]: the dead-man and the devices' threads
get the GIL quickly."""


class LoopHung(BaseException):
    """Raised in the loop's thread by the dead-man's interrupt (a ``BaseException``: no
    ``except Exception`` in a controller or the supervisor can swallow it)."""


@dataclass
class RealtimeReport:
    """What a real-time run did.

    Attributes
    ----------
    periods : periods run
    period : [s]
    deadline_misses : periods whose work ended after the next period's start
    jitter_ms : start - scheduled start of each period [ms]
    step_ms : work time of each period (read, step, send, observers) [ms]
    latency_ms : age of the period's sample when the stimulator acknowledged the command [ms]
        (NaN for a period without a sample)
    events : (t, event) of the supervisor, the envelope, the sensor and the loop
    fallback_periods : periods in which the supervisor's fallback replaced the controller
    stop_reason : ``completed``, ``signal:SIGTERM``, ``signal:SIGINT``, ``stop_file``, ``deadman``,
        ``device_error: ...`` or ``exception: ...``
    stop_requested_at, stopped_at : clock times [s] of the stop request and of the stop sent to
        the stimulator (``None`` for a completed run's request)
    epoch : clock time [s] of run time 0 (``clock_epoch_s`` in the summary: to line the run up with
        another process's time stamps -- a device's, LSL's ``local_clock`` -- on Linux's monotonic
        clock, which is the machine's)
    realtime : the loop ran under ``SCHED_FIFO`` (and so did every Python thread of its process)
    deadman : the dead-man's trip: ``tripped``, ``timeout_ms``, and after a trip ``at_s`` (run
        time), ``deadline_s`` (run time of the deadline it enforced: last beat + timeout),
        ``late_ms`` (trip - deadline), ``since_last_beat_ms``, ``stop_sent_ms`` (trip to stop
        sent); empty without a dead-man
    """

    periods: int = 0
    period: float = DEFAULT_PERIOD_S
    deadline_misses: int = 0
    jitter_ms: list[float] = field(default_factory=list)
    step_ms: list[float] = field(default_factory=list)
    latency_ms: list[float] = field(default_factory=list)
    events: list[tuple[float, str]] = field(default_factory=list)
    fallback_periods: int = 0
    stop_reason: str = ""
    stop_requested_at: float | None = None
    stopped_at: float | None = None
    epoch: float | None = None
    realtime: bool = False
    deadman: dict = field(default_factory=dict)

    @property
    def miss_rate(self) -> float:
        """Deadline misses / periods."""
        return self.deadline_misses / self.periods if self.periods else 0.0

    @property
    def fallback_fraction(self) -> float:
        """Periods under the fallback / periods (1.0 for a run without a period)."""
        return self.fallback_periods / self.periods if self.periods else 1.0

    @property
    def latched(self) -> bool:
        """The supervisor latched its fallback (stimulation cut for good)."""
        return any(e == "supervisor:latched" for _, e in self.events)

    @property
    def stop_latency_s(self) -> float | None:
        """From the stop request to the stop sent [s]."""
        if self.stop_requested_at is None or self.stopped_at is None:
            return None
        return self.stopped_at - self.stop_requested_at

    def summary(self) -> dict:
        """A JSON-ready summary."""

        def stats(values):
            a = np.asarray(values, dtype=float)
            a = a[np.isfinite(a)]
            if not len(a):
                return {"p50": None, "p99": None, "max": None}
            return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}

        return {
            "periods": self.periods,
            "period_s": self.period,
            "deadline_misses": self.deadline_misses,
            "deadline_miss_rate": self.miss_rate,
            "jitter_ms": stats(self.jitter_ms),
            "step_ms": stats(self.step_ms),
            "latency_ms": stats(self.latency_ms),
            "fallback_periods": self.fallback_periods,
            "latched": self.latched,
            "events": dict(Counter(e for _, e in self.events)),
            "stop_reason": self.stop_reason,
            "stop_latency_s": self.stop_latency_s,
            "clock_epoch_s": self.epoch,
            "realtime": self.realtime,
            "deadman": self.deadman,
        }


@dataclass(frozen=True)
class _Tap:
    """The supervised controller, noting its raw command (before the envelope) in ``slot``."""

    controller: Any
    slot: list

    @property
    def name(self) -> str:
        return str(self.controller.name)

    def reset(self, obs):
        return self.controller.reset(obs)

    def step(self, state, obs):
        cmd, new, info = self.controller.step(state, obs)
        self.slot[0] = cmd
        return cmd, new, info


_NOW = object()


class _StopRequest:
    """The first reason the run ends (a signal, the stop file, the dead-man, the device, an error) and
    when [clock s]; noting one wakes a loop waiting for its next period."""

    def __init__(self, clock: Callable[[], float]):
        self.reason: str | None = None
        self.at: float | None = None
        self.wake = threading.Event()
        self._clock = clock

    def note(self, reason: str, at: Any = _NOW) -> None:
        """Note ``reason`` (at ``at``, default now; ``None``: no time) unless one was noted before."""
        if self.reason is None:
            self.reason = reason
            self.at = self._clock() if at is _NOW else at
        self.wake.set()


@runtime_checkable
class StartableReference(Protocol):
    """A reference started from the measured angle (a :class:`~fesknee.lab.references.Reference`:
    a ramp from there into its first value); ``start`` gives the reference the loop follows."""

    def start(self, theta: float) -> Callable[[float], float]: ...


@runtime_checkable
class RatedReference(Protocol):
    """A reference t -> rad with its rate ``rate(t)`` [rad/s] (without one the rate is 0)."""

    def __call__(self, t: float) -> float: ...

    def rate(self, t: float) -> float: ...


@dataclass(frozen=True)
class _Reference:
    """The run's reference: ``value(t)`` [rad] and ``rate(t)`` [rad/s] (0 without a rate)."""

    value: Callable[[float], float]
    rate: Callable[[float], float] | None

    @classmethod
    def started(cls, reference: Any, theta: Any) -> _Reference:
        """``reference``, a :class:`StartableReference` first started from the measured ``theta``."""
        if isinstance(reference, StartableReference):
            if not (isinstance(theta, (int, float)) and math.isfinite(theta)):
                raise ValueError("the sensor gives no plausible knee angle at the start: nothing to ramp from")
            reference = reference.start(float(theta))
        return cls(reference, reference.rate if isinstance(reference, RatedReference) else None)

    def at(self, t: float) -> tuple[float, float]:
        """(value [rad], rate [rad/s]) at ``t``."""
        return float(self.value(t)), float(self.rate(t)) if self.rate is not None else 0.0


# --------------------------------------------------------------------------- what a run changes


@contextlib.contextmanager
def _signals(request: _StopRequest, handle: bool, deadman: bool, armed: list[bool], hung: list[bool]) -> Iterator[None]:
    """Every terminating signal (:func:`fesknee.lab.signals.terminating_signals`: SIGHUP, SIGQUIT, ...
    as SIGTERM and SIGINT) notes a stop (``handle``); SIGUSR1 raises :class:`LoopHung` once the dead-man
    tripped (``hung``) while ``armed`` (its interrupt of a hung step); another SIGUSR1 is a signal like
    the others. Main thread only; the previous handlers come back."""
    in_main = threading.current_thread() is threading.main_thread()

    def on_signal(signum, frame):
        if signum == signal.SIGUSR1 and hung[0]:
            if armed[0]:
                raise LoopHung("the dead-man stopped stimulation: the loop missed its heartbeat")
            return
        request.note(f"signal:{signal_name(signum)}")

    def on_hung(signum, frame):
        if armed[0] and hung[0]:
            raise LoopHung("the dead-man stopped stimulation: the loop missed its heartbeat")

    with contextlib.ExitStack() as stack:
        if handle:
            stack.enter_context(handling(on_signal))
        elif deadman and in_main:
            previous = signal.signal(signal.SIGUSR1, on_hung)
            stack.callback(signal.signal, signal.SIGUSR1, previous)
        yield


@contextlib.contextmanager
def _switch_interval(seconds: float) -> Iterator[None]:
    """The interpreter's thread switch interval at most ``seconds``, then as it was."""
    old = sys.getswitchinterval()
    sys.setswitchinterval(min(old, seconds))
    try:
        yield
    finally:
        sys.setswitchinterval(old)


@contextlib.contextmanager
def _scheduling(priority: int | None, report: RealtimeReport) -> Iterator[Any]:
    """The loop's thread under SCHED_FIFO at ``priority`` (and every Python thread of the process: they
    share the GIL with the loop and the dead-man, see :mod:`fesknee.lab.sched`); yields the previous
    policy (``None``: not real-time)."""
    old_policy = sched.set_fifo(priority)
    if priority is not None and old_policy is None:
        report.events.append((0.0, "loop:no_realtime_priority"))
    raised = sched.raise_threads(priority) if old_policy is not None else []
    report.realtime = old_policy is not None
    try:
        yield old_policy
    finally:
        sched.restore(raised)
        sched.restore(old_policy)


@contextlib.contextmanager
def _gc_frozen() -> Iterator[Callable[[], None]]:
    """Yields ``freeze()``: what exists then is never scanned again (shorter collections inside the
    loop); unfrozen on the way out."""

    def freeze() -> None:
        gc.collect()
        gc.freeze()

    try:
        yield freeze
    finally:
        gc.unfreeze()


@contextlib.contextmanager
def _device(
    stimulator: Stimulator, sensor: SensorPort, report: RealtimeReport, request: _StopRequest, clock
) -> Iterator[None]:
    """On the way out, whatever ended the run: ``stimulator.stop()`` (a failed stop is noted: the link
    is down, the device's own watchdog stops it), then the sensor stopped and the stimulator closed."""
    try:
        yield
    finally:
        try:
            stimulator.stop()
        except StimulatorError as exc:
            report.events.append((report.periods * report.period, "device:stop_failed"))
            request.note(f"device_error: {exc}", at=None)
        finally:
            report.stopped_at = clock()
            sensor.stop()
            stimulator.close()


@contextlib.contextmanager
def _deadman_watching(
    stimulator: Stimulator,
    timeout: float | None,
    t0: float,
    clock,
    request: _StopRequest,
    priority: int | None,
    hung: list[bool],
) -> Iterator[DeadMan | None]:
    """The dead-man's monitor (``None`` without a ``timeout``); a trip notes the stop and, in the main
    thread, interrupts the loop (SIGUSR1 -> :class:`LoopHung`). Entered last, closed first."""
    if timeout is None:
        yield None
        return
    in_main = threading.current_thread() is threading.main_thread()
    main_ident = threading.get_ident()

    def tripped():
        request.note("deadman")
        hung[0] = True
        if in_main:
            signal.pthread_kill(main_ident, signal.SIGUSR1)

    monitor = DeadMan(stimulator, timeout, t0, clock=clock, on_trip=tripped, priority=priority).start()
    try:
        yield monitor
    finally:
        monitor.close()


def _deadman_report(report: RealtimeReport, monitor: DeadMan, t0: float) -> None:
    """The dead-man's trip into ``report.deadman`` (and the event ``loop:deadman``)."""
    report.deadman = {"tripped": monitor.tripped, "timeout_ms": 1e3 * monitor.timeout}
    if monitor.tripped_at is not None and monitor.deadline is not None:
        report.deadman.update(
            at_s=monitor.tripped_at - t0,
            deadline_s=monitor.deadline - t0,
            late_ms=1e3 * (monitor.tripped_at - monitor.deadline),
            since_last_beat_ms=1e3 * (monitor.tripped_at - monitor.last_beat),
            stop_sent_ms=1e3 * ((monitor.stop_sent_at or monitor.tripped_at) - monitor.tripped_at),
            error=monitor.error,
        )
        report.events.append((monitor.tripped_at - t0, "loop:deadman"))


# --------------------------------------------------------------------------- the loop body


@dataclass
class _Loop:
    """One run's fixed parts and its period step."""

    controller: Any
    stimulator: Stimulator
    sensor: SensorPort
    reference: _Reference
    period: float
    clock: Callable[[], float]
    faults: tuple[Fault, ...]
    observers: Sequence[Observer]
    report: RealtimeReport
    request: _StopRequest
    stop_file: str | os.PathLike | None
    slot: list = field(default_factory=lambda: [None])
    sensor_faults: SensorFaults | None = None
    state: Any = None

    def template(self, first: Measurement) -> PeriodRecord:
        """A record of the run's columns before the clock starts (the recording's schema)."""
        r0, rr0 = self.reference.at(0.0)
        warm = Measurement(
            t=0.0, theta=first.theta, theta_ref=r0, theta_ref_rate=rr0, period=self.period, sample_time=0.0
        )
        record = self._record(0, 0.0, 0.0, (0.0, 0.0, 0.0, 0.0), math.nan, warm, r0, rr0, None, None, {}, ())
        return dataclasses.replace(record, faults=())

    def start(self, reference: Any, plain: Any, freeze: Callable[[], None], n: int) -> float:
        """Before the clock starts: the reference started from the sensor's angle, one step of the plain
        controller taken and discarded (the step is pure: it only loads what the controller lazily
        needs), the observers prepared, the garbage collector frozen; returns run time 0 [clock s]
        (the sensor and the observers told it)."""
        self.sensor.sync(self.clock())
        first = self.sensor.peek()
        self.reference = _Reference.started(reference, first.theta)
        template = self.template(first)
        with contextlib.suppress(Exception):
            plain.step(plain.reset(template.measurement), template.measurement)
        # the re-linearisations of the reference's operating points, built now rather than in the loop
        prefetch_designs(plain, lambda t: self.reference.at(t)[0], self.period, n)
        for x in self.observers:
            if isinstance(x, Prepares):
                x.prepare(template)  # e.g. the recording's schema
        freeze()
        t0 = self.clock()
        self.report.epoch = t0
        self.sensor.sync(t0)
        for x in self.observers:
            if isinstance(x, Syncs):
                x.sync(t0)
        return t0

    def run(self, t0: float, n: int, monitor: DeadMan | None) -> None:
        """Periods ``0 .. n - 1`` from clock time ``t0`` until one notes a stop."""
        ack_grace = (
            float(self.stimulator.ack_timeout or 0.0) if isinstance(self.stimulator, AcknowledgesWithin) else 0.0
        )
        k = 0
        while k < n:
            scheduled = t0 + k * self.period
            remaining = scheduled - self.clock()
            if remaining > 0:
                self.request.wake.wait(remaining)
            start = self.clock()
            if self.request.reason is None and self.stop_file is not None and os.path.exists(self.stop_file):
                self.request.note("stop_file", at=start)
            if self.request.reason is not None or not self.step(k, t0, scheduled, start, monitor, ack_grace):
                break
            end = self.clock()
            self.report.step_ms.append((end - start) * 1e3)
            self.report.periods += 1
            k += 1
            if end > scheduled + self.period:
                self.report.deadline_misses += 1
                k = max(k, int(math.floor((end - t0) / self.period)) + 1)  # re-anchor, no burst

    def step(self, k: int, t0: float, scheduled: float, start: float, monitor: DeadMan | None, grace: float) -> bool:
        """One period: read, step, send, observe. False when the stimulator failed (the run ends)."""
        t = k * self.period
        jitter = (start - scheduled) * 1e3
        self.report.jitter_ms.append(jitter)
        m = self.sensor.read(t)
        t_read = self.clock()
        if self.sensor_faults is not None and m.sample_time is not None:
            m = self.sensor_faults.measure(m.sample_time, m.theta, theta_ref=math.nan)
        ref, ref_rate = self.reference.at(t)
        obs = Measurement(
            t=t,
            theta=m.theta,
            theta_ref=ref,
            theta_ref_rate=ref_rate,
            period=self.period,
            sample_time=m.sample_time,
            earlier=m.earlier,  # a chunk read whole: the supervisor checks every sample
        )
        if self.state is None:
            self.state = self.controller.reset(obs)
        self.slot[0] = None
        cmd, self.state, info = self.controller.step(self.state, obs)
        t_step = self.clock()
        events = [*info.get("events", ()), *self.sensor.drain_events()]
        self.report.events += [(t, e) for e in events]
        if monitor is not None:
            monitor.beat(grace)  # a command is ready; its acknowledgement has the driver's deadline
        try:
            self.stimulator.send(cmd, t)
        except StimulatorError as exc:
            self.report.events.append((t, "device:disconnect"))
            self.request.note(f"device_error: {exc}")
            return False
        t_sent = self.clock()
        if monitor is not None:
            monitor.beat()
        self.sensor.send(cmd, t)
        latency = (t_sent - (t0 + m.sample_time)) * 1e3 if m.sample_time is not None else math.nan
        self.report.latency_ms.append(latency)
        self.report.fallback_periods += info.get("fallback", 0.0) == 1.0
        if self.observers:
            record = self._record(
                k,
                t,
                jitter,
                (start, t_read, t_step, t_sent),
                latency,
                m,
                ref,
                ref_rate,
                self.slot[0],
                cmd,
                info,
                events,
            )
            for observer in self.observers:
                observer(record)
        return True

    def _record(self, k, t, jitter, times, latency, m, ref, ref_rate, requested, cmd, info, events) -> PeriodRecord:
        last = self.sensor.last_sample()
        state = self.state if isinstance(self.controller, Supervisor) else None
        accepted = state.sensor.theta if state is not None else None
        stamp = state.sensor.sample_time if state is not None else None  # the sample that drove the period
        return PeriodRecord(
            k=k,
            t=t,
            jitter_ms=jitter,
            start=times[0],
            t_read=times[1],
            t_step=times[2],
            t_sent=times[3],
            latency_ms=latency,
            measurement=m,
            sample_value=float(last.value) if last is not None and m.sample_time is not None else math.nan,
            sample_sensor_time=last.sensor_time if last is not None else math.nan,
            theta_accepted=accepted if isinstance(accepted, float) else math.nan,
            sample_age_ms=(t + jitter / 1e3 - stamp) * 1e3 if isinstance(stamp, float) else math.nan,
            reference=ref,
            reference_rate=ref_rate,
            requested=requested,
            command=cmd,
            info=info,
            events=tuple(events),
            faults=tuple(f.kind for f in self.faults if f.active(t)),
        )


def run_realtime(
    controller,
    stimulator,
    reference: Callable[[float], float],
    duration: float,
    period: float = DEFAULT_PERIOD_S,
    sensor=None,
    stop_file: str | os.PathLike | None = None,
    clock: Callable[[], float] = time.monotonic,
    handle_signals: bool = True,
    priority: int | None = None,
    deadman: float | None = None,
    faults=(),
    observers: Sequence[Observer] = (),
) -> RealtimeReport:
    """Run ``controller`` on ``stimulator`` at ``1/period`` Hz on the wall clock for ``duration`` s.

    Parameters
    ----------
    controller : a controller (normally a :class:`~fesknee.safety.supervisor.Supervisor`)
    stimulator : a :class:`~fesknee.lab.stimulators.base.Stimulator` (and a sensor when ``sensor`` is
        None: a :class:`~fesknee.simulation.virtual.VirtualDevice`)
    reference : t [s] -> reference angle [rad] (with an optional ``rate(t)`` [rad/s]); an object
        with ``start(theta)`` is first started from the measured angle (a ramp into its first value)
    duration : [s], > 0
    period : [s]
    sensor : a :class:`~fesknee.lab.sensors.protocol.Sensor` (``read(t) -> Measurement``: the newest
        sample, ``sample_time`` on the run's clock, ``None`` when none arrived); default: the
        stimulator. A sensor that also receives commands gets them too (a simulated knee beside a
        real stimulator)
    stop_file : a path; the run stops when it appears (emergency stop)
    clock : monotonic clock [s]
    handle_signals : handle every terminating signal as a stop (SIGTERM, SIGINT, SIGHUP, SIGQUIT, ...:
        :mod:`fesknee.lab.signals`), let the dead-man interrupt a hung step, and end the process when
        the loop does not come back (:class:`~fesknee.lab.signals.Backstop`; main thread only)
    priority : run the loop's thread under SCHED_FIFO at this priority (1-98; Linux, needs the
        privilege -- else the event ``loop:no_realtime_priority``); ``None``: the normal scheduler
    deadman : the dead-man's timeout [s] (``None``: no dead-man); see :mod:`fesknee.lab.deadman`
    faults : faults to inject (``KIND@T[:DURATION]`` or :class:`~fesknee.safety.faults.Fault`):
        sensor kinds into the measurement, controller kinds (``controller-hang`` included) into the
        controller -- inside the supervisor when the controller is one
    observers : :class:`~fesknee.lab.period.Observer` objects, called with each period's
        :class:`~fesknee.lab.period.PeriodRecord` (after the command was sent); they must not block

    Returns
    -------
    RealtimeReport
    """
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be a finite number > 0 s, got {duration}")
    if not (isinstance(period, (int, float)) and math.isfinite(period) and period > 0):
        raise ValueError(f"period must be a finite number > 0 s, got {period}")
    faults = as_faults(faults, realtime=True)
    if any(f.kind == "device-disconnect" for f in faults):
        raise ValueError("device-disconnect cannot be injected in the real-time loop: pull the link instead")
    chain = build_chain(controller, safety=None, faults=faults, wall_clock=True)
    return run_chain(
        dataclasses.replace(chain, plain=controller),  # warmed up as given, before any fault is injected
        stimulator,
        reference,
        duration,
        period,
        sensor=sensor,
        stop_file=stop_file,
        clock=clock,
        handle_signals=handle_signals,
        priority=priority,
        deadman=deadman,
        observers=observers,
    )


def run_chain(
    chain: Chain,
    stimulator: Stimulator,
    reference: Any,
    duration: float,
    period: float,
    *,
    sensor: Any = None,
    stop_file: str | os.PathLike | None = None,
    clock: Callable[[], float] = time.monotonic,
    handle_signals: bool = True,
    priority: int | None = None,
    deadman: float | None = None,
    observers: Sequence[Observer] = (),
) -> RealtimeReport:
    """:func:`run_realtime` of a chain already built and checked (:func:`fesknee.simulation.chain.build_chain`
    with ``wall_clock=True``): what a lab session runs, nothing checked again."""
    source: Any = stimulator if sensor is None else sensor  # the virtual knee is both
    loop = _Loop(
        controller=chain.controller,
        stimulator=stimulator,
        sensor=SensorPort.of(source, shared=source is stimulator),
        reference=_Reference(reference, None),
        period=period,
        clock=clock,
        faults=chain.faults,
        observers=tuple(observers),
        report=RealtimeReport(period=period),
        request=_StopRequest(clock),
        stop_file=stop_file,
        sensor_faults=chain.sample_faults,
    )
    plain = chain.plain if chain.plain is not None else chain.controller
    if isinstance(loop.controller, Supervisor):
        loop.controller = dataclasses.replace(loop.controller, controller=_Tap(loop.controller.controller, loop.slot))
    report, request = loop.report, loop.request
    armed = [True]  # the dead-man's interrupt raises only inside the loop, never in its clean-up
    hung = [False]  # the dead-man tripped (its SIGUSR1 is then the interrupt, not a stop request)
    monitor: list[DeadMan | None] = [None]
    in_main = threading.current_thread() is threading.main_thread()
    with contextlib.ExitStack() as stack:
        freeze = stack.enter_context(_gc_frozen())
        stack.enter_context(_signals(request, handle_signals, deadman is not None, armed, hung))
        stack.enter_context(_switch_interval(SWITCH_INTERVAL_S))
        old_policy = stack.enter_context(_scheduling(priority, report))
        stack.enter_context(_device(stimulator, loop.sensor, report, request, clock))
        backstop = None
        if handle_signals and in_main:  # a step that never comes back cannot keep the process (closed first)
            backstop = stack.enter_context(Backstop(stimulator, lambda: request.reason, request.note, warmup=WARMUP_S))
        try:
            n = int(round(duration / period))
            t0 = loop.start(reference, plain, freeze, n)
            if backstop is not None:
                backstop.warmed_up()
            fifo = None if old_policy is None or priority is None else min(int(priority) + 1, 99)
            monitor[0] = stack.enter_context(_deadman_watching(stimulator, deadman, t0, clock, request, fifo, hung))
            loop.run(t0, n, monitor[0])
        except LoopHung:
            armed[0] = False
            request.note("deadman")
        except BaseException as exc:
            armed[0] = False
            request.note(f"exception: {type(exc).__name__}: {exc}")
            raise
        finally:
            armed[0] = False
    if monitor[0] is not None:
        _deadman_report(report, monitor[0], t0)
    report.stop_reason = request.reason or "completed"
    report.stop_requested_at = request.at
    return report
