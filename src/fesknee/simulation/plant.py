"""The plant as a pure transition: pulse trains, muscle inputs and the full model.

:func:`advance` takes an explicit :class:`PlantState` and the stimulation held
over an interval, and returns the new state; nothing is mutated. Each channel
sends a pulse every 1/f while it is on; the first pulse of a train comes at
once. During ``contraction_window`` after a pulse u_ch = +contraction_rate with
the alpha of that pulse; otherwise u_ch = -relaxation_rate (relaxation).
Time is split at every pulse and window edge before integrating.

Speed. The timing of an interval -- where the pulses and window edges fall,
which u_ch holds on each piece, how many RK4 steps each piece takes -- depends
only on the times since the last pulses, the channels' on/off state and
frequencies and the muscles' timing constants, not on the state or the
recruitment. It is computed once and cached (:func:`step_schedule`); an
interval then costs one call of :func:`~fesknee.simulation.integrate.run_one`.

Examples
--------
>>> import numpy as np
>>> from fesknee.model.params import load_subject
>>> from fesknee.model.stimulation import Stim, OFF
>>> s = load_subject("healthy")
>>> st = initial_state(np.radians(90))
>>> st = advance(st, (Stim(60, 300, 40), OFF), 0.5, s)
>>> round(st.t, 3), bool(st.x[2] > 100)        # quadriceps force builds up
(0.5, True)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from ..model.knee import param_vector
from ..model.params import Muscle, Subject
from ..model.stimulation import Stim
from .integrate import MAX_STEP, _addr, integrate_segment, n_steps, run_one

__all__ = [
    "Channel",
    "PlantState",
    "initial_state",
    "advance",
    "step_schedule",
    "schedule_for",
    "Schedule",
    "stim_alpha",
    "step_inputs",
    "next_channels",
]

_EPS = 1e-12
ZERO, PREVIOUS, NEW = 0, 1, 2
"""Where a step's recruitment comes from: none, the channel's last pulse, the new command."""


@dataclass(frozen=True)
class Channel:
    """Pulse-train state of one channel: time of the last pulse [s] and its recruitment."""

    last_pulse: float = -math.inf
    alpha: float = 0.0


@dataclass(frozen=True)
class PlantState:
    """Time [s], the 6-state vector of the full model, and both channels' pulse trains."""

    t: float
    x: np.ndarray
    quad: Channel = field(default_factory=Channel)
    ham: Channel = field(default_factory=Channel)


def initial_state(theta, omega=0.0, t=0.0) -> PlantState:
    """Muscles relaxed (K_c = F_c = 0), knee at ``theta`` [rad] moving at ``omega`` [rad/s]."""
    return PlantState(t=float(t), x=np.array([0.0, 0.0, 0.0, 0.0, float(theta), float(omega)]))


def stim_alpha(stim: Stim, muscle: Muscle) -> float:
    """Recruitment of ``stim`` (0 when off); the scalar form of :func:`~fesknee.model.stimulation.recruitment`."""
    if not stim.on:
        return 0.0
    q = stim.current * stim.pulse_width * 1e-3
    a = (q - muscle.threshold_charge) / (muscle.saturation_charge - muscle.threshold_charge)
    return 0.0 if a < 0.0 else 1.0 if a > 1.0 else float(a)


@dataclass(frozen=True, eq=False)
class Schedule:
    """The RK4 steps of one interval, relative to its start.

    Attributes
    ----------
    h : (s,) step lengths [s]
    u_ch : (s, 2) chemical input of (quadriceps, hamstrings) on each step [1/s]
    source : (s, 2) where each step's alpha comes from: ZERO, PREVIOUS (last pulse) or NEW (command)
    last_pulse : (quadriceps, hamstrings) time of the last pulse sent in the interval, relative, or None
    segments : (k + 1,) segment edges, relative (for the reference integrator)
    seg_steps : (k,) index of each segment's first step
    ptrs : addresses of (h, u_ch, source), for the compiled integrator
    """

    h: np.ndarray
    u_ch: np.ndarray
    source: np.ndarray
    last_pulse: tuple
    segments: tuple
    seg_steps: tuple
    ptrs: tuple = ()


def _train(last: float, period: float | None, T: float) -> list[float]:
    if period is None:
        return []
    first = 0.0 if last == -math.inf else max(0.0, last + period)
    n = max(0, math.ceil((T - first) / period - 1e-9))
    return [first + k * period for k in range(n) if first + k * period < T - _EPS]


@lru_cache(maxsize=8192)
def step_schedule(T: float, last: tuple, period: tuple, timing: tuple, max_step: float) -> Schedule:
    """The :class:`Schedule` of an interval of length ``T`` (cached).

    Parameters
    ----------
    T : interval length [s]
    last : per channel, time of the last pulse relative to the interval's start (<= 0, or -inf)
    period : per channel, pulse period [s], or None when the channel is off
    timing : per channel, (contraction_window, contraction_rate, relaxation_rate)
    max_step : largest RK4 step [s]
    """
    trains = [_train(lp, per, T) for lp, per in zip(last, period)]
    edges = {0.0, T}
    for lp, train, (window, _, _) in zip(last, trains, timing):
        for pt in [lp, *train]:
            for e in (pt, pt + window):
                if _EPS < e < T - _EPS:
                    edges.add(e)
    grid = sorted(edges)
    hs, uch, src, seg_steps = [], [], [], []
    for a, b in zip(grid[:-1], grid[1:]):
        mid = 0.5 * (a + b)
        u_row, s_row = [], []
        for lp, train, (window, rate_c, rate_r) in zip(last, trains, timing):
            lst, s = lp, PREVIOUS
            for pt in train:
                if pt <= mid:
                    lst, s = pt, NEW
            if mid < lst + window:
                u_row.append(rate_c)
                s_row.append(s)
            else:
                u_row.append(-rate_r)
                s_row.append(ZERO)
        n = n_steps(b - a, max_step)
        seg_steps.append(len(hs))
        hs += [(b - a) / n] * n
        uch += [u_row] * n
        src += [s_row] * n
    arrays = (np.array(hs), np.array(uch, dtype=float).reshape(-1, 2), np.array(src, dtype=np.intc).reshape(-1, 2))
    for a in arrays:
        a.flags.writeable = False
    return Schedule(
        *arrays,
        tuple(t[-1] if t else None for t in trains),
        tuple(grid),
        tuple(seg_steps),
        tuple(_addr(a) for a in arrays),
    )


