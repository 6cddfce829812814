"""The passive knee, written once: gravity, joint elasticity and viscosity, baseline torque, stops.

The torque on the shank without muscle forces (Eq. 5 with F_q = F_h = 0, Eq. 11; docs/conventions.md)::

    τ_p(θ, ω) = m g l cos(θ + α) − K_e (θ − θ_r) + τ_0 − F_v ω + τ_stop(θ, ω)

α (``segment.thigh_inclination_deg``), θ_r (``passive.rest_angle_deg``) and τ_0
(``passive.baseline_torque``) are 0 in the chapter, which gives Eq. 11 exactly; τ_stop is
zero inside the range of motion. :func:`passive_torque` is what the full model
(:func:`fesknee.model.knee.knee_torques`), the reduced model, the pendulum fit and the
synthetic trials evaluate; :func:`mechanical_energy` and :func:`passive_equilibrium` follow
from it.

The identification fits one of the :data:`STRUCTURES` of the joint terms (``chapter``,
``rest-angle``, ``baseline-torque``). Each is linear in its parameters through the affine
form τ_joint = −K_e θ + c − F_v ω, so one :class:`Structure` object gives the regressors,
the parameter maps and the subject fields for every structure.

Examples
--------
>>> import numpy as np
>>> from fesknee.model.params import load_subject
>>> s = load_subject("healthy")
>>> rest = passive_equilibrium(s)
>>> round(float(np.degrees(rest)), 2)     # gravity against K_e theta: 1.6 deg short of 90
88.39
>>> abs(float(passive_torque(rest, 0.0, s.segment, s.passive))) < 1e-9
True
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from ._math import Expr, ops

__all__ = [
    "REST",
    "rest_angle_deg",
    "angle_or_rest_deg",
    "DEG",
    "PassiveTerms",
    "Structure",
    "STRUCTURES",
    "structure",
    "affine_terms",
    "gravity_torque",
    "joint_torque",
    "joint_stop_torque",
    "passive_torque",
    "mechanical_energy",
    "passive_equilibrium",
]

DEG = math.pi / 180
"""One degree in radians (the schema stores a few angles in degrees, ``*_deg``)."""


@dataclass(frozen=True)
class PassiveTerms:
    """Joint terms shaped like :class:`~fesknee.model.params.Passive` (numbers or CasADi symbols).

    The default has no joint stops (zero stop stiffness and damping): the pendulum of Eq. 11.
    """

    viscosity: Any = 0.0
    stiffness: Any = 0.0
    rest_angle_deg: Any = 0.0
    baseline_torque: Any = 0.0
    extension_stop_deg: float = -180.0
    flexion_stop_deg: float = 360.0
    stop_stiffness: float = 0.0
    stop_damping: float = 0.0


def gravity_torque(theta: Expr, segment: Any) -> Expr:
    """m g l cos(θ + α) [N m]: gravity on the shank, α the thigh's inclination below the horizontal."""
    m = ops(theta, segment.mass, segment.thigh_inclination_deg)
    return segment.mass * segment.gravity * segment.com_distance * m.cos(theta + segment.thigh_inclination_deg * DEG)


def joint_torque(theta: Expr, omega: Expr, passive: Any) -> Expr:
    """−K_e (θ − θ_r) + τ_0 − F_v ω [N m]: the joint's elasticity, baseline torque and viscosity."""
    return (
        -passive.stiffness * (theta - passive.rest_angle_deg * DEG)
        + passive.baseline_torque
        - passive.viscosity * omega
    )


def joint_stop_torque(theta: Expr, passive: Any, omega: Expr = 0.0) -> Expr:
    """Soft end-of-range stops [N m], zero inside [extension_stop_deg, flexion_stop_deg] (Eq. 5 unchanged there).

    Past a stop by δ [rad]: k_stop δ² pushing back, and Hunt-Crossley damping -c_stop δ ω, so an
    impact dissipates energy and the restoring torque stays continuous at the stop.
    """
    m = ops(theta, omega, passive.stop_stiffness)
    lo, hi = passive.extension_stop_deg * DEG, passive.flexion_stop_deg * DEG
    d_lo, d_hi = m.fmax(0.0, lo - theta), m.fmax(0.0, theta - hi)
    return passive.stop_stiffness * (d_lo**2 - d_hi**2) - passive.stop_damping * (d_lo + d_hi) * omega


def passive_torque(theta: Expr, omega: Expr, segment: Any, passive: Any) -> Expr:
    """τ_p(θ, ω) [N m] of the module docstring: gravity + joint terms + stops (positive flexes).

    ``segment`` and ``passive`` are a subject's parts (or anything with their fields:
    :class:`PassiveTerms`, :func:`fesknee.model.knee.unpack`'s namespaces); θ in rad, ω in rad/s.
    """
    return (
        gravity_torque(theta, segment) + joint_torque(theta, omega, passive) + joint_stop_torque(theta, passive, omega)
    )


