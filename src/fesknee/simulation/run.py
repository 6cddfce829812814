"""One closed-loop run, described once: :class:`RunDescription`, resolved and checked by :func:`describe`.

The boundary -- the command line, the Python API (:func:`fesknee.simulate_closed_loop`,
:func:`~fesknee.simulation.simulate.simulate_batch`), a study, a lab session -- turns what it was
given into one frozen description: the plants, the controller (designed on its model), the
reference in radians with its rate, the initial angles in radians (``"rest"`` already a number),
the duration, the period, the stimulation frequency, the safety chain, the faults (parsed and
range-checked), the seeds and the measurement noise. What runs it --
:func:`~fesknee.simulation.simulate.run_description` for the one loop, the lab session for the
wall clock, both through :func:`fesknee.simulation.chain.build_chain` -- takes it as checked and
checks nothing again.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..control.base import DEFAULT_PERIOD_S
from ..model.params import Subject
from ..safety.chain import DEFAULT_SAFETY, check_safety
from ..safety.envelope import Envelope
from ..safety.faults import Fault, as_faults
from ..safety.supervisor import SupervisorConfig
from .loop import check_timing, per_plant
from .plants import Plant

__all__ = [
    "RunDescription",
    "describe",
    "check_faults",
    "check_frequency",
    "design_controller",
    "MIN_PERIOD_S",
    "MAX_PERIOD_S",
    "MIN_FREQUENCY_HZ",
    "MAX_FREQUENCY_HZ",
]

MIN_PERIOD_S = 0.001
"""Shortest loop period a run may have [s] (1 kHz: a scenario's ``period_s``, ``fesknee run --period-ms``)."""

MAX_PERIOD_S = 0.1
"""Longest loop period a run may have [s] (10 Hz)."""

MIN_FREQUENCY_HZ = 1.0
"""Lowest stimulation frequency a run may hold [Hz] (the envelope's device limit)."""

MAX_FREQUENCY_HZ = 100.0
"""Highest stimulation frequency a run may hold [Hz] (the envelope's device limit)."""


@dataclass(frozen=True)
class RunDescription:
    """One closed-loop run on N plants in lockstep, every field checked (build it with :func:`describe`).

    Attributes
    ----------
    plants : the plant subjects (N >= 1)
    controller : the designed controller (designed on its model), or a ready supervisor
    reference : t [s] -> reference angle [rad] (on the wall clock: a reference the loop starts from the
        measured angle, :class:`~fesknee.lab.realtime.StartableReference`)
    reference_rate : t [s] -> reference rate [rad/s], or None (0)
    duration : simulated time [s], a whole number of periods
    theta0 : initial knee angle of each plant [rad]
    period : the loop's sample period [s]
    frequency : the stimulation frequency the run holds [Hz] (the controller designed for it, the
        envelope held to it), or None: the controller's own choice within the envelope's range
    safety : the chain between the controller and the muscle, one of
        :data:`~fesknee.safety.chain.SAFETY_MODES`
    faults : the injected faults, each starting before the end of the run
    seeds : the measurement noise's seed of each plant
    noise, quantization : the measurement noise sd and its quantisation step [rad]
    torque : external torque t [s] -> N m, or None
    envelope, supervisor : the envelope (default: the first plant's) and the supervisor's
        configuration (default: the real-time loop's, its deadline checked only for an ``overrun``)
    method : ``"rk4"`` or ``"reference"`` (:func:`~fesknee.simulation.loop.run_loop`)
    """

    plants: tuple[Plant, ...]
    controller: Any
    reference: Any
    duration: float
    theta0: tuple[float, ...]
    reference_rate: Callable[[float], float] | None = None
    period: float = DEFAULT_PERIOD_S
    frequency: float | None = None
    safety: str = "supervised"
    faults: tuple[Fault, ...] = ()
    seeds: tuple[int, ...] = (0,)
    noise: float = 0.0
    quantization: float = 0.0
    torque: Callable[[float], float] | None = None
    envelope: Envelope | None = None
    supervisor: SupervisorConfig | None = None
    method: str = "rk4"
    notes: tuple[str, ...] = field(default=())

    @property
    def n(self) -> int:
        """Number of plants."""
        return len(self.plants)


def check_faults(
    faults: Sequence[Fault | str], duration: float, safety: str | None, realtime: bool = False
) -> tuple[Fault, ...]:
    """Faults parsed (``KIND@T[:DURATION]`` strings or :class:`~fesknee.safety.faults.Fault`) and checked
    once: each starts before the end of the run (one at or after it could never act), and they need
    the supervisor (the stateless envelope alone catches none of them; ``safety=None``: not asked)."""
    parsed = as_faults(faults, realtime=realtime)
    for f in parsed:
        if f.start >= duration:
            raise ValueError(
                f"--fault {f.spec}: starts at {f.start:g} s, at or after the end of the run ({duration:g} s)"
            )
    if parsed and safety is not None and safety != "supervised":
        raise ValueError(
            "injected faults are caught by the supervisor: --raw (the envelope alone) cannot run them; "
            "drop --raw to inject --fault"
        )
    return parsed


def check_frequency(frequency: float | None) -> float | None:
    """A stimulation frequency [Hz] within [:data:`MIN_FREQUENCY_HZ`, :data:`MAX_FREQUENCY_HZ`] (or None)."""
    if frequency is None:
        return None
    if not (
        isinstance(frequency, (int, float))
        and math.isfinite(frequency)
        and MIN_FREQUENCY_HZ <= frequency <= MAX_FREQUENCY_HZ
    ):
        raise ValueError(
            f"--frequency must be within [{MIN_FREQUENCY_HZ:g}, {MAX_FREQUENCY_HZ:g}] Hz, got {frequency!r}"
        )
    return float(frequency)


def design_controller(
    name: str, model: Subject, options: Mapping[str, Any] | None = None, frequency: float | None = None
) -> Any:
    """Controller ``name`` designed on ``model`` with ``options``, for the stimulation ``frequency`` [Hz]
    (None: its own default). A controller that chooses its frequency itself (no fixed actuation, e.g.
    ``fatigue-mpc``) cannot be held to one: ValueError."""
    from ..control.registry import make_controller

    options = dict(options or {})
    controller = make_controller(name, model, **options)
    if frequency is None:
        return controller
    actuation = getattr(getattr(controller, "config", None), "actuation", None)
    if actuation is None:
        raise ValueError(
            f"controller '{name}' chooses its stimulation frequency itself: it cannot be held to --frequency "
            f"{frequency:g} Hz (leave --frequency out)"
        )
    if actuation.frequency == frequency:
        return controller
    return make_controller(name, model, **{**options, "actuation": dataclasses.replace(actuation, frequency=frequency)})


def _angles(value: float | Sequence[float], n: int, name: str) -> tuple[float, ...]:
    a = per_plant(value, n, name)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite angles [rad], got {value!r}")
    return tuple(float(v) for v in a)


def _nonnegative(name: str, v: float) -> float:
    if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
        raise ValueError(f"{name} must be a finite number >= 0 deg, got {v!r}")
    return float(v)


def describe(
    plants: Sequence[Plant],
    controller: Any,
    reference: Callable[[float], float],
    duration: float,
    *,
    theta0: float | Sequence[float] = math.pi / 2,
    period: float = DEFAULT_PERIOD_S,
    torque: Callable[[float], float] | None = None,
    reference_rate: Callable[[float], float] | None = None,
    safety: str = DEFAULT_SAFETY,
    envelope: Envelope | None = None,
    supervisor: SupervisorConfig | None = None,
    noise_deg: float = 0.0,
    quantization_deg: float = 0.0,
    seeds: int | Sequence[int] = 0,
    method: str = "rk4",
    faults: Sequence[Fault | str] = (),
    frequency: float | None = None,
    faults_need_supervisor: bool = False,
) -> RunDescription:
    """Check every argument once and return the run's description (a bad one: ValueError naming it).

    Parameters
    ----------
    plants : N plant subjects, or one external plant (:mod:`fesknee.simulation.plants`; the controller was
        designed on its own model)
    controller : a controller (:mod:`fesknee.control.base`), or a ready
        :class:`~fesknee.safety.supervisor.Supervisor`
    reference : t [s] -> reference angle [rad]
    duration : simulated time [s]
    theta0 : initial knee angle(s) [rad]
    period : sampling period Ts [s]
    torque : external torque t [s] -> N m (positive flexes)
    reference_rate : t [s] -> reference rate [rad/s] (default 0)
    safety : ``"supervised"`` (the default: the supervisor of the real-time loop) or ``"envelope"`` (the
        stateless envelope alone: the chapter's unsupervised studies)
    envelope : the envelope (default: the first plant subject's limits)
    supervisor : the supervisor's configuration (``safety="supervised"``); by default the supervisor of
        the real-time loop, except that the controller's deadline is not checked (simulated results
        would depend on the machine's load) unless an ``overrun`` fault is injected
    noise_deg, quantization_deg : measurement noise sd and quantisation step [deg]
    seeds : measurement-noise seed per plant (one number: the same for all)
    method : ``"rk4"`` or ``"reference"`` (see :func:`~fesknee.simulation.loop.run_loop`)
    faults : :class:`~fesknee.safety.faults.Fault` objects or ``KIND@T[:DURATION]`` strings, each starting
        before the end of the run
    frequency : the stimulation frequency the run holds [Hz] (the controller designed for it:
        :func:`~fesknee.simulation.run.design_controller`); None: the controller's own

    faults_need_supervisor : refuse faults without the supervisor (the studies' and the command line's
        rule; the Python API lets a test run a fault on the raw chain)

    Returns
    -------
    RunDescription
    """
    plants = tuple(plants)
    if not plants:
        raise ValueError("a batch needs at least one plant")
    check_safety(safety)
    check_timing(period, duration, method)
    seed_arr = np.asarray(seeds)
    seed_list = [int(seed_arr)] * len(plants) if seed_arr.ndim == 0 else [int(s) for s in seed_arr]
    if len(seed_list) != len(plants):
        raise ValueError(f"got {len(seed_list)} seeds for {len(plants)} plants")
    parsed = check_faults(faults, duration, safety if faults_need_supervisor else None)
    return RunDescription(
        plants=plants,
        controller=controller,
        reference=reference,
        duration=float(duration),
        theta0=_angles(theta0, len(plants), "theta0"),
        reference_rate=reference_rate,
        period=float(period),
        frequency=check_frequency(frequency),
        safety=safety,
        faults=parsed,
        seeds=tuple(seed_list),
        noise=math.radians(_nonnegative("noise_deg", noise_deg)),
        quantization=math.radians(_nonnegative("quantization_deg", quantization_deg)),
        torque=torque,
        envelope=envelope,
        supervisor=supervisor,
        method=method,
    )
