"""Pendulum test: F_v and K_e by linear least squares on Eq. 11, clinical metrics, re-simulation.

The passive pendulum (Eq. 11 in the flexion convention of SPEC-NOTES 1, with the
thigh inclined by ``alpha`` below the horizontal; ``alpha = 0`` is the chapter's
seated subject)::

    I θ̈ = m g l cos(θ + α) + τ_p(θ, θ̇)

with the passive torque ``τ_p`` of one of the :data:`STRUCTURES`:

``chapter``          τ_p = − K_e θ − F_v θ̇              (Eq. 11; stiffness about full extension)
``rest-angle``       τ_p = − K_e (θ − θ_r) − F_v θ̇      (stiffness about a rest angle θ_r)
``baseline-torque``  τ_p = τ_0 − F_v θ̇                  (a constant baseline torque)

Every structure is linear in its parameters once I, m, l are known, so a first
estimate is linear least squares on the filtered angle and its derivatives
(:func:`fit_linear`); :func:`refine` then fits the trajectory re-simulated from
release (single shooting, ``scipy.optimize.least_squares``).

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
from dataclasses import dataclass, field

import numpy as np

from .kinematics import DEFAULT_CUTOFF_HZ, derivatives, detect_release, lowpass

__all__ = [
    "STRUCTURES",
    "Structure",
    "PendulumFit",
    "passive_torque",
    "simulate_pendulum",
    "fit_linear",
    "refine",
    "clinical_metrics",
    "fit_window",
    "MIN_FIT_SECONDS",
]

MIN_FIT_SECONDS = 2.0
"""Shortest swing after release that can be fitted [s] (about two pendulum periods)."""


@dataclass(frozen=True)
class Structure:
    """A passive-torque structure: its parameter names, units and equation."""

    name: str
    params: tuple[str, ...]
    units: tuple[str, ...]
    equation: str


STRUCTURES: dict[str, Structure] = {
    "chapter": Structure(
        "chapter", ("F_v", "K_e"), ("N m s/rad", "N m/rad"), "tau_p = -K_e theta - F_v omega  (Eq. 11)"
    ),
    "rest-angle": Structure(
        "rest-angle",
        ("F_v", "K_e", "theta_r"),
        ("N m s/rad", "N m/rad", "rad"),
        "tau_p = -K_e (theta - theta_r) - F_v omega",
    ),
    "baseline-torque": Structure(
        "baseline-torque", ("F_v", "tau_0"), ("N m s/rad", "N m"), "tau_p = tau_0 - F_v omega"
    ),
}
"""The passive-model structures, by name."""


def _structure(name: str) -> Structure:
    if name not in STRUCTURES:
        raise ValueError(f"unknown passive structure '{name}': use one of {', '.join(STRUCTURES)}")
    return STRUCTURES[name]


def passive_torque(structure: str, p, theta, omega):
    """Passive joint torque τ_p [N m] of ``structure`` with parameters ``p`` (SI units, rad).

    Examples
    --------
    >>> passive_torque("chapter", (0.1, 0.2), 1.0, 2.0)
    -0.4
    >>> passive_torque("rest-angle", (0.0, 1.0, 1.5), 1.0, 0.0)
    0.5
    """
    if structure == "chapter":
        return -p[1] * theta - p[0] * omega
    if structure == "rest-angle":
        return -p[1] * (theta - p[2]) - p[0] * omega
    if structure == "baseline-torque":
        return p[1] - p[0] * omega
    raise ValueError(f"unknown passive structure '{structure}': use one of {', '.join(STRUCTURES)}")


def _seg(segment):
    """(I, m g l) from a Segment-like object or a tuple (I, m, l[, g])."""
    if hasattr(segment, "inertia"):
        return segment.inertia, segment.mass * segment.gravity * segment.com_distance
    I, m, l, *g = segment
    return I, m * (g[0] if g else 9.81) * l


def simulate_pendulum(
    t, theta0: float, omega0: float, segment, structure: str, p, inclination: float = 0.0, substeps: int = 4
) -> np.ndarray:
    """Knee angle [rad] of the passive pendulum at times ``t`` (fixed-step RK4).

    Parameters
    ----------
    t : (n,) increasing, evenly spaced sample times [s]; the pendulum starts at ``t[0]``
    theta0, omega0 : initial angle [rad] and velocity [rad/s]
    segment : a :class:`~fesknee.model.params.Segment` or ``(I, m, l[, g])``
    structure, p : passive structure name and its parameters (see :data:`STRUCTURES`)
    inclination : thigh inclination below the horizontal [rad]
    substeps : RK4 steps per sample interval (4 at 50 Hz: error < 1e-6 rad)

    Examples
    --------
    >>> import numpy as np
    >>> th = simulate_pendulum(np.arange(0, 2, 0.02), np.pi / 2, 0.0, (0.17, 4.9, 0.19), "baseline-torque", (0.1, 0.0))
    >>> float(np.ptp(th))       # hanging at rest, no baseline torque: stays put
    0.0
    """
    t = np.asarray(t, dtype=float)
    I, mgl = _seg(segment)
    p = tuple(float(v) for v in p)
    a = float(inclination)
    cos = math.cos

    if structure == "chapter":
        Fv, Ke = p

        def acc(th, om):
            return (mgl * cos(th + a) - Ke * th - Fv * om) / I
    elif structure == "rest-angle":
        Fv, Ke, thr = p

        def acc(th, om):
            return (mgl * cos(th + a) - Ke * (th - thr) - Fv * om) / I
    elif structure == "baseline-torque":
        Fv, tau0 = p

        def acc(th, om):
            return (mgl * cos(th + a) + tau0 - Fv * om) / I
    elif structure == "_affine":  # tau_p = -K_e theta + c - F_v omega: every structure, linearly
        Fv, Ke, c = p

        def acc(th, om):
            return (mgl * cos(th + a) - Ke * th + c - Fv * om) / I
    else:
        _structure(structure)

    out = np.empty(len(t))
    th, om = float(theta0), float(omega0)
    out[0] = th
    for k in range(1, len(t)):
        h = (t[k] - t[k - 1]) / substeps
        for _ in range(substeps):
            k1t, k1o = om, acc(th, om)
            k2t, k2o = om + 0.5 * h * k1o, acc(th + 0.5 * h * k1t, om + 0.5 * h * k1o)
            k3t, k3o = om + 0.5 * h * k2o, acc(th + 0.5 * h * k2t, om + 0.5 * h * k2o)
            k4t, k4o = om + h * k3o, acc(th + h * k3t, om + h * k3o)
            th += h / 6 * (k1t + 2 * k2t + 2 * k3t + k4t)
            om += h / 6 * (k1o + 2 * k2o + 2 * k3o + k4o)
        if not (abs(th) < 1e3):
            out[k:] = np.nan
            break
        out[k] = th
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


def _regressors(structure: str, theta, omega):
    one = np.ones_like(theta)
    if structure == "chapter":
        return np.column_stack([-omega, -theta])
    if structure == "rest-angle":
        return np.column_stack([-omega, -theta, one])
    if structure == "baseline-torque":
        return np.column_stack([-omega, one])
    _structure(structure)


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

    The angle is low-pass filtered (zero phase, :func:`~.kinematics.lowpass`),
    differentiated (:func:`~.kinematics.derivatives`), and over the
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
    release_time : [s]; detected with :func:`~.kinematics.detect_release` when None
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
    st = _structure(structure)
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
    I, mgl = _seg(segment)
    alpha = np.radians(inclination_deg)
    th = np.radians(lowpass(theta_deg, rate, cutoff))
    om, ac = derivatives(th, rate)
    i0, i1 = fit_window(time, release_time, cutoff)
    _check_length(time, i0, i1)
    sl = slice(i0, i1)
    y = I * ac[sl] - mgl * np.cos(th[sl] + alpha)
    Phi = _regressors(structure, th[sl], om[sl])
    beta, *_ = np.linalg.lstsq(Phi, y, rcond=None)
    resid = y - Phi @ beta
    n, k = Phi.shape
    sigma2 = float(resid @ resid) / (n - k)
    cov = sigma2 * np.linalg.inv(Phi.T @ Phi)
    params, sd = _from_beta(structure, beta, cov)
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


def _to_beta(structure, p):
    """Structure parameters -> the linear parameters of its regressors (rest-angle: c = K_e theta_r)."""
    if structure == "rest-angle":
        return (p[0], p[1], p[1] * p[2])
    return tuple(p)


def _affine_matrix(structure) -> np.ndarray:
    """A with (F_v, K_e, c) = A @ beta for the structure's linear parameters beta."""
    return {
        "chapter": np.array([[1.0, 0], [0, 1], [0, 0]]),
        "rest-angle": np.eye(3),
        "baseline-torque": np.array([[1.0, 0], [0, 0], [0, 1]]),
    }[structure]


