"""Force-length width b_l (Eq. 12) from an isometric force-angle table.

Eq. 12: ``F(L) = F_max exp(-((L / L0 - 1) / b_l)^2)`` with ``L`` the muscle length
at the knee angle (Eq. 1 or Eq. 2) and ``L0`` its length at the rest position
(90 deg, docs/conventions.md). Given isometric forces at several angles under the same
stimulation (or joint torques, divided by the muscle's moment arm), ``F_max`` and
``b_l`` are fitted by nonlinear least squares, with standard deviations in percent.

Examples
--------
>>> import numpy as np
>>> from fesknee.model.params import load_subject
>>> g = load_subject("healthy").geometry
>>> th = np.arange(20, 121, 10.0)
>>> F = isometric_force(th, g, "quadriceps", 500.0, 0.3)
>>> fit = fit_force_length(th, F, g, "quadriceps")
>>> round(fit["b_l"], 3), round(fit["F_max"], 1)
(0.3, 500.0)
"""

from __future__ import annotations

import numpy as np

from ..model import geometry as geo

__all__ = ["fit_force_length", "isometric_force", "muscle_forces"]


def _lbar(theta_deg, geometry, muscle: str):
    th = np.radians(np.asarray(theta_deg, float))
    Lq0, Lh0 = geo.rest_lengths(geometry)
    if muscle == "quadriceps":
        return geo.quadriceps_length(th, geometry) / Lq0, geo.quadriceps_moment_arm(th, geometry)
    if muscle == "hamstrings":
        return geo.hamstrings_length(th, geometry) / Lh0, geo.hamstrings_moment_arm(th, geometry)
    raise ValueError(f"muscle must be 'quadriceps' or 'hamstrings', got '{muscle}'")


def isometric_force(theta_deg, geometry, muscle: str, F_max: float, b_l: float) -> np.ndarray:
    """Eq. 12 force [N] at knee angles ``theta_deg`` (for synthetic tables and checks)."""
    lbar, _ = _lbar(theta_deg, geometry, muscle)
    return F_max * np.exp(-(((lbar - 1.0) / b_l) ** 2))


def muscle_forces(theta_deg, values, geometry, muscle: str, kind: str = "force") -> np.ndarray:
    """The muscle's forces [N] from forces (``kind="force"``) or knee torques [N m] over its moment arm."""
    if kind not in ("force", "torque"):
        raise ValueError(f"kind must be 'force' or 'torque', got '{kind}'")
    y = np.asarray(values, float)
    return np.abs(y) / _lbar(theta_deg, geometry, muscle)[1] if kind == "torque" else y


def fit_force_length(theta_deg, values, geometry, muscle: str, kind: str = "force") -> dict:
    """Fit ``F_max`` and ``b_l`` of Eq. 12 to isometric forces (or torques) at several angles.

    Parameters
    ----------
    theta_deg : (n,) knee flexion angles [deg], n >= 3
    values : (n,) isometric forces [N] (``kind="force"``) or knee torques [N m] (``kind="torque"``)
    geometry : :class:`~fesknee.model.params.Geometry` or (L_0, r, L_iq, L_ii)
    muscle : ``"quadriceps"`` or ``"hamstrings"``

    Returns
    -------
    dict with ``F_max`` [N], ``b_l`` [1], ``F_max_sd_percent``, ``b_l_sd_percent``, ``rmse_N``, ``converged``
    """
    from scipy.optimize import least_squares

    th = np.asarray(theta_deg, float)
    y = np.asarray(values, float)
    if th.shape != y.shape or th.size < 3:
        raise ValueError("need at least 3 (angle, force) pairs of equal length")
    if not np.all(np.isfinite(y)) or not np.all(np.isfinite(th)):
        raise ValueError("the force table has missing values")
    lbar, _ = _lbar(th, geometry, muscle)
    F = muscle_forces(th, y, geometry, muscle, kind)
    spread = np.ptp(lbar)
    if spread < 1e-3:
        raise ValueError("the angles span too small a range of muscle lengths to identify b_l")

    def resid(p):
        return p[0] * np.exp(-(((lbar - 1.0) / p[1]) ** 2)) - F

    x0 = np.array([max(F.max(), 1e-6), max(spread, 0.05)])
    sol = least_squares(resid, x0, method="lm", x_scale=x0)
    n = F.size
    rss = float(sol.fun @ sol.fun)
    try:
        cov = rss / max(n - 2, 1) * np.linalg.inv(sol.jac.T @ sol.jac)
        sd = 100 * np.sqrt(np.clip(np.diag(cov), 0, None)) / np.abs(sol.x)
    except np.linalg.LinAlgError:
        sd = np.array([np.inf, np.inf])
    return {
        "F_max": float(sol.x[0]),
        "b_l": float(abs(sol.x[1])),
        "F_max_sd_percent": float(sd[0]),
        "b_l_sd_percent": float(sd[1]),
        "rmse_N": float(np.sqrt(rss / n)),
        "converged": bool(sol.success),
    }
