"""Synthetic stimulated-muscle recordings: the protocols and the plant that plays them.

Two protocols, each a stimulation sequence per sample, built for a subject's muscle (its clinical
current limit ``max_current``, the device's longest pulse width :data:`MAX_PULSE_WIDTH_US`) and
scaled in time to ``duration`` (the times below are for 30 s):

``isometric`` (knee clamped at ``angle_deg``, default 60 deg)
    three single pulses at maximal stimulation (0.5, 1.5, 2.5 s); 1 s trains at 10, 20 and 40 Hz at
    maximal stimulation (3.5, 5.5, 7.5 s); a current ramp 0 -> max_current at 300 us (9.5-15.5 s); a
    pulse-width ramp 0 -> 500 us at max_current (16.5-22.5 s); a current ramp at 150 us (23.5-29.5 s);
    trains at 40 Hz. The torque is :func:`~fesknee.simulation.plant.simulate_clamped`'s.
``free-shank`` (the shank hanging at rest, free)
    two single pulses recruiting alpha = 0.6 at 500 us (1, 4 s); a current ramp at 300 us up to the
    current that recruits 0.35 and back (7-10-12 s); 1 s trains at 20 and 40 Hz recruiting 0.2 (14, 17
    s); a pulse-width ramp 100 -> 500 -> 100 us at the current that recruits 0.25 at 300 us (20-23-25
    s); every train at 40 Hz unless said. The knee moves over about 0-140 deg (the healthy subject:
    4-127 deg) without reaching the joint stops. The angle is the one loop's
    (:func:`~fesknee.simulation.open_loop.simulate_open_loop`: the full model, stops included).

Noise: white and Gaussian, seeded -- ``noise_percent`` of the largest torque (isometric) or
``noise_deg`` on the angle (free shank).

Examples
--------
>>> from fesknee.model.params import load_subject
>>> rec = synth_muscle(load_subject("healthy"), "isometric", duration=3.0, seed=0)
>>> rec.protocol, rec.rate, len(rec.time), rec.stimulated_channels()
('isometric', 500.0, 1501, ('quadriceps',))
>>> bool(rec.torque_Nm.max() > 10)
True
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TypeAlias

import numpy as np

from ...model.params import Muscle, Subject
from ...model.stimulation import OFF, Stim, current_for
from .io import CHANNELS, MuscleRecording

__all__ = [
    "PROTOCOLS",
    "MAX_PULSE_WIDTH_US",
    "DEFAULT_RATE_HZ",
    "protocol_commands",
    "synth_muscle",
]

PROTOCOLS = ("isometric", "free-shank")
"""The synthetic protocols."""

MAX_PULSE_WIDTH_US = 500.0
"""The longest pulse width of the stimulator (RehaStim2; :class:`fesknee.safety.envelope.DeviceLimits`)."""

DEFAULT_RATE_HZ = {"isometric": 500.0, "free-shank": 100.0}
"""Default sampling rates: a dynamometer's torque, a goniometer's or motion capture's angle."""

_FREE_SHANK_ALPHA = (0.6, 0.35, 0.2, 0.25)
"""Free shank: recruitment of the single pulses (at 500 us), of the current ramp's top, of the trains and
of the pulse-width ramp's current (at 300 us): the knee moves over about 0-140 deg without the stops."""


_Level: TypeAlias = float | Callable[[np.ndarray], np.ndarray]
"""A block's current [mA] or pulse width [us]: constant, or a function of u in [0, 1] along the block."""
_Block: TypeAlias = tuple[float, float | None, _Level, _Level, float]
"""(start [s], stop [s] or None for a single pulse, current, pulse width, frequency [Hz])."""


def _blocks(kind: str, muscle: Muscle, duration: float) -> list[_Block]:
    """(start, stop, current(u), pulse_width(u), frequency) blocks, u in [0, 1] along the block, times in s."""
    imax, pwmax = float(muscle.max_current), MAX_PULSE_WIDTH_US
    c = duration / 30.0
    if kind == "isometric":
        out: list[_Block] = [(c * t, None, imax, pwmax, 40.0) for t in (0.5, 1.5, 2.5)]  # single pulses
        out += [(c * t, c * (t + 1.0), imax, pwmax, f) for t, f in ((3.5, 10.0), (5.5, 20.0), (7.5, 40.0))]
        out += [
            (c * 9.5, c * 15.5, lambda u: imax * u, 300.0, 40.0),
            (c * 16.5, c * 22.5, imax, lambda u: pwmax * u, 40.0),
            (c * 23.5, c * 29.5, lambda u: imax * u, 150.0, 40.0),
        ]
        return out
    widths = (pwmax, 300.0, 300.0, 300.0)
    tw, lift, train, pw_cur = (
        min(imax, float(current_for(a, w, muscle))) for a, w in zip(_FREE_SHANK_ALPHA, widths, strict=True)
    )
    free: list[_Block] = [(c * t, None, tw, pwmax, 40.0) for t in (1.0, 4.0)]
    free += [
        (c * 7.0, c * 10.0, lambda u: lift * u, 300.0, 40.0),
        (c * 10.0, c * 12.0, lambda u: lift * (1.0 - u), 300.0, 40.0),
        (c * 14.0, c * 15.0, train, 300.0, 20.0),
        (c * 17.0, c * 18.0, train, 300.0, 40.0),
        (c * 20.0, c * 23.0, pw_cur, lambda u: 100.0 + (pwmax - 100.0) * u, 40.0),
        (c * 23.0, c * 25.0, pw_cur, lambda u: pwmax - (pwmax - 100.0) * u, 40.0),
    ]
    return free


