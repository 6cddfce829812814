"""Open-loop simulation of the full model under a stimulation schedule.

An open loop is the one loop (:func:`fesknee.simulation.loop.run_loop`) with a schedule in place of
the controller (:class:`ScheduleController`): the stimulation depends on time only.

Examples
--------
>>> from fesknee.model.params import load_subject
>>> res = simulate_open_loop(load_subject("healthy"), duration=1.0, theta0_deg=45.0)
>>> len(res.time), round(float(res.theta_deg.max()), 0)
(101, 127.0)
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, TypeAlias

import numpy as np

from ..control.base import DEFAULT_PERIOD_S, Observation, ObservationBatch
from ..model.params import Subject
from ..model.stimulation import OFF, Stim
from .integrate import MAX_STEP
from .loop import LoopResult, run_loop, whole_periods
from .result import SimulationResult

__all__ = [
    "Schedule",
    "ScheduleController",
    "no_stimulation",
    "constant",
    "simulate_open_loop",
    "simulate_batch_open_loop",
    "whole_periods",
]

Schedule: TypeAlias = "Callable[[float], tuple[Stim, Stim]]"  # a string: autosummary cannot document the alias
"""Stimulation as a function of time: t -> (quadriceps, hamstrings)."""


def no_stimulation(t: float) -> tuple[Stim, Stim]:
    """The passive pendulum's schedule."""
    return OFF, OFF


def constant(quadriceps: Stim = OFF, hamstrings: Stim = OFF, start: float = 0.0, stop: float = np.inf) -> Schedule:
    """Constant stimulation between ``start`` and ``stop`` [s], off otherwise."""

    def schedule(t: float) -> tuple[Stim, Stim]:
        return (quadriceps, hamstrings) if start <= t < stop else (OFF, OFF)

    return schedule


@dataclass(frozen=True)
class ScheduleController:
    """The schedule's stimulation at ``obs.t``, whatever is measured (the controller of an open loop)."""

    schedule: Schedule
    name: str = "open-loop"

    def reset(self, obs: Observation) -> None:
        """No state."""
        return None

    def step(self, state: None, obs: Observation) -> tuple[tuple[Stim, Stim], None, dict[str, Any]]:
        """The scheduled command."""
        q, h = self.schedule(obs.t)
        return (q, h), None, {}

    def reset_batch(self, obs: ObservationBatch) -> None:
        """No state."""
        return None

    def step_batch(self, state: None, obs: ObservationBatch) -> tuple[np.ndarray, None, dict[str, Any]]:
        """The scheduled command, for every plant."""
        q, h = self.schedule(obs.t)
        row = np.array([[q.current, q.pulse_width, q.frequency], [h.current, h.pulse_width, h.frequency]], float)
        return np.broadcast_to(row, (obs.n, 2, 3)), None, {}


def _no_reference(t: float) -> float:
    return math.nan


def simulate_batch_open_loop(
    plants: Sequence[Subject],
    schedule: Schedule = no_stimulation,
    duration: float = 10.0,
    theta0_deg: float | Sequence[float] = 90.0,
    period: float = DEFAULT_PERIOD_S,
    torque: Callable[[float], float] | None = None,
    omega0_deg_s: float | Sequence[float] = 0.0,
    method: str = "rk4",
    max_step: float = MAX_STEP,
) -> LoopResult:
    """N plants under one open-loop stimulation ``schedule``, sampled every ``period`` s and held.

    Parameters
    ----------
    plants : the plants' parameters
    schedule : t -> (quadriceps, hamstrings) stimulation
    duration : simulated time [s], a whole number of periods
    theta0_deg, omega0_deg_s : initial knee angle(s) [deg] and velocity (velocities) [deg/s]
    period : sampling period of the schedule and of the result [s]
    torque : optional external torque t -> N m (positive flexes)
    method : ``"rk4"`` (fast, pulse-aligned) or ``"reference"`` (adaptive DOP853, rtol 1e-10)
    max_step : largest RK4 step [s]
    """
    if not (isinstance(duration, (int, float)) and duration > 0):
        raise ValueError(f"duration must be > 0 s, got {duration}")
    if not period > 0:
        raise ValueError(f"period must be > 0 s, got {period}")
    whole_periods(duration, period)
    return run_loop(
        plants,
        ScheduleController(schedule),
        _no_reference,
        duration,
        theta0=np.radians(np.asarray(theta0_deg, dtype=float)),
        omega0=np.radians(np.asarray(omega0_deg_s, dtype=float)),
        period=period,
        torque=torque,
        method=method,
        max_step=max_step,
    )


def simulate_open_loop(
    subject: Subject,
    schedule: Schedule = no_stimulation,
    duration: float = 10.0,
    theta0_deg: float = 90.0,
    omega0_deg_s: float = 0.0,
    period: float = DEFAULT_PERIOD_S,
    torque: Callable[[float], float] | None = None,
    method: str = "rk4",
    max_step: float = MAX_STEP,
) -> SimulationResult:
    """One plant under ``schedule``: :func:`simulate_batch_open_loop` with N = 1 (same parameters)."""
    out = simulate_batch_open_loop(
        [subject], schedule, duration, theta0_deg, period, torque, omega0_deg_s, method, max_step
    )
    return out.run(0).result
