"""One run's chain, built once for both loops: controller -> fault wrappers -> supervisor or envelope,
and the sensor and link hooks.

:func:`build_chain` is what :func:`fesknee.simulation.simulate.simulate_batch` (the one loop,
:func:`~fesknee.simulation.loop.run_loop`) and :func:`fesknee.lab.realtime.run_realtime` (the wall
clock) both call. What differs between the two is said by one argument, ``wall_clock``: the
simulated supervisor checks the controller's deadline only when an ``overrun`` is what the run is
about (a simulated run's numbers must not depend on how loaded the machine is), the wall-clock one
always; the simulation's sensor is a hook of the loop (noise, quantisation, injected sensor faults
per plant), the wall clock's sensor faults act on each sample the real sensor gives.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from ..model.params import Subject
from ..safety.chain import safety_chain
from ..safety.envelope import Envelope
from ..safety.faults import DeviceLink, Fault, FaultyController, FaultySensor, SensorFaults
from ..safety.supervisor import Supervisor, SupervisorConfig
from .loop import NoisySensor
from .plants import Plant
from .run import RunDescription

__all__ = ["Chain", "build_chain", "chain_of", "CONTROLLER_FAULTS"]

CONTROLLER_FAULTS = ("controller-exception", "solver-failure", "overrun", "controller-hang")
"""Fault kinds injected into the controller (the others act on the sensor or the link)."""


@dataclass(frozen=True)
class Chain:
    """What stands between a controller's step and the plant or the device.

    Attributes
    ----------
    controller : the controller behind its safety chain, the injected controller faults inside
    sensor : the one loop's sensor hook (:class:`~fesknee.simulation.loop.NoisySensor`, or
        :class:`~fesknee.safety.faults.FaultySensor` around it)
    link : the one loop's link hook (:class:`~fesknee.safety.faults.DeviceLink` for a disconnect), or None
    sample_faults : the wall clock's injected sensor faults, applied to each sample, or None
    faults : the injected faults
    plain : the same chain without the injected faults (the wall clock's warm-up step)
    """

    controller: Any
    sensor: NoisySensor | FaultySensor
    link: DeviceLink | None
    sample_faults: SensorFaults | None
    faults: tuple[Fault, ...] = ()
    plain: Any = None


def _controller(
    controller: Any,
    subject: Plant | None,
    safety: str | None,
    envelope: Envelope | None,
    supervisor: SupervisorConfig | None,
    faults: tuple[Fault, ...],
    wall_clock: bool,
) -> Any:
    inject = any(f.kind in CONTROLLER_FAULTS for f in faults)
    if isinstance(controller, Supervisor):  # already a chain: keep it (and its envelope)
        if inject:
            controller = dataclasses.replace(controller, controller=FaultyController(controller.controller, faults))
        return controller
    if inject:
        controller = FaultyController(controller, faults)
    if safety is None or subject is None:  # a bare controller, as the caller gave it
        return controller
    if (
        safety == "supervised"
        and supervisor is None
        and not wall_clock
        and not any(f.kind == "overrun" for f in faults)
    ):
        supervisor = SupervisorConfig(deadline=math.inf)
    envelope = envelope or Envelope.from_plant(subject)  # an external plant's limits are its stimulation's
    limits = subject if isinstance(subject, Subject) else subject.stimulation  # whose clinical limits
    return safety_chain(controller, limits, safety, envelope, supervisor if safety == "supervised" else None)


def chain_of(desc: RunDescription) -> Chain:
    """The chain of the one loop's run ``desc``."""
    return build_chain(
        desc.controller,
        desc.plants[0],
        safety=desc.safety,
        faults=desc.faults,
        envelope=desc.envelope,
        supervisor=desc.supervisor,
        noise=desc.noise,
        quantization=desc.quantization,
        frequency=desc.frequency,
    )


def build_chain(
    controller: Any,
    subject: Plant | None = None,
    *,
    safety: str | None = "supervised",
    faults: Sequence[Fault] = (),
    envelope: Envelope | None = None,
    supervisor: SupervisorConfig | None = None,
    noise: float = 0.0,
    quantization: float = 0.0,
    frequency: float | None = None,
    wall_clock: bool = False,
) -> Chain:
    """The chain of one run (its arguments already checked: :mod:`fesknee.simulation.run`).

    Parameters
    ----------
    controller : a controller, or a ready :class:`~fesknee.safety.supervisor.Supervisor` (kept, the
        controller faults injected inside it)
    subject : whose limits the envelope takes (the plant's: an external plant's are its ``stimulation``
        subject's); None: ``controller`` is used as given
    safety : ``"supervised"`` or ``"envelope"`` (:data:`fesknee.safety.chain.SAFETY_MODES`), or None
        for no chain
    faults : the injected faults (parsed and range-checked)
    envelope, supervisor : the envelope and the supervisor's configuration (default: the subject's
        envelope; the real-time supervisor, its deadline checked only on the wall clock or for an
        ``overrun``)
    noise, quantization : the simulated measurement's noise sd and quantisation step [rad]
    frequency : the run's one stimulation frequency [Hz]: the envelope holds the commands to it
        (None: the envelope's range)
    wall_clock : the chain of :func:`fesknee.lab.realtime.run_realtime`
    """
    faults = tuple(faults)
    if frequency is not None and subject is not None:
        envelope = (envelope or Envelope.from_plant(subject)).holding_frequency(frequency)
    sensor: NoisySensor | FaultySensor = NoisySensor(noise, quantization)
    has_sensor_faults = any(f.kind.startswith("sensor-") for f in faults)
    if has_sensor_faults:
        sensor = FaultySensor(faults, sensor)
    return Chain(
        controller=_controller(controller, subject, safety, envelope, supervisor, faults, wall_clock),
        sensor=sensor,
        link=DeviceLink(faults) if any(f.kind == "device-disconnect" for f in faults) else None,
        sample_faults=SensorFaults(faults) if has_sensor_faults and wall_clock else None,
        faults=faults,
        plain=_controller(controller, subject, safety, envelope, supervisor, (), wall_clock),
    )
