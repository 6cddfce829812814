"""The reduced 4-state model (Eq. 29) and its linearisation (Eq. 30), derived in our convention.

Assumptions of the chapter (Sec. 4.2), applied to the full model:
quadriceps only (hamstrings relaxed, F_h = 0); u_ch constant and positive
(fused stimulation: s_u = 1, s0 = 1) -- we take the pulse-period average
(:func:`~fesknee.model.stimulation.fused_input`), which adds a fusion gain g
on alpha; the tendon is stiff (p = q = 0, so de_c/dt = a de/dt). With
de/dt = r ω / L0_q and the force-length factor f_l(θ), state x = (K, F, θ, ω),
input u = (alpha, tau_ext)::

    dK/dt = -u_ch K + u_ch g k0 f_l(θ) f_v(ω) mu alpha - β K |ω|
    dF/dt = -u_ch F + u_ch g F0 f_l(θ) f_v(ω) mu alpha + (b r / L0_q) K ω - β F |ω|
    dθ/dt = ω
    dω/dt = (-r F + m g l cos θ - K_e θ - F_v ω + tau_ext) / I

with β = a r / L0_q (the chapter's b = r/L_c0 when L0_q = L_c0 a),
b = L_c0 a (Eq. 8), f_v the force-velocity factor at de/dt = r ω / L0_q and mu the
fitness (both 1 in fesknee 0.1; :func:`~fesknee.model.knee.effective_recruitments`).
Compared with the printed Eq. 29: d = +b r / L0_q (printed
-r, in the other sign convention), the torque of F is -r F (extension), and
the K_e θ term, missing in print, is kept.

The chapter also assumes the contractile element always shortens (s_v = -1,
|ω| replaced by -ω). That holds while the knee extends but not when it flexes
back; with a stiff tendon s_v = sign(ω) exactly, so by default
(``sv="resolved"``) we keep |ω|. ``sv="chapter"`` gives the chapter's form.
``docs/model.md`` (section 9) compares both with the full model on the Fig. 11
scenario. Either way the linearisation at rest
(ω = 0) is the same, except for the β K ω terms the chapter's form keeps.

Examples
--------
>>> import numpy as np
>>> from fesknee.model.params import load_subject
>>> s = load_subject("healthy")
>>> x_eq, alpha = reduced_equilibrium(np.radians(45), s)
>>> round(alpha, 3)
0.184
>>> bool(np.allclose(reduced_rhs(0, x_eq, [alpha, 0.0], s), 0))
True
>>> sys = linearize_reduced(x_eq, [alpha, 0.0], s)
>>> sys.nstates, sys.ninputs, sys.noutputs
(4, 2, 1)
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np
import numpy.typing as npt

from . import geometry as geo
from ._math import Expr, ops
from .knee import N_PARAMS, Params, _geometry, effective_recruitments, knee_torques, param_vector, unpack
from .params import Subject
from .stimulation import DEFAULT_FREQUENCY_HZ, fused_input

if TYPE_CHECKING:  # python-control (with scipy.signal, matplotlib) costs seconds to import: only when used
    import control

ParamsLike = Subject | npt.ArrayLike

STATE_NAMES = ("K", "F", "theta", "omega")
INPUT_NAMES = ("alpha", "tau_ext")
TWO_STATE_NAMES = ("K_q", "F_q", "K_h", "F_h", "theta", "omega")
"""States of the two-muscle reduced model (:func:`reduced_two_rhs_expr`)."""
TWO_INPUT_NAMES = ("alpha_q", "alpha_h", "tau_ext")
"""Inputs of the two-muscle reduced model."""


SV_MODES = ("resolved", "chapter")


def _muscle_rates(K: Expr, F: Expr, drive: Expr, ec: Expr, muscle: Any, u_ch: Expr, sv: str) -> tuple[Expr, Expr]:
    """(dK/dt, dF/dt) of one muscle in the reduced model: u_ch constant (fused), de_c/dt = ``ec`` (stiff tendon).

    ``drive`` is u_ch g alpha~ (alpha~ with f_l, f_v and the fitness). The resolved form has -|de_c/dt|
    (s_v = sign(de_c/dt)); the chapter's (``sv="chapter"``) assumes shortening, -|de_c/dt| = de_c/dt.
    """
    shortening = -ops(ec).fabs(ec) if sv == "resolved" else ec
    dK = -u_ch * K + muscle.max_stiffness * drive + K * shortening
    dF = -u_ch * F + muscle.max_force * drive + muscle.contractile_length * K * ec + F * shortening
    return dK, dF


def _contractile_strain_rates(theta: Expr, omega: Expr, P: Params) -> tuple[Expr, Expr]:
    """(de_c/dt quadriceps, de_c/dt hamstrings) with a stiff tendon: a de/dt, a = L0 / L_c0 [1/s]."""
    eps_q, eps_h = geo.strain_rates(theta, omega, _geometry(P))
    q, h = P.quadriceps, P.hamstrings
    a_q = (q.contractile_length + q.series_length) / q.contractile_length
    a_h = (h.contractile_length + h.series_length) / h.contractile_length
    return a_q * eps_q, a_h * eps_h


def _check_sv(sv: str) -> None:
    if sv not in SV_MODES:
        raise ValueError(f"sv must be one of {SV_MODES}, got {sv!r}")


def reduced_rhs_expr(
    x: Expr, u: Expr, P: Params, frequency: Expr = DEFAULT_FREQUENCY_HZ, sv: str = "resolved"
) -> list[Expr]:
    """dx/dt of the reduced model as a list of expressions (numpy or CasADi)."""
    _check_sv(sv)
    K, F, theta, omega = (x[i] for i in range(4))
    alpha, tau = u[0], u[1]
    q = P.quadriceps
    u_ch, gain = fused_input(q, frequency)
    drive = u_ch * gain * effective_recruitments(theta, omega, alpha, 0.0, P)[0]
    dK, dF = _muscle_rates(K, F, drive, _contractile_strain_rates(theta, omega, P)[0], q, u_ch, sv)
    domega = knee_torques(theta, omega, F, 0.0, tau, P) / P.segment.inertia
    return [dK, dF, omega, domega]


def reduced_two_rhs_expr(
    x: Expr, u: Expr, P: Params, frequency: Expr = DEFAULT_FREQUENCY_HZ, sv: str = "resolved"
) -> list[Expr]:
    """dx/dt of the two-muscle reduced model, x = :data:`TWO_STATE_NAMES`, u = :data:`TWO_INPUT_NAMES`.

    Each muscle as the quadriceps of :func:`reduced_rhs_expr` (its own fused u_ch and gain, its own
    strain rate through its moment arm), both torques in Eq. 5.
    """
    _check_sv(sv)
    K_q, F_q, K_h, F_h, theta, omega = (x[i] for i in range(6))
    a_q, a_h, tau = u[0], u[1], u[2]
    q, h = P.quadriceps, P.hamstrings
    ae_q, ae_h = effective_recruitments(theta, omega, a_q, a_h, P)
    ec_q, ec_h = _contractile_strain_rates(theta, omega, P)
    (u_q, g_q), (u_h, g_h) = fused_input(q, frequency), fused_input(h, frequency)
    dK_q, dF_q = _muscle_rates(K_q, F_q, u_q * g_q * ae_q, ec_q, q, u_q, sv)
    dK_h, dF_h = _muscle_rates(K_h, F_h, u_h * g_h * ae_h, ec_h, h, u_h, sv)
    domega = knee_torques(theta, omega, F_q, F_h, tau, P) / P.segment.inertia
    return [dK_q, dF_q, dK_h, dF_h, omega, domega]


def _functions(rhs: Any, nx: int, nu: int, name: str) -> tuple[dict[str, ca.Function], dict[str, ca.Function]]:
    x, u, p, fr = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("p", N_PARAMS), ca.SX.sym("f")
    exprs = {sv: ca.vertcat(*rhs(x, u, unpack(p), fr, sv)) for sv in SV_MODES}
    io = (["x", "u", "p", "f"],)
    f = {sv: ca.Function(f"{name}_rhs", [x, u, p, fr], [e], *io, ["xdot"]) for sv, e in exprs.items()}
    jac = {
        sv: ca.Function(f"{name}_jac", [x, u, p, fr], [ca.jacobian(e, x), ca.jacobian(e, u)], *io, ["A", "B"])
        for sv, e in exprs.items()
    }
    return f, jac


REDUCED_RHS, REDUCED_JAC = _functions(reduced_rhs_expr, 4, 2, "reduced")
"""CasADi functions (x, u, p, frequency) -> dx/dt, and -> (df/dx, df/du) by automatic differentiation,
of the reduced model, by ``sv`` mode."""
REDUCED_TWO_RHS, REDUCED_TWO_JAC = _functions(reduced_two_rhs_expr, 6, 3, "reduced_two")
"""The same for the two-muscle reduced model (:func:`reduced_two_rhs_expr`)."""


def reduced_rhs(
    t: float,
    x: npt.ArrayLike,
    u: npt.ArrayLike,
    params: ParamsLike,
    frequency: float = DEFAULT_FREQUENCY_HZ,
    sv: str = "resolved",
) -> np.ndarray:
    """dx/dt of the reduced model, ``f(t, x, u, params)``; u = (alpha, tau_ext)."""
    return np.asarray(
        REDUCED_RHS[sv](np.asarray(x, float), np.asarray(u, float), param_vector(params), frequency)
    ).ravel()


def reduced_jacobians(
    x: npt.ArrayLike,
    u: npt.ArrayLike,
    params: ParamsLike,
    frequency: float = DEFAULT_FREQUENCY_HZ,
    sv: str = "resolved",
) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of Eq. 30 at the operating point (x, u); B has a column for alpha and for tau_ext."""
    A, B = REDUCED_JAC[sv](np.asarray(x, float), np.asarray(u, float), param_vector(params), frequency)
    return np.asarray(A), np.asarray(B)


