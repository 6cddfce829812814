"""The full muscle-knee model: Eq. 5 and Eq. 9-10 in the flexion convention (docs/conventions.md).

State x = (K_q, K_h, F_q, F_h, theta, omega) -- the chapter's x1..x6: contractile
stiffness [N/m] and force [N] of quadriceps and hamstrings, knee flexion angle
[rad] and its rate [rad/s]. Input u = (u_q, alpha_q, u_h, alpha_h, tau_ext): the
chemical inputs [1/s], the recruitments [1] and an external torque [N m]
(positive flexes; zero unless a scenario perturbs the knee).

Equation of motion (Eq. 5, signs of docs/conventions.md)::

    I dω/dt = - r F_q + OH(θ) F_h + m g l cos θ - K_e θ - F_v ω + τ_ext

(the passive terms, with the optional thigh inclination α, rest angle θ_r and baseline
torque τ_0 -- all 0 by default, which is the chapter's Eq. 5 -- and the joint stops, are
:func:`fesknee.model.passive.passive_torque`)

The quadriceps extends (θ decreases), the hamstrings flex; gravity holds the
shank hanging near 90°. Each muscle follows :mod:`fesknee.model.muscle` with
its strain rate from the geometry and alpha scaled by the force-length factor
(Eq. 12) at its current length, the force-velocity factor and the fitness
(:func:`effective_recruitments`; both 1 in fesknee 0.1).

The right-hand side is written once (:func:`full_rhs_expr`) and evaluated with
numpy or as a CasADi function (symbolic, for Jacobians and controllers;
compiled virtual machine for speed).

Examples
--------
>>> import numpy as np
>>> from fesknee.model.params import load_subject
>>> s = load_subject("healthy")
>>> xdot = full_rhs(0.0, [0, 0, 0, 0, np.pi / 4, 0], [-5, 0, -5, 0, 0], s)
>>> bool(xdot[5] > 0)     # released at 45 deg, gravity flexes the knee
True
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any, TypeAlias

import casadi as ca
import numpy as np
import numpy.typing as npt

from . import geometry as geo
from ._math import Expr
from .muscle import contractile_rates, force_length, force_velocity
from .params import PARAM_NAMES, Subject
from .passive import joint_stop_torque, mechanical_energy, passive_equilibrium, passive_torque  # noqa: F401 (re-exports)

Params: TypeAlias = Any
"""A :class:`~fesknee.model.params.Subject`, or :func:`unpack` of its parameter vector (numbers or CasADi
symbols): the same attribute paths, ``P.segment.mass``."""

INPUT_NAMES = ("u_q", "alpha_q", "u_h", "alpha_h", "tau_ext")
N_PARAMS = len(PARAM_NAMES)


def unpack(p: Expr) -> SimpleNamespace:
    """A parameter vector (numpy or CasADi) as ``P.segment.mass`` etc., like a :class:`Subject`."""
    parts: dict[str, dict[str, Expr]] = {}
    for i, name in enumerate(PARAM_NAMES):
        part, field = name.split(".")
        parts.setdefault(part, {})[field] = p[i]
    return SimpleNamespace(**{k: SimpleNamespace(**v) for k, v in parts.items()})


def param_vector(params: Subject | npt.ArrayLike) -> np.ndarray:
    """A :class:`Subject` or an existing vector, as the flat parameter vector."""
    return params.vector() if isinstance(params, Subject) else np.asarray(params, dtype=float)


def _geometry(P: Params) -> tuple[Expr, Expr, Expr, Expr]:
    g = P.geometry
    return g.thigh_length, g.pulley_radius, g.quad_insertion, g.ham_insertion


def knee_torques(theta: Expr, omega: Expr, F_q: Expr, F_h: Expr, tau_ext: Expr, P: Params) -> Expr:
    """Right-hand side of Eq. 5 times I: the net torque on the shank [N m].

    The muscles' torques through their moment arms, the passive torque
    (:func:`fesknee.model.passive.passive_torque`: gravity, joint terms, stops) and ``tau_ext``.
    """
    g = _geometry(P)
    return (
        -geo.quadriceps_moment_arm(theta, g) * F_q
        + geo.hamstrings_moment_arm(theta, g) * F_h
        + passive_torque(theta, omega, P.segment, P.passive)
        + tau_ext
    )


def force_length_factors(theta: Expr, P: Params) -> tuple[Expr, Expr]:
    """(f_l quadriceps, f_l hamstrings) of Eq. 12 at knee angle ``theta``.

    l_bar = L(theta) / L(theta_opt) with each muscle's ``optimal_angle_deg`` (90 deg: the rest length).
    """
    g = _geometry(P)
    d2r = np.pi / 180
    Lq0 = geo.quadriceps_length(P.quadriceps.optimal_angle_deg * d2r, g)
    Lh0 = geo.hamstrings_length(P.hamstrings.optimal_angle_deg * d2r, g)
    return (
        force_length(geo.quadriceps_length(theta, g) / Lq0, P.quadriceps.force_length_width),
        force_length(geo.hamstrings_length(theta, g) / Lh0, P.hamstrings.force_length_width),
    )


def effective_recruitments(theta: Expr, omega: Expr, a_q: Expr, a_h: Expr, P: Params) -> tuple[Expr, Expr]:
    """(alpha~_q, alpha~_h) = alpha f_l(theta) f_v(de/dt) mu: what Eq. 6 receives as alpha."""
    eps_q, eps_h = geo.strain_rates(theta, omega, _geometry(P))
    fl_q, fl_h = force_length_factors(theta, P)
    q, h = P.quadriceps, P.hamstrings
    return (
        a_q * fl_q * force_velocity(eps_q, q) * q.fitness,
        a_h * fl_h * force_velocity(eps_h, h) * h.fitness,
    )


def full_rhs_expr(x: Expr, u: Expr, P: Params) -> list[Expr]:
    """dx/dt of the 6-state model as a list of expressions (Eq. 10)."""
    K_q, K_h, F_q, F_h, theta, omega = (x[i] for i in range(6))
    u_q, a_q, u_h, a_h, tau = (u[i] for i in range(5))
    eps_q, eps_h = geo.strain_rates(theta, omega, _geometry(P))
    ae_q, ae_h = effective_recruitments(theta, omega, a_q, a_h, P)
    dK_q, dF_q = contractile_rates(K_q, F_q, u_q, ae_q, eps_q, P.quadriceps)
    dK_h, dF_h = contractile_rates(K_h, F_h, u_h, ae_h, eps_h, P.hamstrings)
    domega = knee_torques(theta, omega, F_q, F_h, tau, P) / P.segment.inertia
    return [dK_q, dK_h, dF_q, dF_h, omega, domega]


_x = ca.SX.sym("x", 6)
_u = ca.SX.sym("u", 5)
_p = ca.SX.sym("p", N_PARAMS)
FULL_RHS = ca.Function(
    "full_rhs", [_x, _u, _p], [ca.vertcat(*full_rhs_expr(_x, _u, unpack(_p)))], ["x", "u", "p"], ["xdot"]
)
"""CasADi function (x, u, p) -> dx/dt of the full model."""
FULL_JAC = ca.Function(
    "full_jac",
    [_x, _u, _p],
    [ca.jacobian(FULL_RHS(_x, _u, _p), _x), ca.jacobian(FULL_RHS(_x, _u, _p), _u)],
    ["x", "u", "p"],
    ["A", "B"],
)
"""CasADi function (x, u, p) -> (df/dx, df/du) by automatic differentiation."""


def full_rhs(t: float, x: npt.ArrayLike, u: npt.ArrayLike, params: Subject | npt.ArrayLike) -> np.ndarray:
    """dx/dt of the full model, python-control style ``f(t, x, u, params)``.

    ``params`` is a :class:`Subject` or its :meth:`~Subject.vector`; ``t`` is unused
    (the model is autonomous; time enters through the inputs).
    """
    return np.asarray(FULL_RHS(np.asarray(x, float), np.asarray(u, float), param_vector(params))).ravel()


def full_jacobians(
    x: npt.ArrayLike, u: npt.ArrayLike, params: Subject | npt.ArrayLike
) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) = (df/dx, df/du) of the full model at (x, u), by automatic differentiation."""
    A, B = FULL_JAC(np.asarray(x, float), np.asarray(u, float), param_vector(params))
    return np.asarray(A), np.asarray(B)
