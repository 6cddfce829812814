"""PID with gravity feedforward and back-calculation anti-windup: the practical baseline.

Error e = θ - θ_d (positive: too flexed, extend). The signed request
v = v_ff + Kp e + Ki ∫e + Kd de/dt, saturated to [-1, 1], selects the muscle by
its sign (:mod:`fesknee.control.actuation`). Default gains were chosen on
``extension-45`` (healthy) from a grid over kp in {0.05, 0.1, 0.2},
kd in {0.03, 0.05, 0.08}, ki in {0.3, 0.6}: larger kp destabilises the lightly
damped knee behind the muscle's force lag. The feedforward v_ff is the
recruitment that holds θ_d at rest on the controller's model (reduced model
equilibrium; hamstrings when the model needs a flexing torque). The derivative
acts on the measurement through a first-order filter (time constant ``tau_d``);
the integrator is unwound at rate 1/``t_track`` while saturated.

Examples
--------
>>> from fesknee.model.params import load_subject
>>> c = design(load_subject("healthy"))
>>> c.kp, c.ki, c.kd
(0.1, 0.3, 0.05)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.params import Subject
from .actuation import Actuation, signed_to_command
from .base import Observation
from .feedforward import holding_request


@dataclass(frozen=True)
class PIDState:
    """Integral [rad s], filtered derivative [rad/s], last measurement [rad]."""

    integral: float
    derivative: float
    last_theta: float


@dataclass(frozen=True)
class PID:
    """A designed PID controller (frozen); see the module docstring."""

    name: str
    model: Subject
    kp: float
    ki: float
    kd: float
    tau_d: float
    t_track: float
    feedforward: bool
    actuation: Actuation

    def reset(self, obs: Observation) -> PIDState:
        return PIDState(0.0, 0.0, obs.theta)

    def step(self, state: PIDState, obs: Observation):
        e = obs.theta - obs.theta_ref
        a = obs.period / (self.tau_d + obs.period)
        d = (1 - a) * state.derivative + a * (obs.theta - state.last_theta) / obs.period
        v_ff = holding_request(obs.theta_ref, self.model, self.actuation.frequency) if self.feedforward else 0.0
        v = v_ff + self.kp * e + self.ki * state.integral + self.kd * d
        v_sat = float(np.clip(v, -1.0, 1.0)) if np.isfinite(v) else 0.0
        integral = state.integral + obs.period * (e + (v_sat - v) / (self.ki * self.t_track) if self.ki > 0 else e)
        cmd = signed_to_command(v_sat, self.model, self.actuation)
        return (
            cmd,
            PIDState(integral, d, obs.theta),
            {
                "u": float(v),
                "alpha": v_sat,
                "saturated": float(abs(v) >= 1.0),
                "solver_ok": 1.0,
                "solve_time_ms": 0.0,
                "feedforward": v_ff,
            },
        )


def design(
    model: Subject,
    kp: float = 0.1,
    ki: float = 0.3,
    kd: float = 0.05,
    tau_d: float = 0.03,
    t_track: float = 0.2,
    feedforward: bool = True,
    actuation: Actuation = Actuation(),
) -> PID:
    """A PID on the controller's ``model``; gains in recruitment per rad, rad s, rad/s."""
    return PID("pid", model, kp, ki, kd, tau_d, t_track, feedforward, actuation)
