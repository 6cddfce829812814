"""A knee on the Lab Streaming Layer, in its own process: what an LSL goniometer looks like to the loop.

:func:`stream_knee` publishes a knee angle [deg] on an LSL outlet (``name``, type ``Angle``, one
channel, ``rate`` Hz, a ``source_id`` so that inlets recover it) until ``duration`` s or a signal:

* ``mode="simulate"``: the full-model knee (:class:`~fesknee.simulation.virtual.VirtualDevice`)
  stepping on the wall clock, stimulated by the commands it reads from the run's LSL outlet
  (``fesknee run --lsl-outlet NAME``, :mod:`fesknee.lab.lsl_outlet`) -- a closed loop over LSL;
* ``mode="sine"``: a known trajectory, 90 - 30 sin(2 pi 0.2 t) deg.

As real sensors behave: ``chunk`` samples pushed at once (LSL apps, USB and Bluetooth bridges),
each chunk delivered late by up to ``jitter_ms`` (uniform), a fraction ``drop`` of the samples lost,
time stamps from a sensor clock that runs ``clock_drift_ppm`` fast (negative: slow); ``imu=True``
streams two IMUs instead of an angle (``NAME-thigh`` and ``NAME-shank``, type ``IMU``, channels
``gx gy gz`` [deg/s] ``ax ay az`` [g], from :class:`~fesknee.lab.imu_synth.IMUGenerator`: gyroscope
bias 0.5 deg/s, noise, 5 deg misalignment). Faults: ``stop_after`` ends the stream early (a lost
sensor), ``pause=(t, d)`` stops sending for ``d`` s at ``t`` (a stalled one), ``freeze=(t, d)``
re-sends the value of ``t`` with fresh time stamps for ``d`` s (a bridge whose firmware hung; SIGUSR1
freezes it from then on);
``source_id`` gives the outlet another identity (an impostor under the same name). ``priority`` runs
it under SCHED_FIFO; ``log`` writes every angle sample sent as ``timestamp,value`` lines (to check
what the loop recorded); ``seed`` seeds the jitter, the losses and the IMU noise. ``fesknee emulate
knee`` runs it from the command line.
"""

from __future__ import annotations

import math
import signal
import time

import numpy as np

from . import sched

