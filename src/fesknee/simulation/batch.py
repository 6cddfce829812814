"""Batch simulation: many plants (a Monte-Carlo sweep's draws) integrated together.

:func:`simulate_batch` runs the closed loop of :func:`~fesknee.simulation.closed_loop.simulate_closed_loop`
for N plants at once: every sample, each plant's controller steps (its own
explicit state) and the envelope makes its command safe, then **all N plants
are integrated to the next sample in one call** of the compiled integrator
(:func:`~fesknee.simulation.integrate.run_schedule`), each over its own
pulse-aligned schedule (:func:`~fesknee.simulation.plant.step_schedule`,
cached: plants whose channels are in the same timing state share it).
:func:`simulate_batch_open_loop` does the same for one open-loop stimulation
schedule shared by all plants (one schedule per sample for the whole batch).

The result of plant i is the one :func:`simulate_closed_loop` gives for it
alone (same integrator, same order of operations; see ``tests/test_batch.py``),
so :meth:`BatchResult.run` feeds :func:`~fesknee.simulation.metrics.tracking_metrics`
directly. Measurement noise uses seed ``seeds[i]`` for plant i.

Examples
--------
>>> import numpy as np
>>> from fesknee.model.params import load_subject
>>> from fesknee.control.registry import make_controller
>>> s = load_subject("healthy")
>>> plants = [s.replace(**{"segment.mass": s.segment.mass * f}) for f in (0.8, 1.0, 1.2)]
>>> b = simulate_batch(plants, make_controller("pid", s), lambda t: np.radians(45), duration=0.5)
>>> b.states.shape
(3, 51, 6)
>>> bool(np.all(np.diff(b.theta_deg[:, -1]) > 0))      # heavier shanks hang lower
True
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from ..control.base import Observation
from ..model.params import Subject
from ..model.stimulation import OFF, RecruitmentCurve, Stim, recruitment
from ..safety.envelope import Envelope
from .closed_loop import ClosedLoopRun
from .integrate import MAX_STEP, NX, run_schedule
from .plant import Channel, PlantState, initial_state, muscle_timing, step_schedule
from .result import SimulationResult

__all__ = ["BatchResult", "simulate_batch", "simulate_batch_open_loop", "advance_batch"]


@dataclass(frozen=True)
class BatchResult:
    """Signals of N runs on a common time grid.

    Attributes
    ----------
    time : (n,) [s]
    states : (N, n, 6) full-model states
    stim : (N, n, 2, 3) commands after the envelope: (quadriceps, hamstrings) x (mA, us, Hz)
    alpha : (N, n, 2) recruitment of the commands
    theta_ref : (n,) reference [rad] (NaN in open loop)
    tau_ext : (n,) external torque [N m]
    info : controller values, each (N, n)
    events : per run, the envelope's events (t, "channel:reason")
    """

    time: np.ndarray
    states: np.ndarray
    stim: np.ndarray
    alpha: np.ndarray
    theta_ref: np.ndarray
    tau_ext: np.ndarray
    info: dict[str, np.ndarray] = field(default_factory=dict)
    events: list[list[tuple[float, str]]] = field(default_factory=list)

    @property
    def n_runs(self) -> int:
        """Number of plants N."""
        return self.states.shape[0]

    @property
    def theta_deg(self) -> np.ndarray:
        """(N, n) knee flexion angle [deg]."""
        return np.degrees(self.states[:, :, 4])

    def run(self, i: int) -> ClosedLoopRun:
        """Run ``i`` as a :class:`~fesknee.simulation.closed_loop.ClosedLoopRun` (for the metrics)."""
        info = {k: v[i] for k, v in self.info.items()}
        extra = {k: v for k, v in info.items() if k == "s"}
        res = SimulationResult(
            self.time, self.states[i], self.stim[i], self.alpha[i], self.theta_ref, self.tau_ext, extra
        )
        return ClosedLoopRun(res, info, list(self.events[i]) if self.events else [])


class _Plants:
    """N plants' state as arrays: time, states (N, 6), last pulse (N, 2) and its recruitment (N, 2)."""

    def __init__(self, plants: Sequence[Subject], x0: np.ndarray):
        self.n = len(plants)
        self.t = 0.0
        self.x = np.ascontiguousarray(x0, dtype=float)
        self.last = np.full((self.n, 2), -np.inf)
        self.ch_alpha = np.zeros((self.n, 2))
        self.p = np.ascontiguousarray([pl.vector() for pl in plants], dtype=float)
        self.timing = [tuple(muscle_timing(m) for m in (pl.quadriceps, pl.hamstrings)) for pl in plants]
        self.curve = RecruitmentCurve.of([[pl.quadriceps, pl.hamstrings] for pl in plants])

    def alphas(self, stim: np.ndarray) -> np.ndarray:
        """(N, 2) recruitment of commands ``stim`` (N, 2, 3) = (mA, us, Hz); 0 when a channel is off."""
        on = np.all(stim > 0, axis=2)
        return np.where(on, recruitment(stim[:, :, 0], stim[:, :, 1], self.curve), 0.0)

    def advance(self, stim: np.ndarray, t_end: float, tau_ext: float, max_step: float = MAX_STEP) -> None:
        """Integrate every plant to ``t_end`` with its command held (``stim`` as in :meth:`alphas`)."""
        t0 = self.t
        T = t_end - t0
        on = np.all(stim > 0, axis=2)
        alpha = self.alphas(stim)
        rel = (self.last - t0).tolist()
        freq = stim[:, :, 2].tolist()
        onl = on.tolist()
        groups: dict = {}
        for i in range(self.n):
            per = (1.0 / freq[i][0] if onl[i][0] else None, 1.0 / freq[i][1] if onl[i][1] else None)
            sched = step_schedule(T, (rel[i][0], rel[i][1]), per, self.timing[i], max_step)
            groups.setdefault(id(sched), (sched, []))[1].append(i)
        A = np.zeros((self.n, 6))
        A[:, 1], A[:, 2], A[:, 4], A[:, 5] = self.ch_alpha[:, 0], alpha[:, 0], self.ch_alpha[:, 1], alpha[:, 1]
        tau = np.full(self.n, float(tau_ext))
        if len(groups) == 1:
            ((sched, _),) = groups.values()
            run_schedule(self.x, self.p, sched.h, sched.u_ch, sched.source, A, tau, shared_schedule=True)
        else:
            s_max = max(len(g[0].h) for g in groups.values())
            h = np.zeros((self.n, s_max))
            u_ch = np.zeros((self.n, s_max, 2))
            src = np.zeros((self.n, s_max, 2), dtype=np.intc)
            for sched, idx in groups.values():
                m = len(sched.h)
                h[idx, :m], u_ch[idx, :m], src[idx, :m] = sched.h, sched.u_ch, sched.source
            run_schedule(self.x, self.p, h, u_ch, src, A, tau)
        for sched, idx in groups.values():
            for c in range(2):
                if sched.last_pulse[c] is not None:
                    self.last[idx, c] = t0 + sched.last_pulse[c]
                    self.ch_alpha[idx, c] = alpha[idx, c]
        self.t = float(t_end)


