"""Knee geometry, Eq. 1-4 of the chapter, with theta the flexion angle [rad].

theta = 0 is full extension, pi/2 the rest position (shank hanging). The
quadriceps lengthens with flexion (Eq. 1), the hamstrings shorten (Eq. 2); the
muscle rest lengths are the lengths at theta = pi/2 (docs/conventions.md).

Every function accepts floats, numpy arrays or CasADi symbols.

Examples
--------
>>> import numpy as np
>>> from fesknee.model.params import load_subject
>>> g = load_subject("healthy").geometry
>>> round(float(quadriceps_length(np.pi / 2, g)), 4), round(float(hamstrings_length(np.pi / 2, g)), 4)
(0.4385, 0.3782)
>>> round(float(hamstrings_moment_arm(np.pi / 2, g)), 4)
0.0638
"""

from __future__ import annotations

from typing import Any, TypeAlias

import numpy as np

from ._math import Expr, ops

GeometryLike: TypeAlias = Any
"""A :class:`~fesknee.model.params.Geometry`, anything with its four fields (the model's parameter
namespace), or the tuple (L_0, r, L_iq, L_ii) of numbers or CasADi symbols."""

REST_ANGLE = np.pi / 2
"""The rest position, theta = 90 degrees [rad]."""


def _p(geometry: GeometryLike) -> tuple[Expr, Expr, Expr, Expr]:
    """(L_0, r, L_iq, L_ii) from a :class:`~fesknee.model.params.Geometry` or a tuple."""
    if hasattr(geometry, "thigh_length"):
        return geometry.thigh_length, geometry.pulley_radius, geometry.quad_insertion, geometry.ham_insertion
    L0, r, Liq, Lii = geometry
    return L0, r, Liq, Lii


def quadriceps_length(theta: Expr, geometry: GeometryLike) -> Expr:
    """Eq. 1: L_q = sqrt(L_0^2 - r^2) + r theta + sqrt(L_iq^2 - r^2) [m]."""
    L0, r, Liq, _ = _p(geometry)
    m = ops(theta, L0, r, Liq)
    return m.sqrt(L0**2 - r**2) + r * theta + m.sqrt(Liq**2 - r**2)


def hamstrings_length(theta: Expr, geometry: GeometryLike) -> Expr:
    """Eq. 2: L_h = sqrt(L_0^2 + L_ii^2 + 2 L_0 L_ii cos theta) [m]."""
    L0, _, _, Lii = _p(geometry)
    m = ops(theta, L0, Lii)
    return m.sqrt(L0**2 + Lii**2 + 2 * L0 * Lii * m.cos(theta))


def quadriceps_moment_arm(theta: Expr, geometry: GeometryLike) -> Expr:
    """Quadriceps moment arm: the constant pulley radius r, dL_q/dtheta [m]."""
    return _p(geometry)[1] + 0 * theta


def hamstrings_moment_arm(theta: Expr, geometry: GeometryLike) -> Expr:
    """Eq. 4: OH(theta) = L_0 L_ii sin theta / L_h(theta) = -dL_h/dtheta [m]."""
    L0, _, _, Lii = _p(geometry)
    return L0 * Lii * ops(theta, L0, Lii).sin(theta) / hamstrings_length(theta, geometry)


def rest_lengths(geometry: GeometryLike) -> tuple[Expr, Expr]:
    """(L0_q, L0_h): muscle lengths at the rest position theta = 90 deg [m]."""
    return quadriceps_length(REST_ANGLE, geometry), hamstrings_length(REST_ANGLE, geometry)


def strains(theta: Expr, geometry: GeometryLike) -> tuple[Expr, Expr]:
    """Eq. 3: relative elongations (eps_q, eps_h) with respect to the rest lengths."""
    Lq0, Lh0 = rest_lengths(geometry)
    return (quadriceps_length(theta, geometry) - Lq0) / Lq0, (hamstrings_length(theta, geometry) - Lh0) / Lh0


def strain_rates(theta: Expr, omega: Expr, geometry: GeometryLike) -> tuple[Expr, Expr]:
    """(deps_q/dt, deps_h/dt) = (r omega / L0_q, -OH(theta) omega / L0_h) [1/s]."""
    Lq0, Lh0 = rest_lengths(geometry)
    return (
        quadriceps_moment_arm(theta, geometry) * omega / Lq0,
        -hamstrings_moment_arm(theta, geometry) * omega / Lh0,
    )