__all__ = ["stream_knee", "sine_deg", "check_stream_options"]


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
    chunk: int = 1,
    jitter_ms: float = 0.0,
    drop: float = 0.0,
    clock_drift_ppm: float = 0.0,
    imu: bool = False,
    freeze: tuple[float, float] | None = None,
    source_id: str | None = None,
    seed: int = 0,
) -> int:
    """Publish the knee (see the module docstring); returns the number of samples sent."""
    import pylsl

    from ..model.params import load_subject
    from ..model.stimulation import Stim
    from ..simulation.virtual import VirtualDevice

    check_stream_options(mode, rate, chunk, jitter_ms, drop, clock_drift_ppm)
    if priority:  # a sensor is hardware in the lab: do not let a loaded machine starve it
        sched.set_fifo(priority)
    rng = np.random.default_rng(seed)
    sid = source_id or f"fesknee-knee-{name}"
    if imu:
        from .imu_synth import IMUGenerator

        gen = IMUGenerator(seed)
        outlets = {}
        for seg in ("thigh", "shank"):
            info = pylsl.StreamInfo(f"{name}-{seg}", "IMU", 6, rate, "double64", f"{sid}-{seg}")
            chans = info.desc().append_child("channels")
            for label, unit in (
                ("gx", "deg/s"),
                ("gy", "deg/s"),
                ("gz", "deg/s"),
                ("ax", "g"),
                ("ay", "g"),
                ("az", "g"),
            ):
                ch = chans.append_child("channel")
                ch.append_child_value("label", label)
                ch.append_child_value("unit", unit)
            outlets[seg] = pylsl.StreamOutlet(info, chunk_size=chunk)
    else:
        info = pylsl.StreamInfo(name, "Angle", 1, rate, "double64", sid)
        ch = info.desc().append_child("channels").append_child("channel")
        ch.append_child_value("label", "knee_flexion")
        ch.append_child_value("unit", "deg")
        outlet = pylsl.StreamOutlet(info, chunk_size=chunk)
    knee = VirtualDevice(load_subject(subject), theta0_deg=theta0_deg) if mode == "simulate" else None
    inlet = None
    stop = []
    signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
    frozen_at: list[float] = []
    signal.signal(signal.SIGUSR1, lambda *a: frozen_at.append(time.monotonic() - t0))  # freeze from now on
    if ready is not None:
        ready()
    t0 = time.monotonic()
    clock0 = pylsl.local_clock()
    drift = 1.0 + clock_drift_ppm * 1e-6
    n, k, dt = 0, 0, 1.0 / rate
    sent: list[tuple[float, float]] = []
    pending: list[tuple[float, float]] = []  # (stamp, value) of the chunk being filled
    history = [math.radians(theta0_deg)] * 3
    frozen_value: float | None = None
    while not stop:
        now = k * dt  # the sample's own time (the loop below sleeps until it)
        if now >= duration or (stop_after is not None and now >= stop_after):
            break
        time.sleep(max(0.0, t0 + now - time.monotonic()))
        if knee is not None:
            if inlet is None and commands:
                found = pylsl.resolve_byprop("name", commands, 1, 0.0)
                if found:
                    inlet = pylsl.StreamInlet(found[0], max_buflen=1)
                    inlet.open_stream(1.0)
            if inlet is not None:
                got, _ = inlet.pull_chunk(timeout=0.0)
                if got:
                    c = got[-1]  # theta, ref, q (I, PW, f), h (I, PW, f), fallback
                    knee.send((Stim(c[2], c[3], c[4]), Stim(c[5], c[6], c[7])), now)
            theta = math.degrees(knee.read(now).theta)
        else:
            theta = sine_deg(now)
        k += 1
        if frozen_at and freeze is None:
            freeze = (frozen_at[0], math.inf)
        if freeze is not None and freeze[0] <= now < freeze[0] + freeze[1]:
            frozen_value = theta if frozen_value is None else frozen_value  # the firmware re-sends its cache
            theta = frozen_value
        paused = pause is not None and pause[0] <= now < pause[0] + pause[1]
        if paused or (drop and rng.random() < drop):
            continue
        stamp = clock0 + now * drift  # the sensor's clock (drifting by clock_drift_ppm)
        if imu:
            history = [*history[1:], math.radians(theta)]
            omega = (history[2] - history[1]) * rate
            alpha = (history[2] - 2 * history[1] + history[0]) * rate * rate
            pending.append((stamp, theta))
            for seg, (gyro, acc) in gen.sample(history[2], omega, alpha).items():
                outlets[seg].push_sample([*gyro, *acc], stamp)
        else:
            pending.append((stamp, theta))
        if len(pending) >= chunk:
            if jitter_ms:  # a bridge delivers late, by up to jitter_ms after the chunk's last sample (no drift)
                time.sleep(max(0.0, t0 + now + rng.uniform(0.0, jitter_ms) / 1e3 - time.monotonic()))
            if not imu:
                outlet.push_chunk([[v] for _, v in pending], [st for st, _ in pending])
            n += len(pending)
            if log is not None:
                sent += pending
            pending = []
    if log is not None:
        with open(log, "w") as f:
            f.writelines(f"{a!r},{b!r}\n" for a, b in sent)
    return n


def check_stream_options(mode: str, rate: float, chunk: int, jitter_ms: float, drop: float, drift_ppm: float) -> None:
    """:class:`ValueError` naming the option out of its range."""
    if mode not in ("simulate", "sine"):
        raise ValueError(f"--mode must be simulate or sine, got '{mode}'")
    if not (math.isfinite(rate) and 1 <= rate <= 5000):
        raise ValueError(f"--rate must be within [1, 5000] Hz, got {rate}")
    if not (isinstance(chunk, int) and 1 <= chunk <= 1000):
        raise ValueError(f"--chunk must be an integer within [1, 1000] samples, got {chunk}")
    if not (math.isfinite(jitter_ms) and 0 <= jitter_ms <= 1000):
        raise ValueError(f"--jitter-ms must be within [0, 1000] ms, got {jitter_ms}")
    if not (math.isfinite(drop) and 0 <= drop < 1):
        raise ValueError(f"--drop must be a fraction within [0, 1) of the samples, got {drop}")
    if not (math.isfinite(drift_ppm) and abs(drift_ppm) <= 10_000):
        raise ValueError(f"--clock-drift-ppm must be within [-10000, 10000] ppm, got {drift_ppm}")
