"""The real-time loop: sensor -> supervisor -> stimulator every period on the wall clock.

:func:`run_realtime` waits for each period's start on a monotonic clock, reads the
sensor, steps the controller (normally a :class:`~fesknee.safety.supervisor.Supervisor`),
sends the command, and measures the loop's jitter (start - scheduled start) and its
deadline misses (a period whose work ended after the next period's start; the
schedule is then re-anchored rather than caught up in a burst).

Before the clock starts, one step is taken and discarded (the step is pure, so
this only loads what the controller lazily needs) and the garbage collector's
existing objects are frozen (``gc.freeze``), which shortens collections in the loop. The loop can run under
SCHED_FIFO (``priority``), which on a loaded machine is what keeps its jitter
below a tenth of a millisecond.

Stopping. SIGTERM, SIGINT (Ctrl-C) and the appearance of ``stop_file`` end the run:
the wait for the next period is interrupted at once and the stimulator is sent a
stop before anything else, so stimulation ends within one period of the request.
Every exit -- the end of ``duration``, a stop request, an exception in the loop, a
device error -- goes through ``finally: stimulator.stop(); stimulator.close()``.
A ``SIGKILL`` cannot be caught: then only the stimulator's own watchdog (no command
from the PC for about a second) stops it.

:class:`VirtualDevice` is the simulated plant stepping in real time (stimulator
and goniometer in one), to rehearse.

Examples
--------
>>> from fesknee.model.params import load_subject
>>> from fesknee.control.registry import make_controller
>>> from fesknee.safety.envelope import Envelope
>>> from fesknee.safety.supervisor import Supervisor
>>> s = load_subject("healthy")
>>> dev = VirtualDevice(s)
>>> sup = Supervisor(make_controller("pid", s), Envelope.from_subject(s))
>>> rep = run_realtime(sup, dev, lambda t: 0.8, duration=0.1, handle_signals=False)
>>> rep.stop_reason, dev.commands[-1][1] == (OFF, OFF), 0 < rep.periods <= 10
('completed', True, True)
"""

from __future__ import annotations

import contextlib
import gc
import math
import os
import signal
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..model.params import Subject
from ..model.stimulation import OFF
from .envelope import Command
from .sensor import Measurement


class StimulatorError(RuntimeError):
    """The stimulator failed or stopped answering (a disconnect)."""


class VirtualDevice:
    """The simulated plant in real time: :meth:`send` holds a command, :meth:`read` advances the plant
    to ``t`` with the held command (zero-order hold) and returns the angle.

    Attributes
    ----------
    commands : every command sent, as (t [s], command), stops included
    """

    name = "virtual"

    def __init__(self, plant: Subject, theta0_deg: float = 90.0):
        from ..simulation.plant import advance, initial_state

        advance(initial_state(0.0), (OFF, OFF), 0.01, plant)  # warm the integrator up

        self.plant = plant
        self._state = initial_state(math.radians(theta0_deg))
        self._held: Command = (OFF, OFF)
        self._t = 0.0
        self.commands: list[tuple[float, Command]] = []

    def open(self) -> None:
        """Nothing to open."""

    def read(self, t: float) -> Measurement:
        """The plant advanced to ``t`` [s] (run time), measured."""
        from ..simulation.plant import advance

        if t > self._state.t:
            self._state = advance(self._state, self._held, t, self.plant)
        self._t = t
        return Measurement(t=t, theta=float(self._state.x[4]), theta_ref=math.nan, sample_time=t)

    def send(self, command: Command, t: float | None = None) -> None:
        """Hold ``command`` from now on."""
        self._held = command
        self.commands.append((self._t if t is None else t, command))

    def stop(self) -> None:
        """Stimulation off."""
        self.send((OFF, OFF))

    def close(self) -> None:
        """Nothing to close."""


@dataclass
class RealtimeReport:
    """What a real-time run did.

    Attributes
    ----------
    periods : periods run
    period : [s]
    deadline_misses : periods whose work ended after the next period's start
    jitter_ms : start - scheduled start of each period [ms]
    step_ms : work time of each period (read, step, send) [ms]
    events : (t, event) of the supervisor, the envelope and the loop
    stop_reason : ``completed``, ``signal:SIGTERM``, ``signal:SIGINT``, ``stop_file``,
        ``device_error: ...`` or ``exception: ...``
    stop_requested_at, stopped_at : monotonic clock times [s] of the stop request and of the
        stop sent to the stimulator (``None`` for a completed run's request)
    """

    periods: int = 0
    period: float = 0.01
    deadline_misses: int = 0
    jitter_ms: list[float] = field(default_factory=list)
    step_ms: list[float] = field(default_factory=list)
    events: list[tuple[float, str]] = field(default_factory=list)
    stop_reason: str = ""
    stop_requested_at: float | None = None
    stopped_at: float | None = None

    @property
    def miss_rate(self) -> float:
        """Deadline misses / periods."""
        return self.deadline_misses / self.periods if self.periods else 0.0

    @property
    def stop_latency_s(self) -> float | None:
        """From the stop request to the stop sent [s]."""
        if self.stop_requested_at is None or self.stopped_at is None:
            return None
        return self.stopped_at - self.stop_requested_at

    def summary(self) -> dict:
        """A JSON-ready summary."""
        j, s = np.asarray(self.jitter_ms), np.asarray(self.step_ms)

        def pct(a, q):
            return float(np.percentile(a, q)) if len(a) else None

        return {
            "periods": self.periods,
            "period_s": self.period,
            "deadline_misses": self.deadline_misses,
            "deadline_miss_rate": self.miss_rate,
            "jitter_ms": {"p50": pct(j, 50), "p99": pct(j, 99), "max": float(j.max()) if len(j) else None},
            "step_ms": {"p50": pct(s, 50), "p99": pct(s, 99), "max": float(s.max()) if len(s) else None},
            "events": dict(Counter(e for _, e in self.events)),
            "stop_reason": self.stop_reason,
            "stop_latency_s": self.stop_latency_s,
        }


