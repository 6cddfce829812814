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
from ..model.stimulation import Stim, recruitment
from .integrate import MAX_STEP, _addr, integrate_segment, n_steps, run_one, run_schedule

__all__ = [
    "Channel",
    "PlantState",
    "PlantBatch",
    "BatchState",
    "advance_batch",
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


# ----------------------------------------------------------------------------- N plants in lockstep


@dataclass(frozen=True, eq=False)
class PlantBatch:
    """N plants' parameters, prepared once for :func:`advance_batch`.

    Attributes
    ----------
    subjects : the N subjects
    p : (N, N_PARAMS) parameter vectors
    timing : per plant, the two channels' pulse-train timing (see :func:`step_schedule`)
    """

    subjects: tuple[Subject, ...]
    p: np.ndarray
    timing: tuple
    _groups: tuple = field(default=(), repr=False)

    @classmethod
    def of(cls, subjects) -> PlantBatch:
        """The batch of ``subjects`` (a sequence of :class:`~fesknee.model.params.Subject`)."""
        subjects = tuple(subjects)
        if not subjects:
            raise ValueError("a batch needs at least one plant")
        if not all(isinstance(s, Subject) for s in subjects):
            raise ValueError("plants must be Subject objects (use Subject.replace for Monte-Carlo draws)")
        p = np.ascontiguousarray([s.vector() for s in subjects], dtype=float)
        p.flags.writeable = False
        timing = tuple((_timing(s.quadriceps), _timing(s.hamstrings)) for s in subjects)
        groups: dict = {}
        for i, s in enumerate(subjects):  # plants sharing a muscle share one vectorised recruitment call
            groups.setdefault((s.quadriceps, s.hamstrings), []).append(i)
        return cls(subjects, p, timing, tuple((k, np.array(v)) for k, v in groups.items()))

    @property
    def n(self) -> int:
        """Number of plants N."""
        return len(self.subjects)

    def alphas(self, stim: np.ndarray) -> np.ndarray:
        """(N, 2) recruitment of the commands ``stim`` (N, 2, 3) = (mA, us, Hz); 0 where a channel is off."""
        stim = np.asarray(stim, dtype=float)
        if self.n == 1:  # the scalar form: no numpy overhead for one plant
            (q, h), s = stim[0], self.subjects[0]
            return np.array([[stim_alpha(Stim(*q), s.quadriceps), stim_alpha(Stim(*h), s.hamstrings)]])
        out = np.zeros((self.n, 2))
        on = np.all(stim > 0, axis=2)
        for muscles, idx in self._groups:
            for c, m in enumerate(muscles):
                a = np.asarray(recruitment(stim[idx, c, 0], stim[idx, c, 1], m), dtype=float)
                out[idx, c] = np.where(on[idx, c], a, 0.0)
        return out


@dataclass(frozen=True, eq=False)
class BatchState:
    """N plant states at one common time: states (N, 6), last pulse (N, 2) and its recruitment (N, 2)."""

    t: float
    x: np.ndarray
    last_pulse: np.ndarray
    alpha: np.ndarray

    @classmethod
    def of(cls, states) -> BatchState:
        """The batch of N :class:`PlantState` (all at the same time)."""
        states = list(states)
        t = states[0].t
        if any(abs(s.t - t) > _EPS for s in states):
            raise ValueError("the plant states of a batch must all be at the same time")
        return cls(
            float(t),
            np.array([s.x for s in states], dtype=float).reshape(len(states), 6),
            np.array([[s.quad.last_pulse, s.ham.last_pulse] for s in states], dtype=float),
            np.array([[s.quad.alpha, s.ham.alpha] for s in states], dtype=float),
        )

    @classmethod
    def initial(cls, theta, omega=0.0, t: float = 0.0) -> BatchState:
        """Muscles relaxed, knees at ``theta`` (N,) [rad] moving at ``omega`` [rad/s]."""
        theta = np.atleast_1d(np.asarray(theta, dtype=float))
        n = len(theta)
        x = np.zeros((n, 6))
        x[:, 4], x[:, 5] = theta, np.broadcast_to(np.asarray(omega, dtype=float), (n,))
        return cls(float(t), x, np.full((n, 2), -math.inf), np.zeros((n, 2)))

    @property
    def n(self) -> int:
        """Number of plants N."""
        return self.x.shape[0]

    def item(self, i: int) -> PlantState:
        """Plant ``i``'s :class:`PlantState`."""
        return PlantState(
            self.t,
            self.x[i].copy(),
            Channel(float(self.last_pulse[i, 0]), float(self.alpha[i, 0])),
            Channel(float(self.last_pulse[i, 1]), float(self.alpha[i, 1])),
        )


def advance_batch(
    state: BatchState,
    stim: np.ndarray,
    t_end: float,
    plants: PlantBatch,
    tau_ext=0.0,
    max_step: float = MAX_STEP,
    alpha: np.ndarray | None = None,
) -> BatchState:
    """:func:`advance` for N plants in lockstep, in one compiled call; plant i's numbers are :func:`advance`'s.

    Parameters
    ----------
    state : the N plants' state
    stim : (N, 2, 3) commands (quadriceps, hamstrings) x (mA, us, Hz) held until ``t_end``
    t_end : [s]
    plants : the N plants' parameters (:meth:`PlantBatch.of`)
    tau_ext : external torque [N m], shared or (N,)
    max_step : largest RK4 step [s]
    alpha : (N, 2) the commands' recruitment, if the caller has it (:meth:`PlantBatch.alphas`)
    """
    t0 = state.t
    if t_end < t0 - _EPS:
        raise ValueError(f"t_end ({t_end}) is before the state's time ({t0})")
    n = state.n
    stim = np.asarray(stim, dtype=float).reshape(n, 2, 3)
    on = np.all(stim > 0, axis=2)
    alpha = plants.alphas(stim) if alpha is None else alpha
    if t_end - t0 <= _EPS:
        return BatchState(float(t_end), state.x.copy(), state.last_pulse, state.alpha)
    T = t_end - t0
    rel = (state.last_pulse - t0).tolist()
    freq = stim[:, :, 2].tolist()
    onl = on.tolist()
    groups: dict = {}
    for i in range(n):
        per = (1.0 / freq[i][0] if onl[i][0] else None, 1.0 / freq[i][1] if onl[i][1] else None)
        sched = step_schedule(T, (rel[i][0], rel[i][1]), per, plants.timing[i], max_step)
        groups.setdefault(id(sched), (sched, []))[1].append(i)
    A = np.zeros((n, 6))
    A[:, 1], A[:, 2], A[:, 4], A[:, 5] = state.alpha[:, 0], alpha[:, 0], state.alpha[:, 1], alpha[:, 1]
    tau = np.ascontiguousarray(np.broadcast_to(np.asarray(tau_ext, dtype=float), (n,)))
    x = np.array(state.x, dtype=float, order="C")
    if len(groups) == 1:
        ((sched, _),) = groups.values()
        run_schedule(x, plants.p, sched.h, sched.u_ch, sched.source, A, tau, shared_schedule=True)
    else:
        s_max = max(len(g[0].h) for g in groups.values())
        h = np.zeros((n, s_max))
        u_ch = np.zeros((n, s_max, 2))
        src = np.zeros((n, s_max, 2), dtype=np.intc)
        for sched, idx in groups.values():
            m = len(sched.h)
            h[idx, :m], u_ch[idx, :m], src[idx, :m] = sched.h, sched.u_ch, sched.source
        run_schedule(x, plants.p, h, u_ch, src, A, tau)
    last, ch_alpha = state.last_pulse.copy(), state.alpha.copy()
    for sched, idx in groups.values():
        for c in range(2):
            if sched.last_pulse[c] is not None:
                last[idx, c] = t0 + sched.last_pulse[c]
                ch_alpha[idx, c] = alpha[idx, c]
    return BatchState(float(t_end), x, last, ch_alpha)
