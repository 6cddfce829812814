"""Physics checks of a subject that need the model itself: a passive rest angle between the stops,
and a full model the simulator's fixed-step RK4 can integrate.

Registered with :func:`fesknee.model.params.register_physics_check` when :mod:`fesknee.model` is
imported, they run whenever a :class:`~fesknee.model.params.Subject` is validated (loaded, replaced,
scaled). Integrability: the largest |lambda| of the Jacobian of Eq. 9-10 (:data:`~fesknee.model.knee.
FULL_JAC`) over probe states across the joint's range must satisfy |lambda| h <= :data:`RK4_STABLE_RADIUS`
with h = :data:`INTEGRATOR_STEP_S`; a refusal names the single field change that fixes it (inertia up,
stop damping or viscosity down) with its bound for that subject.

Examples
--------
>>> from fesknee.model.params import load_subject
>>> rate, x = fastest_mode(load_subject("healthy"))
>>> bool(rate * INTEGRATOR_STEP_S < RK4_STABLE_RADIUS)
True
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from .knee import FULL_JAC, Params, knee_torques, unpack
from .params import _MODELS, PARAM_NAMES, Subject, refuse, register_physics_check
from .state import F_Q, OMEGA, THETA

__all__ = [
    "INTEGRATOR_STEP_S",
    "RK4_STABLE_RADIUS",
    "THETA_RANGE_DEG",
    "fastest_mode",
    "check_rest_angle",
    "check_integrable",
    "stiffness_bound",
]

INTEGRATOR_STEP_S = 2e-3
"""The plant's fixed RK4 step [s] (``fesknee.simulation.integrate.MAX_STEP``; a test keeps them equal)."""

RK4_STABLE_RADIUS = 2.5
"""Largest |lambda h| accepted: the classical RK4 is stable on the whole left half-disc of radius 2.6
(|R(z)| <= 0.98) and on none of radius 2.7; 2.5 keeps |R(z)| <= 0.88."""


def _passive_torque_deg(subject: Subject, theta_deg: float) -> float:
    """The passive knee torque [N m] at rest at ``theta_deg`` (the model's own function)."""
    return float(knee_torques(np.radians(theta_deg), 0.0, 0.0, 0.0, 0.0, subject))


THETA_RANGE_DEG = (-10.0, 160.0)
"""Knee angles a run may start from or be asked to reach (scenario files, the command line) [deg]."""

PROBE_OMEGA = 10.0
"""Largest knee speed of the probe states [rad/s] (a released pendulum reaches about 6 rad/s)."""


def _probe_states(P: Params) -> tuple[np.ndarray, np.ndarray]:
    """States (6, k) and inputs (5, k) across the joint's range where the Jacobian is evaluated.

    Angles span the stops, the range a run may start in (:data:`THETA_RANGE_DEG`), and go past each
    stop by the depth where it balances the largest torque (gravity and both muscles at F0);
    velocities -10, 0, 10 rad/s; muscles relaxed, or both at full stiffness, 90 % of F0, full
    recruitment and contracting.
    """
    lo, hi = np.radians(P.passive.extension_stop_deg), np.radians(P.passive.flexion_stop_deg)
    thetas = list(np.linspace(lo, hi, 9)) + list(np.radians(THETA_RANGE_DEG))
    if P.passive.stop_stiffness > 0:
        s, g = P.segment, P.geometry
        tau = s.mass * s.gravity * s.com_distance + g.pulley_radius * P.quadriceps.max_force
        tau += (g.thigh_length * g.ham_insertion / abs(g.thigh_length - g.ham_insertion)) * P.hamstrings.max_force
        depth = min(float(np.sqrt(tau / P.passive.stop_stiffness)), np.radians(15.0))
        thetas += [lo - depth, hi + depth]
    q, h = P.quadriceps, P.hamstrings
    xs, us = [], []
    for th in thetas:
        for om in (-PROBE_OMEGA, 0.0, PROBE_OMEGA):
            xs.append([0.0, 0.0, 0.0, 0.0, th, om])
            us.append([-q.relaxation_rate, 0.0, -h.relaxation_rate, 0.0, 0.0])
            xs.append([q.max_stiffness, h.max_stiffness, 0.9 * q.max_force, 0.9 * h.max_force, th, om])
            us.append([q.contraction_rate, 1.0, h.contraction_rate, 1.0, 0.0])
    return np.array(xs).T, np.array(us).T


@functools.lru_cache(maxsize=8)
def _jacobian_map(k: int) -> ca.Function:
    """The full model's Jacobians at k states in one call (built once per k: building costs milliseconds)."""
    return FULL_JAC.map(k)


def fastest_mode(subject_or_vector: Subject | np.ndarray) -> tuple[float, np.ndarray]:
    """(max |lambda| [1/s], the state where it occurs) over the full model's Jacobians at the probe states.

    RK4 with step h integrates the model stably when ``max |lambda| * h <= RK4_STABLE_RADIUS``.
    """
    p = subject_or_vector.vector() if isinstance(subject_or_vector, Subject) else np.asarray(subject_or_vector)
    X, U = _probe_states(unpack(p))
    k = X.shape[1]
    A, _ = _jacobian_map(k)(X, U, np.repeat(p[:, None], k, axis=1))
    A = np.asarray(A).reshape(6, k, 6).transpose(1, 0, 2)
    ev = np.abs(np.linalg.eigvals(A))
    ev[~np.isfinite(ev)] = np.inf
    i = np.unravel_index(int(np.argmax(ev)), ev.shape)
    return float(ev[i]), X[:, i[0]]


