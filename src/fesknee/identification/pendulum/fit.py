"""Pendulum test: F_v and K_e by linear least squares on Eq. 11, clinical metrics, re-simulation.

The passive pendulum (Eq. 11 in the flexion convention of docs/conventions.md; the thigh inclined by
``alpha`` below the horizontal, 0 for the chapter's seated subject)::

    I θ̈ = m g l cos(θ + α) + τ_p(θ, θ̇)

with the joint torque ``τ_p`` of one of the :data:`STRUCTURES` (defined, with the passive torque
itself, once in :mod:`fesknee.model.passive`):

``chapter``          τ_p = − K_e θ − F_v θ̇              (Eq. 11; stiffness about full extension)
``rest-angle``       τ_p = − K_e (θ − θ_r) − F_v θ̇      (stiffness about a rest angle θ_r)
``baseline-torque``  τ_p = τ_0 − F_v θ̇                  (a constant baseline torque)

Every structure is linear in its parameters once I, m, l are known: :func:`fit_linear` is linear
least squares on the filtered angle and its derivatives; :func:`refine` fits the trajectory
(single shooting, ``scipy.optimize.least_squares``; RK4 of ``rk4_expr``, exact sensitivities).

Examples
--------
>>> import numpy as np
>>> from fesknee.model.params import load_subject
>>> s = load_subject("healthy")
>>> t = np.arange(0, 20, 0.02)
>>> th = simulate_pendulum(t, np.radians(45), 0.0, s.segment, "chapter", (0.0838, 0.17))
>>> round(float(np.degrees(th.max())), 0)
127.0
>>> fit = fit_linear(t, np.degrees(th), s.segment, release_time=0.0)
>>> round(fit.params["F_v"], 2), round(fit.params["K_e"], 2)
(0.09, 0.17)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from types import SimpleNamespace

import casadi as ca
import numpy as np

from ...model.passive import STRUCTURES, Structure, affine_terms, gravity_torque, passive_torque
from ...model.passive import structure as get_structure
from ...simulation.integrate import rk4_expr
from ..kinematics import DEFAULT_CUTOFF_HZ, derivatives, detect_release, lowpass

__all__ = [
    "STRUCTURES",
    "Structure",
    "PendulumFit",
    "PENDULUM_STEP",
    "simulate_pendulum",
    "fit_linear",
    "refine",
    "clinical_metrics",
    "fit_window",
    "MIN_FIT_SECONDS",
    "SUBSTEPS",
]

MIN_FIT_SECONDS = 2.0
"""Shortest swing after release that can be fitted [s] (about two pendulum periods)."""

SUBSTEPS = 4
"""RK4 steps per sample interval of the pendulum model (at 50 Hz the error is below 1e-6 rad)."""


def _pendulum_rhs(z, a, s):
    """d(θ, ω)/dt of the pendulum: the passive torque of :mod:`fesknee.model.passive` over I.

    ``a`` = (F_v, K_e, c) of the affine joint torque (every structure), ``s`` = (I, m, g, l, α [deg]).
    """
    seg = SimpleNamespace(inertia=s[0], mass=s[1], gravity=s[2], com_distance=s[3], thigh_inclination_deg=s[4])
    return ca.vertcat(z[1], passive_torque(z[0], z[1], seg, affine_terms(a[0], a[1], a[2])) / s[0])


def _step_functions():
    z, a, s, h = ca.SX.sym("z", 2), ca.SX.sym("a", 3), ca.SX.sym("s", 5), ca.SX.sym("h")
    z1 = rk4_expr(lambda zz: _pendulum_rhs(zz, a, s), z, h, SUBSTEPS)
    step = ca.Function("pendulum_step", [z, a, s, h], [z1], ["z", "a", "s", "h"], ["z_next"])
    # the same step carrying the sensitivities S = d z / d (z0, a) (forward, exact): single shooting
    S = ca.SX.sym("S", 2, 5)
    S1 = ca.jacobian(z1, z) @ S + ca.horzcat(ca.SX.zeros(2, 2), ca.jacobian(z1, a))
    zs = ca.vertcat(z, ca.vec(S))
    sens = ca.Function("pendulum_step_sens", [zs, a, s, h], [ca.vertcat(z1, ca.vec(S1))])
    return step, sens


PENDULUM_STEP, _SENS_STEP = _step_functions()
"""CasADi function (z, a, s, h) -> z after h seconds: z = (θ, ω), a = (F_v, K_e, c), s = (I, m, g, l, α_deg)."""


def _segment_vector(segment, inclination: float) -> np.ndarray:
    """(I, m, g, l, α [deg]) from a Segment-like object or a tuple (I, m, l[, g]); α given in rad."""
    if hasattr(segment, "inertia"):
        values = (segment.inertia, segment.mass, segment.gravity, segment.com_distance)
    else:
        inertia, mass, lever, *rest = segment
        values = (inertia, mass, rest[0] if rest else 9.81, lever)
    return np.array([*values, math.degrees(inclination)], dtype=float)


def _steps(t) -> np.ndarray:
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or len(t) < 2 or not np.all(np.diff(t) > 0):
        raise ValueError("t must be at least two increasing sample times")
    return np.diff(t)


def simulate_pendulum(t, theta0: float, omega0: float, segment, structure: str, p, inclination: float = 0.0):
    """Knee angle [rad] of the passive pendulum at times ``t`` (RK4, :data:`SUBSTEPS` per interval).

    Parameters
    ----------
    t : (n,) increasing sample times [s]; the pendulum starts at ``t[0]``
    theta0, omega0 : initial angle [rad] and velocity [rad/s]
    segment : a :class:`~fesknee.model.params.Segment` or ``(I, m, l[, g])``
    structure, p : passive structure name and its parameters (see :data:`STRUCTURES`)
    inclination : thigh inclination below the horizontal [rad]

    Returns
    -------
    (n,) angle [rad]; NaN from the first sample where the integration diverged.

    Examples
    --------
    >>> import numpy as np
    >>> th = simulate_pendulum(np.arange(0, 2, 0.02), np.pi / 2, 0.0, (0.17, 4.9, 0.19), "baseline-torque", (0.1, 0.0))
    >>> float(np.ptp(th)) < 1e-12       # hanging at rest, no baseline torque: stays put
    True
    """
    a = np.asarray(get_structure(structure).to_affine(tuple(float(v) for v in p)), dtype=float)
    h = _steps(t).reshape(1, -1)
    Z = np.asarray(PENDULUM_STEP.mapaccum(h.shape[1])([theta0, omega0], a, _segment_vector(segment, inclination), h))
    out = np.concatenate([[float(theta0)], Z[0]])
    bad = ~(np.abs(out) < 1e3)
    if bad.any():
        out[int(np.argmax(bad)) :] = np.nan
    return out


@dataclass
class PendulumFit:
    """Result of a pendulum-test fit.

    Attributes
    ----------
    structure : passive structure name
    params : parameter name -> value (SI units; ``theta_r`` in rad)
    sd_percent : parameter name -> standard deviation in percent of the value
    release_time : detected or given release [s]
    start_time : first sample of the fit and of the re-simulation [s]
    theta0, omega0 : initial state of the re-simulation [rad], [rad/s]
    inclination : thigh inclination below the horizontal used for gravity [rad]
    time, theta_meas, theta_sim : fitted window, measured and re-simulated angle [deg]
    fit_rmse_deg : RMS of ``theta_sim - theta_meas`` [deg]
    cutoff : low-pass cutoff used [Hz]
    converged : whether the (nonlinear) refinement converged; True for the linear fit
    method : ``"linear"`` or ``"trajectory"``
    aic, bic : information criteria of the trajectory fit (lower is better)
    """

    structure: str
    params: dict[str, float]
    sd_percent: dict[str, float]
    release_time: float
    start_time: float
    theta0: float
    omega0: float
    inclination: float
    time: np.ndarray
    theta_meas: np.ndarray
    theta_sim: np.ndarray
    fit_rmse_deg: float
    cutoff: float
    converged: bool = True
    method: str = "linear"
    aic: float = float("nan")
    bic: float = float("nan")
    message: str = ""
    extra: dict = field(default_factory=dict)

    def vector(self) -> tuple[float, ...]:
        """Parameters in the structure's order."""
        return tuple(self.params[n] for n in STRUCTURES[self.structure].params)