def linearize_reduced(
    x: npt.ArrayLike,
    u: npt.ArrayLike,
    params: ParamsLike,
    frequency: float = DEFAULT_FREQUENCY_HZ,
    sv: str = "resolved",
) -> control.StateSpace:
    """Eq. 30 as a python-control :class:`~control.StateSpace`, output θ (C = [0 0 1 0], D = 0).

    The state space is in deviations from the operating point (x, u).
    """
    A, B = reduced_jacobians(x, u, params, frequency, sv)
    C = np.array([[0.0, 0.0, 1.0, 0.0]])
    import control

    return control.ss(A, B, C, np.zeros((1, 2)), states=list(STATE_NAMES), inputs=list(INPUT_NAMES), outputs=["theta"])


def reduced_equilibrium(
    theta: float, params: ParamsLike, frequency: float = DEFAULT_FREQUENCY_HZ, tau_ext: float = 0.0
) -> tuple[np.ndarray, float]:
    """The state at rest at angle ``theta`` [rad] and the recruitment alpha that holds it.

    alpha may fall outside [0, 1] when the angle cannot be held by the quadriceps
    alone (for instance flexed beyond the passive rest angle, alpha < 0).
    """
    P = unpack(param_vector(params))
    q = P.quadriceps
    F = knee_torques(theta, 0.0, 0.0, 0.0, tau_ext, P) / P.geometry.pulley_radius
    u_ch, gain = fused_input(q, frequency)
    per_alpha = effective_recruitments(theta, 0.0, 1.0, 0.0, P)[0]  # f_l(theta) mu (f_v = 1 at rest)
    alpha = F / (q.max_force * gain * per_alpha)
    K = q.max_stiffness * gain * per_alpha * alpha
    return np.array([K, F, theta, 0.0]), float(alpha)