def mechanical_energy(theta: Expr, omega: Expr, subject: Any) -> np.ndarray:
    """E = I ω²/2 − m g l sin(θ + α) + K_e (θ − θ_r)²/2 − τ_0 θ + stop energy [J].

    The potential is minus the integral of the conservative part of :func:`passive_torque`, so without
    muscles dE/dt = −F_v ω² − c_stop δ ω² <= 0 (δ the penetration past a stop).
    """
    s, k = subject.segment, subject.passive
    theta, omega = np.asarray(theta), np.asarray(omega)
    lo, hi = k.extension_stop_deg * DEG, k.flexion_stop_deg * DEG
    stops = k.stop_stiffness / 3 * (np.fmax(0, lo - theta) ** 3 + np.fmax(0, theta - hi) ** 3)
    energy: np.ndarray = (
        0.5 * s.inertia * omega**2
        - s.mass * s.gravity * s.com_distance * np.sin(theta + s.thigh_inclination_deg * DEG)
        + 0.5 * k.stiffness * (theta - k.rest_angle_deg * DEG) ** 2
        - k.baseline_torque * theta
        + stops
    )
    return energy


def passive_equilibrium(subject: Any, segment: Any = None, passive: Any = None) -> float:
    """The angle [rad] where the shank rests without muscles: :func:`passive_torque` (θ, 0) = 0.

    A little under 90° in the chapter (K_e θ shifts it by 1.6° for the healthy subject). ``segment``
    and ``passive`` override the subject's parts. Raises ``ValueError`` when no rest angle lies in
    [−45°, 180°] (a passive structure with no stops that never balances gravity there).
    """
    from scipy.optimize import brentq

    seg = subject.segment if segment is None else segment
    pas = subject.passive if passive is None else passive

    def f(th: float) -> float:
        return float(passive_torque(th, 0.0, seg, pas))

    lo, hi = -math.pi / 4, math.pi
    if not f(lo) * f(hi) < 0:
        raise ValueError("no passive rest angle between -45 and 180 deg: gravity and the joint torque never balance")
    return float(brentq(f, lo, hi, xtol=1e-12))


# --------------------------------------------------------------------------- structures


@dataclass(frozen=True)
class Structure:
    """A passive structure: which of the joint terms a fit estimates, and every map it needs.

    Parameters are a subset of ``F_v`` [N m s/rad], ``K_e`` [N m/rad], ``theta_r`` [rad] and
    ``tau_0`` [N m]. The linear parameters ``beta`` are the affine form's (F_v, K_e, c) that the
    structure has: ``c`` is carried by ``theta_r`` (c = K_e θ_r) or by ``tau_0`` (c = τ_0).

    Examples
    --------
    >>> st = STRUCTURES["rest-angle"]
    >>> st.to_affine((0.1, 2.0, 1.5))
    (0.1, 2.0, 3.0)
    >>> st.subject_values((0.1, 2.0, np.pi / 2))["passive.rest_angle_deg"]
    90.0
    >>> STRUCTURES["baseline-torque"].affine_matrix.tolist()
    [[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]]
    """

    name: str
    params: tuple[str, ...]
    units: tuple[str, ...]
    equation: str

    @property
    def affine_matrix(self) -> np.ndarray:
        """A with (F_v, K_e, c) = A @ beta (a selection matrix, 3 x len(params))."""
        rows = [0] + ([1] if "K_e" in self.params else []) + ([2] if self.offset else [])
        A = np.zeros((3, len(rows)))
        A[rows, range(len(rows))] = 1.0
        return A

    @property
    def offset(self) -> str | None:
        """The parameter carrying the affine offset c: ``"theta_r"``, ``"tau_0"`` or None."""
        return next((p for p in ("theta_r", "tau_0") if p in self.params), None)

    def named(self, p: Sequence[float] | np.ndarray) -> dict[str, Any]:
        """Parameters ``p`` (in :attr:`params` order) by name, the absent ones 0."""
        if len(p) != len(self.params):
            raise ValueError(f"structure '{self.name}' has {len(self.params)} parameters {self.params}, got {len(p)}")
        return {"F_v": 0.0, "K_e": 0.0, "theta_r": 0.0, "tau_0": 0.0, **dict(zip(self.params, p, strict=True))}

    def to_affine(self, p: Sequence[float] | np.ndarray) -> tuple[Any, ...]:
        """(F_v, K_e, c) of τ_joint = −K_e θ + c − F_v ω."""
        v = self.named(p)
        return (v["F_v"], v["K_e"], v["K_e"] * v["theta_r"] + v["tau_0"])

    def beta(self, p: Sequence[float] | np.ndarray) -> np.ndarray:
        """The linear parameters (the affine components this structure has)."""
        return np.asarray(self.affine_matrix.T @ np.asarray(self.to_affine(p), dtype=float), dtype=float)

    def from_beta(self, beta: npt.ArrayLike, cov: npt.ArrayLike) -> tuple[dict[str, float], dict[str, float]]:
        """Parameters and their sd [% of the value] from the linear ones and their covariance.

        θ_r = c / K_e and its sd by the delta method; the others are linear parameters themselves.
        """
        beta = np.asarray(beta, dtype=float)
        F_v, K_e, c = self.affine_matrix @ beta
        G = np.eye(len(beta))  # d(params)/d(beta)
        values = list(beta)
        if self.offset == "theta_r":
            values[-1] = c / K_e if K_e != 0 else float("nan")
            G[-1] = [0.0, -c / K_e**2, 1.0 / K_e] if K_e != 0 else np.nan
        sds = np.sqrt(np.clip(np.diag(G @ np.asarray(cov, dtype=float) @ G.T), 0, None))
        params = {n: float(v) for n, v in zip(self.params, values, strict=True)}
        sd = {n: _percent(s, v) for n, s, v in zip(self.params, sds, values, strict=True)}
        return params, sd

    def regressors(self, theta: npt.ArrayLike, omega: npt.ArrayLike) -> np.ndarray:
        """Φ with τ_joint = Φ @ beta: columns of [−ω, −θ, 1] that the structure has."""
        phi = np.column_stack([-np.asarray(omega), -np.asarray(theta), np.ones_like(theta)])
        return np.asarray(phi @ self.affine_matrix, dtype=float)

    def terms(self, p: Sequence[float] | np.ndarray) -> PassiveTerms:
        """The joint terms of parameters ``p`` (no stops)."""
        v = self.named(p)
        return PassiveTerms(v["F_v"], v["K_e"], v["theta_r"] / DEG, v["tau_0"])

    def subject_values(self, p: Sequence[float] | np.ndarray) -> dict[str, float]:
        """The subject fields ``passive.*`` that parameters ``p`` set (the absent ones 0)."""
        t = self.terms(p)
        names = ("viscosity", "stiffness", "rest_angle_deg", "baseline_torque")
        return {f"passive.{n}": float(getattr(t, n)) for n in names}


