"""The one closed loop: N plants in lockstep, sample by sample; the only owner of time.

Every period Ts, for all N plants at once (one sample is one call of each)::

    θ(t) --sensor--> ObservationBatch --controller.step_batch--> commands (N, 2, 3)
         --link--> delivered (N, 2, 3) --advance_batch, held over Ts--> θ(t + Ts)

The plant is the full model with its pulse trains (:func:`~fesknee.simulation.plant.advance_batch`), or
one external plant (an OpenSim model, :mod:`fesknee.simulation.plants`: N = 1, stepped by its own
``advance``, no fatigue, no reference integrator).
The controller is anything following :mod:`fesknee.control.base` (a scalar controller is stepped once
per plant by :func:`~fesknee.control.base.as_batch`). The sensor and the link are hooks: the default
sensor adds seeded Gaussian noise and quantisation, the default link delivers every command; fault
injection (``fesknee.safety.faults``) and device watchdogs plug in as wrappers of these hooks. This
module applies no stimulation envelope: the safety chain wraps the controller
(``fesknee.safety``), and :func:`fesknee.simulate_closed_loop` always builds one.

Run i's numbers depend on its own plant, seed and the shared inputs only, never on N or on the
other runs of the batch.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from ..control.base import DEFAULT_PERIOD_S, Measurement, Observation, ObservationBatch, as_batch
from ..model.params import Subject
from ..model.state import THETA
from ..model.stimulation import Stim
from .closed_loop import ClosedLoopRun
from .integrate import MAX_STEP
from .plant import BatchState, PlantBatch, PlantState, advance, advance_batch, stim_alpha
from .plants import ExternalPlant, is_external
from .result import SimulationResult

__all__ = [
    "run_loop",
    "whole_periods",
    "check_timing",
    "LoopResult",
    "NoisySensor",
    "PerfectLink",
    "SensorRun",
    "LinkRun",
    "LOOP_MAX_DURATION_S",
]

LOOP_MAX_DURATION_S = 4 * 3600.0
"""Longest simulated time of one call [s] (a guard against a mistyped duration)."""

SCALAR_MAX_N = 2
"""Batches of at most this many plants step each plant with the scalar transition
(:func:`~fesknee.simulation.plant.advance`, the same numbers with less overhead per sample)."""


class SensorRun(Protocol):
    """A sensor during one run of N plants: the measurement of the true angles at ``t``."""

    def measure(self, t: float, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """(measured angles (N,) [rad], the samples' time stamps (N,) [s] -- NaN: no sample -- or None: at ``t``)."""


class LinkRun(Protocol):
    """The link to the stimulators during one run: what reaches each plant of the commands sent."""

    def deliver(self, t: float, commands: np.ndarray) -> tuple[np.ndarray, list[tuple[int, str]]]:
        """(delivered commands (N, 2, 3), events as (run index, 'source:reason'))."""


@dataclass(frozen=True)
class NoisySensor:
    """The default sensor: the true angle plus seeded Gaussian noise, then quantised.

    Attributes
    ----------
    noise_sd : standard deviation of the noise [rad]
    quantization : quantisation step [rad] (0: none)
    """

    noise_sd: float = 0.0
    quantization: float = 0.0

    def __post_init__(self) -> None:
        for name in ("noise_sd", "quantization"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0 rad, got {v!r}")

    def start(self, seeds: Sequence[int]) -> SensorRun:
        """The sensor of one run: one generator per plant, ``numpy.random.default_rng(seeds[i])``."""
        return _NoisyRun(self, [np.random.default_rng(int(s)) for s in seeds])


@dataclass
class _NoisyRun:
    spec: NoisySensor
    rngs: list[np.random.Generator]

    def measure(self, t: float, theta: np.ndarray) -> tuple[np.ndarray, None]:
        meas = np.array(theta, dtype=float)
        if self.spec.noise_sd > 0:
            meas = meas + self.spec.noise_sd * np.array([r.standard_normal() for r in self.rngs])
        q = self.spec.quantization
        if q > 0:
            meas = q * np.round(meas / q)
        return meas, None


@dataclass(frozen=True)
class PerfectLink:
    """The default link: every command reaches its plant at once."""

    def start(self, n: int) -> LinkRun:
        """The link of one run of ``n`` plants."""
        return _Perfect()


class _Perfect:
    def deliver(self, t: float, commands: np.ndarray) -> tuple[np.ndarray, list[tuple[int, str]]]:
        return commands, []


@dataclass(frozen=True)
class LoopResult:
    """N closed-loop runs on a common time grid.

    Attributes
    ----------
    time : (n,) [s]
    states : (N, n, 6) full-model states
    stim : (N, n, 2, 3) commands delivered to the plants: (quadriceps, hamstrings) x (mA, us, Hz)
    alpha : (N, n, 2) recruitment of the delivered commands
    theta_meas : (N, n) measured angles [rad] (NaN: no sample)
    theta_ref : (n,) reference [rad]
    tau_ext : (n,) external torque [N m]
    info : the controller's ``info`` values, each (N, n)
    events : per run, ``(t, 'source:reason')`` of the controller chain and the link
    fitness : (N, n, 2) the muscles' fitness mu (quadriceps, hamstrings) at each sample, or None when no
        plant fatigues (:mod:`fesknee.model.fatigue`)
    fatigues : (N,) whether each plant simulated its fitness state
    """

    time: np.ndarray
    states: np.ndarray
    stim: np.ndarray
    alpha: np.ndarray
    theta_meas: np.ndarray
    theta_ref: np.ndarray
    tau_ext: np.ndarray
    info: dict[str, np.ndarray] = field(default_factory=dict)
    events: list[list[tuple[float, str]]] = field(default_factory=list)
    fitness: np.ndarray | None = None
    fatigues: tuple[bool, ...] = ()

    @property
    def n_runs(self) -> int:
        """Number of runs N."""
        return int(self.states.shape[0])

    @property
    def theta_deg(self) -> np.ndarray:
        """(N, n) knee flexion angle [deg]."""
        theta: np.ndarray = np.degrees(self.states[:, :, THETA])
        return theta

    def run(self, i: int) -> ClosedLoopRun:
        """Run ``i`` as a :class:`~fesknee.simulation.closed_loop.ClosedLoopRun`."""
        info = {k: v[i] for k, v in self.info.items()}
        extra = {k: v for k, v in info.items() if k == "s"}
        fit = self.fitness[i] if self.fitness is not None and self.fatigues and self.fatigues[i] else None
        res = SimulationResult(
            self.time, self.states[i], self.stim[i], self.alpha[i], self.theta_ref, self.tau_ext, extra, fit
        )
        return ClosedLoopRun(res, info, list(self.events[i]) if self.events else [], self.theta_meas[i])


def check_timing(period: float, duration: float, method: str) -> int:
    """The number of periods of a run of ``duration`` s sampled every ``period`` s, integrated by
    ``method`` (``"rk4"`` or ``"reference"``), each checked (a bad one: :class:`ValueError` naming it)."""
    if not (isinstance(period, (int, float)) and math.isfinite(period) and period > 0):
        raise ValueError(f"period must be a finite number > 0 s, got {period!r}")
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and 0 < duration <= LOOP_MAX_DURATION_S):
        raise ValueError(f"duration must be within (0, {LOOP_MAX_DURATION_S:g}] s, got {duration!r}")
    if method not in ("rk4", "reference"):
        raise ValueError(f"unknown integration method '{method}': use 'rk4' or 'reference'")
    return whole_periods(duration, period)


def whole_periods(duration: float, period: float) -> int:
    """Number of periods in ``duration``; a duration that is not a whole number of periods is an error."""
    n = duration / period
    if n < 1 - 1e-9 or abs(n - round(n)) > 1e-6 * max(1.0, n):
        raise ValueError(
            f"duration {duration:g} s is not a whole number of {period:g} s periods "
            f"(nearest: {max(1, round(n)) * period:g} s)"
        )
    return int(round(n))


def per_plant(value: float | Sequence[float], n: int, name: str) -> np.ndarray:
    """``value`` as one number per plant: (n,) floats (one number for all, or one each), else ValueError."""
    a = np.asarray(value, dtype=float)
    if a.ndim == 0:
        a = np.full(n, float(a))
    if a.shape != (n,):
        raise ValueError(f"{name} must be one number or one per plant ({n}), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {a}")
    return a


def run_loop(
    plants: Subject | ExternalPlant | Sequence[Subject | ExternalPlant],
    controller: Any,
    reference: Callable[[float], float],
    duration: float,
    *,
    theta0: float | Sequence[float] = math.pi / 2,
    omega0: float | Sequence[float] = 0.0,
    period: float = DEFAULT_PERIOD_S,
    torque: Callable[[float], float] | None = None,
    reference_rate: Callable[[float], float] | None = None,
    sensor: Any = None,
    link: Any = None,
    seeds: int | Sequence[int] = 0,
    method: str = "rk4",
    max_step: float = MAX_STEP,
) -> LoopResult:
    """Run ``controller`` on N ``plants`` in lockstep for ``duration`` seconds (see the module docstring).

    Parameters
    ----------
    plants : one subject or N subjects (the plants' parameters; the controller has its own model), or one
        external plant (:class:`~fesknee.simulation.plants.ExternalPlant`)
    controller : one controller design for all plants (:mod:`fesknee.control.base`)
    reference : t [s] -> reference angle [rad], shared by the plants
    duration : simulated time [s], a whole number of periods, at most :data:`LOOP_MAX_DURATION_S`
    theta0 : initial knee angle(s) [rad]
    omega0 : initial knee angular velocity (velocities) [rad/s]
    period : sampling period Ts [s]
    torque : external torque t [s] -> N m (positive flexes), held over each period
    reference_rate : t [s] -> reference rate [rad/s] (default 0: a piecewise-constant reference)
    sensor : an object with ``start(seeds) -> SensorRun`` (default :class:`NoisySensor` without noise)
    link : an object with ``start(n) -> LinkRun`` (default :class:`PerfectLink`)
    seeds : the sensor's seed per plant (one number: the same seed for every plant)
    method : ``"rk4"`` (compiled, fixed steps of at most ``max_step``) or ``"reference"`` (adaptive
        DOP853 per pulse segment, for validation; one plant at a time)
    max_step : largest RK4 step [s]

    Returns
    -------
    LoopResult
    """
    listed: list[Any] = [plants] if isinstance(plants, Subject) or is_external(plants) else list(plants)  # type: ignore[arg-type]
    external = _external(listed, method)
    subjects: list[Subject] = [] if external is not None else listed
    batch = PlantBatch.of(subjects) if external is None else None
    N = len(listed)
    n = check_timing(period, duration, method)
    theta0s = per_plant(theta0, N, "theta0")
    omega0s = per_plant(omega0, N, "omega0")
    seed_arr = np.asarray(seeds)
    seed_list = [int(seed_arr)] * N if seed_arr.ndim == 0 else [int(s) for s in seed_arr]
    if len(seed_list) != N:
        raise ValueError(f"got {len(seed_list)} seeds for {N} plants")
    sense = (sensor if sensor is not None else NoisySensor()).start(seed_list)
    deliver = link.start(N) if link is not None else None
    rec = _Record(n, N, period, batch)
    state = BatchState.initial(theta0s, omega0s)
    scalar = N == 1 and hasattr(controller, "step")  # one plant: the scalar protocol, no array round trips
    if batch is not None:
        alphas, muscles = batch.alphas, (subjects[0].quadriceps, subjects[0].hamstrings)
    elif external is not None:
        alphas, muscles = external.alphas, external.muscles
    lane: _ScalarLane | _BatchLane = (
        _ScalarLane(controller, muscles, alphas) if scalar else _BatchLane(controller, alphas, N)
    )
    # A few plants go through the scalar transition (the same numbers, less numpy overhead per sample).
    singles: list[Any] | None = (
        [state.item(i) for i in range(N)] if method == "reference" or N <= SCALAR_MAX_N else None
    )
    if external is not None:
        singles = [external.initial(float(theta0s[0]), float(omega0s[0]))]
    for k in range(n + 1):
        t = rec.time[k]
        r = float(reference(t))
        rate = float(reference_rate(t)) if reference_rate is not None else 0.0
        tq = float(torque(t)) if torque is not None else 0.0
        rec.ref[k], rec.tau[k] = r, tq
        x_now = state.x if singles is None else np.array([st.x for st in singles])
        rec.xs[k] = x_now
        if rec.fit is not None:
            rec.fit[k] = rec.fitness_now(state, singles)
        theta, stamp = sense.measure(t, x_now[:, THETA])
        rec.meas[k] = theta
        cmds, pairs = lane.step(rec, k, t, theta, stamp, r, rate)
        if deliver is not None:
            cmds, link_events = deliver.deliver(t, np.array(cmds, dtype=float))
            for i, e in link_events:
                rec.events[i].append((t, e))
            pairs = None
        rec.stim[k] = cmds
        rec.alpha[k] = lane.alphas(cmds, pairs)
        if k < n:
            t_next = rec.time[k + 1]
            if external is not None and singles is not None:
                singles = [external.advance(singles[0], rec.stim[k][0], t_next, tq)]
            elif batch is None:  # pragma: no cover - an external plant is stepped above
                raise AssertionError("no plant to step")
            elif singles is None:
                state = advance_batch(state, cmds, t_next, batch, tq, max_step, alpha=rec.alpha[k])
            else:
                pairs = pairs if pairs is not None else [_pair(c) for c in rec.stim[k]]
                singles = [
                    advance(st, pairs[i], t_next, pl, tau_ext=tq, method=method, max_step=max_step, p=batch.p[i])
                    for i, (st, pl) in enumerate(zip(singles, subjects, strict=True))
                ]
    return rec.result()


def _external(plants: list[Any], method: str) -> ExternalPlant | None:
    """The one external plant of ``plants``, or None when they are all subjects; what it cannot do refused."""
    ext = [p for p in plants if is_external(p)]
    if not ext:
        return None
    if len(plants) != 1:
        raise ValueError(
            f"an OpenSim plant runs alone (N = 1), got {len(plants)} plants: run a sweep's plants one per process"
        )
    if method != "rk4":
        raise ValueError(
            f"an OpenSim plant integrates itself: method '{method}' is fesknee's plant's (use the default)"
        )
    plant: ExternalPlant = ext[0]
    return plant


class _Record:
    """What the loop records, sample by sample: (n + 1, N, ...) arrays, filled in place."""

    def __init__(self, n: int, N: int, period: float, batch: PlantBatch | None):
        self.n, self.N, self.period = n, N, period
        fatigues = None if batch is None else batch.fatigues  # an external plant never fatigues
        self.fatigues = () if fatigues is None else tuple(bool(f) for f in fatigues)
        self.fit = None if fatigues is None else np.empty((n + 1, N, 2))
        self.fit0 = batch.initial_fitness() if batch is not None and fatigues is not None else None
        self.time = [k * period for k in range(n + 1)]
        self.xs = np.empty((n + 1, N, 6))
        self.stim = np.zeros((n + 1, N, 2, 3))
        self.alpha = np.zeros((n + 1, N, 2))
        self.meas = np.empty((n + 1, N))
        self.ref, self.tau = np.empty(n + 1), np.zeros(n + 1)
        self.info: dict[str, np.ndarray] = {}
        self.events: list[list[tuple[float, str]]] = [[] for _ in range(N)]

    def values(self, k: int, t: float, values: dict[str, Any]) -> None:
        """Store one sample's ``info`` (numbers, or (N,) arrays) and events."""
        for key, v in values.items():
            if key == "events":
                evs = (v,) if self.N == 1 and (not v or isinstance(v[0], str)) else v
                for i, ev in enumerate(evs):
                    if ev:
                        self.events[i].extend((t, str(e)) for e in ev)
                continue
            col = self.info.get(key)
            if col is None:
                col = self.info[key] = np.full((self.n + 1, self.N), np.nan)
            try:
                col[k] = v
            except (TypeError, ValueError):  # not a number: recorded as missing
                col[k] = np.nan

    def fitness_now(self, state: BatchState, singles: list[PlantState] | None) -> np.ndarray:
        """(N, 2) the plants' fitness now (their own values before the first interval)."""
        fit0 = self.fit0
        if fit0 is None:
            raise ValueError("no plant of this run simulates its fitness state")
        if singles is None:
            return fit0 if state.fitness is None else state.fitness
        return np.array([fit0[i] if st.fitness is None else st.fitness for i, st in enumerate(singles)])

    def result(self) -> LoopResult:
        return LoopResult(
            np.asarray(self.time),
            self.xs.transpose(1, 0, 2).copy(),
            self.stim.transpose(1, 0, 2, 3).copy(),
            self.alpha.transpose(1, 0, 2).copy(),
            self.meas.T.copy(),
            self.ref,
            self.tau,
            {k: v.T.copy() for k, v in self.info.items()},
            self.events,
            None if self.fit is None else self.fit.transpose(1, 0, 2).copy(),
            self.fatigues,
        )


class _ScalarLane:
    """One plant through the scalar protocol: ``Observation`` in, a ``(Stim, Stim)`` pair out."""

    def __init__(self, controller: Any, muscles: tuple[Any, Any], alphas: Callable[[np.ndarray], np.ndarray]) -> None:
        self.controller, self.muscles = controller, muscles
        self.state: Any = None
        self.batch_alphas = alphas

    def step(
        self, rec: _Record, k: int, t: float, theta: np.ndarray, stamp: np.ndarray | None, r: float, rate: float
    ) -> tuple[np.ndarray, list[tuple[Stim, Stim]] | None]:
        th = float(theta[0])
        if stamp is None:
            obs = Observation(t, th, r, rate, rec.period)
        else:
            ts = float(stamp[0])
            obs = Measurement(t, th, r, rate, rec.period, ts if ts == ts else None)
        if self.state is None:
            self.state = self.controller.reset(obs)
        cmd, self.state, values = self.controller.step(self.state, obs)
        rec.values(k, t, values)
        try:
            q, h = cmd
            row = ((q.current, q.pulse_width, q.frequency), (h.current, h.pulse_width, h.frequency))
        except (TypeError, ValueError, AttributeError):  # malformed: NaN, which nothing downstream turns on
            return np.full((1, 2, 3), np.nan), None
        return np.array([row], dtype=float), [(q, h)]

    def alphas(self, cmds: np.ndarray, pairs: list[tuple[Stim, Stim]] | None) -> np.ndarray:
        if pairs is None or not all(isinstance(c, Stim) for c in pairs[0]):
            return self.batch_alphas(cmds)
        (q, h), (mq, mh) = pairs[0], self.muscles
        return np.array([[stim_alpha(q, mq), stim_alpha(h, mh)]])


class _BatchLane:
    """N plants through the batched protocol: an ``ObservationBatch`` in, (N, 2, 3) commands out."""

    def __init__(self, controller: Any, alphas: Callable[[np.ndarray], np.ndarray], N: int) -> None:
        self.controller, self.batch_alphas = as_batch(controller), alphas
        self.state: Any = None
        self.zeros = np.zeros(N)

    def step(
        self, rec: _Record, k: int, t: float, theta: np.ndarray, stamp: np.ndarray | None, r: float, rate: float
    ) -> tuple[np.ndarray, list[tuple[Stim, Stim]] | None]:
        obs = ObservationBatch(t, theta, self.zeros + r, self.zeros + rate, rec.period, stamp)
        if self.state is None:
            self.state = self.controller.reset_batch(obs)
        cmds, self.state, values = self.controller.step_batch(self.state, obs)
        rec.values(k, t, values)
        return np.asarray(cmds, dtype=float), None

    def alphas(self, cmds: np.ndarray, pairs: list[tuple[Stim, Stim]] | None) -> np.ndarray:
        return self.batch_alphas(cmds)


def _pair(row: np.ndarray) -> tuple[Stim, Stim]:
    return Stim(*map(float, row[0])), Stim(*map(float, row[1]))