class _Shooter:
    """The pendulum re-simulated by RK4 as a CasADi function of (theta0, omega0) and (F_v, K_e, c),
    with its exact Jacobian by automatic differentiation (fast single shooting)."""

    def __init__(self, n: int, h: float, I: float, mgl: float, alpha: float, substeps: int = 2):
        import casadi as ca

        x = ca.SX.sym("x", 2)
        p = ca.SX.sym("p", 3)

        def f(z):
            return ca.vertcat(z[1], (mgl * ca.cos(z[0] + alpha) - p[1] * z[0] + p[2] - p[0] * z[1]) / I)

        z, dt = x, h / substeps
        for _ in range(substeps):
            k1 = f(z)
            k2 = f(z + 0.5 * dt * k1)
            k3 = f(z + 0.5 * dt * k2)
            k4 = f(z + dt * k3)
            z = z + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        step = ca.Function("step", [x, p], [z])
        acc = step.mapaccum("acc", n - 1)
        x0 = ca.MX.sym("x0", 2)
        pp = ca.MX.sym("p", 3)
        X = acc(x0, ca.repmat(pp, 1, n - 1))
        th = ca.vertcat(x0[0], X[0, :].T)
        self._traj = ca.Function("traj", [x0, pp], [th])
        self._jac = ca.Function("traj_jacobian", [x0, pp], [ca.jacobian(th, x0), ca.jacobian(th, pp)])

    def traj(self, x0, p) -> np.ndarray:
        return np.asarray(self._traj(x0, p)).ravel()

    def jac(self, x0, p):
        Jx, Jp = self._jac(x0, p)
        return np.asarray(Jx), np.asarray(Jp)


