"""The plant as a pure transition: pulse trains, muscle inputs and the full model.

:func:`advance` takes an explicit :class:`PlantState` and the stimulation held
over an interval, and returns the new state; nothing is mutated. Each channel
sends a pulse every 1/f while it is on; the first pulse of a train comes at
once. Each pulse starts the muscle's activation (plateau, then decay:
:mod:`fesknee.model.stimulation`); each RK4 step carries the step's mean
activation as a contraction part (u_ch > 0, the pulse's alpha) then a
relaxation part (u_ch < 0), so that Eq. 6 sees one sign at a time
(``docs/model.md`` 6). With no decay this is the box of fesknee 0.1: u_ch =
+contraction_rate during ``contraction_window`` after a pulse, -relaxation_rate
otherwise. Time is split at every pulse and plateau edge before integrating.

Speed. The timing of an interval -- where the pulses and plateau edges fall,
which u_ch holds on each step, how many RK4 steps each piece takes -- depends
only on the times since the last pulses, the channels' on/off state and
frequencies and the muscles' timing constants (:func:`muscle_timing`), not on
the state or the recruitment. It is computed once and cached
(:func:`step_schedule`); an interval then costs one call of
:func:`~fesknee.simulation.integrate.run_one`. :func:`simulate_clamped` is the
same plant at a dynamometer (knee angle imposed), for the physiology card.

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
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Protocol, TypeAlias

import numpy as np
import numpy.typing as npt

from ..model.fatigue import FITNESS_INDEX, fatigue_activation, fitness_step, relaxation_factor
from ..model.knee import param_vector
from ..model.params import Fatigue, Muscle, Subject
from ..model.state import F_H, F_Q, OMEGA, THETA
from ..model.stimulation import Stim, activation_tail, recruitment
from .integrate import CLAMPED_RK4_STEP, MAX_STEP, _addr, integrate_segment, n_steps, run_one, run_schedule

__all__ = [
    "Channel",
    "PlantState",
    "PlantBatch",
    "BatchState",
    "advance_batch",
    "initial_state",
    "advance",
    "step_schedule",
    "muscle_timing",
    "Schedule",
    "stim_alpha",
    "step_inputs",
    "ClampedResponse",
    "ClampedPlant",
    "simulate_clamped",
]

_EPS = 1e-12
ZERO, PREVIOUS, NEW = 0, 1, 2
"""Where a step's recruitment comes from: none, the channel's last pulse, the new command."""

Timing: TypeAlias = "tuple[float, float, float, float, float]"  # a string: autodoc documents the alias
"""One muscle's chemical-input timing constants (:func:`muscle_timing`)."""


@dataclass(frozen=True)
class Channel:
    """Pulse-train state of one channel: time of the last pulse [s] and its recruitment."""

    last_pulse: float = -math.inf
    alpha: float = 0.0


@dataclass(frozen=True)
class PlantState:
    """Time [s], the 6-state vector of the full model, both channels' pulse trains, and the fitness.

    ``fitness`` is (quadriceps, hamstrings) mu when the plant fatigues (``subject.fatigues``); ``None``
    before the first interval, meaning the muscles' own ``fitness`` values (rested, or as the file says).
    """

    t: float
    x: np.ndarray
    quad: Channel = field(default_factory=Channel)
    ham: Channel = field(default_factory=Channel)
    fitness: tuple[float, float] | None = None


def initial_state(theta: float, omega: float = 0.0, t: float = 0.0) -> PlantState:
    """Muscles relaxed (K_c = F_c = 0), knee at ``theta`` [rad] moving at ``omega`` [rad/s]."""
    return PlantState(t=float(t), x=np.array([0.0, 0.0, 0.0, 0.0, float(theta), float(omega)]))


def stim_alpha(stim: Stim, muscle: Muscle) -> float:
    """Recruitment of ``stim`` (0 when off): :func:`~fesknee.model.stimulation.recruitment` of its current and width."""
    if not stim.on:
        return 0.0
    return recruitment(float(stim.current), float(stim.pulse_width), muscle)