def fit_window(time, release_time: float, cutoff: float) -> tuple[int, int]:
    """Index range ``[i0, i1)`` of the samples fitted after release.

    The window starts ``max(0.1 s, 1/cutoff)`` after release: the release is a
    step in acceleration that the zero-phase filter smears over about
    ``1/cutoff`` on both sides, so the samples nearer to it carry filter
    transients rather than Eq. 11. It ends ``1/cutoff`` before the end of the
    recording (the filter's end transient).

    Examples
    --------
    >>> import numpy as np
    >>> fit_window(np.arange(0, 10, 0.02), 1.0, 5.0)
    (60, 490)
    """
    time = np.asarray(time, float)
    skip = max(0.1, 1.0 / cutoff)
    i0 = int(np.searchsorted(time, release_time + skip - 1e-9))
    i1 = int(np.searchsorted(time, time[-1] - 1.0 / cutoff + 1e-9))
    return i0, i1


def _check_length(time, i0, i1):
    dur = (time[i1 - 1] - time[i0]) if i1 > i0 else 0.0
    if i1 - i0 < 20 or dur < MIN_FIT_SECONDS:
        raise ValueError(
            f"recording too short: {max(dur, 0.0):.2f} s of swing after release to fit "
            f"(at least {MIN_FIT_SECONDS:g} s needed; record until the shank comes to rest)"
        )


