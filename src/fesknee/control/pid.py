"""PID with gravity feedforward and back-calculation anti-windup: the practical baseline.

Error e = θ - θ_d (positive: too flexed, extend). The signed request
v = v_ff + Kp e + Ki ∫e + Kd de/dt, saturated to [-1, 1], selects the muscle by its sign
(:mod:`fesknee.control.actuation`). v_ff is the recruitment that holds θ_d at rest on the
controller's model (:func:`~fesknee.control.feedforward.holding_request`; hamstrings when the
model needs a flexing torque). The derivative acts on the measurement through a first-order
filter (time constant ``tau_d``); the integrator is unwound at rate 1/``t_track`` while saturated.
The options and their defaults are :class:`PIDConfig` (chosen in ``docs/control-hosm.md``); the
scalar step is the batched step with N = 1.

Examples
--------
>>> from fesknee.model.params import load_subject
>>> c = design(load_subject("healthy"))
>>> c.config.kp, c.config.ki, c.config.kd
(0.1, 0.3, 0.05)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from ..model.params import Subject
from ._batch import holding_requests, signed_commands, single
from .actuation import Actuation
from .base import Command, Observation, ObservationBatch, array_to_commands
from .config import check_range, config_from_options, takes_options
from .design_cache import DesignCache

__all__ = ["PIDConfig", "PIDState", "PID", "design"]


@dataclass(frozen=True)
class PIDConfig:
    """Options of ``pid``.

    Attributes
    ----------
    kp, ki, kd : gains, in recruitment per rad, per rad s and per rad/s
    tau_d : time constant of the derivative's filter [s]
    t_track : back-calculation time constant of the anti-windup [s]
    feedforward : add the model's static holding request
    actuation : how alpha becomes stimulation
    """

    kp: float = 0.1
    ki: float = 0.3
    kd: float = 0.05
    tau_d: float = 0.03
    t_track: float = 0.2
    feedforward: bool = True
    actuation: Actuation = Actuation()

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd", "tau_d"):
            check_range(name, getattr(self, name), 0.0, 1e6)
        check_range("t_track", self.t_track, 0.0, 1e6, open_lo=True)
        if not isinstance(self.actuation, Actuation):
            raise ValueError(f"option actuation must be an Actuation, got {self.actuation!r}")


@dataclass(frozen=True)
class PIDState:
    """The state of N controllers, arrays of shape (N,) (N = 1 for the scalar step).

    Attributes
    ----------
    integral : ∫e [rad s]
    derivative : the filtered de/dt [rad/s]
    last_theta : previous measurement [rad]
    last_ref : previous reference [rad] (NaN at reset)
    holding : the model's holding request for ``last_ref`` [1]
    """

    integral: np.ndarray
    derivative: np.ndarray
    last_theta: np.ndarray
    last_ref: np.ndarray
    holding: np.ndarray


@dataclass(frozen=True, eq=False)
class PID:
    """A designed PID controller (frozen); see the module docstring."""

    name: str
    model: Subject
    config: PIDConfig
    cache: DesignCache = field(default_factory=DesignCache, repr=False, compare=False)
    """The pure cache of the feedforward's holding requests, by reference angle."""

    def reset(self, obs: Observation) -> PIDState:
        """State before the first sample."""
        return self.reset_batch(single(obs))

    def step(self, state: PIDState, obs: Observation) -> tuple[Command, PIDState, dict[str, float]]:
        """One sample: :meth:`step_batch` with N = 1."""
        cmds, state, info = self.step_batch(state, single(obs))
        return array_to_commands(cmds)[0], state, {k: float(v[0]) for k, v in info.items()}

    def reset_batch(self, obs: ObservationBatch) -> PIDState:
        """State of N controllers before the first sample."""
        th = np.asarray(obs.theta, dtype=float)
        z, nan = np.zeros_like(th), np.full_like(th, np.nan)
        return PIDState(z, z, th.copy(), nan, nan)

    def step_batch(
        self, state: PIDState, obs: ObservationBatch
    ) -> tuple[npt.NDArray[np.float64], PIDState, dict[str, npt.NDArray[np.float64]]]:
        """One sample of N controllers: commands (N, 2, 3), next state, info of (N,) arrays."""
        cfg = self.config
        ts = float(obs.period)
        th = np.asarray(obs.theta, dtype=float)
        ref = np.asarray(obs.theta_ref, dtype=float)
        e = th - ref
        a = ts / (cfg.tau_d + ts)
        d = (1 - a) * state.derivative + a * (th - state.last_theta) / ts
        if cfg.feedforward:
            holding = holding_requests(
                ref, self.model, cfg.actuation.frequency, state.last_ref, state.holding, self.cache
            )
            v_ff = holding
        else:
            holding, v_ff = state.holding, np.zeros_like(th)
        v = v_ff + cfg.kp * e + cfg.ki * state.integral + cfg.kd * d
        v_sat = np.where(np.isfinite(v), np.clip(v, -1.0, 1.0), 0.0)
        if cfg.ki > 0:
            integral = state.integral + ts * (e + (v_sat - v) / (cfg.ki * cfg.t_track))
        else:
            integral = state.integral + ts * e
        info = {
            "u": v,
            "alpha": v_sat,
            "saturated": (np.abs(v) >= 1.0).astype(float),
            "solver_ok": np.ones_like(th),
            "solve_time_ms": np.zeros_like(th),
            "feedforward": v_ff,
        }
        cmds = signed_commands(v_sat, self.model, cfg.actuation)
        return cmds, PIDState(integral, d, th.copy(), ref.copy(), holding), info


@takes_options(PIDConfig)
def design(model: Subject, **options: Any) -> PID:
    """A PID on the controller's ``model``; ``options`` are the fields of :class:`PIDConfig`."""
    return PID("pid", model, config_from_options("pid", PIDConfig, options))