def _set_fifo(priority, report):
    """Switch the calling thread to SCHED_FIFO; the previous (policy, param) or ``None``."""
    if priority is None:
        return None
    try:
        old = (os.sched_getscheduler(0), os.sched_getparam(0))
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
        return old
    except (AttributeError, OSError, ValueError):
        report.events.append((0.0, "loop:no_realtime_priority"))
        return None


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
) -> RealtimeReport:
    """Run ``controller`` on ``stimulator`` at ``1/period`` Hz on the wall clock for ``duration`` s.

    Parameters
    ----------
    controller : a controller (normally a :class:`~fesknee.safety.supervisor.Supervisor`)
    stimulator : has ``send(command, t)``, ``stop()``, ``close()`` (and ``read(t)`` when it is the sensor)
    reference : t [s] -> reference angle [rad]
    duration : [s], > 0
    period : [s]
    sensor : has ``read(t) -> Measurement``; default: the stimulator (a :class:`VirtualDevice`). A
        sensor that also has ``send`` receives the commands too (a simulated knee beside a real
        stimulator)
    stop_file : a path; the run stops when it appears (emergency stop)
    clock : monotonic clock [s]
    handle_signals : install SIGTERM/SIGINT handlers (main thread only)
    priority : run the loop's thread under SCHED_FIFO at this priority (1-99; Linux, needs the
        privilege -- else the event ``loop:no_realtime_priority``); ``None``: the normal scheduler

    Returns
    -------
    RealtimeReport
    """
    if not duration > 0:
        raise ValueError(f"duration must be > 0 s, got {duration}")
    if not period > 0:
        raise ValueError(f"period must be > 0 s, got {period}")
    sensor = stimulator if sensor is None else sensor
    report = RealtimeReport(period=period)
    wake = threading.Event()
    request: dict = {}

    def on_signal(signum, frame):
        if "reason" not in request:
            request.update(reason=f"signal:{signal.Signals(signum).name}", at=clock())
        wake.set()

    previous = {}
    if handle_signals and threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGTERM, signal.SIGINT):
            previous[sig] = signal.signal(sig, on_signal)
    old_policy = _set_fifo(priority, report)
    n = int(round(duration / period))
    # warm-up off the clock: the step is pure, so one discarded step loads what it lazily needs
    first = sensor.read(0.0)
    warm = Measurement(
        t=0.0, theta=first.theta, theta_ref=float(reference(0.0)), period=period, sample_time=first.sample_time
    )
    with contextlib.suppress(Exception):
        controller.step(controller.reset(warm), warm)
    gc.collect()
    gc.freeze()  # what exists now is never scanned again: shorter collections inside the loop
    t0 = clock()
    state, k = None, 0
    try:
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
            report.jitter_ms.append((start - scheduled) * 1e3)
            obs = sensor.read(t)
            obs = Measurement(
                t=t,
                theta=obs.theta,
                theta_ref=float(reference(t)),
                theta_ref_rate=0.0,
                period=period,
                sample_time=obs.sample_time,
            )
            if state is None:
                state = controller.reset(obs)
            cmd, state, info = controller.step(state, obs)
            report.events += [(t, e) for e in info.get("events", ())]
            try:
                stimulator.send(cmd, t)
            except StimulatorError as exc:
                report.events.append((t, "device:disconnect"))
                request.update(reason=f"device_error: {exc}", at=clock())
                break
            if sensor is not stimulator and hasattr(sensor, "send"):
                sensor.send(cmd, t)
            end = clock()
            report.step_ms.append((end - start) * 1e3)
            report.periods += 1
            k += 1
            if end > scheduled + period:
                report.deadline_misses += 1
                k = max(k, int(math.floor((end - t0) / period)) + 1)  # re-anchor, no burst
    except BaseException as exc:
        request.setdefault("reason", f"exception: {type(exc).__name__}: {exc}")
        request.setdefault("at", clock())
        raise
    finally:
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
            if old_policy is not None:
                os.sched_setscheduler(0, *old_policy)
            gc.unfreeze()
            report.stop_reason = request.get("reason", "completed")
            report.stop_requested_at = request.get("at")
    return report
