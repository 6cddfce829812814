"""The closed-loop simulator: it alone owns time.

Every ``period`` (Ts = 0.01 s by default) the knee angle is measured (optional
seeded Gaussian noise and quantisation), the controller steps, the envelope
makes its command safe, and the plant -- the full model with its pulse trains --
is integrated to the next sample with the stimulation held (zero-order hold).
The plant's parameters and the controller's model are separate inputs: the
controller was designed on its own model (see
:func:`fesknee.control.registry.make_controller`), the plant is ``plant``.

``faults`` injects the faults of :mod:`fesknee.safety.faults` (sensor faults into
the measurement, controller faults into the controller -- inside a
:class:`~fesknee.safety.supervisor.Supervisor` when the controller is one -- and
a device disconnect between the envelope and the plant). A controller may log
events by returning ``info["events"]``, a tuple of strings.

Examples
--------
>>> from fesknee.model.params import load_subject
>>> from fesknee.control.registry import make_controller
>>> s = load_subject("healthy")
>>> ctrl = make_controller("pid", s)
>>> run = simulate_closed_loop(s, ctrl, lambda t: 1.2, duration=1.0)
>>> len(run.result.time)
101
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..control.base import Observation
from ..model.knee import param_vector
from ..model.params import Subject
from ..model.stimulation import OFF, recruitment
from ..safety.envelope import Envelope
from ..safety.faults import DEVICE_WATCHDOG_S, FaultyController, SensorFaults, as_faults, device_connected
from ..safety.supervisor import Supervisor
from .plant import advance, initial_state
from .result import SimulationResult

CONTROLLER_FAULTS = ("controller-exception", "solver-failure", "overrun")


@dataclass(frozen=True)
class ClosedLoopRun:
    """A closed-loop run: the signals, the controller's logged values and the envelope's events."""

    result: SimulationResult
    info: dict[str, np.ndarray]
    events: list[tuple[float, str]] = field(default_factory=list)

    @property
    def envelope_clamps(self) -> dict[str, int]:
        """Number of interventions of the envelope, by kind."""
        return dict(Counter(e for _, e in self.events))


def simulate_closed_loop(
    plant: Subject,
    controller,
    reference: Callable[[float], float],
    duration: float,
    theta0_deg: float = 90.0,
    period: float = 0.01,
    torque: Callable[[float], float] | None = None,
    envelope: Envelope | None = None,
    noise_deg: float = 0.0,
    quantization_deg: float = 0.0,
    seed: int = 0,
    method: str = "rk4",
    faults=(),
) -> ClosedLoopRun:
    """Run ``controller`` on the ``plant`` to track ``reference`` (t -> rad) for ``duration`` s.

    Parameters
    ----------
    plant : the plant's parameters (may differ from the controller's model)
    controller : anything following :class:`fesknee.control.base.Controller`
    reference : t [s] -> reference angle [rad]
    duration : [s], > 0
    theta0_deg : initial knee angle, at rest [deg]
    period : sampling period Ts [s]
    torque : external torque t -> N m, held over each period
    envelope : the stimulation envelope (default: the plant subject's and RehaStim2's limits)
    noise_deg, quantization_deg : measurement noise sd and quantisation step [deg]
    seed : seed of the measurement noise
    faults : :class:`fesknee.safety.faults.Fault` objects or ``KIND@T[:DURATION]`` strings to inject
    """
    if not duration > 0:
        raise ValueError(f"duration must be > 0 s, got {duration}")
    envelope = envelope or Envelope.from_subject(plant)
    rng = np.random.default_rng(seed)
    n = int(round(duration / period))
    times = np.arange(n + 1) * period
    p = param_vector(plant)
    muscles = (plant.quadriceps, plant.hamstrings)
    state = initial_state(np.radians(theta0_deg))
    xs, stim, alpha = np.empty((n + 1, 6)), np.zeros((n + 1, 2, 3)), np.zeros((n + 1, 2))
    ref, tau = np.empty(n + 1), np.zeros(n + 1)
    info: dict[str, list] = {}
    events: list[tuple[float, str]] = []
    ctrl_state = None
    faults = as_faults(faults)
    sensor = SensorFaults(faults, seed) if faults else None
    if any(f.kind in CONTROLLER_FAULTS for f in faults):
        if isinstance(controller, Supervisor):
            controller = dataclasses.replace(controller, controller=FaultyController(controller.controller, faults))
        else:
            controller = FaultyController(controller, faults)
    lost_at, delivered = None, (OFF, OFF)
    for k in range(n + 1):
        t = times[k]
        theta = state.x[4]
        meas = theta + (np.radians(noise_deg) * rng.standard_normal() if noise_deg > 0 else 0.0)
        if quantization_deg > 0:
            q = np.radians(quantization_deg)
            meas = q * np.round(meas / q)
        r = float(reference(t))
        if sensor is None:
            obs = Observation(t=float(t), theta=float(meas), theta_ref=r, theta_ref_rate=0.0, period=period)
        else:
            obs = sensor.measure(float(t), float(meas), theta_ref=r, theta_ref_rate=0.0, period=period)
        if ctrl_state is None:
            ctrl_state = controller.reset(obs)
        raw, ctrl_state, values = controller.step(ctrl_state, obs)
        if "events" in values:
            values = dict(values)
            events += [(float(t), str(e)) for e in values.pop("events")]
        cmd, ev = envelope.apply(raw)
        events += [(float(t), e) for e in ev]
        if faults:
            if lost_at is None and not device_connected(faults, t):
                lost_at = float(t)
                events.append((float(t), "device:disconnect"))
            if lost_at is not None:  # the link is gone: the device holds, then its watchdog stops it
                held = not device_connected(faults, t) and t - lost_at < DEVICE_WATCHDOG_S - 1e-9
                cmd = delivered if held else (OFF, OFF)
            delivered = cmd
        for key in [*info, *(key for key in values if key not in info)]:
            info.setdefault(key, [np.nan] * k).append(values.get(key, np.nan))
        tq = torque(t) if torque is not None else 0.0
        xs[k], ref[k], tau[k] = state.x, r, tq
        stim[k] = [[c.current, c.pulse_width, c.frequency] for c in cmd]
        if k < n:
            state = advance(state, cmd, times[k + 1], plant, tau_ext=tq, method=method, p=p)
    for i, m in enumerate(muscles):
        on = (stim[:, i, 0] > 0) & (stim[:, i, 1] > 0) & (stim[:, i, 2] > 0)
        alpha[:, i] = np.where(on, recruitment(stim[:, i, 0], stim[:, i, 1], m), 0.0)
    info_arr = {k: np.asarray(v, dtype=float) for k, v in info.items()}
    extra = {k: v for k, v in info_arr.items() if k == "s"}
    return ClosedLoopRun(SimulationResult(times, xs, stim, alpha, ref, tau, extra), info_arr, events)