def _rate(time) -> float:
    dt = np.diff(time)
    if len(dt) == 0 or not np.all(dt > 0):
        raise ValueError("time must be strictly increasing")
    if np.ptp(dt) > 0.02 * np.mean(dt):
        raise ValueError("samples must be evenly spaced in time (resample the recording first)")
    return 1.0 / float(np.mean(dt))


def fit_linear(
    time,
    theta_deg,
    segment,
    structure: str = "chapter",
    release_time: float | None = None,
    cutoff: float = DEFAULT_CUTOFF_HZ,
    inclination_deg: float = 0.0,
) -> PendulumFit:
    """Linear least squares on Eq. 11 (or another structure) from a pendulum-test angle.

    The angle is low-pass filtered (zero phase, :func:`~fesknee.identification.kinematics.lowpass`),
    differentiated (:func:`~fesknee.identification.kinematics.derivatives`), and over the
    :func:`fit_window` the torque residual ``I θ̈ − m g l cos(θ + α)`` is regressed
    on the structure's regressors (``[−θ̇, −θ]`` for Eq. 11). The standard
    deviations follow from the residual covariance ``σ² (ΦᵀΦ)⁻¹`` with
    ``σ² = ‖r‖² / (n − k)``, as for the chapter's Table 3 (Gautier & Poignet 2002).
    The residuals are coloured (filtered noise), so this is not a calibrated
    confidence: on synthetic trials it is several times the actual scatter of the
    estimates (``docs/identification.md``).

    Parameters
    ----------
    time : (n,) evenly spaced [s]
    theta_deg : (n,) knee flexion angle [deg]
    segment : Segment or ``(I, m, l[, g])``
    structure : see :data:`STRUCTURES`
    release_time : [s]; detected with :func:`~fesknee.identification.kinematics.detect_release` when None
    cutoff : low-pass cutoff [Hz]
    inclination_deg : thigh inclination below the horizontal [deg]

    Returns
    -------
    PendulumFit

    Examples
    --------
    >>> import numpy as np
    >>> t = np.arange(0, 15, 0.02)
    >>> th = simulate_pendulum(t, np.radians(40), 0.0, (0.15, 4.6, 0.19), "rest-angle", (0.1, 0.5, 1.2))
    >>> f = fit_linear(t, np.degrees(th), (0.15, 4.6, 0.19), "rest-angle", release_time=0.0)
    >>> round(f.params["K_e"], 2), round(float(np.degrees(f.params["theta_r"])))
    (0.5, 69)
    """
    st = get_structure(structure)
    time = np.asarray(time, dtype=float)
    theta_deg = np.asarray(theta_deg, dtype=float)
    if time.shape != theta_deg.shape:
        raise ValueError("time and theta_deg must have the same length")
    if not np.all(np.isfinite(theta_deg)):
        raise ValueError("the knee angle has missing values (NaN); fill gaps first")
    rate = _rate(time)
    if len(time) < 20 or time[-1] - time[0] < MIN_FIT_SECONDS:
        raise ValueError(
            f"recording too short: {time[-1] - time[0]:.2f} s in all (at least {MIN_FIT_SECONDS:g} s "
            "of swing after release are needed; record until the shank comes to rest)"
        )
    if release_time is None:
        release_time = detect_release(time, theta_deg, rate, cutoff)
    elif not time[0] <= release_time < time[-1]:
        raise ValueError(f"release time {release_time:g} s is outside the recording ({time[0]:g} to {time[-1]:g} s)")
    inertia, mass, g, lever, _ = _segment_vector(segment, 0.0)
    alpha = np.radians(inclination_deg)
    th = np.radians(lowpass(theta_deg, rate, cutoff))
    om, ac = derivatives(th, rate)
    i0, i1 = fit_window(time, release_time, cutoff)
    _check_length(time, i0, i1)
    sl = slice(i0, i1)
    gravity = SimpleNamespace(mass=mass, gravity=g, com_distance=lever, thigh_inclination_deg=inclination_deg)
    y = inertia * ac[sl] - gravity_torque(th[sl], gravity)
    Phi = st.regressors(th[sl], om[sl])
    beta, *_ = np.linalg.lstsq(Phi, y, rcond=None)
    resid = y - Phi @ beta
    n, k = Phi.shape
    sigma2 = float(resid @ resid) / (n - k)
    try:
        cov = sigma2 * np.linalg.inv(Phi.T @ Phi)
    except np.linalg.LinAlgError:  # regressors collinear (no motion): nothing identified, sd infinite
        cov = np.full((k, k), np.inf)
    params, sd = st.from_beta(beta, cov)
    fit = PendulumFit(
        structure=structure,
        params=params,
        sd_percent=sd,
        release_time=float(release_time),
        start_time=float(time[i0]),
        theta0=float(th[i0]),
        omega0=float(om[i0]),
        inclination=float(alpha),
        time=time[sl],
        theta_meas=theta_deg[sl],
        theta_sim=np.empty(0),
        fit_rmse_deg=float("nan"),
        cutoff=cutoff,
        extra={"residual_torque_rms": float(np.sqrt(np.mean(resid**2)))},
    )
    _resimulate(fit, segment)
    return fit