@dataclass(frozen=True, eq=False)
class Schedule:
    """The RK4 steps of one interval, relative to its start.

    Attributes
    ----------
    h : (s,) step lengths [s]
    u_ch : (s, 2) chemical input of (quadriceps, hamstrings) on each step [1/s]
    source : (s, 2) where each step's alpha comes from: ZERO, PREVIOUS (last pulse) or NEW (command)
    last_pulse : (quadriceps, hamstrings) time of the last pulse sent in the interval, relative, or None
    segments : (k + 1,) edges of the runs of steps with the same input, relative (for the reference integrator)
    seg_steps : (k,) index of each run's first step
    ptrs : addresses of (h, u_ch, source), for the compiled integrator
    """

    h: np.ndarray
    u_ch: np.ndarray
    source: np.ndarray
    last_pulse: tuple[float | None, ...]
    segments: tuple[float, ...]
    seg_steps: tuple[int, ...]
    ptrs: tuple[int, int, int]


def _train(last: float, period: float | None, T: float) -> list[float]:
    if period is None:
        return []
    first = 0.0 if last == -math.inf else max(0.0, last + period)
    n = max(0, math.ceil((T - first) / period - 1e-9))
    return [first + k * period for k in range(n) if first + k * period < T - _EPS]


def muscle_timing(m: Muscle) -> Timing:
    """The timing constants of ``m``'s chemical input, as :func:`step_schedule` takes them (hashable).

    (contraction_window, contraction_rate, relaxation_rate, activation_decay, activation_saturation).
    """
    return (m.contraction_window, m.contraction_rate, m.relaxation_rate, m.activation_decay, m.activation_saturation)


_G_NEGLIGIBLE = 1e-6
"""Contraction share u+ / (u+ + u-) below which a step is pure relaxation (its force target < 1e-6 alpha F0)."""


def _channel_step(t0: float, t1: float, lst: float, s: int, timing: Timing) -> tuple[str, float, int, float]:
    """One channel on the step [t0, t1] after its last pulse ``lst``: (kind, rate, source, contraction fraction).

    kind "c": u_ch = +rate (contraction, the pulse's alpha); "r": u_ch = -rate (relaxation); "m": both at
    once -- contraction for the first ``fraction`` of the step, relaxation for the rest, each at ``rate``.
    """
    window, rate_c, rate_r, decay, sat = timing
    if lst == -math.inf:
        return "r", rate_r, ZERO, 0.0
    mid = 0.5 * (t0 + t1)
    if mid < lst + window:
        return "c", rate_c, s, 1.0
    if not decay > 0:
        return "r", rate_r, ZERO, 0.0
    h = t1 - t0
    x = (activation_tail(t1 - lst, window, decay, sat) - activation_tail(t0 - lst, window, decay, sat)) / h
    x = min(x, 1.0)
    u_pos, u_neg = rate_c * x, rate_r * (1.0 - x)
    rate = u_pos + u_neg
    lam, g = rate * h, u_pos / rate
    if g < _G_NEGLIGIBLE:
        return "r", rate_r, ZERO, 0.0
    # Exact split: over the step, contracting for A/lam of it then relaxing, both at ``rate``, maps F
    # (and K) exactly as du+ (aF0 - F) - u- F would at fixed length: e^-B = g + (1 - g) e^-lam, A = lam - B.
    b = -math.log(g + (1.0 - g) * math.exp(-lam))
    frac = (lam - b) / lam
    if frac >= 1.0 - 1e-12:
        return "c", rate, s, 1.0
    if frac <= 1e-12:
        return "r", rate, ZERO, 0.0
    return "m", rate, s, frac


