"""A knee on the Lab Streaming Layer, in its own process: what an LSL goniometer looks like to the loop.

:func:`stream_knee` publishes a knee angle [deg] on an LSL outlet (``name``, type ``Angle``, one
channel, ``rate`` Hz, a ``source_id`` so that inlets recover it) until ``duration`` s or a signal:

* ``mode="simulate"``: the full-model knee (:class:`~fesknee.simulation.virtual.VirtualDevice`)
  stepping on the wall clock, stimulated by the commands it reads from the run's LSL outlet
  (``fesknee run --lsl-outlet NAME``, :mod:`fesknee.lab.lsl_outlet`) -- a closed loop over LSL;
* ``mode="sine"``: a known trajectory, 90 - 30 sin(2 pi 0.2 t) deg.

``stop_after`` ends the stream early (a lost sensor), ``pause=(t, d)`` stops sending for ``d`` s
at ``t`` (a stalled one); ``priority`` runs it under SCHED_FIFO; ``log`` writes every sample sent as
``timestamp,value`` lines (to check what the loop recorded). ``fesknee emulate knee`` runs it from the command line.
"""

from __future__ import annotations

import math
import signal
import time

from . import sched

__all__ = ["stream_knee", "sine_deg"]


def sine_deg(t: float) -> float:
    """The ``sine`` mode's angle at ``t`` [s] after the first sample [deg]."""
    return 90.0 - 30.0 * math.sin(2 * math.pi * 0.2 * t)


def stream_knee(
    name: str = "fesknee-knee",
    rate: float = 500.0,
    duration: float = 60.0,
    mode: str = "simulate",
    commands: str | None = "fesknee-run",
    subject: str = "healthy",
    theta0_deg: float = 90.0,
    stop_after: float | None = None,
    pause: tuple[float, float] | None = None,
    ready=None,
    log: str | None = None,
    priority: int | None = None,
) -> int:
    """Publish the knee (see the module docstring); returns the number of samples sent."""
    import pylsl

    from ..model.params import load_subject
    from ..model.stimulation import Stim
    from ..simulation.virtual import VirtualDevice

    if mode not in ("simulate", "sine"):
        raise ValueError(f"mode must be simulate or sine, got '{mode}'")
    if not (math.isfinite(rate) and 1 <= rate <= 5000):
        raise ValueError(f"rate must be within [1, 5000] Hz, got {rate}")
    if priority:  # a sensor is hardware in the lab: do not let a loaded machine starve it
        sched.set_fifo(priority)
    info = pylsl.StreamInfo(name, "Angle", 1, rate, "double64", f"fesknee-knee-{name}")
    ch = info.desc().append_child("channels").append_child("channel")
    ch.append_child_value("label", "knee_flexion")
    ch.append_child_value("unit", "deg")
    outlet = pylsl.StreamOutlet(info)
    knee = VirtualDevice(load_subject(subject), theta0_deg=theta0_deg) if mode == "simulate" else None
    inlet = None
    stop = []
    signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
    if ready is not None:
        ready()
    t0 = time.monotonic()
    n, dt = 0, 1.0 / rate
    sent: list[tuple[float, float]] = []
    while not stop:
        now = time.monotonic() - t0
        if now >= duration or (stop_after is not None and now >= stop_after):
            break
        if knee is not None:
            if inlet is None and commands:
                found = pylsl.resolve_byprop("name", commands, 1, 0.0)
                if found:
                    inlet = pylsl.StreamInlet(found[0], max_buflen=1)
                    inlet.open_stream(1.0)
            if inlet is not None:
                chunk, _ = inlet.pull_chunk(timeout=0.0)
                if chunk:
                    c = chunk[-1]  # theta, ref, q (I, PW, f), h (I, PW, f), fallback
                    knee.send((Stim(c[2], c[3], c[4]), Stim(c[5], c[6], c[7])), now)
            theta = math.degrees(knee.read(now).theta)
        else:
            theta = sine_deg(now)
        if pause is None or not (pause[0] <= now < pause[0] + pause[1]):
            stamp = pylsl.local_clock()
            outlet.push_sample([theta], stamp)
            n += 1
            if log is not None:
                sent.append((stamp, theta))
        next_t = t0 + (math.floor(now / dt) + 1) * dt
        time.sleep(max(0.0, next_t - time.monotonic()))
    if log is not None:
        with open(log, "w") as f:
            f.writelines(f"{a!r},{b!r}\n" for a, b in sent)
    return n