_STIFFNESS_REMEDIES = (  # (field, direction): which single changes can make the model integrable
    ("segment.inertia", +1),
    ("passive.stop_damping", -1),
    ("passive.viscosity", -1),
)


def _bounds(name: str) -> tuple[float | None, float | None]:
    """(lower, upper) bound of field ``name`` in the schema."""
    part, field = name.split(".")
    lo = hi = None
    for m in _MODELS[part].model_fields[field].metadata:
        for attr in ("gt", "ge"):
            if getattr(m, attr, None) is not None:
                lo = getattr(m, attr)
        for attr in ("lt", "le"):
            if getattr(m, attr, None) is not None:
                hi = getattr(m, attr)
    return lo, hi


def _unit(name: str) -> str:
    """The unit of field ``name`` ("part.field") in the schema, or ""."""
    part, field = name.split(".")
    extra = _MODELS[part].model_fields[field].json_schema_extra
    return str(extra.get("unit", "")) if isinstance(extra, dict) else ""


def stiffness_bound(p: np.ndarray, name: str, direction: int, limit: float) -> float | None:
    """The bound on field ``name`` of parameter vector ``p`` (the others fixed), within its schema range,
    where the fastest mode is ``limit`` [1/s], moving it up (``direction`` +1) or down (-1) from its
    value in ``p``, which must be too stiff; None if not even the range's end makes it integrable."""
    i = PARAM_NAMES.index(name)
    lo, hi = _bounds(name)
    q = p.copy()
    end = hi if direction > 0 else (lo or 0.0)
    if end is None:  # no upper bound in the schema: no end of the range to try
        raise ValueError(f"{name} has no upper bound in the schema: a stiffness remedy needs one")
    q[i] = float(end)
    if fastest_mode(q)[0] > limit:
        return None
    good, bad = float(q[i]), float(p[i])
    for _ in range(40):
        mid = float(np.sqrt(good * bad)) if good > 0 and bad > 0 else 0.5 * (good + bad)
        q[i] = mid
        if fastest_mode(q)[0] <= limit:
            good = mid
        else:
            bad = mid
    return good


def check_integrable(subject: Subject) -> None:
    """Refuse ``subject`` (a located validation error) if RK4 at :data:`INTEGRATOR_STEP_S` cannot integrate it."""
    limit = RK4_STABLE_RADIUS / INTEGRATOR_STEP_S
    rate, x = fastest_mode(subject)
    if rate <= limit:
        return
    p = subject.vector()
    remedies = []
    for name, direction in _STIFFNESS_REMEDIES:
        bound = stiffness_bound(p, name, direction, limit)
        if bound is not None:
            value = p[PARAM_NAMES.index(name)]
            cost = abs(np.log(max(bound, 1e-300) / value)) if value > 0 else np.inf
            remedies.append((cost, name, direction, bound))
    remedies.sort()
    where = f"at theta = {np.degrees(x[THETA]):.0f} deg, omega = {x[OMEGA]:g} rad/s" + (
        ", muscles contracting" if x[F_Q] > 0 else ", muscles relaxed"
    )
    head = (
        f"too stiff for fesknee's fixed-step RK4 ({INTEGRATOR_STEP_S * 1e3:g} ms steps): the full model's "
        f"fastest mode is {rate:.3g} 1/s ({where}); RK4 is stable up to {limit:.0f} 1/s"
    )
    if not remedies:
        refuse(("segment", "inertia"), subject.segment.inertia, head + "; no single field within its range fixes it")
    unit = {n: _unit(n) for _, n, _, _ in remedies}
    text = [f"{n.split('.')[1]} {'>=' if d > 0 else '<='} {b:.3g} {unit[n]}" for _, n, d, b in remedies]
    first = remedies[0][1]
    others = "".join(f", or {n} {'>=' if d > 0 else '<='} {b:.3g} {unit[n]}" for _, n, d, b in remedies[1:])
    refuse(
        tuple(first.split(".")),
        subject.get(first),
        f"{subject.get(first):g} {unit[first]} makes the subject {head} (allowed for this subject: {text[0]}{others})",
    )


def check_rest_angle(subject: Subject) -> None:
    """Refuse ``subject`` unless its passive knee has a rest angle strictly between its stops (the passive
    torque flexes at the extension stop and extends at the flexion stop)."""
    lo, hi = subject.passive.extension_stop_deg, subject.passive.flexion_stop_deg
    t_lo, t_hi = _passive_torque_deg(subject, lo), _passive_torque_deg(subject, hi)
    if not (t_lo > 0 > t_hi):
        which = "extension" if t_lo <= 0 else "flexion"
        refuse(
            ("passive",),
            None,
            f"the passive knee has no rest angle between its stops ({lo:g} to {hi:g} deg): gravity, "
            f"stiffness and baseline torque push it past the {which} stop (torque {t_lo:.3g} N m at "
            f"{lo:g} deg, {t_hi:.3g} N m at {hi:g} deg; positive flexes): check passive.baseline_torque, "
            "passive.stiffness, passive.rest_angle_deg and segment.thigh_inclination_deg",
        )


register_physics_check(check_rest_angle)
register_physics_check(check_integrable)
