"""The real-time loop: sensor -> supervisor -> stimulator every period on the wall clock.

:func:`run_realtime` waits for each period's start on a monotonic clock, reads the sensor (the
newest sample, time-stamped on the loop's clock), steps the controller (normally a
:class:`~fesknee.safety.supervisor.Supervisor`), sends the command, beats the dead-man
(:mod:`fesknee.lab.deadman`) and hands the period's row to the observers (the recording, the live
view, an LSL outlet). It measures each period's jitter, work, and the sensor-to-command latency
(the age of the sample when the stimulator acknowledged the command), and counts deadline misses
(work ended after the next period's start; the schedule is then re-anchored, not caught up).

Before the clock starts, one step is taken and discarded (the step is pure: it only loads what the
controller lazily needs) and the garbage collector's objects are frozen. The loop can run under
SCHED_FIFO (``priority``), and then so does every Python thread of its process
(:mod:`fesknee.lab.sched`). SIGTERM, SIGINT and the appearance of ``stop_file`` end the run at the
next period; every exit goes through ``finally: stimulator.stop(); stimulator.close()``. A loop
that stops beating (a hung step) is stopped by the dead-man within one period of the missed beat;
in the main thread its step is then interrupted (:class:`LoopHung`). A ``SIGKILL`` leaves only the
stimulator's own watchdog.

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
>>> rep.stop_reason, dev.commands[-1][1] == (OFF, OFF), 0 < rep.periods <= 10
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
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..control.base import INFO_KEYS, Measurement
from ..safety.faults import FaultyController, SensorFaults, as_faults
from ..safety.supervisor import Supervisor
from . import sched
from .deadman import DeadMan
from .prefetch import prefetch_designs
from .stimulators.base import StimulatorError

__all__ = [
    "LoopHung",
    "RealtimeReport",
    "run_realtime",
    "INFO_COLUMNS",
]

INFO_COLUMNS = tuple(k for k in INFO_KEYS if k != "events")
"""The numeric ``info`` keys recorded every period (NaN when the controller did not give one)."""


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
    period: float = 0.01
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
        return getattr(self.controller, "name", "controller")

    def reset(self, obs):
        return self.controller.reset(obs)

    def step(self, state, obs):
        cmd, new, info = self.controller.step(state, obs)
        self.slot[0] = cmd
        return cmd, new, info


def _reference_at(reference, t: float) -> tuple[float, float]:
    """(value [rad], rate [rad/s]) of ``reference`` at ``t``: a callable t -> rad, optionally with
    a ``rate(t)`` method."""
    value = float(reference(t))
    rate = getattr(reference, "rate", None)
    return value, float(rate(t)) if rate is not None else 0.0


def _pair(cmd) -> tuple:
    """``cmd`` as two channel objects (``None`` for what is missing or malformed)."""
    try:
        q, h = cmd
        return q, h
    except (TypeError, ValueError):
        return None, None


def _stim_fields(prefix: str, cmd) -> dict:
    out = {}
    for name, s in zip(("q", "h"), _pair(cmd), strict=True):
        ok = s is not None and all(hasattr(s, a) for a in ("current", "pulse_width", "frequency"))
        for a, unit in (("current", "mA"), ("pulse_width", "us"), ("frequency", "Hz")):
            v = getattr(s, a) if ok else math.nan
            try:
                v = float(v)
            except (TypeError, ValueError):
                v = math.nan
            out[f"{prefix}{name}_{a}_{unit}"] = v
    return out


def run_realtime(
    controller,
    stimulator,
    reference: Callable[[float], float],
    duration: float,
    period: float = 0.01,
    sensor=None,
    stop_file: str | os.PathLike | None = None,
    clock: Callable[[], float] = time.monotonic,
    handle_signals: bool = True,
    priority: int | None = None,
    deadman: float | None = None,
    faults=(),
    observers: Sequence[Callable[[dict], None]] = (),
) -> RealtimeReport:
    """Run ``controller`` on ``stimulator`` at ``1/period`` Hz on the wall clock for ``duration`` s.

    Parameters
    ----------
    controller : a controller (normally a :class:`~fesknee.safety.supervisor.Supervisor`)
    stimulator : has ``send(command, t)``, ``stop()``, ``close()`` (and ``read(t)`` when it is the
        sensor; ``emergency_stop(t)`` for the dead-man)
    reference : t [s] -> reference angle [rad] (with an optional ``rate(t)`` [rad/s]); an object
        with ``start(theta)`` is first started from the measured angle (a ramp into its first value)
    duration : [s], > 0
    period : [s]
    sensor : has ``read(t) -> Measurement`` (the newest sample; ``sample_time`` on the run's clock,
        ``None`` when none arrived) and optionally ``sync(epoch)`` (the clock value of run time 0)
        and ``drain_events()``; default: the stimulator (a
        :class:`~fesknee.simulation.virtual.VirtualDevice`). A sensor that also has ``send``
        receives the commands too (a simulated knee beside a real stimulator)
    stop_file : a path; the run stops when it appears (emergency stop)
    clock : monotonic clock [s]
    handle_signals : install SIGTERM/SIGINT handlers, and let the dead-man interrupt a hung step
        (main thread only)
    priority : run the loop's thread under SCHED_FIFO at this priority (1-98; Linux, needs the
        privilege -- else the event ``loop:no_realtime_priority``); ``None``: the normal scheduler
    deadman : the dead-man's timeout [s] (``None``: no dead-man); see :mod:`fesknee.lab.deadman`
    faults : faults to inject (``KIND@T[:DURATION]`` or :class:`~fesknee.safety.faults.Fault`):
        sensor kinds into the measurement, controller kinds (``controller-hang`` included) into the
        controller -- inside the supervisor when the controller is one
    observers : called with each period's row (a dict, after the command was sent); they must not
        block (the recording, the live view); one with ``sync(epoch)`` is told the clock of run time 0

    Returns
    -------
    RealtimeReport
    """
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be a finite number > 0 s, got {duration}")
    if not (isinstance(period, (int, float)) and math.isfinite(period) and period > 0):
        raise ValueError(f"period must be a finite number > 0 s, got {period}")
    faults = as_faults(faults, realtime=True)
    plain = controller  # warmed up before any fault is injected
    if any(f.kind == "device-disconnect" for f in faults):
        raise ValueError("device-disconnect cannot be injected in the real-time loop: pull the link instead")
    if any(f.kind.startswith("controller") or f.kind in ("solver-failure", "overrun") for f in faults):
        if isinstance(controller, Supervisor):
            controller = dataclasses.replace(controller, controller=FaultyController(controller.controller, faults))
        else:
            controller = FaultyController(controller, faults)
    sensor_faults = SensorFaults(faults) if any(f.kind.startswith("sensor") for f in faults) else None
    slot: list = [None]
    if isinstance(controller, Supervisor):
        controller = dataclasses.replace(controller, controller=_Tap(controller.controller, slot))
    sensor = stimulator if sensor is None else sensor
    report = RealtimeReport(period=period)
    wake = threading.Event()
    request: dict = {}
    in_main = threading.current_thread() is threading.main_thread()

    def on_signal(signum, frame):
        if "reason" not in request:
            request.update(reason=f"signal:{signal.Signals(signum).name}", at=clock())
        wake.set()

    armed = [True]  # the dead-man's interrupt raises only inside the loop, never in its clean-up

    def on_hung(signum, frame):
        if armed[0]:
            raise LoopHung("the dead-man stopped stimulation: the loop missed its heartbeat")

    previous = {}
    if handle_signals and in_main:
        for sig in (signal.SIGTERM, signal.SIGINT):
            previous[sig] = signal.signal(sig, on_signal)
    if deadman is not None and in_main:
        previous[signal.SIGUSR1] = signal.signal(signal.SIGUSR1, on_hung)
    old_switch = sys.getswitchinterval()
    sys.setswitchinterval(min(old_switch, 0.0005))  # the dead-man and the devices' threads get the GIL quickly
    old_policy = sched.set_fifo(priority)
    if priority is not None and old_policy is None:
        report.events.append((0.0, "loop:no_realtime_priority"))
    # every Python thread of the process shares the GIL with the loop and the dead-man: none may
    # hold it while the kernel runs another process (see fesknee.lab.sched)
    raised = sched.raise_threads(priority) if old_policy is not None else []
    report.realtime = old_policy is not None
    n = int(round(duration / period))
    monitor: DeadMan | None = None
    ack_grace = float(getattr(stimulator, "ack_timeout", 0.0) or 0.0)
    state, k = None, 0
    t0 = clock()
    try:
        if hasattr(sensor, "sync"):
            sensor.sync(t0)
        first = sensor.peek() if hasattr(sensor, "peek") else sensor.read(0.0)
        if hasattr(reference, "start"):
            if not (isinstance(first.theta, (int, float)) and math.isfinite(first.theta)):
                raise ValueError("the sensor gives no plausible knee angle at the start: nothing to ramp from")
            reference = reference.start(float(first.theta))
        r0, rr0 = _reference_at(reference, 0.0)
        warm = Measurement(t=0.0, theta=first.theta, theta_ref=r0, theta_ref_rate=rr0, period=period, sample_time=0.0)
        with contextlib.suppress(Exception):
            plain.step(plain.reset(warm), warm)
        # the re-linearisations of the reference's operating points, built now rather than in the loop
        prefetch_designs(plain, lambda t: _reference_at(reference, t)[0], period, n)
        template = _row(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, math.nan, warm, sensor, None, r0, rr0, None, None, {}, [], ())
        for x in observers:
            if hasattr(x, "prepare"):
                x.prepare(template)  # e.g. the recording's schema, before the clock starts
        gc.collect()
        gc.freeze()  # what exists now is never scanned again: shorter collections inside the loop
        t0 = clock()
        report.epoch = t0
        for x in (sensor, *observers):
            if hasattr(x, "sync"):
                x.sync(t0)
        if deadman is not None:
            main_ident = threading.get_ident()  # in_main: this thread is the main thread

            def tripped():
                request.setdefault("reason", "deadman")
                request.setdefault("at", clock())
                wake.set()
                if in_main:
                    signal.pthread_kill(main_ident, signal.SIGUSR1)

            fifo = None if old_policy is None or priority is None else min(int(priority) + 1, 99)
            monitor = DeadMan(stimulator, deadman, t0, clock=clock, on_trip=tripped, priority=fifo).start()
        while k < n:
            scheduled = t0 + k * period
            remaining = scheduled - clock()
            if remaining > 0:
                wake.wait(remaining)
            start = clock()
            if "reason" not in request and stop_file is not None and os.path.exists(stop_file):
                request.update(reason="stop_file", at=start)
            if "reason" in request:
                break
            t = k * period
            jitter = (start - scheduled) * 1e3
            report.jitter_ms.append(jitter)
            m = sensor.read(t)
            t_read = clock()
            if sensor_faults is not None and m.sample_time is not None:
                m = sensor_faults.measure(m.sample_time, m.theta, theta_ref=math.nan)
            ref, ref_rate = _reference_at(reference, t)
            obs = Measurement(
                t=t,
                theta=m.theta,
                theta_ref=ref,
                theta_ref_rate=ref_rate,
                period=period,
                sample_time=m.sample_time,
                earlier=getattr(m, "earlier", ()),  # a chunk read whole: the supervisor checks every sample
            )
            if state is None:
                state = controller.reset(obs)
            slot[0] = None
            cmd, state, info = controller.step(state, obs)
            t_step = clock()
            events = [(t, e) for e in info.get("events", ())]
            if hasattr(sensor, "drain_events"):
                events += [(t, e) for e in sensor.drain_events()]
            report.events += events
            if monitor is not None:
                monitor.beat(ack_grace)  # a command is ready; its acknowledgement has the driver's deadline
            try:
                stimulator.send(cmd, t)
            except StimulatorError as exc:
                report.events.append((t, "device:disconnect"))
                request.setdefault("reason", f"device_error: {exc}")
                request.setdefault("at", clock())
                break
            t_sent = clock()
            if monitor is not None:
                monitor.beat()
            if sensor is not stimulator and hasattr(sensor, "send"):
                sensor.send(cmd, t)
            latency = (t_sent - (t0 + m.sample_time)) * 1e3 if m.sample_time is not None else math.nan
            report.latency_ms.append(latency)
            fallback = info.get("fallback", 0.0) == 1.0
            report.fallback_periods += fallback
            if observers:
                row = _row(
                    k,
                    t,
                    jitter,
                    start,
                    t_read,
                    t_step,
                    t_sent,
                    latency,
                    m,
                    sensor,
                    state,
                    ref,
                    ref_rate,
                    slot[0],
                    cmd,
                    info,
                    events,
                    faults,
                )
                for obs_fn in observers:
                    obs_fn(row)
            end = clock()
            report.step_ms.append((end - start) * 1e3)
            report.periods += 1
            k += 1
            if end > scheduled + period:
                report.deadline_misses += 1
                k = max(k, int(math.floor((end - t0) / period)) + 1)  # re-anchor, no burst
    except LoopHung:
        armed[0] = False
        request.setdefault("reason", "deadman")
        request.setdefault("at", clock())
    except BaseException as exc:
        armed[0] = False
        request.setdefault("reason", f"exception: {type(exc).__name__}: {exc}")
        request.setdefault("at", clock())
        raise
    finally:
        armed[0] = False
        if monitor is not None:
            monitor.close()
        try:
            stimulator.stop()
        except StimulatorError as exc:  # the link is down: the device's own watchdog stops it
            report.events.append((report.periods * period, "device:stop_failed"))
            request.setdefault("reason", f"device_error: {exc}")
        finally:
            report.stopped_at = clock()
            if sensor is not stimulator and hasattr(sensor, "stop"):
                sensor.stop()
            stimulator.close()
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            sched.restore(raised)
            sched.restore(old_policy)
            sys.setswitchinterval(old_switch)
            gc.unfreeze()
            report.stop_reason = request.get("reason", "completed")
            report.stop_requested_at = request.get("at")
            if monitor is not None:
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
    return report


def _row(
    k,
    t,
    jitter,
    start,
    t_read,
    t_step,
    t_sent,
    latency,
    m,
    sensor,
    state,
    ref,
    ref_rate,
    raw,
    cmd,
    info,
    events,
    faults,
) -> dict:
    """One period as the observers see it (units in the names)."""
    return {
        "k": k,
        "t_s": t,
        "jitter_ms": jitter,
        "read_ms": (t_read - start) * 1e3,
        "step_ms": (t_step - t_read) * 1e3,
        "ack_ms": (t_sent - t_step) * 1e3,
        "latency_ms": latency,
        "sample_time_s": math.nan if m.sample_time is None else m.sample_time,
        "sensor_raw": _raw(sensor, m),
        "sensor_time_native_s": getattr(getattr(sensor, "last_sample", None), "sensor_time", math.nan),
        "theta_deg": math.degrees(m.theta) if isinstance(m.theta, float) else math.nan,
        "theta_accepted_deg": _accepted_deg(state),
        "sample_age_ms": _sample_age_ms(state, t + jitter / 1e3),
        "theta_ref_deg": math.degrees(ref),
        "theta_ref_rate_deg_s": math.degrees(ref_rate),
        **_stim_fields("req_", raw),
        **_stim_fields("", cmd),
        **{f"info_{key}": _num(info.get(key)) for key in INFO_COLUMNS},
        "events": ";".join(e for _, e in events),
        "faults": ";".join(f.kind for f in faults if f.active(t)),
    }


def _num(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _raw(sensor, m) -> float:
    """The sensor's raw value of the period's sample (NaN for a dropout or a sensor without one)."""
    last = getattr(sensor, "last_sample", None)
    if m.sample_time is None or last is None:
        return math.nan
    return float(last.value)


def _sample_age_ms(state, now: float) -> float:
    """Age at the read ``now`` (run time [s]) of the sample that drove the period -- the supervisor's
    newest accepted one, new or held [ms] (NaN without a supervisor or before a sample)."""
    ts = getattr(getattr(state, "sensor", None), "sample_time", None)
    return (now - ts) * 1e3 if isinstance(ts, float) else math.nan


def _accepted_deg(state) -> float:
    """The supervisor's last accepted angle [deg] (NaN without a supervisor or before a sample)."""
    theta = getattr(getattr(state, "sensor", None), "theta", None)
    return math.degrees(theta) if isinstance(theta, float) else math.nan
