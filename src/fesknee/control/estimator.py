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
from ..model.reduced import reduced_equilibrium, reduced_jacobians, reduced_two_equilibrium, reduced_two_jacobians
from ..model.stimulation import DEFAULT_FREQUENCY_HZ
from .base import DEFAULT_PERIOD_S

__all__ = [
    "STATES",
    "TWO_STATES",
    "LinearModel",
    "linear_model",
    "holdable_range",
    "TwoMuscleLinearModel",
    "linear_model_two",
    "holdable_range_two",
    "TwoMuscleTargets",
    "two_muscle_targets",
    "MIN_TORQUE_SHARE",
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
TWO_STATES = ("F_q", "F_h", "theta", "omega", "d")
"""The same with both muscles' forces [N] (:class:`TwoMuscleLinearModel`)."""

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


@dataclass(frozen=True, eq=False)
class TwoMuscleLinearModel:
    """The two-muscle reduced model linearised at rest at ``theta_op``, discretised (ZOH), on (F_q, F_h, θ, ω).

    Attributes
    ----------
    theta_op : operating angle [rad]
    alpha_op : (alpha_q, alpha_h) holding ``theta_op`` (one of them 0) [-]
    x_op : operating state (F_q, F_h, θ, ω) [N, N, rad, rad/s]
    A, B, E : discrete-time matrices: state (4x4), recruitments (4x2), external torque (4,)
    Ac, Bc, Ec : the continuous-time ones
    C : output row (4,): the angle
    period : sampling period [s]
    """

    theta_op: float
    alpha_op: np.ndarray
    x_op: np.ndarray
    A: np.ndarray
    B: np.ndarray
    E: np.ndarray
    Ac: np.ndarray
    Bc: np.ndarray
    Ec: np.ndarray
    C: np.ndarray
    period: float

    def static_gains(self) -> np.ndarray:
        """Angular acceleration [rad/s²] per unit of each recruitment once its force has settled (< 0: extends)."""
        forces = np.arange(2)
        return np.asarray(-self.Ac[3, forces] * self.Bc[forces, forces] / self.Ac[forces, forces], dtype=float)

    def available(self) -> tuple[bool, bool]:
        """Whether each muscle acts at ``theta_op``: its static gain at least :data:`MIN_TORQUE_SHARE` of the other's.

        Near full extension the hamstrings' moment arm (chapter Eq. 4) vanishes: they cannot hold or move the knee.
        """
        g = np.abs(self.static_gains())
        return bool(g[0] >= MIN_TORQUE_SHARE * g[1]), bool(g[1] >= MIN_TORQUE_SHARE * g[0])


MIN_TORQUE_SHARE = 0.05
"""A muscle whose torque per recruitment is below this share of its antagonist's, at an operating angle,
is not used to hold or to brake there (:meth:`TwoMuscleLinearModel.available`)."""

_KEEP_TWO = (1, 3, 4, 5)
"""Indices of (F_q, F_h, θ, ω) in the two-muscle reduced state (K_q, F_q, K_h, F_h, θ, ω)."""


def linear_model_two(
    model: Subject,
    theta_op: float,
    period: float = DEFAULT_PERIOD_S,
    frequency: float = DEFAULT_FREQUENCY_HZ,
    sv: str = "resolved",
) -> TwoMuscleLinearModel:
    """Linearise the two-muscle reduced model at rest at ``theta_op`` [rad] (CasADi AD) and discretise it (ZOH).

    The stiffnesses K_q, K_h act on nothing at rest and are dropped, as in :func:`linear_model`.

    >>> import numpy as np
    >>> from fesknee.model.params import load_subject
    >>> lin = linear_model_two(load_subject("healthy"), np.radians(130))
    >>> lin.B.shape, float(lin.alpha_op[0]), bool(lin.alpha_op[1] > 0)
    ((4, 2), 0.0, True)
    """
    if not (math.isfinite(period) and period > 0):
        raise ValueError(f"period must be a finite number > 0 s, got {period}")
    x_eq, alpha = reduced_two_equilibrium(theta_op, model, frequency)
    A6, B6 = reduced_two_jacobians(x_eq, [alpha[0], alpha[1], 0.0], model, frequency, sv)
    idx = np.array(_KEEP_TWO)
    Ac, Bc = A6[np.ix_(idx, idx)], B6[idx, :]
    n = len(idx)
    Mx = np.zeros((n + 3, n + 3))
    Mx[:n, :n], Mx[:n, n:] = Ac * period, Bc * period
    Phi = sla.expm(Mx)
    return TwoMuscleLinearModel(
        float(theta_op),
        np.array(alpha, dtype=float),
        x_eq[idx].copy(),
        Phi[:n, :n],
        Phi[:n, n : n + 2].copy(),
        Phi[:n, n + 2].copy(),
        Ac,
        Bc[:, :2].copy(),
        Bc[:, 2].copy(),
        np.array([0.0, 0.0, 1.0, 0.0]),
        float(period),
    )


def holdable_range_two(model: Subject, frequency: float = DEFAULT_FREQUENCY_HZ) -> tuple[float, float]:
    """Angles [rad] the two muscles can hold at rest, one at a time: from the quadriceps' full
    recruitment (:func:`holdable_range`) to the hamstrings' (or the flexion stop, if they hold it).

    >>> import numpy as np
    >>> from fesknee.model.params import load_subject
    >>> lo, hi = holdable_range_two(load_subject("healthy"))
    >>> bool(np.radians(130) < hi <= np.radians(150))
    True
    """
    lo, rest = holdable_range(model, frequency)
    stop = math.radians(model.passive.flexion_stop_deg)

    def a_h(th: float) -> float:
        return float(reduced_two_equilibrium(th, model, frequency)[1][1])

    hi = stop if a_h(stop) <= 1.0 else brentq(lambda th: a_h(th) - 1.0, rest, stop)
    return lo, float(hi)


@dataclass(frozen=True, eq=False)
class TwoMuscleTargets:
    """The steady state (x_s, alpha_s) at θ_t with d̂ of a :class:`TwoMuscleLinearModel`, one muscle holding.

    With q = (d̂, θ_t, 1): in mode m (0 quadriceps, 1 hamstrings) ``x[m] @ q`` is x_s (F_q, F_h, θ, ω)
    and ``alpha[m] @ q`` is (alpha_q, alpha_h), the other muscle's recruitment 0. Mode 0 is used
    where its alpha_q >= 0 (``mode``), mode 1 otherwise.
    """

    x: np.ndarray
    alpha: np.ndarray
    available: tuple[bool, bool] = (True, True)

    def mode(self, q: np.ndarray) -> int:
        """0 where the quadriceps holds θ_t (its steady recruitment >= 0), else 1 (the hamstrings).

        A muscle that does not act at the operating angle (``available``) never holds.
        """
        if not self.available[1]:
            return 0
        if not self.available[0]:
            return 1
        return 0 if float(self.alpha[0, 0] @ q) >= 0.0 else 1


def two_muscle_targets(lin: TwoMuscleLinearModel) -> TwoMuscleTargets:
    """The affine target maps of both modes (see :class:`TwoMuscleTargets`).

    In mode m, [[A - I, B_m], [C, 0]] (x_s - x_op, alpha_m - alpha_op,m) = (-E d - B_o (0 - alpha_op,o),
    θ_t - θ_op), o the other muscle, held at 0. A muscle that does not act at θ_op
    (:meth:`TwoMuscleLinearModel.available`) gets no mode of its own (its maps are the other's).
    """
    n = lin.A.shape[0]
    xs, als = np.zeros((2, n, 3)), np.zeros((2, 2, 3))
    available = lin.available()
    for m in (0, 1):
        if not available[m]:
            continue
        o = 1 - m
        Mt = np.zeros((n + 1, n + 1))
        Mt[:n, :n], Mt[:n, n], Mt[n, :n] = lin.A - np.eye(n), lin.B[:, m], lin.C
        T = np.linalg.inv(Mt)
        rhs = np.zeros((n + 1, 3))  # over (d, θ_t, 1)
        rhs[:n, 0] = -lin.E
        rhs[n, 1] = 1.0
        rhs[:n, 2] = lin.B[:, o] * lin.alpha_op[o]
        rhs[n, 2] = -lin.theta_op
        sol = T @ rhs
        xs[m] = sol[:n]
        xs[m][:, 2] += lin.x_op
        als[m, m] = sol[n]
        als[m, m, 2] += lin.alpha_op[m]
    for m in (0, 1):
        if not available[m]:
            xs[m], als[m] = xs[1 - m], als[1 - m]
    return TwoMuscleTargets(xs, als, available)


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


def augmented(lin: LinearModel | TwoMuscleLinearModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C) of the model with the disturbance state appended: x = (forces, θ, ω, d), d constant."""
    n = lin.A.shape[0]
    Aa = np.zeros((n + 1, n + 1))
    Aa[:n, :n], Aa[:n, n], Aa[n, n] = lin.A, lin.E, 1.0
    Ba = np.append(lin.B, 0.0) if lin.B.ndim == 1 else np.vstack([lin.B, np.zeros((1, lin.B.shape[1]))])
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


def kalman_gain(lin: LinearModel | TwoMuscleLinearModel, noise: KalmanNoise = KalmanNoise()) -> np.ndarray:
    """Steady-state Kalman filter gain M (n + 1,) of the current-estimator form (``force_sd`` on each force).

    With the default :class:`KalmanNoise` the disturbance estimate settles in
    about 0.3 s on the healthy subject while 0.1 deg of angle noise is not
    amplified much.
    """
    Aa, _, Ca = augmented(lin)
    forces = lin.A.shape[0] - 2
    Q = np.diag([noise.force_sd**2] * forces + [1e-10, noise.omega_sd**2, noise.disturbance_sd**2])
    R = np.array([[noise.angle_sd**2]])
    P = sla.solve_discrete_are(Aa.T, Ca[:, None], Q, R)
    return np.asarray((P @ Ca) / (Ca @ P @ Ca + R[0, 0]), dtype=float)


def observer_gain(
    lin: LinearModel | TwoMuscleLinearModel, poles: Sequence[complex] | np.ndarray, disturbance: bool = True
) -> np.ndarray:
    """Current-estimator gain M placing the estimation-error poles (continuous, 1/s) by pole placement.

    The discrete poles are z = exp(s Ts). The predictor gain L = A M is placed on
    the dual system (``control.place(A.T, C.T, z).T``), so that
    eig(A - L C) = z. With ``disturbance=False`` the observer has the model's
    states only and M has a zero disturbance entry.
    """
    s = np.asarray(poles, dtype=complex)
    Aa, _, Ca = augmented(lin)
    n = Aa.shape[0] if disturbance else Aa.shape[0] - 1
    if len(s) != n:
        names = ", ".join(_state_names(lin)[:n])
        raise ValueError(f"observer_poles needs {n} poles ({names}), got {len(s)}")
    A, C = Aa[:n, :n], Ca[None, :n]
    z = np.exp(s * lin.period)
    import control  # seconds to import (scipy.signal, matplotlib): only for a design that places poles

    L = np.asarray(control.place(A.T, C.T, z)).T.ravel()
    M = np.linalg.solve(A, L)
    return M if disturbance else np.append(M, 0.0)


def _state_names(lin: LinearModel | TwoMuscleLinearModel) -> tuple[str, ...]:
    return STATES if lin.A.shape[0] == 3 else TWO_STATES


def estimator_poles(lin: LinearModel | TwoMuscleLinearModel, M: np.ndarray) -> np.ndarray:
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