@lru_cache(maxsize=8192)
def step_schedule(
    T: float,
    last: tuple[float, ...],
    period: tuple[float | None, ...],
    timing: tuple[Timing, ...],
    max_step: float,
) -> Schedule:
    """The :class:`Schedule` of an interval of length ``T`` (cached).

    Parameters
    ----------
    T : interval length [s]
    last : per channel, time of the last pulse relative to the interval's start (<= 0, or -inf)
    period : per channel, pulse period [s], or None when the channel is off
    timing : per channel, :func:`muscle_timing` of its muscle
    max_step : largest RK4 step [s]

    Each pulse opens the plateau (u_ch = +u_c with the pulse's alpha); after it, while the activation
    decays, each step of at most ``max_step`` carries the mean activation of the step and is split into
    a contraction and a relaxation part (``_channel_step``); with no decay (the v0 box) u_ch = -u_r.
    """
    trains = [_train(lp, per, T) for lp, per in zip(last, period, strict=True)]
    edges = {0.0, T}
    for lp, train, tm in zip(last, trains, timing, strict=True):
        for pt in [lp, *train]:
            for e in (pt, pt + tm[0]):
                if _EPS < e < T - _EPS:
                    edges.add(e)
    grid = sorted(edges)
    hs: list[float] = []
    uch: list[list[float]] = []
    src: list[list[int]] = []
    starts: list[float] = []
    for a, b in zip(grid[:-1], grid[1:], strict=True):
        mid = 0.5 * (a + b)
        pulses: list[tuple[float, int]] = []
        for lp, train in zip(last, trains, strict=True):
            lst, s = lp, PREVIOUS
            for pt in train:
                if pt <= mid:
                    lst, s = pt, NEW
            pulses.append((lst, s))
        n = n_steps(b - a, max_step)
        h = (b - a) / n
        for k in range(n):
            t0 = a + k * h
            chans = [_channel_step(t0, t0 + h, lst, s, tm) for (lst, s), tm in zip(pulses, timing, strict=True)]
            cuts = sorted({c[3] for c in chans if c[0] == "m"})
            if not cuts:
                starts.append(t0)
                hs.append(h)
                uch.append([c[1] if c[0] == "c" else -c[1] for c in chans])
                src.append([c[2] for c in chans])
                continue
            lo = 0.0
            for hi in [*cuts, 1.0]:
                f = 0.5 * (lo + hi)
                starts.append(t0 + lo * h)
                hs.append((hi - lo) * h)
                uch.append([c[1] if c[0] == "c" or (c[0] == "m" and f < c[3]) else -c[1] for c in chans])
                src.append([c[2] if c[0] == "c" or (c[0] == "m" and f < c[3]) else ZERO for c in chans])
                lo = hi
    arrays = (np.array(hs), np.array(uch, dtype=float).reshape(-1, 2), np.array(src, dtype=np.intc).reshape(-1, 2))
    for arr in arrays:
        arr.flags.writeable = False
    # runs of steps with one input, for the reference integrator
    seg_steps = [j for j in range(len(hs)) if j == 0 or uch[j] != uch[j - 1] or src[j] != src[j - 1]]
    segments = [starts[j] for j in seg_steps] + [T]
    return Schedule(
        *arrays,
        tuple(t[-1] if t else None for t in trains),
        tuple(segments),
        tuple(seg_steps),
        (_addr(arrays[0]), _addr(arrays[1]), _addr(arrays[2])),
    )


