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

from typing import TYPE_CHECKING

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


SV_MODES = ("resolved", "chapter")


def reduced_rhs_expr(
    x: Expr, u: Expr, P: Params, frequency: Expr = DEFAULT_FREQUENCY_HZ, sv: str = "resolved"
) -> list[Expr]:
    """dx/dt of the reduced model as a list of expressions (numpy or CasADi)."""
    if sv not in SV_MODES:
        raise ValueError(f"sv must be one of {SV_MODES}, got {sv!r}")
    K, F, theta, omega = (x[i] for i in range(4))
    alpha, tau = u[0], u[1]
    q = P.quadriceps
    Lq0 = geo.rest_lengths(_geometry(P))[0]
    r = P.geometry.pulley_radius
    a = (q.contractile_length + q.series_length) / q.contractile_length
    beta = a * r / Lq0
    u_ch, gain = fused_input(q, frequency)
    drive = u_ch * gain * effective_recruitments(theta, omega, alpha, 0.0, P)[0]
    shortening = -ops(omega, beta).fabs(omega) if sv == "resolved" else omega  # = -|de_c/dt| / β
    dK = -u_ch * K + q.max_stiffness * drive + beta * K * shortening
    dF = -u_ch * F + q.max_force * drive + q.contractile_length * a * r / Lq0 * K * omega + beta * F * shortening
    domega = knee_torques(theta, omega, F, 0.0, tau, P) / P.segment.inertia
    return [dK, dF, omega, domega]


_x = ca.SX.sym("x", 4)
_u = ca.SX.sym("u", 2)
_p = ca.SX.sym("p", N_PARAMS)
_fr = ca.SX.sym("f")
_EXPR = {sv: ca.vertcat(*reduced_rhs_expr(_x, _u, unpack(_p), _fr, sv)) for sv in SV_MODES}
REDUCED_RHS = {
    sv: ca.Function("reduced_rhs", [_x, _u, _p, _fr], [e], ["x", "u", "p", "f"], ["xdot"]) for sv, e in _EXPR.items()
}
"""CasADi functions (x, u, p, frequency) -> dx/dt of the reduced model, by ``sv`` mode."""
REDUCED_JAC = {
    sv: ca.Function(
        "reduced_jac", [_x, _u, _p, _fr], [ca.jacobian(e, _x), ca.jacobian(e, _u)], ["x", "u", "p", "f"], ["A", "B"]
    )
    for sv, e in _EXPR.items()
}
"""CasADi functions (x, u, p, frequency) -> (df/dx, df/du), by automatic differentiation."""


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
