"""Pole placement with both muscles (``pp``): the holding muscle's law, its antagonist for negative requests.

Model: the two-muscle reduced model linearised at rest at the reference
(:func:`~fesknee.control.estimator.linear_model_two`) on (F_q, F_h, θ, ω), discretised at the
observation's period; a steady-state Kalman filter of (F_q, F_h, θ, ω, d) fed by the angle,
predicting with both applied recruitments (the two forces act on the angle through their difference
of torques, and tell themselves apart only by their lags: placing five observer poles needed gains of
1e15, the filter trades them off). The target (x_s, α_s) at θ_d with d̂ is held by one muscle m
(:func:`~fesknee.control.estimator.two_muscle_targets`), and m's law is the one of ``pp-q``::

    u_m = α_s,m - K_m (x̂ - x_s),   eig(A_m - B_m K_m) = exp(poles · Ts)   (control.place)

on m's subsystem (F_m, θ, ω) (the other force, uncontrolled by u_m, decays at its own rate
and is left out of the law). A negative request asks for the antagonist o: α_o = -u_m ρ, ρ the
ratio of the two muscles' static torque per recruitment at θ_op, so that the law's torque is kept.
One muscle is stimulated at a time by construction. Poles, results: ``docs/control-mpc-pp.md``.

>>> import numpy as np
>>> from fesknee.model.params import load_subject
>>> from fesknee.control.base import Observation
>>> c = design(load_subject("healthy"))
>>> obs = Observation(t=0.0, theta=np.radians(90), theta_ref=np.radians(130), period=0.01)
>>> (q, h), state, info = c.step(c.reset(obs), obs)
>>> q.on, h.on, info["alpha"] < 0
(False, True, True)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar

import control
import numpy as np

from ..model.params import Subject
from ..model.reduced import SV_MODES
from ..model.stimulation import OFF, Stim
from .actuation import MIN_ALPHA, Actuation, for_subject, pair_to_command
from .base import Observation, ObservationBatch, reset_each, stack_commands, stack_info
from .config import config_from_options, takes_options
from .design_cache import DesignCache
from .estimator import (
    KalmanNoise,
    TwoMuscleLinearModel,
    holdable_range_two,
    kalman_gain,
    linear_model_two,
    two_muscle_targets,
)
from .pp import check_poles

__all__ = ["TwoMusclePP", "TwoMusclePPConfig", "TwoMusclePPGains", "TwoMusclePPState", "design"]


@dataclass(frozen=True)
class TwoMusclePPConfig:
    """Options of the two-muscle ``pp`` (the defaults are written here only). Poles [1/s].

    Attributes
    ----------
    poles : closed-loop poles of the holding muscle's (F_m, θ, ω), continuous time; z = exp(s Ts)
    kalman : noise levels of the observer, a steady-state Kalman filter (``force_sd`` on each force)
    sv : reduced model form, one of :data:`fesknee.model.reduced.SV_MODES`
    actuation : how α becomes stimulation (both muscles); its frequency is the reduced model's;
        the fixed current None (default): the subject's full-recruitment current at 500 us
    """

    poles: tuple[complex | float, ...] = (-4.5 + 4.6j, -4.5 - 4.6j, -20.0)
    kalman: KalmanNoise = KalmanNoise(disturbance_sd=0.1)
    sv: str = "resolved"
    actuation: Actuation = Actuation(mode="pulse_width", current=None)

    def __post_init__(self) -> None:
        object.__setattr__(self, "poles", check_poles("poles", self.poles, 3))
        if not isinstance(self.kalman, KalmanNoise):
            raise ValueError(f"kalman must be a KalmanNoise, got {self.kalman!r}")
        if self.sv not in SV_MODES:
            raise ValueError(f"sv must be one of {SV_MODES}, got {self.sv!r}")
        if not isinstance(self.actuation, Actuation):
            raise ValueError(f"actuation must be an Actuation, got {self.actuation!r}")


@dataclass(frozen=True, eq=False)
class TwoMusclePPGains:
    """The design at one (operating angle, period): pure data; index m = 0 quadriceps, 1 hamstrings holding.

    Attributes
    ----------
    lin : the linear model
    K : (2, 4) state feedback of each mode on (F_q, F_h, θ, ω) (0 on the other muscle's force)
    M : observer gain (5,) of the current-estimator form
    law : (2, 7) u_m = law[m] @ (F̂_q, F̂_h, θ̂, ω̂, d̂, θ_d, 1)
    feedforward : (2, 7) α_s,m = feedforward[m] @ (same)
    rho : (2,) antagonist recruitment per unit of negative request, by mode (0: no antagonist)
    Pm : next prediction x̂(k+1|k) = Pm @ (F̂_q, F̂_h, θ̂, ω̂, d̂, α_q, α_h, 1)
    available : whether each muscle acts at the operating angle
        (:meth:`~fesknee.control.estimator.TwoMuscleLinearModel.available`)
    """

    lin: TwoMuscleLinearModel
    K: np.ndarray
    M: np.ndarray
    law: np.ndarray
    feedforward: np.ndarray
    rho: np.ndarray
    Pm: np.ndarray
    available: tuple[bool, bool] = (True, True)

    def mode(self, p: np.ndarray) -> int:
        """The holding muscle for p: 0 where the quadriceps' target recruitment is >= 0, else 1;
        never a muscle that does not act at the operating angle."""
        if not self.available[1]:
            return 0
        if not self.available[0]:
            return 1
        return 0 if float(self.feedforward[0] @ p) >= 0.0 else 1


@dataclass(frozen=True)
class TwoMusclePPState:
    """The observer's prediction x̂(k|k-1) = (F_q, F_h, θ, ω, d) and the operating angle in use [rad]."""

    estimate: tuple[float, float, float, float, float]
    theta_op: float


@dataclass(frozen=True, eq=False)
class TwoMusclePP:
    """The two-muscle pole-placement design (see the module docstring). Build it with :func:`design`.

    Attributes
    ----------
    model : the controller's model of the subject
    config : the options
    holdable : angles [rad] the muscles can hold, one at a time; operating angles are clipped to it
    cache : the pure cache of per-(angle, period) gains
    """

    name: ClassVar[str] = "pp"
    model: Subject
    config: TwoMusclePPConfig
    holdable: tuple[float, float]
    cache: DesignCache = field(default_factory=DesignCache, repr=False, compare=False)

    def gains(self, theta_op: float, period: float) -> TwoMusclePPGains:
        """The memoised design at the operating angle ``theta_op`` [rad] and ``period`` [s]."""
        return self.cache.get((float(theta_op), float(period)), self._build)

    def _build(self, key: tuple[float, float]) -> TwoMusclePPGains:
        theta_op, period = key
        cfg = self.config
        lin = linear_model_two(self.model, theta_op, period, cfg.actuation.frequency, cfg.sv)
        targets = two_muscle_targets(lin)
        z = np.exp(np.asarray(cfg.poles, dtype=complex) * period)
        K, law, ff, rho = np.zeros((2, 4)), np.zeros((2, 7)), np.zeros((2, 7)), np.zeros(2)
        static, available = lin.static_gains(), targets.available
        for m in (0, 1):
            if not available[m]:
                continue
            sub = [m, 2, 3]
            K[m, sub] = np.asarray(control.place(lin.A[np.ix_(sub, sub)], lin.B[sub, m][:, None], z)).ravel()
            xs = np.zeros((4, 7))  # x_s over p = (F_q, F_h, θ, ω, d, θ_d, 1)
            xs[:, 4:] = targets.x[m]
            ff[m, 4:] = targets.alpha[m, m]
            law[m] = ff[m] + K[m] @ xs
            law[m, :4] -= K[m]
            rho[m] = abs(static[m] / static[1 - m]) if available[1 - m] else 0.0  # no antagonist where it cannot act
        M = kalman_gain(lin, cfg.kalman)
        Pm = np.zeros((4, 8))
        Pm[:, :4], Pm[:, 4], Pm[:, 5:7] = lin.A, lin.E, lin.B
        Pm[:, 7] = lin.x_op - lin.A @ lin.x_op - lin.B @ lin.alpha_op
        return TwoMusclePPGains(lin, _ro(K), _ro(M), _ro(law), _ro(ff), _ro(rho), _ro(Pm), available)

    def operating_point(self, theta_ref: float) -> float:
        """The linearisation angle [rad] for ``theta_ref``: clipped to the holdable range (NaN: the upper end)."""
        lo, hi = self.holdable
        return hi if not math.isfinite(theta_ref) else lo if theta_ref < lo else hi if theta_ref > hi else theta_ref

    def reset(self, obs: Observation) -> TwoMusclePPState:
        """At rest at the measured angle, no disturbance."""
        theta = float(obs.theta) if math.isfinite(obs.theta) else self.holdable[1]
        return TwoMusclePPState((0.0, 0.0, theta, 0.0, 0.0), self.operating_point(obs.theta_ref))

    def step(
        self, state: TwoMusclePPState, obs: Observation
    ) -> tuple[tuple[Stim, Stim], TwoMusclePPState, dict[str, float]]:
        """One sample: correct the estimate, the holding muscle's law (or its antagonist), predict."""
        ref = float(obs.theta_ref)
        has_ref = math.isfinite(ref)
        theta_op = self.operating_point(ref) if has_ref else state.theta_op
        g = self.gains(theta_op, obs.period)
        est = np.array(state.estimate)
        innov = obs.theta - est[2] if math.isfinite(obs.theta) else 0.0
        p = np.empty(7)
        p[:5] = est + g.M * innov
        p[5], p[6] = (ref if has_ref else 0.0), 1.0
        req = [0.0, 0.0]
        ff = 0.0
        if has_ref:
            m = g.mode(p)
            v = float(g.law[m] @ p)
            ff = float(g.feedforward[m] @ p)
            if v >= 0.0:
                req[m] = v
            else:
                req[1 - m] = -v * float(g.rho[m])
        aq, ah = _clip(req[0]), _clip(req[1])
        command = pair_to_command(aq, ah, self.model, self.config.actuation) if has_ref else (OFF, OFF)
        x = g.Pm @ np.array([*p[:5], aq, ah, 1.0])
        new = TwoMusclePPState((float(x[0]), float(x[1]), float(x[2]), float(x[3]), float(p[4])), theta_op)
        info = {
            "alpha": aq - ah,
            "u": req[0] - req[1],
            "saturated": 1.0 if max(req) > 1.0 else 0.0,
            "solver_ok": 1.0,
            "solve_time_ms": 0.0,
            "disturbance_Nm": float(p[4]),
            "feedforward": ff,
        }
        return command, new, info

    def reset_batch(
        self,
        obs: ObservationBatch,
        state: tuple[TwoMusclePPState, ...] | None = None,
        where: np.ndarray | None = None,
    ) -> tuple[TwoMusclePPState, ...]:
        """:meth:`reset` of N plants (a tuple of N states); with ``state`` and ``where``, only the runs ``where``."""
        return reset_each(self, obs, state, where)

    def step_batch(
        self, state: tuple[TwoMusclePPState, ...], obs: ObservationBatch
    ) -> tuple[np.ndarray, tuple[TwoMusclePPState, ...], dict[str, Any]]:
        """:meth:`step` of N plants, the scalar step in a loop."""
        out = [self.step(state[i], obs.item(i)) for i in range(obs.n)]
        return stack_commands([o[0] for o in out]), tuple(o[1] for o in out), stack_info([o[2] for o in out])


def _clip(u: float) -> float:
    a = 0.0 if not u > 0.0 else 1.0 if u > 1.0 else u
    return a if a >= MIN_ALPHA else 0.0


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=float)
    a.flags.writeable = False
    return a


@takes_options(TwoMusclePPConfig)
def design(model: Subject, **options: Any) -> TwoMusclePP:
    """The two-muscle ``pp`` on the controller's ``model``; ``options`` are the fields of :class:`TwoMusclePPConfig`."""
    cfg = config_from_options("pp", TwoMusclePPConfig, options)
    cfg = replace(cfg, actuation=for_subject(cfg.actuation, model))
    c = TwoMusclePP(model, cfg, holdable_range_two(model, cfg.actuation.frequency))
    c.gains(c.operating_point(math.radians(45.0)), 0.01)  # fail early on a bad pole set
    return c