def _shooter(n, h, I, mgl, alpha) -> _Shooter:
    key = (n, round(h, 12), I, mgl, alpha)
    if key not in _SHOOTERS:
        if len(_SHOOTERS) > 16:
            _SHOOTERS.clear()
        _SHOOTERS[key] = _Shooter(n, h, I, mgl, alpha)
    return _SHOOTERS[key]


_SHOOTERS: dict = {}


def _affine(structure, beta):
    """Linear parameters -> (F_v, K_e, c) of tau_p = -K_e theta + c - F_v omega."""
    if structure == "chapter":
        return (beta[0], beta[1], 0.0)
    if structure == "rest-angle":
        return tuple(beta)
    return (beta[0], 0.0, beta[1])


def _from_beta(structure, beta, cov):
    names = STRUCTURES[structure].params
    sds = np.sqrt(np.clip(np.diag(cov), 0, None))
    if structure == "rest-angle":
        Fv, Ke, c = beta
        thr = c / Ke if Ke != 0 else float("nan")
        # delta method for theta_r = c / K_e
        g = np.array([0.0, -c / Ke**2, 1.0 / Ke]) if Ke != 0 else np.zeros(3)
        sd_thr = float(np.sqrt(max(g @ cov @ g, 0.0)))
        values = (Fv, Ke, thr)
        sds = (sds[0], sds[1], sd_thr)
    else:
        values = tuple(beta)
    params = {n: float(v) for n, v in zip(names, values)}
    sd = {n: _pct(s, v) for n, s, v in zip(names, sds, values)}
    return params, sd


