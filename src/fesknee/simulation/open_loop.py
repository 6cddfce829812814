"""Open-loop simulation of the full model under a stimulation schedule.

Examples
--------
>>> from fesknee.model.params import load_subject
>>> res = simulate_open_loop(load_subject("healthy"), duration=1.0, theta0_deg=45.0)
>>> len(res.time), round(float(res.theta_deg.max()), 0)
(101, 127.0)
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..model.knee import param_vector
from ..model.params import Subject
from ..model.stimulation import OFF, Stim, recruitment
from .integrate import MAX_STEP
from .plant import advance, initial_state
from .result import SimulationResult

Schedule = Callable[[float], tuple[Stim, Stim]]
"""Stimulation as a function of time: t -> (quadriceps, hamstrings)."""


def whole_periods(duration: float, period: float) -> int:
    """Number of periods in ``duration``; a duration that is not a whole number of periods is an error."""
    n = duration / period
    if n < 1 - 1e-9 or abs(n - round(n)) > 1e-6 * max(1.0, n):
        raise ValueError(
            f"duration {duration:g} s is not a whole number of {period:g} s periods "
            f"(nearest: {max(1, round(n)) * period:g} s)"
        )
    return int(round(n))


def no_stimulation(t: float) -> tuple[Stim, Stim]:
    """The passive pendulum's schedule."""
    return OFF, OFF


def constant(quadriceps: Stim = OFF, hamstrings: Stim = OFF, start: float = 0.0, stop: float = np.inf) -> Schedule:
    """Constant stimulation between ``start`` and ``stop`` [s], off otherwise."""

    def schedule(t: float) -> tuple[Stim, Stim]:
        return (quadriceps, hamstrings) if start <= t < stop else (OFF, OFF)

    return schedule


def simulate_open_loop(
    subject: Subject,
    schedule: Schedule = no_stimulation,
    duration: float = 10.0,
    theta0_deg: float = 90.0,
    omega0_deg_s: float = 0.0,
    period: float = 0.01,
    torque: Callable[[float], float] | None = None,
    method: str = "rk4",
    max_step: float = MAX_STEP,
) -> SimulationResult:
    """Simulate the full model; the schedule and torque are sampled every ``period`` s and held.

    Parameters
    ----------
    subject : the plant's parameters
    schedule : t -> (quadriceps, hamstrings) stimulation
    duration : simulated time [s], > 0
    theta0_deg, omega0_deg_s : initial knee angle [deg] and velocity [deg/s]
    period : sampling period of the schedule and of the result [s]
    torque : optional external torque t -> N m (positive flexes)
    method : ``"rk4"`` (fast, pulse-aligned) or ``"reference"`` (adaptive DOP853, rtol 1e-10)
    """
    if not duration > 0:
        raise ValueError(f"duration must be > 0 s, got {duration}")
    if not period > 0:
        raise ValueError(f"period must be > 0 s, got {period}")
    n = whole_periods(duration, period)
    p = param_vector(subject)
    muscles = (subject.quadriceps, subject.hamstrings)
    state = initial_state(np.radians(theta0_deg), np.radians(omega0_deg_s))
    xs = np.empty((n + 1, 6))
    stim = np.zeros((n + 1, 2, 3))
    alpha = np.zeros((n + 1, 2))
    tau = np.zeros(n + 1)
    times = np.arange(n + 1) * period
    for k in range(n + 1):
        t = times[k]
        cmd = schedule(t)
        tq = torque(t) if torque is not None else 0.0
        xs[k] = state.x
        stim[k] = [[c.current, c.pulse_width, c.frequency] for c in cmd]
        alpha[k] = [recruitment(c.current, c.pulse_width, m) if c.on else 0.0 for c, m in zip(cmd, muscles)]
        tau[k] = tq
        if k < n:
            state = advance(state, cmd, times[k + 1], subject, tau_ext=tq, method=method, max_step=max_step, p=p)
    return SimulationResult(times, xs, stim, alpha, np.full(n + 1, np.nan), tau)