def advance_batch(
    states: Sequence[PlantState],
    commands: Sequence[tuple[Stim, Stim]],
    t_end: float,
    plants: Sequence[Subject],
    tau_ext: float = 0.0,
    max_step: float = MAX_STEP,
) -> list[PlantState]:
    """:func:`~fesknee.simulation.plant.advance` for N plants (all at the same time), in one compiled call.

    Parameters
    ----------
    states : N plant states, all at the same time
    commands : N commands (quadriceps, hamstrings) held until ``t_end``
    t_end : [s]
    plants : N subjects
    tau_ext : external torque [N m], shared
    max_step : largest RK4 step [s]
    """
    b = _Plants(plants, np.array([st.x for st in states], dtype=float).reshape(len(states), NX))
    b.t = states[0].t
    b.last[:] = [[st.quad.last_pulse, st.ham.last_pulse] for st in states]
    b.ch_alpha[:] = [[st.quad.alpha, st.ham.alpha] for st in states]
    b.advance(_stim_array(commands), t_end, tau_ext, max_step)
    return [
        PlantState(
            t=float(t_end),
            x=b.x[i].copy(),
            quad=Channel(b.last[i, 0], b.ch_alpha[i, 0]),
            ham=Channel(b.last[i, 1], b.ch_alpha[i, 1]),
        )
        for i in range(len(states))
    ]


def _stim_array(commands) -> np.ndarray:
    return np.array([[[c.current, c.pulse_width, c.frequency] for c in cmd] for cmd in commands], dtype=float).reshape(
        len(commands), 2, 3
    )


def _common(plants, duration, period, theta0_deg):
    if not duration > 0:
        raise ValueError(f"duration must be > 0 s, got {duration}")
    plants = list(plants)
    if not plants:
        raise ValueError("simulate_batch needs at least one plant")
    if not all(isinstance(pl, Subject) for pl in plants):
        raise ValueError("plants must be Subject objects (use Subject.replace for Monte-Carlo draws)")
    n = int(round(duration / period))
    times = np.arange(n + 1) * period
    theta0 = np.broadcast_to(np.asarray(theta0_deg, dtype=float), (len(plants),))
    x0 = np.array([initial_state(np.radians(th)).x for th in theta0])
    return plants, n, times, _Plants(plants, x0)