def step_inputs(sched: Schedule, state: PlantState, alphas: tuple[float, float], tau_ext: float) -> np.ndarray:
    """(s, 5) full-model input on each step of ``sched``: (u_q, alpha_q, u_h, alpha_h, tau_ext)."""
    u = np.empty((len(sched.h), 5))
    u[:, 0], u[:, 2] = sched.u_ch[:, 0], sched.u_ch[:, 1]
    u[:, 1] = np.array((0.0, state.quad.alpha, alphas[0]))[sched.source[:, 0]]
    u[:, 3] = np.array((0.0, state.ham.alpha, alphas[1]))[sched.source[:, 1]]
    u[:, 4] = tau_ext
    return u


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
        return PlantState(t=float(t_end), x=np.array(state.x, dtype=float), quad=quad, ham=ham, fitness=state.fitness)
    timing: tuple[Timing, ...] = (muscle_timing(mq), muscle_timing(mh))
    fitness = state.fitness
    if subject.fatigues:
        mu0 = fitness if fitness is not None else (mq.fitness, mh.fitness)
        fitness, mean = _fitness_interval(
            mu0, (a_q, a_h), (cq.frequency if on_q else 0.0, ch.frequency if on_h else 0.0), t_end - t0, subject
        )
        p = _with_fitness(p, mean)
        timing = _fatigued_timing(timing, mu0, subject.fatigue)
    sched = step_schedule(
        t_end - t0,
        (quad.last_pulse - t0, ham.last_pulse - t0),
        (1.0 / cq.frequency if on_q else None, 1.0 / ch.frequency if on_h else None),
        timing,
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
        for a, b, j in zip(sched.segments[:-1], sched.segments[1:], sched.seg_steps, strict=True):
            x = integrate_segment(x, u[j], p, b - a, method="reference")
    lq, lh = sched.last_pulse
    if lq is not None:
        quad = Channel(t0 + lq, a_q)
    if lh is not None:
        ham = Channel(t0 + lh, a_h)
    return PlantState(t=float(t_end), x=x, quad=quad, ham=ham, fitness=fitness)


def _fitness_interval(
    mu0: Sequence[float], alphas: Sequence[float], freqs: Sequence[float], T: float, subject: Subject
) -> tuple[tuple[float, float], tuple[float, float]]:
    """((mu_q, mu_h) at the end of an interval of ``T`` s, their interval means): the exact update of
    :mod:`fesknee.model.fatigue` under the held recruitments ``alphas`` at ``freqs`` (0: off)."""
    fat = _fatigue_of(subject.fatigue)
    ends, means = [], []
    for mu, alpha, f, m in zip(mu0, alphas, freqs, (subject.quadriceps, subject.hamstrings), strict=True):
        end, mean = fitness_step(float(mu), fatigue_activation(alpha, f, m), f, T, fat)
        ends.append(end)
        means.append(mean)
    return (ends[0], ends[1]), (means[0], means[1])


def _fatigue_of(fat: Fatigue | None) -> Fatigue:
    """The subject's ``[fatigue]`` table, which a fatiguing plant has (refused by name otherwise)."""
    if fat is None:
        raise ValueError("the plant's fitness state needs the subject's [fatigue] table, and it has none")
    return fat


def _with_fitness(p: np.ndarray, mean: tuple[float, float]) -> np.ndarray:
    """A copy of the parameter vector ``p`` with the muscles' fitness set to ``mean``."""
    q = np.array(p, dtype=float)
    q[FITNESS_INDEX[0]], q[FITNESS_INDEX[1]] = mean
    return q


def _fatigued_timing(timing: tuple[Timing, ...], mu: Sequence[float], fatigue: Fatigue | None) -> tuple[Timing, ...]:
    """The channels' timing with the Ding-type slower relaxation at fitness ``mu`` (unchanged when off)."""
    fat = _fatigue_of(fatigue)
    if not fat.relaxation_slowing > 0.0:
        return timing
    out = []
    for tm, m in zip(timing, mu, strict=True):
        w, uc, ur, td, k = tm
        out.append((w, uc, ur * relaxation_factor(float(m), fat), td, k))
    return tuple(out)


# ----------------------------------------------------------------------------- N plants in lockstep


@dataclass(frozen=True, eq=False)
class PlantBatch:
    """N plants' parameters, prepared once for :func:`advance_batch`.

    Attributes
    ----------
    subjects : the N subjects
    p : (N, N_PARAMS) parameter vectors
    timing : per plant, the two channels' pulse-train timing (see :func:`step_schedule`)
    fatigues : (N,) True where the plant simulates its fitness state; None when no plant does
    """

    subjects: tuple[Subject, ...]
    p: np.ndarray
    timing: tuple[tuple[Timing, ...], ...]
    _groups: tuple[tuple[tuple[Muscle, Muscle], np.ndarray], ...] = field(default=(), repr=False)
    fatigues: np.ndarray | None = None

    @classmethod
    def of(cls, subjects: Iterable[Subject]) -> PlantBatch:
        """The batch of ``subjects`` (a sequence of :class:`~fesknee.model.params.Subject`)."""
        plants = tuple(subjects)
        if not plants:
            raise ValueError("a batch needs at least one plant")
        if not all(isinstance(s, Subject) for s in plants):
            raise ValueError("plants must be Subject objects (use Subject.replace for Monte-Carlo draws)")
        p = np.ascontiguousarray([s.vector() for s in plants], dtype=float)
        p.flags.writeable = False
        timing = tuple((muscle_timing(s.quadriceps), muscle_timing(s.hamstrings)) for s in plants)
        groups: dict[tuple[Muscle, Muscle], list[int]] = {}
        for i, s in enumerate(plants):  # plants sharing a muscle share one vectorised recruitment call
            groups.setdefault((s.quadriceps, s.hamstrings), []).append(i)
        fatigues = np.array([s.fatigues for s in plants], dtype=bool)
        fatigues.flags.writeable = False
        return cls(
            plants,
            p,
            timing,
            tuple((k, np.array(v)) for k, v in groups.items()),
            fatigues if fatigues.any() else None,
        )

    def initial_fitness(self) -> np.ndarray:
        """(N, 2) the muscles' own ``fitness`` values (where each plant's fitness state starts)."""
        return np.array([[s.quadriceps.fitness, s.hamstrings.fitness] for s in self.subjects], dtype=float)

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
    """N plant states at one common time: states (N, 6), last pulse (N, 2) and its recruitment (N, 2),
    and the fitness (N, 2) of plants that fatigue (None before the first interval, or when none does)."""

    t: float
    x: np.ndarray
    last_pulse: np.ndarray
    alpha: np.ndarray
    fitness: np.ndarray | None = None

    @classmethod
    def of(cls, plant_states: Iterable[PlantState]) -> BatchState:
        """The batch of N :class:`PlantState` (all at the same time)."""
        states = list(plant_states)
        t = states[0].t
        if any(abs(s.t - t) > _EPS for s in states):
            raise ValueError("the plant states of a batch must all be at the same time")
        fit = None
        if any(s.fitness is not None for s in states):
            if not all(s.fitness is not None for s in states):
                raise ValueError("either every plant state of a batch has a fitness or none has")
            fit = np.array([s.fitness for s in states], dtype=float).reshape(len(states), 2)
        return cls(
            float(t),
            np.array([s.x for s in states], dtype=float).reshape(len(states), 6),
            np.array([[s.quad.last_pulse, s.ham.last_pulse] for s in states], dtype=float),
            np.array([[s.quad.alpha, s.ham.alpha] for s in states], dtype=float),
            fit,
        )

    @classmethod
    def initial(cls, theta: npt.ArrayLike, omega: npt.ArrayLike = 0.0, t: float = 0.0) -> BatchState:
        """Muscles relaxed, knees at ``theta`` (N,) [rad] moving at ``omega`` [rad/s]."""
        th = np.atleast_1d(np.asarray(theta, dtype=float))
        n = len(th)
        x = np.zeros((n, 6))
        x[:, THETA], x[:, OMEGA] = th, np.broadcast_to(np.asarray(omega, dtype=float), (n,))
        return cls(float(t), x, np.full((n, 2), -math.inf), np.zeros((n, 2)))

    @property
    def n(self) -> int:
        """Number of plants N."""
        return int(self.x.shape[0])

    def item(self, i: int) -> PlantState:
        """Plant ``i``'s :class:`PlantState`."""
        return PlantState(
            self.t,
            self.x[i].copy(),
            Channel(float(self.last_pulse[i, 0]), float(self.alpha[i, 0])),
            Channel(float(self.last_pulse[i, 1]), float(self.alpha[i, 1])),
            None if self.fitness is None else (float(self.fitness[i, 0]), float(self.fitness[i, 1])),
        )


def advance_batch(
    state: BatchState,
    stim: np.ndarray,
    t_end: float,
    plants: PlantBatch,
    tau_ext: npt.ArrayLike = 0.0,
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
        return BatchState(float(t_end), state.x.copy(), state.last_pulse, state.alpha, state.fitness)
    T = t_end - t0
    rel = (state.last_pulse - t0).tolist()
    freq = stim[:, :, 2].tolist()
    onl = on.tolist()
    p, fitness = plants.p, state.fitness
    timings: Sequence[tuple[Timing, ...]] = plants.timing
    if plants.fatigues is not None:  # the fitness state: the same per-plant update as advance's
        mu0 = plants.initial_fitness() if fitness is None else fitness
        fitness, p, fatigued = mu0.copy(), np.array(plants.p), list(plants.timing)
        al = alpha.tolist()
        for j in np.flatnonzero(plants.fatigues):
            s = plants.subjects[j]
            fr = (freq[j][0] if onl[j][0] else 0.0, freq[j][1] if onl[j][1] else 0.0)
            a = (al[j][0] if onl[j][0] else 0.0, al[j][1] if onl[j][1] else 0.0)
            end, mean = _fitness_interval((mu0[j, 0], mu0[j, 1]), a, fr, T, s)
            fitness[j] = end
            p[j, FITNESS_INDEX[0]], p[j, FITNESS_INDEX[1]] = mean
            fatigued[j] = _fatigued_timing(fatigued[j], (mu0[j, 0], mu0[j, 1]), s.fatigue)
        timings = fatigued
    groups: dict[int, tuple[Schedule, list[int]]] = {}
    for i in range(n):
        per = (1.0 / freq[i][0] if onl[i][0] else None, 1.0 / freq[i][1] if onl[i][1] else None)
        sched = step_schedule(T, (rel[i][0], rel[i][1]), per, timings[i], max_step)
        groups.setdefault(id(sched), (sched, []))[1].append(i)
    A = np.zeros((n, 6))
    A[:, 1], A[:, 2], A[:, 4], A[:, 5] = state.alpha[:, 0], alpha[:, 0], state.alpha[:, 1], alpha[:, 1]
    tau = np.ascontiguousarray(np.broadcast_to(np.asarray(tau_ext, dtype=float), (n,)))
    x = np.array(state.x, dtype=float, order="C")
    if len(groups) == 1:
        ((sched, _),) = groups.values()
        run_schedule(x, p, sched.h, sched.u_ch, sched.source, A, tau, shared_schedule=True)
    else:
        s_max = max(len(g[0].h) for g in groups.values())
        h = np.zeros((n, s_max))
        u_ch = np.zeros((n, s_max, 2))
        src = np.zeros((n, s_max, 2), dtype=np.intc)
        for sched, idx in groups.values():
            m = len(sched.h)
            h[idx, :m], u_ch[idx, :m], src[idx, :m] = sched.h, sched.u_ch, sched.source
        run_schedule(x, p, h, u_ch, src, A, tau)
    last, ch_alpha = state.last_pulse.copy(), state.alpha.copy()
    for sched, idx in groups.values():
        for c in range(2):
            lp = sched.last_pulse[c]
            if lp is not None:
                last[idx, c] = t0 + lp
                ch_alpha[idx, c] = alpha[idx, c]
    return BatchState(float(t_end), x, last, ch_alpha, fitness)


# ----------------------------------------------------------------------------- the dynamometer


@dataclass(frozen=True)
class ClampedResponse:
    """The muscles' response with the knee driven by a dynamometer (:func:`simulate_clamped`).

    Attributes
    ----------
    time : (n,) [s]
    theta : (n,) knee angle [rad]
    force : (n, 2) contractile forces F_q, F_h [N]
    torque : (n, 2) their knee torques [N m]: extension r F_q and flexion OH(theta) F_h, both >= 0
    alpha : (quadriceps, hamstrings) recruitment of the command; for a schedule, (n, 2): the command's
        recruitment on each sample interval (0 where a channel is off), the last row repeated
    fitness : (n, 2) the muscles' fitness when the subject fatigues (``subject.fatigues``), else None
    """

    time: np.ndarray
    theta: np.ndarray
    force: np.ndarray
    torque: np.ndarray
    alpha: tuple[float, float] | np.ndarray
    fitness: np.ndarray | None = None


class ClampedPlant(Protocol):
    """A plant with its own dynamometer (an OpenSim leg, :mod:`fesknee.simulation.opensim`)."""

    def simulate_clamped(
        self,
        command: tuple[Stim, Stim] | Callable[[float], tuple[Stim, Stim]],
        duration: float,
        theta0: float,
        omega: float = 0.0,
        stim_end: float = math.inf,
        move_start: float = 0.0,
        sample: float = 1e-3,
        on: Callable[[float], bool] | None = None,
    ) -> ClampedResponse:
        """:func:`simulate_clamped` on this plant."""


def simulate_clamped(
    subject: Subject | ClampedPlant,
    command: tuple[Stim, Stim] | Callable[[float], tuple[Stim, Stim]],
    duration: float,
    theta0: float,
    omega: float = 0.0,
    stim_end: float = math.inf,
    move_start: float = 0.0,
    sample: float = 1e-3,
    max_step: float = MAX_STEP,
    on: Callable[[float], bool] | None = None,
) -> ClampedResponse:
    """The full model's muscles with the knee held by a dynamometer: theta = theta0 + omega (t - move_start)+.

    ``command`` (quadriceps, hamstrings) is held from t = 0 (its first pulses at once) until ``stim_end``
    [s], then both channels are off; or it is a schedule, t -> (quadriceps, hamstrings), read at the
    start of each sample and held over it (a protocol of trains, twitches and ramps; the pulse trains
    continue across samples as in :func:`advance`). ``on(t)`` (optional) switches the command off where
    it returns False, for intermittent protocols (evaluated at each sample). ``omega`` [rad/s] is 0 for
    an isometric clamp, < 0 for an isokinetic extension (quadriceps shortening), imposed from
    ``move_start`` [s] on (a whole number of samples).
    The muscles follow Eq. 10's rows with the same pulse-aligned schedule as
    :func:`advance`; the equation of motion is replaced by the imposed motion (what the dynamometer's
    motor does). A single pulse: ``stim_end`` shorter than the period.

    >>> import numpy as np
    >>> from fesknee.model.params import load_subject
    >>> s = load_subject("healthy")
    >>> r = simulate_clamped(s, (Stim(100, 500, 50), Stim()), 0.5, np.radians(60))
    >>> bool(r.torque[-1, 0] > 10), float(r.torque[-1, 1])
    (True, 0.0)
    """
    from ..model import geometry as geo

    if not isinstance(subject, Subject):  # an external plant (an OpenSim leg) at its own dynamometer
        clamped: ClampedResponse = subject.simulate_clamped(
            command, duration, theta0, omega, stim_end, move_start, sample, on
        )
        return clamped
    if not duration > 0 or not sample > 0:
        raise ValueError(f"duration and sample must be > 0 s, got {duration}, {sample}")
    p = param_vector(subject)
    muscles = (subject.quadriceps, subject.hamstrings)
    timing = tuple(muscle_timing(m) for m in muscles)

    def held(cmd: Sequence[Stim]) -> tuple[tuple[float, float], tuple[float | None, ...]]:
        a_q, a_h = (stim_alpha(c, m) for c, m in zip(cmd, muscles, strict=True))
        return (a_q, a_h), tuple(1.0 / c.frequency if c.on else None for c in cmd)

    schedule: Callable[[float], tuple[Stim, Stim]] | None
    fixed: Sequence[Stim]
    if callable(command):
        schedule, fixed = command, ()  # read at each sample
    else:
        schedule, fixed = None, command
        alphas, periods = held(fixed)
    buf, ev = CLAMPED_RK4_STEP.buffer()
    z, v, pin, hin, zout = np.zeros(5), np.zeros(5), np.array(p, dtype=float), np.zeros(1), np.zeros(5)
    for i, arr in enumerate((z, v, pin, hin)):
        # CasADi's stub has the C++ signature (buffer, size); its Python wrapper takes the buffer alone
        buf.set_arg(i, memoryview(arr))  # type: ignore[call-arg, arg-type]
    buf.set_res(0, memoryview(zout))  # type: ignore[call-arg, arg-type]
    z[THETA] = float(theta0)
    n = int(round(duration / sample))
    k_move = int(round(move_start / sample))
    times = np.arange(n + 1) * sample
    out = np.empty((n + 1, 5))
    last, prev = [-math.inf, -math.inf], [0.0, 0.0]
    out[0] = z
    fat = subject.fatigue if subject.fatigues else None
    fit = np.empty((n + 1, 2)) if fat is not None else None
    mu = (muscles[0].fitness, muscles[1].fitness)
    if fit is not None:
        fit[0] = mu
    used = np.zeros((n + 1, 2))
    for k in range(n):
        t0 = times[k]
        cmd = fixed
        if schedule is not None:
            cmd = schedule(float(t0))
            alphas, periods = held(cmd)
        live = t0 < stim_end - _EPS and (on is None or bool(on(t0)))
        active = tuple(per if live else None for per in periods)
        used[k] = [a if per is not None else 0.0 for a, per in zip(alphas, active, strict=True)]
        tm = timing
        if fat is not None and fit is not None:  # (fit is kept exactly when fat is)
            freqs = tuple(c.frequency if per is not None else 0.0 for c, per in zip(cmd, active, strict=True))
            mu_next, mean = _fitness_interval(mu, tuple(used[k]), freqs, sample, subject)
            pin[FITNESS_INDEX[0]], pin[FITNESS_INDEX[1]] = mean
            tm = _fatigued_timing(timing, mu, fat)
            mu = mu_next
            fit[k + 1] = mu
        sched = step_schedule(sample, (last[0] - t0, last[1] - t0), active, tm, max_step)
        choice = ((0.0, prev[0], alphas[0]), (0.0, prev[1], alphas[1]))
        v[4] = float(omega) if k >= k_move else 0.0
        for j in range(len(sched.h)):
            v[0], v[2] = sched.u_ch[j]
            v[1], v[3] = choice[0][sched.source[j, 0]], choice[1][sched.source[j, 1]]
            hin[0] = sched.h[j]
            ev()
            z[:] = zout
        for c in range(2):
            lp = sched.last_pulse[c]
            if lp is not None:
                last[c], prev[c] = t0 + lp, alphas[c]
        out[k + 1] = z
    theta = out[:, THETA]
    g = subject.geometry
    torque = np.column_stack(
        [geo.quadriceps_moment_arm(theta, g) * out[:, 2], geo.hamstrings_moment_arm(theta, g) * out[:, 3]]
    )
    if schedule is None:
        return ClampedResponse(times, theta, out[:, F_Q : F_H + 1].copy(), torque, alphas, fit)
    used[n] = used[n - 1]
    return ClampedResponse(times, theta, out[:, F_Q : F_H + 1].copy(), torque, used, fit)
