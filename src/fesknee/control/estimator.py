"""State estimation from the knee angle alone, with an offset (disturbance) state.

The chapter's MPC "only uses the knee angle as feedback"; its controllers still
need the muscle force and the angular velocity. This module estimates them on
the **discretised linearisation of the reduced model** (Eq. 29-30 in our
convention, :mod:`fesknee.model.reduced`) at rest at an operating angle, and
adds one **input-disturbance state** d: an unknown external torque [N m] acting
through the ``tau_ext`` column of the model, held constant by the model (a
random walk for the filter). Any mismatch between the controller's model and
the plant -- mass, centre of mass, inertia, passive terms, recruitment, force
ripple, the relaxation of an unstimulated muscle -- shows up at steady state as
a constant torque error; the filter attributes it to d and a controller that
aims at the steady state *including* d (the target calculation of
:mod:`fesknee.control.mpc`, the feedforward of :mod:`fesknee.control.pp`)
reaches the reference with **zero steady-state error** (offset-free tracking:
one disturbance per measured output, Muske & Badgwell 2002, Pannocchia &
Rawlings 2003). The augmented model is observable for every operating angle
(the DC gain from the torque to the angle is not zero).

States. At rest (ω = 0) the linearised stiffness K does not act on F, θ or ω
(it enters dF/dt only through K ω), so K is neither observable from the angle
nor needed to predict it: the estimator and the controllers work on the three
states ``(F, theta, omega)``, plus ``d``. The estimate is kept in absolute
units (N, rad, rad/s, N m), so that changing the linearisation (the MPC
re-linearises when the reference changes) needs no change of coordinates.

Two gains are provided: :func:`kalman_gain` (steady-state Kalman filter, used
by the MPC) and :func:`observer_gain` (pole placement on the dual, used by the
pole-placement controller). Both are used in the *current-estimator* form::

    x̂(k|k)   = x̂(k|k-1) + M (θ_k - C x̂(k|k-1))                (correct)
    x̂(k+1|k) = x_op + A (x̂(k|k) - x_op) + B (α_k - α_op) + E d̂  (predict)

The estimator's state is an explicit, immutable :class:`EstimatorState`,
carried inside the controller's state.

Examples
--------
>>> import numpy as np
>>> from fesknee.model.params import load_subject
>>> lin = linear_model(load_subject("healthy"), np.radians(45))
>>> lin.A.shape, round(lin.alpha_op, 3)
((3, 3), 0.184)
>>> M = kalman_gain(lin)
>>> bool(np.all(np.abs(estimator_poles(lin, M)) < 1))
True
>>> st = initial_estimate(lin, np.radians(50))
>>> x, d, innovation = correct(lin, M, st, np.radians(50))
>>> round(float(np.degrees(x[1])), 1)
50.0
"""

from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np
import scipy.linalg as sla
from scipy.optimize import brentq

from ..model.params import Subject
from ..model.reduced import DEFAULT_FREQUENCY, reduced_equilibrium, reduced_jacobians

__all__ = [
    "STATES",
    "LinearModel",
    "linear_model",
    "holdable_range",
    "operating_angle",
    "augmented",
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
    model: Subject, theta_op: float, period: float = 0.01, frequency: float = DEFAULT_FREQUENCY, sv: str = "resolved"
) -> LinearModel:
    """Linearise the reduced model at rest at ``theta_op`` [rad] and discretise it (zero-order hold).

    The Jacobians come from CasADi's automatic differentiation
    (:func:`~fesknee.model.reduced.reduced_jacobians`).
    """
    if not period > 0:
        raise ValueError(f"period must be > 0 s, got {period}")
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


def holdable_range(model: Subject, frequency: float = DEFAULT_FREQUENCY) -> tuple[float, float]:
    """Angles [rad] the quadriceps alone can hold at rest: alpha_eq in [0, 1].

    The upper end is the reduced model's passive rest angle (alpha_eq = 0); the
    lower end the angle needing full recruitment, or -10 deg if none within range.
    """

    def a(th):
        return reduced_equilibrium(th, model, frequency)[1]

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


def kalman_gain(
    lin: LinearModel,
    force_sd: float = 2.0,
    omega_sd: float = 0.02,
    disturbance_sd: float = 0.05,
    angle_sd_deg: float = 0.1,
) -> np.ndarray:
    """Steady-state Kalman filter gain M (4,) of the current-estimator form.

    Parameters
    ----------
    lin : the linear model
    force_sd : process noise on the force per sample [N] (fusion ripple, recruitment error)
    omega_sd : process noise on the rate per sample [rad/s] (torque errors)
    disturbance_sd : random-walk step of the disturbance torque per sample [N m]
    angle_sd_deg : measurement noise [deg]

    The defaults make the disturbance estimate settle in about 0.3 s on the
    healthy subject while the angle noise of a goniometer (0.1 deg) is not
    amplified much.
    """
    Aa, _, Ca = augmented(lin)
    Q = np.diag([force_sd**2, 1e-10, omega_sd**2, disturbance_sd**2])
    R = np.array([[np.radians(angle_sd_deg) ** 2]])
    P = sla.solve_discrete_are(Aa.T, Ca[:, None], Q, R)
    return (P @ Ca) / (Ca @ P @ Ca + R[0, 0])


def observer_gain(lin: LinearModel, poles, disturbance: bool = True) -> np.ndarray:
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
    return EstimatorState(tuple(float(v) for v in xn), float(d))


MEMO_SIZE = 256
"""Designs kept per controller (one per operating angle; the oldest is dropped first)."""


def memoised(cache: dict, key: float, build):
    """``cache[key]``, built by ``build(key)`` on first use; at most :data:`MEMO_SIZE` entries.

    >>> c = {}
    >>> memoised(c, 1.0, lambda k: k * 2), memoised(c, 1.0, lambda k: 0)
    (2.0, 2.0)
    """
    if key not in cache:
        if len(cache) >= MEMO_SIZE:
            cache.pop(next(iter(cache)))
        cache[key] = build(key)
    return cache[key]