def protocol_commands(kind: str, subject: Subject, time, muscle: str = "quadriceps") -> np.ndarray:
    """(n, 2, 3) stimulation of protocol ``kind`` at sample times ``time`` (the module docstring).

    A single pulse is one sample of stimulation at 40 Hz (shorter than the period: one pulse).
    """
    if kind not in PROTOCOLS:
        raise ValueError(f"unknown protocol '{kind}': use {' or '.join(PROTOCOLS)}")
    if muscle not in CHANNELS:
        raise ValueError(f"muscle must be quadriceps or hamstrings, got '{muscle}'")
    time = np.asarray(time, dtype=float)
    dt = float(time[1] - time[0])
    if not dt < 1.0 / 40.0:
        raise ValueError(f"the sampling interval ({dt:g} s) must be shorter than a 40 Hz period for single pulses")
    m = getattr(subject, muscle)
    c = CHANNELS.index(muscle)
    duration = float(time[-1] - time[0])
    out = np.zeros((len(time), 2, 3))
    t = time - time[0]
    for start, stop, cur, pw, f in _blocks(kind, m, duration):
        if stop is None:  # one sample: a single pulse
            if callable(cur) or callable(pw):
                raise ValueError("a single pulse has a constant current and pulse width")
            k = int(np.searchsorted(t, start - 1e-12))
            if k < len(t) - 1:
                out[k, c] = (cur, pw, f)
            continue
        idx = np.nonzero((t >= start - 1e-12) & (t < stop - 1e-12))[0]
        u = (t[idx] - start) / (stop - start)
        out[idx, c, 0] = cur(u) if callable(cur) else cur
        out[idx, c, 1] = pw(u) if callable(pw) else pw
        out[idx, c, 2] = f
    out[out[:, :, 0] <= 0] = 0.0  # a ramp's first row: off, not 0 mA "on"
    out[out[:, :, 1] <= 0] = 0.0
    return out


def synth_muscle(
    subject: Subject,
    protocol: str = "isometric",
    duration: float = 30.0,
    rate: float | None = None,
    noise_percent: float = 2.0,
    noise_deg: float = 0.5,
    seed: int = 0,
    angle_deg: float = 60.0,
    muscle: str = "quadriceps",
) -> MuscleRecording:
    """A synthetic recording of ``subject``'s ``muscle`` under ``protocol`` (module docstring).

    Parameters
    ----------
    subject : the subject that plays the protocol (its muscle is the "hidden truth")
    protocol : ``"isometric"`` or ``"free-shank"``
    duration : [s], a whole number of samples
    rate : sampling rate [Hz] (default :data:`DEFAULT_RATE_HZ`)
    noise_percent : isometric torque noise sd [% of the largest torque]
    noise_deg : free-shank angle noise sd [deg]
    seed : the noise's seed
    angle_deg : the dynamometer's clamp angle (isometric) [deg]
    muscle : the stimulated muscle
    """
    from ...model.passive import passive_equilibrium
    from ...simulation.loop import whole_periods
    from ...simulation.open_loop import simulate_open_loop
    from ...simulation.plant import simulate_clamped

    rate = DEFAULT_RATE_HZ[protocol] if rate is None and protocol in DEFAULT_RATE_HZ else rate
    if protocol not in PROTOCOLS:
        raise ValueError(f"unknown protocol '{protocol}': use {' or '.join(PROTOCOLS)}")
    if not (isinstance(rate, (int, float)) and 50.0 <= rate <= 5000.0):
        raise ValueError(f"rate must be within [50, 5000] Hz, got {rate!r}")
    period = 1.0 / rate
    n = whole_periods(duration, period)
    time = np.arange(n + 1) * period
    stim = protocol_commands(protocol, subject, time, muscle)
    rng = np.random.default_rng(seed)

    def schedule(t: float) -> tuple[Stim, Stim]:
        k = min(int(round(t / period)), n)
        q, h = stim[k]
        return (Stim(*q) if q[0] > 0 else OFF), (Stim(*h) if h[0] > 0 else OFF)

    truth = {"subject": subject.name, "protocol": protocol, "seed": seed, muscle: getattr(subject, muscle).model_dump()}
    if protocol == "isometric":
        r = simulate_clamped(subject, schedule, duration, math.radians(angle_deg), sample=period)
        torque = r.torque[:, 0] - r.torque[:, 1]
        sd = noise_percent / 100.0 * float(np.max(np.abs(torque)))
        meas = torque + rng.normal(0.0, sd, len(torque)) if sd > 0 else torque.copy()
        truth.update(torque_Nm=torque, noise_sd_Nm=sd, angle_deg=angle_deg)
        return MuscleRecording(time, stim, np.full(n + 1, float(angle_deg)), meas, f"synthetic-{protocol}", truth)
    theta0 = math.degrees(passive_equilibrium(subject))
    res = simulate_open_loop(subject, schedule, duration, theta0_deg=theta0, period=period)
    theta = np.asarray(res.theta_deg, float)
    meas = theta + rng.normal(0.0, noise_deg, len(theta)) if noise_deg > 0 else theta.copy()
    truth.update(theta_deg=theta, noise_sd_deg=noise_deg, theta0_deg=theta0)
    return MuscleRecording(time, stim, meas, None, f"synthetic-{protocol}", truth)
