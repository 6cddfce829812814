"""Simulating a controller on a plant: the one loop behind the safety chain, with its faults.

:func:`simulate_closed_loop` (one plant) and :func:`simulate_batch` (N plants in lockstep) build the
safety chain (:func:`fesknee.safety.chain.safety_chain`), plug the injected faults into the loop's
sensor, controller and link, and run :func:`fesknee.simulation.loop.run_loop`. By default the chain is
the supervisor of ``fesknee run`` (``safety="supervised"``: sensor checks, fault fallback, slew limit,
knee-angle guard, envelope), so that a simulation runs what the real loop runs; ``safety="envelope"``
is the stateless envelope alone (the chapter's unsupervised studies). Every command passes the
envelope. Angles are radians.

Examples
--------
>>> from fesknee.model.params import load_subject
>>> from fesknee.control.registry import make_controller
>>> s = load_subject("healthy")
>>> run = simulate_closed_loop(s, make_controller("pid", s), lambda t: 1.2, duration=1.0)
>>> len(run.result.time)
101
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import Any

from ..model.params import Subject
from ..safety.chain import SAFETY_MODES, safety_chain
from ..safety.envelope import Envelope
from ..safety.faults import DeviceLink, Fault, FaultyController, FaultySensor, as_faults
from ..safety.supervisor import Supervisor, SupervisorConfig
from .closed_loop import ClosedLoopRun
from .loop import LoopResult, NoisySensor, run_loop
from .plants import Plant

__all__ = ["simulate_closed_loop", "simulate_batch", "CONTROLLER_FAULTS"]

CONTROLLER_FAULTS = ("controller-exception", "solver-failure", "overrun")
"""Fault kinds injected into the controller (the others act on the sensor or the link)."""


def _chain(
    controller: Any,
    subject: Plant,
    safety: str,
    envelope: Envelope | None,
    supervisor: SupervisorConfig | None,
    faults: tuple[Fault, ...],
) -> Any:
    if safety not in SAFETY_MODES:
        raise ValueError(f"unknown safety chain '{safety}': use one of {', '.join(SAFETY_MODES)}")
    inject = any(f.kind in CONTROLLER_FAULTS for f in faults)
    if isinstance(controller, Supervisor):  # already a chain: keep it (and its envelope)
        if inject:
            controller = dataclasses.replace(controller, controller=FaultyController(controller.controller, faults))
        return controller
    if inject:
        controller = FaultyController(controller, faults)
    if safety == "supervised" and supervisor is None and not any(f.kind == "overrun" for f in faults):
        # a simulated run's numbers must not depend on how loaded the machine is: the controller's
        # time is checked against its deadline only when an overrun is what the run is about
        supervisor = SupervisorConfig(deadline=math.inf)
    envelope = envelope or Envelope.from_plant(subject)  # an OpenSim plant's limits are its stimulation's
    limits = subject if isinstance(subject, Subject) else subject.stimulation  # whose clinical limits
    return safety_chain(controller, limits, safety, envelope, supervisor if safety == "supervised" else None)


def _hooks(
    faults: tuple[Fault, ...], noise_deg: float, quantization_deg: float, duration: float
) -> tuple[NoisySensor | FaultySensor, DeviceLink | None]:
    for f in faults:
        if f.start > duration + 1e-9:
            raise ValueError(f"fault '{f.spec}' starts after the end of the run ({duration:g} s)")
    sensor: NoisySensor | FaultySensor = NoisySensor(math.radians(noise_deg), math.radians(quantization_deg))
    if any(f.kind.startswith("sensor-") for f in faults):
        sensor = FaultySensor(faults, sensor)
    link = DeviceLink(faults) if any(f.kind == "device-disconnect" for f in faults) else None
    return sensor, link


def simulate_batch(
    plants: Sequence[Plant],
    controller: Any,
    reference: Callable[[float], float],
    duration: float,
    *,
    theta0: float | Sequence[float] = math.pi / 2,
    period: float = 0.01,
    torque: Callable[[float], float] | None = None,
    reference_rate: Callable[[float], float] | None = None,
    safety: str = "supervised",
    envelope: Envelope | None = None,
    supervisor: SupervisorConfig | None = None,
    noise_deg: float = 0.0,
    quantization_deg: float = 0.0,
    seeds: int | Sequence[int] = 0,
    method: str = "rk4",
    faults: Sequence[Fault | str] = (),
) -> LoopResult:
    """Run ``controller`` behind the safety chain on N ``plants`` in lockstep.

    Parameters
    ----------
    plants : N plant subjects (the controller was designed on its own model)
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
    faults : :class:`~fesknee.safety.faults.Fault` objects or ``KIND@T[:DURATION]`` strings

    Returns
    -------
    LoopResult
    """
    plants = list(plants)
    if not plants:
        raise ValueError("a batch needs at least one plant")
    faults = as_faults(faults)
    for name, v in (("noise_deg", noise_deg), ("quantization_deg", quantization_deg)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            raise ValueError(f"{name} must be a finite number >= 0 deg, got {v!r}")
    sensor, link = _hooks(faults, noise_deg, quantization_deg, duration)
    chain = _chain(controller, plants[0], safety, envelope, supervisor, faults)
    return run_loop(
        plants,
        chain,
        reference,
        duration,
        theta0=theta0,
        period=period,
        torque=torque,
        reference_rate=reference_rate,
        sensor=sensor,
        link=link,
        seeds=seeds,
        method=method,
    )


def simulate_closed_loop(
    plant: Plant,
    controller: Any,
    reference: Callable[[float], float],
    duration: float,
    *,
    theta0: float = math.pi / 2,
    seed: int = 0,
    **options: Any,
) -> ClosedLoopRun:
    """Run ``controller`` behind the safety chain on one ``plant``: :func:`simulate_batch` with N = 1.

    ``seed`` is the measurement noise's seed; every other option is :func:`simulate_batch`'s.
    """
    if "seeds" in options:
        raise TypeError("simulate_closed_loop takes seed=, not seeds=")
    unknown = set(options) - _OPTIONS
    if unknown:
        raise TypeError(f"simulate_closed_loop() got unexpected keyword argument(s) {sorted(unknown)}")
    return simulate_batch([plant], controller, reference, duration, theta0=theta0, seeds=seed, **options).run(0)


_OPTIONS = {
    "period",
    "torque",
    "reference_rate",
    "safety",
    "envelope",
    "supervisor",
    "noise_deg",
    "quantization_deg",
    "method",
    "faults",
}
