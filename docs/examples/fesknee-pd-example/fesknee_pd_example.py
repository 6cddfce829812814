"""A complete fesknee controller outside fesknee: PI-D on the knee angle, by pulse width.

Install this folder (``pip install -e docs/examples/fesknee-pd-example``) and every fesknee command
knows the controller ``example-pd``: its ``pyproject.toml`` declares it in the entry-point group
``fesknee.controllers``. The protocol it follows is described in ``docs/extending.md``.

The signed request ``v = kp e + ki integral(e) + kd de/dt``, with ``e = theta - theta_ref``
(positive: the knee is too flexed, extend it), picks the muscle by its sign: ``v > 0`` the
quadriceps, ``v < 0`` the hamstrings. ``|v|`` (clipped to 1) sets the charge per pulse between the
muscle's threshold and saturation charge, delivered as a pulse width at a fixed current.

Examples
--------
>>> import math
>>> from fesknee import Observation, load_subject
>>> c = design(load_subject("healthy"))
>>> obs = Observation(t=0.0, theta=math.radians(90), theta_ref=math.radians(45), period=0.01)
>>> (quad, ham), state, info = c.step(c.reset(obs), obs)
>>> quad.current, round(quad.pulse_width), ham.on, info["saturated"]
(50.0, 161, False, 0.0)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fesknee import Observation, Stim, Subject


@dataclass(frozen=True)
class PIDState:
    """The controller's explicit state: integral of the error [rad s] and the last angle [rad]."""

    integral: float
    last_theta: float


@dataclass(frozen=True)
class ExamplePD:
    """The designed controller: frozen, its gains and the model it was designed on."""

    name: str
    model: Subject
    kp: float  # recruitment per rad
    ki: float  # recruitment per (rad s)
    kd: float  # recruitment per (rad/s)
    current: float  # mA
    frequency: float  # Hz

    def reset(self, obs: Observation) -> PIDState:
        return PIDState(0.0, obs.theta)

    def step(self, state: PIDState, obs: Observation):
        if not (math.isfinite(obs.theta) and math.isfinite(obs.theta_ref)):
            # no valid sample or no reference: stimulate nothing, keep the state
            off = (Stim(), Stim())
            return off, state, {"u": 0.0, "alpha": 0.0, "saturated": 0.0, "solver_ok": 1.0, "solve_time_ms": 0.0}
        e = obs.theta - obs.theta_ref
        rate = (obs.theta - state.last_theta) / obs.period  # time only from the observation
        v = self.kp * e + self.ki * state.integral + self.kd * rate
        alpha = max(-1.0, min(1.0, v))
        saturated = abs(v) >= 1.0
        # anti-windup: integrate only while the request is not saturated
        integral = state.integral if saturated else state.integral + obs.period * e
        muscle = self.model.quadriceps if alpha > 0 else self.model.hamstrings
        stim = self._stim(abs(alpha), muscle)
        command = (stim, Stim()) if alpha > 0 else (Stim(), stim)
        info = {"u": v, "alpha": alpha, "saturated": float(saturated), "solver_ok": 1.0, "solve_time_ms": 0.0}
        return command, PIDState(integral, obs.theta), info

    def _stim(self, a: float, muscle) -> Stim:
        """Recruitment ``a`` in [0, 1] as a pulse width [us] at ``self.current`` [mA]; off below 1e-3."""
        if a < 1e-3:
            return Stim()
        charge = muscle.threshold_charge + a * (muscle.saturation_charge - muscle.threshold_charge)  # uC
        return Stim(self.current, 1e3 * charge / self.current, self.frequency)


def design(
    model: Subject, kp: float = 0.5, ki: float = 1.0, kd: float = 0.05, current: float = 50.0, frequency: float = 40.0
) -> ExamplePD:
    """The design function fesknee calls: ``design(model, **options)`` (options by keyword, checked by
    fesknee against this signature)."""
    for name, value in (("kp", kp), ("ki", ki), ("kd", kd)):
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"example-pd: {name} must be a finite number >= 0, got {value}")
    if not (0 < current <= 126 and 0 < frequency <= 100):
        raise ValueError(f"example-pd: current must be in (0, 126] mA and frequency in (0, 100] Hz")
    return ExamplePD("example-pd", model, kp, ki, kd, float(current), float(frequency))
