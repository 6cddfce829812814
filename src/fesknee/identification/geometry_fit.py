"""Knee geometry (Table 1): Levenberg-Marquardt fit of Eq. 1-2 to muscle-tendon lengths.

The parameters ``(L_0, r, L_iq, L_ii)`` are fitted with
``scipy.optimize.least_squares(method="lm")`` so that Eq. 1 (quadriceps) and
Eq. 2 (hamstrings) match muscle-tendon lengths at several knee angles; each
value comes with its standard deviation in percent (from ``σ² (JᵀJ)⁻¹``), and the
fit is cross-validated on angles not used in it (the chapter's Fig. 4 idea).

The reference lengths are the chapter's Hawkins & Hull (1990) regression: muscle
length as a percentage of the thigh length, linear in the hip and knee angles,
``L = L_thigh (C0 + C1 θ_hip + C2 θ_knee) / 100`` (angles in degrees; the knee
term flexion-positive as here). :func:`regression_lengths` evaluates that form for
the coefficients a user supplies (per muscle: quadriceps, hamstrings); fesknee
ships no coefficient table of its own. A user's own length table (angles and
lengths, for instance from an OpenSim model or imaging) works the same way.

Examples
--------
>>> import numpy as np
>>> from fesknee.model.geometry import quadriceps_length, hamstrings_length
>>> true = (0.3726, 0.0397, 0.0401, 0.0648)
>>> th = np.radians(np.arange(0, 121, 5))
>>> fit = fit_geometry(np.degrees(th), quadriceps_length(th, true), hamstrings_length(th, true))
>>> [round(v, 4) for v in fit.values]
[0.3726, 0.0397, 0.0401, 0.0648]
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.geometry import hamstrings_length, quadriceps_length

__all__ = ["GeometryFit", "fit_geometry", "cross_validate_geometry", "regression_lengths", "GEOMETRY_NAMES"]

GEOMETRY_NAMES = ("thigh_length", "pulley_radius", "quad_insertion", "ham_insertion")
"""Parameter names, as in :class:`~fesknee.model.params.Geometry` (L_0, r, L_iq, L_ii)."""

_START = (0.40, 0.045, 0.05, 0.06)


@dataclass(frozen=True)
class GeometryFit:
    """Fitted geometry with standard deviations.

    Attributes
    ----------
    values : (L_0, r, L_iq, L_ii) [m]
    sd_percent : their standard deviations [% of the value]
    rmse_mm : RMS of the length residuals over both muscles [mm]
    converged : the Levenberg-Marquardt status says so
    n : number of lengths fitted
    """

    values: tuple[float, float, float, float]
    sd_percent: tuple[float, float, float, float]
    rmse_mm: float
    converged: bool
    n: int

    def as_dict(self) -> dict:
        """JSON-ready dict keyed by :data:`GEOMETRY_NAMES` (values, ``<name>_sd_percent``)."""
        out = {k: v for k, v in zip(GEOMETRY_NAMES, self.values, strict=True)}
        out.update({f"{k}_sd_percent": s for k, s in zip(GEOMETRY_NAMES, self.sd_percent, strict=True)})
        out.update(rmse_mm=self.rmse_mm, converged=self.converged, n=self.n)
        return out


def _model(p, th):
    L0, r, Liq, Lii = p
    lq = np.sqrt(max(L0**2 - r**2, 1e-12)) + r * th + np.sqrt(max(Liq**2 - r**2, 0.0))
    return lq, hamstrings_length(th, p)


def _model_d(q, th):
    """Eq. 1-2 in the fitted parametrisation (L_0, r, d, L_ii), d = sqrt(L_iq^2 - r^2).

    L_iq is only slightly larger than r (Table 1: 0.0401 vs 0.0397 m), so fitting
    L_iq directly puts the optimum on the edge of Eq. 1's square root; d is free.
    """
    L0, r, d, Lii = q
    lq = np.sqrt(max(L0**2 - r**2, 1e-12)) + r * th + abs(d)
    return lq, hamstrings_length(th, (L0, r, 0.0, Lii))


def fit_geometry(theta_deg, L_q, L_h, start=_START) -> GeometryFit:
    """Levenberg-Marquardt fit of (L_0, r, L_iq, L_ii) to quadriceps and hamstrings lengths.

    Parameters
    ----------
    theta_deg : (n,) knee flexion angles [deg]
    L_q, L_h : (n,) quadriceps and hamstrings muscle-tendon lengths [m] (NaN = not given)
    start : initial guess (L_0, r, L_iq, L_ii) [m]

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> th = np.arange(0, 121, 5.0)
    >>> true = (0.40, 0.045, 0.047, 0.07)
    >>> lq = quadriceps_length(np.radians(th), true) + rng.normal(0, 2e-4, th.size)
    >>> lh = hamstrings_length(np.radians(th), true) + rng.normal(0, 2e-4, th.size)
    >>> fit = fit_geometry(th, lq, lh)
    >>> fit.converged, max(fit.sd_percent) < 4
    (True, True)
    """
    from scipy.optimize import least_squares

    th = np.radians(np.asarray(theta_deg, dtype=float))
    lq = np.asarray(L_q, dtype=float)
    lh = np.asarray(L_h, dtype=float)
    if not (th.shape == lq.shape == lh.shape):
        raise ValueError("theta_deg, L_q and L_h must have the same length")
    mq, mh = np.isfinite(lq), np.isfinite(lh)
    if mq.sum() < 2 or mh.sum() < 2 or mq.sum() + mh.sum() < 5:
        raise ValueError("need at least 2 lengths per muscle and 5 in all to fit 4 geometry parameters")
    if np.nanmax(np.r_[lq, lh]) > 3:
        raise ValueError("muscle lengths look like millimetres: give metres")

    def resid(q):
        a, b = _model_d(q, th)
        return np.concatenate([(a - lq)[mq], (b - lh)[mh]])

    L0s, rs, Liqs, Liis = (float(v) for v in start)
    q0 = np.array([L0s, rs, np.sqrt(max(Liqs**2 - rs**2, 1e-6)), Liis])
    sol = least_squares(resid, q0, method="lm", x_scale=np.abs(q0), xtol=1e-12, ftol=1e-12, gtol=1e-12)
    L0, r, d, Lii = sol.x
    d = abs(d)
    Liq = float(np.hypot(d, r))
    values = np.array([L0, r, Liq, Lii])
    n, k = sol.fun.size, 4
    rss = float(sol.fun @ sol.fun)
    # covariance in (L0, r, d, Lii), mapped to (L0, r, L_iq, Lii) by the delta method
    G = np.eye(4)
    G[2] = [0.0, r / Liq, d / Liq, 0.0]
    try:
        cov_q = rss / max(n - k, 1) * np.linalg.inv(sol.jac.T @ sol.jac)
        cov = G @ cov_q @ G.T
        sd = 100 * np.sqrt(np.clip(np.diag(cov), 0, None)) / np.abs(values)
    except np.linalg.LinAlgError:
        sd = np.full(4, np.inf)
    return GeometryFit(
        values=_four(values),
        sd_percent=_four(sd),
        rmse_mm=float(1000 * np.sqrt(rss / n)),
        converged=bool(sol.success),
        n=int(n),
    )


def cross_validate_geometry(theta_deg, L_q, L_h, folds: int = 5, seed: int = 0) -> dict:
    """k-fold cross-validation of :func:`fit_geometry` on angles left out of each fit.

    Returns ``rmse_mm`` (pooled RMS prediction error on the left-out angles),
    ``fit_rmse_mm`` (on all angles, fitted on all) and ``param_spread_percent``
    (the largest relative spread of each parameter across folds).

    Examples
    --------
    >>> import numpy as np
    >>> th = np.arange(0, 121, 5.0); true = (0.3726, 0.0397, 0.0401, 0.0648)
    >>> lq, lh = quadriceps_length(np.radians(th), true), hamstrings_length(np.radians(th), true)
    >>> cv = cross_validate_geometry(th, lq, lh)
    >>> cv["rmse_mm"] < 1e-3
    True
    """
    th = np.asarray(theta_deg, float)
    lq, lh = np.asarray(L_q, float), np.asarray(L_h, float)
    rng = np.random.default_rng(seed)
    idx = rng.permutation(th.size)
    errs, vals = [], []
    for f in range(folds):
        test = idx[f::folds]
        train = np.setdiff1d(idx, test)
        fit = fit_geometry(th[train], lq[train], lh[train])
        vals.append(fit.values)
        a, b = _model(fit.values, np.radians(th[test]))
        errs.append(np.concatenate([a - lq[test], b - lh[test]]))
    e = np.concatenate(errs)
    e = e[np.isfinite(e)]
    spread = np.array(vals)
    full = fit_geometry(th, lq, lh)
    return {
        "rmse_mm": float(1000 * np.sqrt(np.mean(e**2))),
        "fit_rmse_mm": full.rmse_mm,
        "param_spread_percent": [float(v) for v in 100 * np.ptp(spread, axis=0) / np.abs(np.mean(spread, axis=0))],
        "folds": folds,
    }


def _four(x) -> tuple[float, float, float, float]:
    a, b, c, d = (float(v) for v in x)  # exactly four (L_0, r, L_iq, L_ii)
    return a, b, c, d


def regression_lengths(theta_knee_deg, thigh_length: float, coefficients: dict, hip_deg: float = 90.0) -> dict:
    """Muscle-tendon lengths [m] of the Hawkins & Hull (1990) regression form.

    ``L = thigh_length * (C0 + C1 * hip_deg + C2 * theta_knee_deg) / 100`` for each
    muscle in ``coefficients`` (``{"quadriceps": (C0, C1, C2), "hamstrings": ...}``),
    the hip flexion ``hip_deg`` fixed (about 90 deg when seated).

    Examples
    --------
    >>> L = regression_lengths([0, 90], 0.4, {"quadriceps": (100.0, 0.0, 0.1)})
    >>> [round(float(v), 3) for v in L["quadriceps"]]
    [0.4, 0.436]
    """
    th = np.asarray(theta_knee_deg, float)
    out = {}
    for name, c in coefficients.items():
        if len(c) != 3:
            raise ValueError(f"coefficients for '{name}' must be (C0, C1, C2), got {c}")
        c0, c1, c2 = c
        out[name] = thigh_length * (c0 + c1 * hip_deg + c2 * th) / 100.0
    return out


def quadriceps_hamstrings(theta_deg, values):
    """(L_q, L_h) [m] of Eq. 1-2 for geometry ``values`` at ``theta_deg`` (convenience)."""
    th = np.radians(np.asarray(theta_deg, float))
    return quadriceps_length(th, tuple(values)), hamstrings_length(th, tuple(values))