def _resimulate(fit: PendulumFit, segment) -> None:
    th = simulate_pendulum(fit.time, fit.theta0, fit.omega0, segment, fit.structure, fit.vector(), fit.inclination)
    fit.theta_sim = np.degrees(th)
    err = fit.theta_sim - fit.theta_meas
    finite = bool(np.all(np.isfinite(err)))
    fit.fit_rmse_deg = float(np.sqrt(np.mean(err**2))) if finite else float("inf")
    n, k = len(err), len(fit.params) + 2
    rss = float(err @ err) if finite else float("inf")
    fit.aic = n * math.log(max(rss, 1e-300) / n) + 2 * k
    fit.bic = n * math.log(max(rss, 1e-300) / n) + k * math.log(n)


class _Shooter:
    """The pendulum re-simulated from (θ0, ω0) with the affine parameters (F_v, K_e, c), and the exact
    Jacobian of the whole trajectory from the sensitivity-carrying RK4 step, in one evaluation."""

    def __init__(self, time, segment, inclination: float):
        h = _steps(time).reshape(1, -1)
        self._acc = _SENS_STEP.mapaccum(h.shape[1])
        self._args = (_segment_vector(segment, inclination), h)
        self._key: bytes | None = None
        self._val: tuple[np.ndarray, np.ndarray] | None = None

    def __call__(self, x0, a):
        """(θ (n,), dθ/d(θ0, ω0, F_v, K_e, c) (n, 5)), memoised on the last arguments."""
        key = np.concatenate([x0, a]).tobytes()
        if key != self._key:
            z0 = np.concatenate([x0, np.eye(2, 5).ravel(order="F")])
            Z = np.asarray(self._acc(z0, a, *self._args))
            th = np.concatenate([[x0[0]], Z[0]])
            J = np.vstack([np.eye(2, 5)[:1], Z[2::2].T])  # rows: dθ_k / d(θ0, ω0, a)
            self._key, self._val = key, (th, J)
        return self._val


