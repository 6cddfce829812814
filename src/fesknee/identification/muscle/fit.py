"""Active-muscle identification: recruitment, F0 and the chemical input from a stimulated recording.

What a lab measures: the knee torque at a dynamometer (**isometric**: twitches, trains, current and
pulse-width ramps) or the angle of a **free shank** under a known stimulation sequence
(:mod:`fesknee.identification.muscle.io` for the file). The fit shoots the full model (Eq. 6-10 with
the calibrated input of ``docs/model.md`` 6: Weiss recruitment, shaped activation, force-length,
force-velocity) over the recording with the plant's own pulse-aligned steps, and minimises the
squared error of the torque (or angle) with ``scipy.optimize.least_squares``; the Jacobian is exact,
from forward sensitivities carried through each RK4 step by CasADi. Standard deviations are ``σ²
(JᵀJ)⁻¹`` at the optimum.

Identified by default (:data:`DEFAULT_FREE`): the recruitment curve's threshold and saturation
charges Q_thr, Q_sat and Weiss's 1/T_ch (only when the recording varies the pulse width), F0, and
the chemical input's rates u_c, u_r and activation decay τ_d. The others keep the base subject's
values (why: ``docs/identification.md``, "Active muscle"). A recording that does not identify a
parameter is refused (:class:`~fesknee.identification.checks.IdentificationError`) by
:mod:`fesknee.identification.checks`: no stimulation, a flat response, a residual large against the
response, an sd not finite or above 100 %, or a value outside the subject schema.

Examples
--------
>>> from fesknee.model.params import load_subject
>>> from fesknee.identification.muscle.synth import synth_muscle
>>> s = load_subject("healthy")
>>> rec = synth_muscle(s, "isometric", duration=6.0, noise_percent=2.0, seed=1)
>>> out = identify_muscle(rec, s, free=("max_force",))
>>> abs(out["fit"].values["max_force"] / 1000.0 - 1) < 0.01
True
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import casadi as ca
import numpy as np

from ...model import geometry as geo
from ...model.knee import N_PARAMS, unpack
from ...model.params import PARAM_NAMES, Muscle, Subject
from ...model.stimulation import RecruitmentCurve, activation_integral, recruitment
from ...simulation.integrate import CLAMPED_RK4_STEP, MAX_STEP, RK4_STEP
from ...simulation.plant import ZERO, _train, step_schedule
from ..checks import REFUSE_NRMSE, WARN_NRMSE, nrmse, refuse, schema_problems, sd_problems
from ..inputs import printable
from .io import CHANNELS, MuscleRecording

__all__ = [
    "FITTABLE",
    "DEFAULT_FREE",
    "TYPICAL_START",
    "WEAK_SD_PERCENT",
    "MIN_TORQUE_NM",
    "MIN_MOTION_DEG",
    "StepGrid",
    "step_grid",
    "MuscleModel",
    "MuscleFit",
    "fit_muscle",
    "identify_muscle",
    "subject_from_muscle_fit",
    "noise_sd",
    "RESIDUAL_NOISE_WARN",
]

FITTABLE = (
    "threshold_charge",
    "saturation_charge",
    "inverse_chronaxie",
    "recruitment_smoothness",
    "max_force",
    "contraction_rate",
    "relaxation_rate",
    "activation_decay",
    "activation_saturation",
)
"""Muscle fields a recording can identify (the plateau ``contraction_window`` moves the steps' edges: kept)."""

DEFAULT_FREE = (
    "threshold_charge",
    "saturation_charge",
    "inverse_chronaxie",
    "max_force",
    "contraction_rate",
    "relaxation_rate",
    "activation_decay",
)
"""Fitted unless told otherwise; ``inverse_chronaxie`` only when the recording varies the pulse width."""

TYPICAL_START = {
    "threshold_charge": 2.0,
    "inverse_chronaxie": 1.0 / 0.35,
    "activation_decay": 0.05,
    "recruitment_smoothness": 0.5,
}
"""Start of a parameter whose base value is 0 (the fit works in log(value)): 2 uC, chronaxie 350 us,
tau_d 50 ms, lambda 0.5."""

WEAK_SD_PERCENT = 10.0
"""Above this sd [% of the value] a parameter is kept with a warning (weakly identified)."""

MIN_TORQUE_NM = 0.5
"""Smallest torque change that is a response to stimulation at a dynamometer [N m]."""

MIN_MOTION_DEG = 2.0
"""Smallest angle change that is a response to stimulation of a free shank [deg]."""

RESIDUAL_NOISE_WARN = 1.3
"""Warn when the fit's RMS residual exceeds this multiple of the recording's sample-to-sample noise
(:func:`noise_sd`): the model misses structure the noise does not explain (a kept value may be wrong)."""

MIN_PULSE_WIDTH_SPREAD = 1.5
"""Largest / smallest pulse width of the recording's pulses from which Weiss's 1/T_ch is fitted."""


def _unit(field: str) -> str:
    """The unit a :class:`~fesknee.model.params.Muscle` field's schema names."""
    extra = Muscle.model_fields[field].json_schema_extra
    if not isinstance(extra, dict):
        raise TypeError(f"Muscle.{field} has no unit in its schema")
    return str(extra["unit"])


_FIELD_UNITS = {f: _unit(f) for f in FITTABLE}


# --------------------------------------------------------------------------- the plant's steps over a recording


@dataclass(frozen=True, eq=False)
class StepGrid:
    """The plant's RK4 steps over a recording, for one stimulated channel.

    Attributes
    ----------
    data : (7, s) per step: length h [s]; time since the last pulse at its start and end [s]; 1 on the
        activation's plateau; 1 after a pulse (decay); current [mA] and pulse width [us] of that pulse
    ends : (n - 1,) index of the step that ends each sample interval
    """

    data: np.ndarray
    ends: np.ndarray


def step_grid(time, stim, channel: int, window: float, max_step: float = MAX_STEP) -> StepGrid:
    """The steps :func:`~fesknee.simulation.plant.advance` takes over ``time`` with commands ``stim`` held.

    The grid is the plant's own (:func:`~fesknee.simulation.plant.step_schedule` with the activation's
    decay set to 0 gives the steps before the plant splits each one into a contraction and a relaxation
    part; those splits depend on the parameters and are computed symbolically by :class:`MuscleModel`);
    pulses follow the plant's train rule. Only ``channel`` is stimulated.
    """
    box = (float(window), 1.0, 1.0, 0.0, 1.0)
    rows: list[tuple] = []
    ends = np.empty(len(time) - 1, dtype=int)
    last_abs, last_cmd = -math.inf, (0.0, 0.0)
    off = None
    for k in range(len(time) - 1):
        t0 = float(time[k])
        T = float(time[k + 1]) - t0
        cur, pw, f = (float(v) for v in stim[k, channel])
        per = 1.0 / f if cur > 0 and pw > 0 and f > 0 else None
        lp = last_abs - t0
        last = (lp, -math.inf) if channel == 0 else (-math.inf, lp)
        period = (per, off) if channel == 0 else (off, per)
        sched = step_schedule(T, last, period, (box, box), max_step)
        train = _train(lp, per, T)
        ta = 0.0
        for j, h in enumerate(sched.h):
            h = float(h)
            mid = ta + 0.5 * h
            lst, new = lp, False
            for pt in train:
                if pt <= mid:
                    lst, new = pt, True
            cmd = (cur, pw) if new else last_cmd
            if lst == -math.inf:
                rows.append((h, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
            elif sched.source[j, channel] != ZERO:
                rows.append((h, ta - lst, ta + h - lst, 1.0, 0.0, *cmd))
            else:
                rows.append((h, ta - lst, ta + h - lst, 0.0, 1.0, *cmd))
            ta += h
        if train:
            last_abs, last_cmd = t0 + train[-1], (cur, pw)
        ends[k] = len(rows) - 1
    data = np.ascontiguousarray(np.array(rows, dtype=float).T)
    return StepGrid(data, ends)


# --------------------------------------------------------------------------- the model and its sensitivities


def _drive(d, m):
    """(rate, contraction fraction) of one step: the plant's split of the step (``plant._channel_step``).

    On the plateau u_ch = +u_c; before any pulse -u_r; after the plateau the step's mean activation x
    gives u+ = u_c x, u- = u_r (1 - x), rate = u+ + u-, and the step contracts for the fraction that maps
    the force exactly as the averaged equation would: e^-B = g + (1 - g) e^-(rate h), g = u+ / rate.
    """
    h, s0, s1, plateau, decay = d[0], d[1], d[2], d[3], d[4]
    x = ca.fmin((activation_integral(s1, m) - activation_integral(s0, m)) / h, 1.0)
    u_pos, u_neg = m.contraction_rate * x, m.relaxation_rate * (1.0 - x)
    rate = u_pos + u_neg
    lam, g = rate * h, u_pos / rate
    frac = (lam + ca.log(g + (1.0 - g) * ca.exp(-lam))) / lam
    small = g < 1e-6  # the plant's pure relaxation (force target below 1e-6 alpha F0)
    rate_d, frac_d = ca.if_else(small, m.relaxation_rate, rate), ca.if_else(small, 0.0, frac)
    rate_all = ca.if_else(plateau > 0, m.contraction_rate, ca.if_else(decay > 0, rate_d, m.relaxation_rate))
    frac_all = ca.if_else(plateau > 0, 1.0, ca.if_else(decay > 0, frac_d, 0.0))
    return rate_all, frac_all


@lru_cache(maxsize=32)
def _functions(protocol: str, channel: int, free: tuple[str, ...]):
    """(step, step with sensitivities) for a protocol, the stimulated channel and the free fields."""
    name = CHANNELS[channel]
    th = ca.SX.sym("theta", len(free))
    pb = ca.SX.sym("p", N_PARAMS)
    entries = [pb[i] for i in range(N_PARAMS)]
    for j, f in enumerate(free):
        entries[PARAM_NAMES.index(f"{name}.{f}")] = th[j]
    p = ca.vertcat(*entries)
    P = unpack(p)
    m, other = getattr(P, name), getattr(P, CHANNELS[1 - channel])
    d = ca.SX.sym("d", 7)
    curve = RecruitmentCurve(m.threshold_charge, m.saturation_charge, m.inverse_chronaxie, m.recruitment_smoothness)
    alpha = recruitment(d[5], d[6], curve)
    rate, frac = _drive(d, m)
    rest = -other.relaxation_rate  # the other muscle relaxed throughout (its force stays 0)
    nz = 5 if protocol == "isometric" else 6
    z = ca.SX.sym("z", nz)

    def inputs(u, a):
        pair = [u, a, rest, 0.0] if channel == 0 else [rest, 0.0, u, a]
        return ca.vertcat(*pair, 0.0)  # omega imposed 0 (isometric) / no external torque (free shank)

    rk4 = CLAMPED_RK4_STEP if protocol == "isometric" else RK4_STEP
    z1 = rk4(z, inputs(rate, alpha), p, frac * d[0])  # contraction part, the pulse's alpha
    z2 = rk4(z1, inputs(-rate, 0.0), p, (1.0 - frac) * d[0])  # relaxation part
    step = ca.Function("muscle_id_step", [z, th, pb, d], [z2])
    n_nuis = 0 if protocol == "isometric" else 2  # initial angle and velocity
    S = ca.SX.sym("S", nz, len(free) + n_nuis)
    B = ca.jacobian(z2, th)
    S2 = ca.jacobian(z2, z) @ S + ca.horzcat(B, ca.SX.zeros(nz, n_nuis))
    sens = ca.Function("muscle_id_sens", [ca.vertcat(z, ca.vec(S)), th, pb, d], [ca.vertcat(z2, ca.vec(S2))])
    return step, _fast(sens)


def _fast(f: ca.Function) -> ca.Function:
    from ..._codegen import fast_function

    return fast_function(f)


class MuscleModel:
    """The full model over a recording as a function of a muscle's free fields (and nuisances).

    ``predict(values, nuisance)`` returns the model's output at every sample -- the knee torque [N m],
    positive extending, plus the constant ``offset`` nuisance (isometric), or the knee angle [rad] from
    the nuisance initial state (theta0 [rad], omega0 [rad/s]) (free shank) -- and its exact Jacobian
    with respect to (values, nuisance). Everything else is the base subject's.
    """

    def __init__(self, rec: MuscleRecording, base: Subject, channel: int, free: tuple[str, ...]):
        self.protocol, self.channel, self.free = rec.protocol, channel, tuple(free)
        self.base = base
        self.p = base.vector()
        muscle = getattr(base, CHANNELS[channel])
        self.grid = step_grid(rec.time, rec.stim, channel, muscle.contraction_window)
        self.theta_clamp = math.radians(float(np.mean(rec.theta_deg)))
        self.n = len(rec.time)
        self.step, self.sens = _functions(self.protocol, channel, self.free)
        self._acc = self.sens.mapaccum(self.grid.data.shape[1])
        self._plain = self.step.mapaccum(self.grid.data.shape[1])
        self._key: bytes | None = None
        self._val: tuple[np.ndarray, np.ndarray] | None = None
        g = base.geometry
        th = self.theta_clamp
        self.arm = float(geo.quadriceps_moment_arm(th, g)) if channel == 0 else -float(geo.hamstrings_moment_arm(th, g))
        self.n_nuisance = 1 if self.protocol == "isometric" else 2

    def _z0(self, nuisance) -> np.ndarray:
        if self.protocol == "isometric":
            return np.array([0.0, 0.0, 0.0, 0.0, self.theta_clamp])
        return np.array([0.0, 0.0, 0.0, 0.0, float(nuisance[0]), float(nuisance[1])])

    def simulate(self, values, nuisance) -> np.ndarray:
        """The model's output at every sample (no Jacobian)."""
        z0 = self._z0(nuisance)
        Z = np.asarray(self._plain(z0, np.asarray(values, float), self.p, self.grid.data))
        return self._output(np.column_stack([z0, Z[:, self.grid.ends]]), nuisance)

    def _output(self, Z, nuisance):
        if self.protocol == "isometric":
            return self.arm * Z[2 + self.channel] + float(nuisance[0])
        return Z[4]

    def predict(self, values, nuisance) -> tuple[np.ndarray, np.ndarray]:
        """(output (n,), Jacobian (n, k + nuisances)), memoised on the last arguments."""
        values, nuisance = np.asarray(values, float), np.asarray(nuisance, float)
        key = np.concatenate([values, nuisance]).tobytes()
        if key == self._key and self._val is not None:
            return self._val
        nz = 5 if self.protocol == "isometric" else 6
        k = len(self.free) + (0 if self.protocol == "isometric" else 2)
        z0 = self._z0(nuisance)
        S0 = np.zeros((nz, k))
        if self.protocol != "isometric":
            S0[4, len(self.free)], S0[5, len(self.free) + 1] = 1.0, 1.0
        ZS = np.asarray(self._acc(np.concatenate([z0, S0.ravel(order="F")]), values, self.p, self.grid.data))
        ZS = np.column_stack([np.concatenate([z0, S0.ravel(order="F")]), ZS[:, self.grid.ends]])
        out = self._output(ZS[:nz], nuisance)
        S = ZS[nz:].reshape(k, nz, -1)  # S[j, i, t] = d z_i(t) / d param_j (vec is column-major)
        if self.protocol == "isometric":
            J = np.column_stack([self.arm * S[:, 2 + self.channel, :].T, np.ones(self.n)])
        else:
            J = S[:, 4, :].T
        self._key, self._val = key, (out, J)
        return out, J


# --------------------------------------------------------------------------- the fit


@dataclass
class MuscleFit:
    """A muscle fit: the identified values, their sd, the re-simulated output, how the fit went.

    Attributes
    ----------
    muscle : ``"quadriceps"`` or ``"hamstrings"``
    protocol : ``"isometric"`` or ``"free-shank"``
    values, sd_percent, start : free field -> identified value, sd [% of the value], where the fit began
    fixed : field -> why it was kept from the base subject
    nuisance : ``offset_Nm`` (isometric) or ``theta0_deg``, ``omega0_deg_s`` (free shank)
    correlation : (k, k) correlations of the free fields' estimates
    measured, simulated : (n,) torque [N m] or angle [deg]
    rmse : RMS of simulated - measured [N m or deg]; nrmse relative to the sd of ``measured``
    converged, message, nfev : how ``least_squares`` stopped
    at_bound : free fields that ended on a schema bound
    """

    muscle: str
    protocol: str
    values: dict
    sd_percent: dict
    start: dict
    fixed: dict
    nuisance: dict
    correlation: np.ndarray
    measured: np.ndarray
    simulated: np.ndarray
    rmse: float
    nrmse: float
    converged: bool
    message: str
    nfev: int
    at_bound: list = field(default_factory=list)

    @property
    def unit(self) -> str:
        """Unit of ``measured``/``rmse``."""
        return "N m" if self.protocol == "isometric" else "deg"


def _schema_range(name: str) -> tuple[float, float]:
    """(lowest, highest) value of the muscle field ``name`` in the subject schema."""
    lo, hi = 0.0, math.inf
    for m in Muscle.model_fields[name].metadata:
        for attr in ("gt", "ge"):
            if getattr(m, attr, None) is not None:
                lo = max(lo, float(getattr(m, attr)))
        for attr in ("lt", "le"):
            if getattr(m, attr, None) is not None:
                hi = min(hi, float(getattr(m, attr)))
    return lo, hi


def _bounds(name: str, start: float) -> tuple[float, float]:
    """Bounds of log(value / start) from the schema's range of ``name``."""
    lo, hi = _schema_range(name)
    return (math.log(lo / start) if lo > 0 else -math.inf), (math.log(hi / start) if math.isfinite(hi) else math.inf)


def _covariance(J: np.ndarray, rss: float, n: int, rcond: float = 1e-10) -> np.ndarray:
    """σ² (JᵀJ)⁻¹ with σ² = RSS / (n - k), by the SVD of J.

    A direction the data do not see (singular value below ``rcond`` times the largest) gives an
    infinite variance to every parameter it involves, and only to those: the others' variances are
    the pseudo-inverse's (a parameter orthogonal to the blind directions is still determined).
    """
    k = J.shape[1]
    if not np.all(np.isfinite(J)):
        return np.full((k, k), np.inf)
    _, sv, vt = np.linalg.svd(J, full_matrices=False)
    blind = sv <= rcond * (sv[0] if sv.size and sv[0] > 0 else 1.0)
    s2 = rss / max(n - k, 1)
    keep = ~blind
    cov = s2 * (vt[keep].T / sv[keep] ** 2) @ vt[keep]
    undetermined = np.any(np.abs(vt[blind]) > 1e-6, axis=0) if blind.any() else np.zeros(k, bool)
    cov[undetermined, :] = np.inf
    cov[:, undetermined] = np.inf
    return cov


def _pulse_width_spread(rec: MuscleRecording, channel: int) -> float:
    on = rec.on()[:-1, channel]
    pw = rec.stim[:-1, channel, 1][on]
    return float(pw.max() / pw.min()) if pw.size else 1.0


def fit_muscle(
    rec: MuscleRecording,
    base: Subject,
    muscle: str | None = None,
    free: tuple[str, ...] | None = None,
    max_nfev: int = 60,
) -> MuscleFit:
    """Fit a muscle's free fields to ``rec`` (no checks: :func:`identify_muscle` refuses a bad fit).

    Parameters
    ----------
    rec : the recording
    base : the subject whose other values the model keeps (and where the fit starts)
    muscle : the stimulated channel (default: the one that is on)
    free : fields of :data:`FITTABLE` to fit (default :data:`DEFAULT_FREE`, 1/T_ch only when the pulse
        width varies by :data:`MIN_PULSE_WIDTH_SPREAD` or more)
    max_nfev : evaluation limit of ``least_squares`` (each evaluation is one shooting with sensitivities)
    """
    from scipy.optimize import least_squares

    muscle = muscle or _stimulated(rec, str(rec.source))
    channel = CHANNELS.index(muscle)
    m = getattr(base, muscle)
    fixed = {}
    if free is None:
        free = tuple(DEFAULT_FREE)
        spread = _pulse_width_spread(rec, channel)
        if spread < MIN_PULSE_WIDTH_SPREAD:
            free = tuple(f for f in free if f != "inverse_chronaxie")
            fixed["inverse_chronaxie"] = (
                f"kept: the pulse widths vary by a factor {spread:.3g} (at least {MIN_PULSE_WIDTH_SPREAD:g} "
                "to separate Weiss's chronaxie from the charges)"
            )
    unknown = [f for f in free if f not in FITTABLE]
    if unknown or not free:
        raise ValueError(f"cannot fit {', '.join(unknown) or 'nothing'}: choose among {', '.join(FITTABLE)}")
    free = tuple(f for f in FITTABLE if f in free)
    for f in FITTABLE:
        if f not in free and f not in fixed:
            fixed[f] = "kept from the base subject"
    fixed["contraction_window"] = "kept from the base subject (it places the steps' edges)"
    start = {f: float(getattr(m, f)) if getattr(m, f) > 0 else TYPICAL_START[f] for f in free}
    model = MuscleModel(rec, base, channel, free)
    s0 = np.array([start[f] for f in free])
    if rec.protocol == "isometric":
        meas = np.asarray(rec.torque_Nm, float)
        nuis0 = np.array([float(np.median(meas[: max(2, int(0.05 * len(meas)))]))])
        if "max_force" in free:  # torque is nearly proportional to F0: start at the scale the data ask for
            y = model.simulate(s0, [0.0])
            c = float(np.dot(y, meas - nuis0[0]) / max(np.dot(y, y), 1e-12))
            if c > 0 and math.isfinite(c):
                i = free.index("max_force")
                s0[i] = min(s0[i] * c, 0.99 * _schema_range("max_force")[1])
        nuis_scale = np.array([max(1.0, float(np.ptp(meas)))])
    else:
        meas = np.radians(np.asarray(rec.theta_deg, float))
        nuis0 = np.array([meas[0], 0.0])
        nuis_scale = np.array([0.1, 1.0])
    k = len(free)
    lo = np.array([_bounds(f, s0[j])[0] for j, f in enumerate(free)] + [-np.inf] * len(nuis0))
    hi = np.array([_bounds(f, s0[j])[1] for j, f in enumerate(free)] + [np.inf] * len(nuis0))

    def unpack_z(z):
        return s0 * np.exp(z[:k]), nuis0 + z[k:] * nuis_scale

    def resid(z):
        v, nu = unpack_z(z)
        r = model.predict(v, nu)[0] - meas
        return np.where(np.isfinite(r), r, 1e3 * (np.ptp(meas) + 1.0))

    def jac(z):
        v, nu = unpack_z(z)
        J = model.predict(v, nu)[1] * np.concatenate([v, nuis_scale])
        return np.where(np.isfinite(J), J, 0.0)

    z_start = np.zeros(k + len(nuis0))
    try:
        sol = least_squares(resid, z_start, jac=jac, bounds=(lo, hi), method="trf", x_scale="jac", max_nfev=max_nfev)
        z, converged, message, nfev = sol.x, bool(sol.success and sol.status > 0), str(sol.message), int(sol.nfev)
        Jz = sol.jac
    except (ValueError, np.linalg.LinAlgError, RuntimeError) as exc:  # a hostile recording
        z, converged, message, nfev = z_start, False, f"least_squares failed: {exc}", 0
        Jz = jac(z)
    values, nuis = unpack_z(z)
    r = resid(z)
    n = len(meas)
    cov = _covariance(Jz, float(r @ r), n)
    sd_z = np.sqrt(np.diag(cov))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = np.where(np.isfinite(np.outer(sd_z[:k], sd_z[:k])), cov[:k, :k] / np.outer(sd_z[:k], sd_z[:k]), np.nan)
    # log(value) has sd sd_z: the value's relative sd (delta method), in percent
    sd_percent = {f: 100.0 * float(sd_z[j]) if math.isfinite(sd_z[j]) else math.inf for j, f in enumerate(free)}
    at_bound = [f for j, f in enumerate(free) if z[j] <= lo[j] + 1e-9 or z[j] >= hi[j] - 1e-9]
    sim = model.predict(values, nuis)[0]
    if rec.protocol == "isometric":
        nuisance = {"offset_Nm": float(nuis[0])}
        meas_out, sim_out = meas, sim
    else:
        nuisance = {"theta0_deg": math.degrees(nuis[0]), "omega0_deg_s": math.degrees(nuis[1])}
        meas_out, sim_out = np.degrees(meas), np.degrees(sim)
    err = sim_out - meas_out
    rmse = float(np.sqrt(np.mean(err**2))) if np.all(np.isfinite(err)) else math.inf
    return MuscleFit(
        muscle=muscle,
        protocol=rec.protocol,
        values={f: float(values[j]) for j, f in enumerate(free)},
        sd_percent=sd_percent,
        start=dict(zip(free, (float(v) for v in s0), strict=True)),
        fixed=fixed,
        nuisance=nuisance,
        correlation=corr,
        measured=meas_out,
        simulated=sim_out,
        rmse=rmse,
        nrmse=nrmse(rmse, meas_out),
        converged=converged,
        message=message,
        nfev=nfev,
        at_bound=at_bound,
    )


# --------------------------------------------------------------------------- checked workflow


def noise_sd(y) -> float:
    """The white-noise sd of a sampled signal from its second differences, robustly (MAD).

    For white noise of sd σ the second difference has sd σ√6; a smooth signal adds little at a
    dynamometer's or a goniometer's rate, and the median ignores the few samples of fast change.
    A low-pass filtered recording gives less than its noise (the residual then looks large).

    >>> y = np.random.default_rng(0).normal(0, 0.3, 20000) + np.sin(np.linspace(0, 20, 20000))
    >>> round(noise_sd(y), 2)
    0.3
    """
    d = np.diff(np.asarray(y, dtype=float), 2)
    return float(1.4826 * np.median(np.abs(d - np.median(d))) / math.sqrt(6.0)) if d.size else math.nan


def _stimulated(rec: MuscleRecording, source: str) -> str:
    chans = rec.stimulated_channels()
    if not chans:
        refuse(
            source,
            "active muscle",
            ["no stimulation: every channel is off in every row"],
            "a muscle recording stimulates one channel (current, pulse width and frequency all > 0)",
        )
    if len(chans) > 1:
        refuse(
            source,
            "active muscle",
            ["both channels are stimulated"],
            "identify one muscle per recording: stimulate the quadriceps or the hamstrings",
        )
    return chans[0]


def _pre_checks(rec: MuscleRecording, muscle: str, base: Subject, source: str) -> None:
    """Refuse a recording with no stimulation of ``muscle``, none above threshold, or no response."""
    from ...model.stimulation import recruitment as alpha_of

    channel = CHANNELS.index(muscle)
    on = rec.on()[:-1, channel]
    if not on.any():
        refuse(source, f"{muscle}", [f"the {muscle} channel is never on"], "choose the stimulated muscle with --muscle")
    if rec.protocol == "isometric":
        y, what, limit, unit = np.asarray(rec.torque_Nm, float), "torque", MIN_TORQUE_NM, "N m"
    else:
        y, what, limit, unit = np.asarray(rec.theta_deg, float), "angle", MIN_MOTION_DEG, "deg"
    # the response: the spread of the one-sample-smoothed output beyond the recording's own noise
    spread = float(np.ptp(np.convolve(y, np.ones(5) / 5, mode="valid"))) if len(y) >= 5 else float(np.ptp(y))
    if spread < limit:
        a_max = float(
            np.max(alpha_of(rec.stim[:-1, channel, 0][on], rec.stim[:-1, channel, 1][on], getattr(base, muscle)))
        )
        refuse(
            source,
            f"{muscle}",
            [f"flat {what}: it changes by only {spread:.3g} {unit} under stimulation (at least {limit:g} {unit})"],
            f"the stimulation recruits at most alpha = {a_max:.2g} with the base subject's curve; "
            "stimulate above the motor threshold, and check the electrodes and the channel",
        )


def identify_muscle(
    rec: MuscleRecording,
    base: Subject,
    muscle: str | None = None,
    free: tuple[str, ...] | None = None,
    max_nfev: int = 60,
) -> dict:
    """Fit a muscle to ``rec`` and check that it identified every free field (:mod:`fesknee.identification.checks`).

    Returns
    -------
    dict with ``fit`` (:class:`MuscleFit`), ``json`` (what ``fesknee identify muscle`` prints),
    ``subject`` (the base subject with the identified fields, each with its source) and ``warnings``.

    Raises
    ------
    IdentificationError
        no stimulation, both channels stimulated, a flat response, a fit that did not converge, a
        residual above half the response's sd, an sd not finite or above 100 %, a value outside the
        subject schema.
    """
    source = str(rec.source) or "recording"
    muscle = muscle or _stimulated(rec, source)
    if muscle not in CHANNELS:
        raise ValueError(f"muscle must be quadriceps or hamstrings, got '{muscle}'")
    _pre_checks(rec, muscle, base, source)
    fit = fit_muscle(rec, base, muscle, free, max_nfev=max_nfev)
    problems = []
    if not fit.converged:
        problems.append(f"the fit did not converge ({fit.message})")
    if not fit.nrmse <= REFUSE_NRMSE:
        problems.append(
            f"the re-simulated {fit.unit.replace('N m', 'torque').replace('deg', 'angle')} misses the recording by "
            f"{fit.rmse:.3g} {fit.unit} RMS, {100 * fit.nrmse:.0f} % of its sd (at most {100 * REFUSE_NRMSE:g} %)"
        )
    problems += sd_problems(fit.sd_percent)
    problems += schema_problems(base, {f"{muscle}.{f}": v for f, v in fit.values.items()})
    if problems:
        refuse(
            source,
            f"{muscle} ({fit.protocol})",
            problems,
            "a recording identifies the recruitment curve when it ramps the stimulation from below the motor threshold "
            "to saturation, F0 when it reaches saturation, the time constants with twitches and trains; "
            "fit fewer fields with --fit",
        )
    notes = []
    for f, v in fit.sd_percent.items():
        if v > WEAK_SD_PERCENT:
            notes.append(f"{muscle}.{f} is weakly identified: sd {v:.3g} % (warning above {WEAK_SD_PERCENT:g} %)")
    for f in fit.at_bound:
        notes.append(f"{muscle}.{f} ended on its schema bound ({fit.values[f]:.4g}); its sd is not meaningful")
    noise = noise_sd(fit.measured)
    ratio = fit.rmse / noise if noise > 0 else math.inf
    if ratio > RESIDUAL_NOISE_WARN:
        notes.append(
            f"the residual ({fit.rmse:.3g} {fit.unit} RMS) is {ratio:.2f} times the recording's sample-to-sample "
            f"noise ({noise:.3g} {fit.unit}; warning above {RESIDUAL_NOISE_WARN:g}): the model misses structure "
            "the noise does not explain -- a value kept from the base subject may be wrong (the force-length "
            "curve, the activation's shape), or the recording is low-pass filtered"
        )
    if fit.nrmse > WARN_NRMSE:
        notes.append(
            f"the model describes the recording only roughly: {fit.rmse:.3g} {fit.unit} RMS, "
            f"{100 * fit.nrmse:.0f} % of its sd (warning above {100 * WARN_NRMSE:g} %)"
        )
    for w in notes:
        warnings.warn(w, UserWarning, stacklevel=2)
    subject = subject_from_muscle_fit(base, fit, Path(source))
    payload = {
        "muscle": muscle,
        "protocol": fit.protocol,
        "params": fit.values,
        "units": {f: _FIELD_UNITS[f] for f in fit.values},
        "sd_percent": fit.sd_percent,
        "start": fit.start,
        "fixed": {f: {"value": float(getattr(getattr(base, muscle), f)), "reason": r} for f, r in fit.fixed.items()},
        "correlation": {
            a: {b: float(fit.correlation[i, j]) for j, b in enumerate(fit.values)} for i, a in enumerate(fit.values)
        },
        "nuisance": fit.nuisance,
        "rmse": fit.rmse,
        "rmse_unit": fit.unit,
        "nrmse": fit.nrmse,
        "noise_estimate": noise,
        "residual_to_noise": ratio,
        "n_samples": len(fit.measured),
        "rate_hz": rec.rate,
        "angle_deg": float(np.mean(rec.theta_deg)) if fit.protocol == "isometric" else None,
        "converged": fit.converged,
        "nfev": fit.nfev,
        "method": "single shooting on the full model (CasADi sensitivities), scipy least_squares (TRF)",
        "base_subject": base.name,
        "warnings": notes,
    }
    return {"fit": fit, "json": payload, "subject": subject, "warnings": notes}


def subject_from_muscle_fit(base: Subject, fit: MuscleFit, file: Path) -> Subject:
    """The base subject with the identified fields, each one's source naming the recording and its sd."""
    name = printable(file.name)
    what = "isometric torque" if fit.protocol == "isometric" else "free-shank angle"
    sources = dict(base.sources)
    for f in fit.values:
        sources[f"{fit.muscle}.{f}"] = (
            f"identified from {name} ({what}; fesknee identify muscle: shooting on the full model, least squares); "
            f"sd {fit.sd_percent[f]:.2f} %"
        )
    try:
        subject = base.replace(**{f"{fit.muscle}.{f}": v for f, v in fit.values.items()})
        data = subject.model_dump()
        data.update(
            name=printable(file.stem) or base.name,
            description=f"{fit.muscle} identified from {name} (base: {base.name})",
            sources=sources,
        )
        return type(subject).model_validate(data)
    except ValueError as exc:
        raise ValueError(f"the identified values do not make a valid subject: {exc}") from None