def _pct(sd, value):
    return float(100 * sd / abs(value)) if value != 0 and np.isfinite(value) else float("inf")


def _resimulate(fit: PendulumFit, segment) -> None:
    th = simulate_pendulum(fit.time, fit.theta0, fit.omega0, segment, fit.structure, fit.vector(), fit.inclination)
    fit.theta_sim = np.degrees(th)
    err = fit.theta_sim - fit.theta_meas
    fit.fit_rmse_deg = float(np.sqrt(np.mean(err**2))) if np.all(np.isfinite(err)) else float("inf")
    n, k = len(err), len(fit.params) + 2
    rss = float(err @ err) if np.all(np.isfinite(err)) else float("inf")
    fit.aic = n * math.log(max(rss, 1e-300) / n) + 2 * k
    fit.bic = n * math.log(max(rss, 1e-300) / n) + k * math.log(n)


def refine(fit: PendulumFit, segment, max_nfev: int = 200) -> PendulumFit:
    """Fit the trajectory: parameters and initial velocity so the re-simulation matches the angle.

    Single shooting from the fit's start sample with ``scipy.optimize.least_squares``
    (trust-region reflective, relative parameter scaling), starting from the
    linear estimate, in the structure's linear parameters (for ``rest-angle``,
    ``c = K_e θ_r`` rather than θ_r, which is ill-conditioned when K_e is small); the initial angle and velocity are estimated too. Standard deviations come from the Jacobian,
    ``σ² (JᵀJ)⁻¹``; ``converged`` is False (with the reason in ``message``) when
    the optimiser stopped on its evaluation limit or failed.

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

    st = fit.structure
    beta = _to_beta(st, fit.vector())
    x0 = np.array(list(beta) + [fit.theta0, fit.omega0], dtype=float)
    scale = np.array([max(abs(fit.params["F_v"]), 1e-2)] + [max(abs(b), 0.1) for b in beta[1:]] + [1.0, 1.0])
    t, meas = fit.time, np.radians(fit.theta_meas)
    nb = len(beta)

    shoot = _shooter(len(t), float(np.mean(np.diff(t))), *_seg(segment), fit.inclination)
    A = _affine_matrix(st)  # (F_v, K_e, c) = A @ beta

    def resid(z):
        x = z * scale
        th = shoot.traj(x[nb:], A @ x[:nb])
        r = th - meas
        return np.where(np.isfinite(r), r, 10.0)

    def jac(z):
        x = z * scale
        Jx, Jp = shoot.jac(x[nb:], A @ x[:nb])
        return np.hstack([Jp @ A, Jx]) * scale

    try:
        sol = least_squares(resid, x0 / scale, jac=jac, method="trf", x_scale="jac", max_nfev=max_nfev)
    except Exception as exc:  # pragma: no cover - numerical failure
        out = _copy(fit)
        out.converged, out.method, out.message = False, "trajectory", f"least_squares failed: {exc}"
        return out
    x = sol.x * scale
    n, k = len(meas), len(x)
    J = sol.jac / scale
    rss = float(sol.fun @ sol.fun)
    try:
        cov = rss / max(n - k, 1) * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        cov = np.full((k, k), np.inf)
    out = _copy(fit)
    out.params, out.sd_percent = _from_beta(st, x[:nb], cov[:nb, :nb])
    out.theta0, out.omega0 = float(x[nb]), float(x[nb + 1])
    out.method = "trajectory"
    out.converged = bool(sol.success and sol.status > 0)
    out.message = sol.message
    _resimulate(out, segment)
    return out


def _copy(fit: PendulumFit) -> PendulumFit:
    from dataclasses import replace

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
    if len(rev) == 0:
        first = float(np.max(np.abs(seg - theta_r)))
    else:
        first = float(abs(seg[rev[0]] - theta_r))
    a0 = abs(theta_r - plateau)
    ri = first / (1.6 * a0) if a0 > 0 else float("nan")
    return {
        "first_swing_deg": first,
        "plateau_deg": plateau,
        "relaxation_index": float(ri),
        "n_oscillations": float(len(rev) / 2.0),
    }