def refine(fit: PendulumFit, segment, max_nfev: int = 200) -> PendulumFit:
    """Fit the trajectory: parameters and initial state so the re-simulation matches the angle.

    Single shooting from the fit's start sample with ``scipy.optimize.least_squares``
    (trust-region reflective, Jacobian scaling), starting from the linear estimate, in the
    structure's linear parameters (for ``rest-angle``, ``c = K_e θ_r`` rather than θ_r, which is
    ill-conditioned when K_e is small); the initial angle and velocity are estimated too.
    Standard deviations come from the Jacobian, ``σ² (JᵀJ)⁻¹``; ``converged`` is False (with the
    reason in ``message``) when the optimiser stopped on its evaluation limit or failed.

    Examples
    --------
    >>> import numpy as np
    >>> t = np.arange(0, 12, 0.02)
    >>> seg = (0.17, 4.9, 0.19)
    >>> th = np.degrees(simulate_pendulum(t, 0.8, 0.0, seg, "baseline-torque", (0.1, 1.5)))
    >>> f = refine(fit_linear(t, th, seg, "baseline-torque", release_time=0.0), seg)
    >>> f.converged, round(f.params["tau_0"], 2), round(f.fit_rmse_deg, 4) < 0.01
    (True, 1.5, True)
    """
    from scipy.optimize import least_squares

    st = get_structure(fit.structure)
    A = st.affine_matrix  # (F_v, K_e, c) = A @ beta
    beta = st.beta(fit.vector())
    nb = len(beta)
    x0 = np.concatenate([beta, [fit.theta0, fit.omega0]])
    scale = np.concatenate([[max(abs(beta[0]), 1e-2)], np.maximum(np.abs(beta[1:]), 0.1), [1.0, 1.0]])
    meas = np.radians(fit.theta_meas)
    shoot = _Shooter(fit.time, segment, fit.inclination)
    order = np.r_[2 : 2 + 3, 0:2]  # Jacobian columns (θ0, ω0, a) -> (a, θ0, ω0)

    def resid(z):
        x = z * scale
        r = shoot(x[nb:], A @ x[:nb])[0] - meas
        return np.where(np.isfinite(r), r, 10.0)

    def jac(z):
        x = z * scale
        J = shoot(x[nb:], A @ x[:nb])[1][:, order]
        J = np.hstack([J[:, :3] @ A, J[:, 3:]])
        return np.where(np.isfinite(J), J, 0.0) * scale

    out = _copy(fit)
    out.method = "trajectory"
    try:
        sol = least_squares(resid, x0 / scale, jac=jac, method="trf", x_scale="jac", max_nfev=max_nfev)
    except (ValueError, np.linalg.LinAlgError, RuntimeError) as exc:  # numerical failure on a hostile recording
        out.converged, out.message = False, f"least_squares failed: {exc}"
        return out
    x = sol.x * scale
    n, k = len(meas), len(x)
    J = sol.jac / scale
    rss = float(sol.fun @ sol.fun)
    try:
        cov = rss / max(n - k, 1) * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        cov = np.full((k, k), np.inf)
    out.params, out.sd_percent = st.from_beta(x[:nb], cov[:nb, :nb])
    out.theta0, out.omega0 = float(x[nb]), float(x[nb + 1])
    out.converged = bool(sol.success and sol.status > 0)
    out.message = sol.message
    _resimulate(out, segment)
    return out


def _copy(fit: PendulumFit) -> PendulumFit:
    return replace(fit, params=dict(fit.params), sd_percent=dict(fit.sd_percent), extra=dict(fit.extra))


def clinical_metrics(
    time,
    theta_deg,
    release_time: float,
    cutoff: float = DEFAULT_CUTOFF_HZ,
    plateau_seconds: float = 1.5,
    threshold_deg: float = 1.0,
) -> dict[str, float]:
    """Pendulum-test clinical metrics from the measured angle.

    ``first_swing_deg``
        excursion from the release angle to the first reversal of the swing [deg];
    ``plateau_deg``
        the final resting angle, the mean of the filtered angle over the last
        ``plateau_seconds`` [deg];
    ``relaxation_index``
        Bajd & Vodovnik's (1984) R2 = A1 / (1.6 A0), A1 the first swing, A0 the
        release angle's distance to the plateau (about 1 or more in healthy
        subjects, lower with spasticity);
    ``n_oscillations``
        the number of swings (direction reversals) whose excursion from the plateau
        exceeds ``threshold_deg``, divided by 2: full cycles, counted to half a cycle.

    Examples
    --------
    >>> import numpy as np
    >>> t = np.arange(0, 20, 0.02)
    >>> th = np.where(t < 1, 45.0, 88 - 43 * np.cos(7.4 * (t - 1)) * np.exp(-0.5 * (t - 1)))
    >>> m = clinical_metrics(t, th, 1.0)
    >>> round(m["first_swing_deg"]), round(m["plateau_deg"]), m["n_oscillations"]
    (78, 88, 8.5)
    """
    time = np.asarray(time, float)
    rate = _rate(time)
    th = lowpass(theta_deg, rate, cutoff)
    om = derivatives(th, rate)[0]
    i_r = int(np.searchsorted(time, release_time))
    last = time >= time[-1] - plateau_seconds
    plateau = float(np.mean(th[last]))
    theta_r = float(th[i_r])
    seg = th[i_r:]
    v = om[i_r:]
    sign = np.sign(v)
    sign[sign == 0] = 1
    rev = np.nonzero(np.diff(sign) != 0)[0] + 1
    # ignore reversals in the still phase right after the release index
    rev = rev[np.abs(seg[rev] - plateau) > threshold_deg] if len(rev) else rev
    first = float(np.max(np.abs(seg - theta_r))) if len(rev) == 0 else float(abs(seg[rev[0]] - theta_r))
    a0 = abs(theta_r - plateau)
    ri = first / (1.6 * a0) if a0 > 0 else float("nan")
    return {
        "first_swing_deg": first,
        "plateau_deg": plateau,
        "relaxation_index": float(ri),
        "n_oscillations": float(len(rev) / 2.0),
    }