def _timing(m: Muscle) -> tuple[float, float, float]:
    return (m.contraction_window, m.contraction_rate, m.relaxation_rate)


def schedule_for(
    state: PlantState,
    command: tuple[Stim, Stim],
    t_end: float,
    muscles: tuple[Muscle, Muscle],
    max_step: float = MAX_STEP,
) -> Schedule:
    """The cached :class:`Schedule` of ``command`` held from ``state.t`` to ``t_end``."""
    t0 = state.t
    q, h = command
    return step_schedule(
        t_end - t0,
        (state.quad.last_pulse - t0, state.ham.last_pulse - t0),
        (1.0 / q.frequency if q.on else None, 1.0 / h.frequency if h.on else None),
        (_timing(muscles[0]), _timing(muscles[1])),
        max_step,
    )


def step_inputs(sched: Schedule, state: PlantState, alphas: tuple[float, float], tau_ext: float) -> np.ndarray:
    """(s, 5) full-model input on each step of ``sched``: (u_q, alpha_q, u_h, alpha_h, tau_ext)."""
    u = np.empty((len(sched.h), 5))
    u[:, 0], u[:, 2] = sched.u_ch[:, 0], sched.u_ch[:, 1]
    u[:, 1] = np.array((0.0, state.quad.alpha, alphas[0]))[sched.source[:, 0]]
    u[:, 3] = np.array((0.0, state.ham.alpha, alphas[1]))[sched.source[:, 1]]
    u[:, 4] = tau_ext
    return u


def next_channels(sched: Schedule, state: PlantState, alphas: tuple[float, float]) -> tuple[Channel, Channel]:
    """Both channels after the interval (the last pulse sent, with its recruitment)."""
    t0 = state.t
    return tuple(
        ch if lp is None else Channel(t0 + lp, a)
        for ch, lp, a in zip((state.quad, state.ham), sched.last_pulse, alphas)
    )


def advance(
    state: PlantState,
    command: tuple[Stim, Stim],
    t_end: float,
    subject: Subject,
    tau_ext: float = 0.0,
    method: str = "rk4",
    max_step: float = MAX_STEP,
    p: np.ndarray | None = None,
) -> PlantState:
    """Integrate from ``state.t`` to ``t_end`` with stimulation ``command = (quadriceps, hamstrings)``
    and a constant external torque ``tau_ext`` [N m] held over the interval.

    ``method`` is ``"rk4"`` (fixed steps of at most ``max_step``, one compiled call)
    or ``"reference"`` (adaptive DOP853 on every segment, for validation).
    """
    t0 = state.t
    if t_end < t0 - _EPS:
        raise ValueError(f"t_end ({t_end}) is before the state's time ({t0})")
    if method != "rk4" and method != "reference":
        raise ValueError(f"unknown integration method '{method}': use 'rk4' or 'reference'")
    if p is None:
        p = param_vector(subject)
    mq, mh = subject.quadriceps, subject.hamstrings
    cq, ch = command
    on_q, on_h = cq.on, ch.on
    a_q = stim_alpha(cq, mq) if on_q else 0.0
    a_h = stim_alpha(ch, mh) if on_h else 0.0
    quad, ham = state.quad, state.ham
    if t_end - t0 <= _EPS:
        return PlantState(t=float(t_end), x=np.array(state.x, dtype=float), quad=quad, ham=ham)
    sched = step_schedule(
        t_end - t0,
        (quad.last_pulse - t0, ham.last_pulse - t0),
        (1.0 / cq.frequency if on_q else None, 1.0 / ch.frequency if on_h else None),
        (
            (mq.contraction_window, mq.contraction_rate, mq.relaxation_rate),
            (mh.contraction_window, mh.contraction_rate, mh.relaxation_rate),
        ),
        max_step,
    )
    if method == "rk4":
        x = run_one(
            state.x,
            p,
            sched.ptrs,
            len(sched.h),
            (0.0, quad.alpha, a_q, 0.0, ham.alpha, a_h),
            tau_ext,
            (sched.h, sched.u_ch, sched.source),
        )
    else:
        u = step_inputs(sched, state, (a_q, a_h), tau_ext)
        x = np.asarray(state.x, float)
        for a, b, j in zip(sched.segments[:-1], sched.segments[1:], sched.seg_steps):
            x = integrate_segment(x, u[j], p, b - a, method="reference")
    lq, lh = sched.last_pulse
    if lq is not None:
        quad = Channel(t0 + lq, a_q)
    if lh is not None:
        ham = Channel(t0 + lh, a_h)
    return PlantState(t=float(t_end), x=x, quad=quad, ham=ham)
