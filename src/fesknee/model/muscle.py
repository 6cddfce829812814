"""The Hill-Huxley muscle of El Makssoud et al. (2004-a): Eq. 6-8 and Eq. 12.

The contractile element E_c (stiffness K_c, force F_c) is in series with a
linear spring E_s of stiffness k_s; the chemical input u_ch > 0 contracts,
u_ch < 0 relaxes; alpha scales the recruited fibres. In primitive form

    dK_c/dt = (s0 alpha k0 - s_u K_c) u_ch - K_c |de_c/dt|
    dF_c/dt = (s0 alpha F0 - s_u F_c) u_ch + L_c0 K_c de_c/dt - F_c |de_c/dt|
    de_c/dt = a de/dt - q dF_c/dt                      (series spring)

with a = L0/L_c0, q = 1/(L_c0 k_s), p = 1/k_s (Eq. 8, L0 = L_c0 + L_s0 of
Table 4). Eliminating dF_c/dt gives the chapter's Eq. 6 exactly, and the
contractile strain rate in closed form

    de_c/dt = w / (1 + p K_c - s_v q F_c),   w = a de/dt - q (s0 alpha F0 - s_u F_c) u_ch

Since the denominator is positive (q F0 < 1 is validated), s_v = sign(de_c/dt)
= sign(w): the sign is resolved without iteration. At w = 0, de_c/dt = 0 and
s_v drops out of every rate; at u_ch = 0 the drive vanishes (s_u = 0).

Every function accepts floats, numpy arrays or CasADi symbols.

Examples
--------
>>> from fesknee.model.params import load_subject
>>> q = load_subject("healthy").quadriceps
>>> dK, dF = contractile_rates(0.0, 0.0, 20.0, 0.5, 0.0, q)   # isometric, from rest
>>> float(dK), float(dF)
(10000.0, 10000.0)
"""

from __future__ import annotations

from typing import Any

from ._math import Expr, ops


def force_length(l_bar: Expr, width: Expr) -> Expr:
    """Eq. 12: f_l = exp(-((l_bar - 1) / b_l)^2), l_bar = L / L_opt [1]."""
    return ops(l_bar, width).exp(-(((l_bar - 1.0) / width) ** 2))


def force_velocity(eps_dot: Expr, muscle: Any) -> Expr:
    """Hill's force-velocity factor f_v of the muscle's strain rate ``eps_dot`` [1/s] (< 0 shortening).

    With z = c_v eps_dot (``force_velocity_slope``), K = ``force_velocity_curvature`` and
    N = ``eccentric_force_ratio``::

        shortening (z < 0):   f_v = max(0, 1 + z / (1 - z K / (1 + K)))  = (1 - v/v_max)/(1 + K v/v_max)
        lengthening (z >= 0): f_v = 1 + z / (1 + z / (N - 1))           -> N as z grows

    v = -eps_dot, v_max = (1 + K)/c_v. Both branches have value 1 and slope c_v at eps_dot = 0 (C1);
    c_v = 0 gives f_v = 1 exactly (no force-velocity term, fesknee 0.1).

    >>> from fesknee.model.params import load_subject
    >>> q = load_subject("healthy").quadriceps
    >>> float(force_velocity(0.0, q))
    1.0
    >>> bool(force_velocity(-0.3, q) < 1.0 < force_velocity(0.3, q))
    True
    """
    m = ops(eps_dot, muscle.force_velocity_slope)
    z = muscle.force_velocity_slope * eps_dot
    k, n = muscle.force_velocity_curvature, muscle.eccentric_force_ratio
    zs, zl = m.fmin(z, 0.0), m.fmax(z, 0.0)
    shortening = m.fmax(0.0, 1.0 + zs / (1.0 - zs * k / (1.0 + k)))
    lengthening = 1.0 + zl / (1.0 + zl / (n - 1.0))
    return shortening + lengthening - 1.0


def contractile_strain_rate(K: Expr, F: Expr, u_ch: Expr, alpha: Expr, eps_dot: Expr, muscle: Any) -> Expr:
    """de_c/dt of the contractile element [1/s] (closed form above)."""
    m = ops(K, F, u_ch, alpha, eps_dot, muscle.max_force)
    Lc0, ks = muscle.contractile_length, muscle.series_stiffness
    a = (Lc0 + muscle.series_length) / Lc0
    q, p = 1.0 / (Lc0 * ks), 1.0 / ks
    s_u = m.sign(u_ch)
    s0 = (1.0 + s_u) / 2.0
    w = a * eps_dot - q * (s0 * alpha * muscle.max_force - s_u * F) * u_ch
    return w / (1.0 + p * K - m.sign(w) * q * F)


def contractile_rates(K: Expr, F: Expr, u_ch: Expr, alpha: Expr, eps_dot: Expr, muscle: Any) -> tuple[Expr, Expr]:
    """(dK_c/dt [N/m/s], dF_c/dt [N/s]) of Eq. 6.

    Parameters
    ----------
    K, F : contractile stiffness [N/m] and force [N]
    u_ch : chemical input [1/s]; > 0 contraction, < 0 relaxation
    alpha : effective recruitment in [0, 1] (already times the force-length, force-velocity and fitness factors)
    eps_dot : strain rate of the whole muscle, de/dt [1/s]
    muscle : :class:`~fesknee.model.params.Muscle` (or any object with its fields)
    """
    m = ops(K, F, u_ch, alpha, eps_dot, muscle.max_force)
    s_u = m.sign(u_ch)
    s0 = (1.0 + s_u) / 2.0
    ec = contractile_strain_rate(K, F, u_ch, alpha, eps_dot, muscle)
    dK = (s0 * alpha * muscle.max_stiffness - s_u * K) * u_ch - K * m.fabs(ec)
    dF = (s0 * alpha * muscle.max_force - s_u * F) * u_ch + muscle.contractile_length * K * ec - F * m.fabs(ec)
    return dK, dF


def contractile_rates_eq6(
    K: Expr, F: Expr, u_ch: Expr, alpha: Expr, eps_dot: Expr, muscle: Any, s_v: Expr
) -> tuple[Expr, Expr]:
    """The chapter's Eq. 6 as printed, for a given s_v (used to check :func:`contractile_rates`)."""
    m = ops(K, F, u_ch, alpha, eps_dot)
    Lc0, ks = muscle.contractile_length, muscle.series_stiffness
    a = (Lc0 + muscle.series_length) / Lc0
    b, p, q = Lc0 + muscle.series_length, 1.0 / ks, 1.0 / (Lc0 * ks)
    s_u = m.sign(u_ch)
    s0 = (1.0 + s_u) / 2.0
    den = 1.0 + p * K - s_v * q * F
    nF = s0 * alpha * muscle.max_force - s_u * F
    dK = (s0 * alpha * muscle.max_stiffness - s_u * K + s_v * q * nF / den * K) * u_ch - s_v * a * K / den * eps_dot
    dF = nF / den * u_ch + (b * K - s_v * a * F) / den * eps_dot
    return dK, dF