def simulate_batch(
    plants: Sequence[Subject],
    controller,
    reference: Callable[[float], float],
    duration: float,
    theta0_deg: float | Sequence[float] = 90.0,
    period: float = 0.01,
    torque: Callable[[float], float] | None = None,
    envelope: Envelope | None = None,
    noise_deg: float = 0.0,
    seeds: int | Sequence[int] = 0,
) -> BatchResult:
    """Closed loop for N plants at once (see module docstring).

    Parameters
    ----------
    plants : N plant parameter sets
    controller : one controller design for all plants, or a sequence of N designs
    reference : t [s] -> reference angle [rad], shared
    duration : [s], > 0
    theta0_deg : initial angle(s) [deg]
    period : sampling period [s]
    torque : external torque t -> N m, shared
    envelope : one envelope for all (default: each plant subject's own limits)
    noise_deg : measurement noise sd [deg]
    seeds : noise seed for every plant, or one per plant
    """
    plants, n, times, b = _common(plants, duration, period, theta0_deg)
    N = len(plants)
    ctrls = list(controller) if isinstance(controller, (list, tuple)) else [controller] * N
    if len(ctrls) != N:
        raise ValueError(f"got {len(ctrls)} controllers for {N} plants")
    envs = [envelope or Envelope.from_subject(pl) for pl in plants]
    seeds = [seeds] * N if np.ndim(seeds) == 0 else list(seeds)
    rngs = [np.random.default_rng(s) for s in seeds]
    xs = np.empty((n + 1, N, 6))
    stim = np.zeros((n + 1, N, 2, 3))
    ref, tau = np.empty(n + 1), np.zeros(n + 1)
    info: dict[str, list] = {}
    events: list[list] = [[] for _ in range(N)]
    cstates = [None] * N
    sd = np.radians(noise_deg)
    for k in range(n + 1):
        t = float(times[k])
        r = float(reference(t))
        tq = torque(t) if torque is not None else 0.0
        ref[k], tau[k] = r, tq
        xs[k] = b.x
        theta = b.x[:, 4].tolist()
        rows = []
        for i in range(N):
            meas = theta[i] + (sd * rngs[i].standard_normal() if noise_deg > 0 else 0.0)
            obs = Observation(t=t, theta=float(meas), theta_ref=r, theta_ref_rate=0.0, period=period)
            if cstates[i] is None:
                cstates[i] = ctrls[i].reset(obs)
            raw, cstates[i], values = ctrls[i].step(cstates[i], obs)
            cmd, ev = envs[i].apply(raw)
            if ev:
                events[i] += [(t, e) for e in ev]
            for key, v in values.items():
                if key not in info:
                    info[key] = [[np.nan] * (n + 1) for _ in range(N)]
                info[key][i][k] = v
            q, h = cmd
            rows.append(((q.current, q.pulse_width, q.frequency), (h.current, h.pulse_width, h.frequency)))
        stim[k] = rows
        if k < n:
            b.advance(stim[k], float(times[k + 1]), tq)
    alpha = np.stack([b.alphas(stim[k]) for k in range(n + 1)])
    info_arr = {key: np.asarray(v, dtype=float) for key, v in info.items()}
    return BatchResult(
        times,
        xs.transpose(1, 0, 2).copy(),
        stim.transpose(1, 0, 2, 3).copy(),
        alpha.transpose(1, 0, 2).copy(),
        ref,
        tau,
        info_arr,
        events,
    )


def simulate_batch_open_loop(
    plants: Sequence[Subject],
    schedule: Callable[[float], tuple[Stim, Stim]],
    duration: float,
    theta0_deg: float | Sequence[float] = 90.0,
    period: float = 0.01,
    torque: Callable[[float], float] | None = None,
) -> BatchResult:
    """N plants under the same open-loop stimulation ``schedule`` (t -> (quadriceps, hamstrings)).

    With equal muscle timing constants the whole batch shares one step schedule
    per sample, so one compiled call integrates every plant and the rest is
    vectorised: the cost per sample hardly grows with N.
    """
    plants, n, times, b = _common(plants, duration, period, theta0_deg)
    N = len(plants)
    xs = np.empty((n + 1, N, 6))
    stim = np.zeros((n + 1, N, 2, 3))
    tau = np.zeros(n + 1)
    for k in range(n + 1):
        t = float(times[k])
        q, h = tuple(schedule(t)) if schedule is not None else (OFF, OFF)
        tq = torque(t) if torque is not None else 0.0
        tau[k] = tq
        xs[k] = b.x
        stim[k] = ((q.current, q.pulse_width, q.frequency), (h.current, h.pulse_width, h.frequency))
        if k < n:
            b.advance(stim[k], float(times[k + 1]), tq)
    alpha = np.stack([b.alphas(stim[k]) for k in range(n + 1)])
    return BatchResult(
        times,
        xs.transpose(1, 0, 2).copy(),
        stim.transpose(1, 0, 2, 3).copy(),
        alpha.transpose(1, 0, 2).copy(),
        np.full(n + 1, np.nan),
        tau,
        {},
        [[] for _ in range(N)],
    )


def envelope_counts(result: BatchResult) -> list[dict[str, int]]:
    """Envelope interventions of each run, by kind."""
    return [dict(Counter(e for _, e in ev)) for ev in result.events]