def _percent(sd: float, value: float) -> float:
    return float(100 * sd / abs(value)) if value != 0 and np.isfinite(value) and np.isfinite(sd) else float("inf")


STRUCTURES: dict[str, Structure] = {
    s.name: s
    for s in (
        Structure("chapter", ("F_v", "K_e"), ("N m s/rad", "N m/rad"), "tau_p = -K_e theta - F_v omega  (Eq. 11)"),
        Structure(
            "rest-angle",
            ("F_v", "K_e", "theta_r"),
            ("N m s/rad", "N m/rad", "rad"),
            "tau_p = -K_e (theta - theta_r) - F_v omega",
        ),
        Structure("baseline-torque", ("F_v", "tau_0"), ("N m s/rad", "N m"), "tau_p = tau_0 - F_v omega"),
    )
}
"""The passive structures, by name (all with gravity ``m g l cos(theta + alpha)``)."""


def structure(name: str) -> Structure:
    """The structure called ``name``, or a ``ValueError`` listing them."""
    if name not in STRUCTURES:
        raise ValueError(f"unknown passive structure '{name}': use one of {', '.join(STRUCTURES)}")
    return STRUCTURES[name]


def affine_terms(F_v: float, K_e: float, c: float) -> PassiveTerms:
    """Joint terms of the affine form −K_e θ + c − F_v ω (every structure, linearly; CasADi-friendly)."""
    return PassiveTerms(viscosity=F_v, stiffness=K_e, baseline_torque=c)


def rest_angle_deg(subject: Any) -> float:
    """``subject``'s passive rest angle [deg] (:func:`passive_equilibrium`), rounded to 1e-9 deg so that it
    reads the same in every file: what a ``"rest"`` angle stands for (a scenario's, ``fesknee run
    --theta0-deg rest``); an external plant (an OpenSim leg) gives its own ``rest_angle()``."""
    own = getattr(subject, "rest_angle", None)
    return round(math.degrees(own() if callable(own) else passive_equilibrium(subject)), 9)


REST: Final = "rest"
"""The value of an angle (a scenario's field, ``fesknee run --theta0-deg``) that means the subject's
passive rest angle."""


def angle_or_rest_deg(angle: float | str, subject: Any) -> float:
    """``angle`` [deg], or ``subject``'s passive rest angle where it is :data:`REST`: the one place
    ``"rest"`` becomes a number.

    >>> from fesknee.model.params import load_subject
    >>> angle_or_rest_deg(45.0, load_subject("healthy"))
    45.0
    """
    return rest_angle_deg(subject) if angle == REST else float(angle)