def reduced_two_equilibrium(
    theta: float, params: ParamsLike, frequency: float = DEFAULT_FREQUENCY_HZ, tau_ext: float = 0.0
) -> tuple[np.ndarray, tuple[float, float]]:
    """The two-muscle state at rest at ``theta`` [rad] and the recruitments (alpha_q, alpha_h) holding it.

    One muscle holds: the quadriceps where the passive torque (with ``tau_ext``) flexes, the
    hamstrings where it extends (flexed past the passive rest angle); the other is relaxed.
    The recruitment may exceed 1 where the muscle cannot hold the angle.

    >>> import numpy as np
    >>> from fesknee.model.params import load_subject
    >>> x, (a_q, a_h) = reduced_two_equilibrium(np.radians(130), load_subject("healthy"))
    >>> a_q, bool(0 < a_h < 1), bool(np.allclose(reduced_two_rhs(0, x, [a_q, a_h, 0.0], load_subject("healthy")), 0))
    (0.0, True, True)
    """
    P = unpack(param_vector(params))
    torque = knee_torques(theta, 0.0, 0.0, 0.0, tau_ext, P)  # > 0: flexes, the quadriceps must hold
    per_q, per_h = effective_recruitments(theta, 0.0, 1.0, 1.0, P)  # f_l(theta) mu (f_v = 1 at rest)
    x = np.zeros(6)
    x[4] = theta
    if torque >= 0:
        _, g = fused_input(P.quadriceps, frequency)
        x[1] = torque / P.geometry.pulley_radius
        alpha = x[1] / (P.quadriceps.max_force * g * per_q)
        x[0] = P.quadriceps.max_stiffness * g * per_q * alpha
        return x, (float(alpha), 0.0)
    _, g = fused_input(P.hamstrings, frequency)
    x[3] = -torque / geo.hamstrings_moment_arm(theta, _geometry(P))
    alpha = x[3] / (P.hamstrings.max_force * g * per_h)
    x[2] = P.hamstrings.max_stiffness * g * per_h * alpha
    return x, (0.0, float(alpha))


def reduced_two_rhs(
    t: float,
    x: npt.ArrayLike,
    u: npt.ArrayLike,
    params: ParamsLike,
    frequency: float = DEFAULT_FREQUENCY_HZ,
    sv: str = "resolved",
) -> np.ndarray:
    """dx/dt of the two-muscle reduced model, ``f(t, x, u, params)``; u = (alpha_q, alpha_h, tau_ext)."""
    return np.asarray(
        REDUCED_TWO_RHS[sv](np.asarray(x, float), np.asarray(u, float), param_vector(params), frequency)
    ).ravel()


def reduced_two_jacobians(
    x: npt.ArrayLike,
    u: npt.ArrayLike,
    params: ParamsLike,
    frequency: float = DEFAULT_FREQUENCY_HZ,
    sv: str = "resolved",
) -> tuple[np.ndarray, np.ndarray]:
    """(df/dx (6, 6), df/du (6, 3)) of the two-muscle reduced model at (x, u)."""
    A, B = REDUCED_TWO_JAC[sv](np.asarray(x, float), np.asarray(u, float), param_vector(params), frequency)
    return np.asarray(A), np.asarray(B)
