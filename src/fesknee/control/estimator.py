"""Angle-only state estimation on the linearised reduced model, with a disturbance state.

The reduced model (Eq. 29, our convention, :mod:`fesknee.model.reduced`) is
linearised at rest at an operating angle (Eq. 30, CasADi Jacobians) and
discretised by a zero-order hold at the observation's period, on the states
(F, θ, ω) -- at rest the stiffness K acts on none of them, so it is dropped --
plus an input-disturbance torque d [N m] through the ``tau_ext`` column, held
constant by the model (offset-free tracking: Muske & Badgwell 2002). Current-
estimator form, with a steady-state Kalman gain (:func:`kalman_gain`, MPC) or
a placed observer gain (:func:`observer_gain`, pole placement)::

    x̂(k|k)   = x̂(k|k-1) + M (θ_k - C x̂(k|k-1))                (correct)
    x̂(k+1|k) = x_op + A (x̂(k|k) - x_op) + B (α_k - α_op) + E d̂  (predict)

Estimates are absolute (N, rad, rad/s, N m): a new linearisation needs no change of coordinates.
:mod:`fesknee.control.design_cache` is the controllers' bounded cache of designs. See ``docs/control-mpc-pp.md``.

Examples
--------
>>> import numpy as np
>>> from fesknee.model.params import load_subject
>>> lin = linear_model(load_subject("healthy"), np.radians(45), period=0.01)
>>> lin.A.shape, round(lin.alpha_op, 3)
((3, 3), 0.184)
>>> M = kalman_gain(lin)
>>> bool(np.all(np.abs(estimator_poles(lin, M)) < 1))
True
>>> x, d, innovation = correct(lin, M, initial_estimate(lin, np.radians(50)), np.radians(50))
>>> round(float(np.degrees(x[1])), 1)
50.0
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from scipy.optimize import brentq

from ..model.params import Subject
from ..model.reduced import reduced_equilibrium, reduced_jacobians
from ..model.stimulation import DEFAULT_FREQUENCY_HZ
from .base import DEFAULT_PERIOD_S

__all__ = [
    "STATES",
    "LinearModel",
    "linear_model",
    "holdable_range",
    "operating_angle",
    "augmented",
    "KalmanNoise",
    "kalman_gain",
    "observer_gain",
    "estimator_poles",
    "EstimatorState",
    "initial_estimate",
    "correct",
    "predict",
]

STATES = ("F", "theta", "omega", "d")
"""Names of the estimated states: quadriceps force [N], angle [rad], rate [rad/s], disturbance torque [N m]."""

_KEEP = (1, 2, 3)
"""Indices of (F, θ, ω) in the reduced model's state (K, F, θ, ω)."""


@dataclass(frozen=True, eq=False)
class LinearModel:
    """The reduced model linearised at rest at ``theta_op`` and discretised (ZOH), on (F, θ, ω).

    Attributes
    ----------
    theta_op : operating angle [rad]
    alpha_op : recruitment holding ``theta_op`` [-]
    x_op : operating state (F, θ, ω) [N, rad, rad/s]
    A, B, E : discrete-time matrices: state (3x3), recruitment (3,), external torque (3,)
    Ac, Bc, Ec : the continuous-time ones
    C : output row (3,): the angle
    period : sampling period [s]
    """

    theta_op: float
    alpha_op: float
    x_op: np.ndarray
    A: np.ndarray
    B: np.ndarray
    E: np.ndarray
    Ac: np.ndarray
    Bc: np.ndarray
    Ec: np.ndarray
    C: np.ndarray
    period: float


def linear_model(
    model: Subject,
    theta_op: float,
    period: float = DEFAULT_PERIOD_S,
    frequency: float = DEFAULT_FREQUENCY_HZ,
    sv: str = "resolved",
) -> LinearModel:
    """Linearise the reduced model at rest at ``theta_op`` [rad] and discretise it (zero-order hold).

    The Jacobians come from CasADi's automatic differentiation
    (:func:`~fesknee.model.reduced.reduced_jacobians`).
    """
    if not (math.isfinite(period) and period > 0):
        raise ValueError(f"period must be a finite number > 0 s, got {period}")
    x_eq, alpha = reduced_equilibrium(theta_op, model, frequency)
    A4, B4 = reduced_jacobians(x_eq, [alpha, 0.0], model, frequency, sv)
    idx = np.array(_KEEP)
    Ac, Bc = A4[np.ix_(idx, idx)], B4[idx, :]
    n = len(idx)
    # ZOH of [x; u]: expm of the block matrix.
    Mx = np.zeros((n + 2, n + 2))
    Mx[:n, :n], Mx[:n, n:] = Ac * period, Bc * period
    Phi = sla.expm(Mx)
    return LinearModel(
        float(theta_op),
        float(alpha),
        x_eq[idx].copy(),
        Phi[:n, :n],
        Phi[:n, n].copy(),
        Phi[:n, n + 1].copy(),
        Ac,
        Bc[:, 0].copy(),
        Bc[:, 1].copy(),
        np.array([0.0, 1.0, 0.0]),
        float(period),
    )


def holdable_range(model: Subject, frequency: float = DEFAULT_FREQUENCY_HZ) -> tuple[float, float]:
    """Angles [rad] the quadriceps alone can hold at rest: alpha_eq in [0, 1].

    The upper end is the reduced model's passive rest angle (alpha_eq = 0); the
    lower end the angle needing full recruitment, or -10 deg if none within range.
    """

    def a(th: float) -> float:
        return float(reduced_equilibrium(th, model, frequency)[1])

    hi = brentq(a, np.radians(-10), np.radians(150))
    lo = brentq(lambda th: a(th) - 1.0, np.radians(-10), hi) if a(np.radians(-10)) > 1.0 else np.radians(-10)
    return float(lo), float(hi)


def operating_angle(theta_ref: float, holdable: tuple[float, float]) -> float:
    """The linearisation angle for a reference: the reference, clipped to the holdable range.

    A reference the quadriceps cannot hold (flexed past the passive rest angle,
    for instance the 90 deg rest reference) is linearised at the nearest
    holdable equilibrium (the passive rest, alpha = 0), where the linear model
    is still physical (no negative force). No reference (NaN) gives the passive
    rest as well.
    """
    if not np.isfinite(theta_ref):
        return float(holdable[1])
    return float(np.clip(theta_ref, *holdable))


def augmented(lin: LinearModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C) of the model with the disturbance state: x = (F, θ, ω, d), d constant."""
    Aa = np.zeros((4, 4))
    Aa[:3, :3], Aa[:3, 3], Aa[3, 3] = lin.A, lin.E, 1.0
    Ba = np.append(lin.B, 0.0)
    Ca = np.append(lin.C, 0.0)
    return Aa, Ba, Ca


@dataclass(frozen=True)
class KalmanNoise:
    """Noise levels of the steady-state Kalman filter (per sample), the defaults written once.

    Attributes
    ----------
    force_sd : process noise on the force [N] (fusion ripple, recruitment error)
    omega_sd : process noise on the rate [rad/s] (torque errors)
    disturbance_sd : random-walk step of the disturbance torque [N m]
    angle_sd : measurement noise of the angle [rad] (0.1 deg, a goniometer)
    """

    force_sd: float = 2.0
    omega_sd: float = 0.02
    disturbance_sd: float = 0.05
    angle_sd: float = float(np.radians(0.1))

    def __post_init__(self) -> None:
        for name in ("force_sd", "omega_sd", "disturbance_sd", "angle_sd"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"KalmanNoise.{name} must be a finite number > 0, got {v!r}")


def kalman_gain(lin: LinearModel, noise: KalmanNoise = KalmanNoise()) -> np.ndarray:
    """Steady-state Kalman filter gain M (4,) of the current-estimator form.

    With the default :class:`KalmanNoise` the disturbance estimate settles in
    about 0.3 s on the healthy subject while 0.1 deg of angle noise is not
    amplified much.
    """
    Aa, _, Ca = augmented(lin)
    Q = np.diag([noise.force_sd**2, 1e-10, noise.omega_sd**2, noise.disturbance_sd**2])
    R = np.array([[noise.angle_sd**2]])
    P = sla.solve_discrete_are(Aa.T, Ca[:, None], Q, R)
    return np.asarray((P @ Ca) / (Ca @ P @ Ca + R[0, 0]), dtype=float)


def observer_gain(lin: LinearModel, poles: Sequence[complex] | np.ndarray, disturbance: bool = True) -> np.ndarray:
    """Current-estimator gain M placing the estimation-error poles (continuous, 1/s) by pole placement.

    The discrete poles are z = exp(s Ts). The predictor gain L = A M is placed on
    the dual system (``control.place(A.T, C.T, z).T``), so that
    eig(A - L C) = z. With ``disturbance=False`` the observer has the three
    states (F, θ, ω) only and M has a zero disturbance entry.
    """
    s = np.asarray(poles, dtype=complex)
    Aa, _, Ca = augmented(lin)
    n = 4 if disturbance else 3
    if len(s) != n:
        raise ValueError(
            f"observer_poles needs {n} poles (F, theta, omega{', d' if disturbance else ''}), got {len(s)}"
        )
    A, C = Aa[:n, :n], Ca[None, :n]
    z = np.exp(s * lin.period)
    import control  # seconds to import (scipy.signal, matplotlib): only for a design that places poles

    L = np.asarray(control.place(A.T, C.T, z)).T.ravel()
    M = np.linalg.solve(A, L)
    return M if disturbance else np.append(M, 0.0)


def estimator_poles(lin: LinearModel, M: np.ndarray) -> np.ndarray:
    """Discrete eigenvalues of the estimation error, eig(A - A M C)."""
    Aa, _, Ca = augmented(lin)
    return np.linalg.eigvals(Aa - Aa @ np.outer(M, Ca))


@dataclass(frozen=True)
class EstimatorState:
    """The predicted estimate x̂(k|k-1): x = (F, θ, ω) [N, rad, rad/s] and d [N m]."""

    x: tuple[float, float, float]
    d: float


def initial_estimate(lin: LinearModel, theta: float) -> EstimatorState:
    """At rest at the measured angle, muscle relaxed, no disturbance."""
    return EstimatorState((0.0, float(theta), 0.0), 0.0)


def correct(lin: LinearModel, M: np.ndarray, st: EstimatorState, theta: float) -> tuple[np.ndarray, float, float]:
    """Measurement update: (x̂(k|k) (3,), d̂(k|k), innovation [rad]).

    A missing (non-finite) measurement gives no correction (innovation 0).
    """
    xa = np.array([*st.x, st.d])
    innovation = float(theta - xa[1]) if np.isfinite(theta) else 0.0
    xa = xa + M * innovation
    return xa[:3], float(xa[3]), innovation


def predict(lin: LinearModel, x: np.ndarray, d: float, alpha: float) -> EstimatorState:
    """Time update with the applied recruitment ``alpha``: x̂(k+1|k)."""
    xn = lin.x_op + lin.A @ (np.asarray(x) - lin.x_op) + lin.B * (alpha - lin.alpha_op) + lin.E * d
    x1, x2, x3 = (float(v) for v in xn)
    return EstimatorState((x1, x2, x3), float(d))
