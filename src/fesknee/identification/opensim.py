"""Identification on an OpenSim leg: the experiments a lab runs, played on the model, fitted by fesknee.

The experiments (:func:`run_experiments`), each on the OpenSim plant (:mod:`fesknee.simulation.opensim`)
and each written in fesknee's own file formats:

``weighing``
    the relaxed knee held still by a dynamometer at :data:`WEIGHING_ANGLES_DEG` (a dynamometer's
    gravity correction, at several angles): the holding torque, gravity and every passive force;
``pendulum``
    released from 45 deg with zero speed, no stimulation, the knee angle sampled at 100 Hz (an ideal
    goniometer plus seeded noise), 20 s;
``lengths``
    the musculotendon length of each channel's muscles against the angle (what an imaging study or
    a model gives; the chapter's Table 1 is fitted to such lengths) -- a channel's length is the mean
    of its muscles' weighted by their maximal isometric force, so that its moment arm is theirs;
``isometric``
    the muscle identification's isometric protocol (:mod:`.muscle.synth`) at 30, 60 and 90 deg, the
    knee locked, every muscle's torque read as the dynamometer reads it (rest taken off), per channel;
``free-shank``
    the free-shank protocol from the relaxed knee's rest, per channel.

The fits (:func:`identify_opensim`) are fesknee's, in order: I (and a viscosity) by linear least
squares of I theta'' + F_v theta' = S(theta) on the pendulum, S the weighed static torque; m g l by least
squares of S = m g l cos(theta + alpha) - K_e theta (Eq. 11's split: a relaxed leg cannot tell gravity
from an angle-dependent passive torque) (:func:`fit_segment`); the geometry (:func:`fit_geometry`:
Eq. 1-2's moment arms on the lengths' slopes); the force-length curve from the torque-angle test
(:func:`fit_torque_angle`); the pendulum identification (:func:`~.workflow.identify_recording`, every
passive structure) with that segment; each channel's muscle (:func:`~.muscle.fit.identify_muscle`) from
the isometric recording at 60 deg (30 and 90 deg fitted alone, as checks), then the free-shank recording
refits F0 and the chemical input's rates. m itself is not identifiable (only m l enters the model).
:func:`own_values` gives what the model itself says (its bodies' inertia and gravity torque, its moment
arms and maximal isometric torques), side by side (``docs/opensim.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..model import geometry as geo
from ..model.params import Subject
from ..model.passive import STRUCTURES
from .kinematics import DEFAULT_CUTOFF_HZ, derivatives, detect_release, lowpass
from .muscle.io import CHANNELS, MuscleRecording
from .pendulum.fit import fit_window
from .pendulum.io import Recording

__all__ = [
    "WEIGHING_ANGLES_DEG",
    "ISOMETRIC_ANGLES_DEG",
    "FACT_ANGLES_DEG",
    "Experiments",
    "run_experiments",
    "fit_geometry",
    "pendulum_test",
    "isometric_test",
    "free_shank_test",
    "fit_segment",
    "own_values",
    "pendulum_rms_deg",
    "identify_opensim",
    "write_identification",
]

WEIGHING_ANGLES_DEG = tuple(float(a) for a in range(0, 121, 5))
"""Angles of the weighing [deg] (those within the knee's range)."""

TORQUE_ANGLE_DEG = tuple(float(a) for a in range(0, 121, 10))
"""Angles of the maximal torque-angle test [deg] (the physiology card's protocol: maximal current,
500 us, 50 Hz, the fused plateau)."""

TORQUE_ANGLE_STIM = (500.0, 50.0)
"""Pulse width [us] and frequency [Hz] of the torque-angle test (at each muscle's maximal current)."""

ISOMETRIC_ANGLES_DEG = (30.0, 60.0, 90.0)
"""Angles of the isometric protocol [deg]; the muscle is fitted at the middle one."""

FIT_ANGLE_DEG = 60.0
"""The isometric recording the muscle identification fits (the others check it)."""

FREE_SHANK_FIT = ("max_force", "contraction_rate", "relaxation_rate", "activation_decay")
"""What the free-shank recording refits (the recruitment curve stays the dynamometer's ramps')."""

FACT_ANGLES_DEG = (0.0, 45.0, 90.0)
"""Angles at which the model's own values are reported [deg]."""

SWING_MARGIN = math.radians(2.0)
"""How far the pendulum may swing beyond the weighing (the spline extrapolated; the model's range ends
the weighing, not the swing: a coordinate's range is no joint stop) [rad]."""

GEOMETRY_STEP_DEG = 5.0
"""Spacing of the length table [deg]."""

PENDULUM_RELEASE_DEG = 45.0
HOLD_S = 1.0
"""The pendulum recording starts with the shank held still at the release angle for this long [s]."""
PENDULUM_RATE_HZ = 100.0
ISOMETRIC_RATE_HZ = 200.0
"""The dynamometer's rate on the OpenSim leg [Hz]: each sample is one integration of the model."""
FREE_SHANK_RATE_HZ = 100.0


@dataclass
class Experiments:
    """What the lab recorded on the OpenSim leg (see the module docstring)."""

    weighing_deg: np.ndarray
    weighing_Nm: np.ndarray
    pendulum: Recording
    length_angles_deg: np.ndarray
    lengths: dict[str, np.ndarray]
    torque_angle: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    isometric: dict[tuple[str, float], MuscleRecording] = field(default_factory=dict)
    free_shank: dict[str, MuscleRecording] = field(default_factory=dict)


def _group_lengths(plant: Any, angles: np.ndarray) -> dict[str, np.ndarray]:
    raw = plant.lengths(list(angles))
    f0 = plant.facts([float(angles[0])])["max_isometric_force"]
    out = {}
    for g in CHANNELS:
        names = getattr(plant.subject.opensim, g)
        w = np.array([f0[n] for n in names])
        out[g] = np.sum([wi * raw[n] for wi, n in zip(w, names, strict=True)], axis=0) / w.sum()
    return out


def _schedule(stim: np.ndarray, period: float):
    from ..model.stimulation import OFF, Stim

    n = len(stim) - 1

    def schedule(t: float):
        k = min(int(round(t / period)), n)
        q, h = stim[k]
        return (Stim(*q) if q[0] > 0 else OFF), (Stim(*h) if h[0] > 0 else OFF)

    return schedule


def pendulum_test(
    plant: Any,
    rng: np.random.Generator,
    theta0_deg: float = PENDULUM_RELEASE_DEG,
    duration: float = 20.0,
    rate: float = PENDULUM_RATE_HZ,
    noise_deg: float = 0.1,
) -> Recording:
    """The pendulum test on the leg: held at ``theta0_deg`` for :data:`HOLD_S`, let go, no stimulation,
    the knee angle at ``rate`` plus seeded Gaussian noise (a knee-angle recording)."""
    from ..simulation.open_loop import simulate_open_loop

    res = simulate_open_loop(plant, duration=duration, theta0_deg=theta0_deg, period=1 / rate)
    held = np.arange(int(round(HOLD_S * rate))) / rate  # the examiner's hand, then let go
    t = np.concatenate([held, HOLD_S + np.asarray(res.time)])
    th = np.concatenate([np.full(len(held), theta0_deg), np.asarray(res.theta_deg)])
    th = th + rng.normal(0.0, noise_deg, len(t)) if noise_deg > 0 else th
    return Recording(t, th, rate, None, f"{plant.name}-pendulum.csv", "csv-angle")


def isometric_test(
    plant: Any,
    muscle: str,
    angle_deg: float,
    rng: np.random.Generator,
    duration: float = 30.0,
    rate: float = ISOMETRIC_RATE_HZ,
    noise_percent: float = 1.0,
) -> MuscleRecording:
    """The muscle identification's isometric protocol (:mod:`.muscle.synth`) on the leg, the knee locked at
    ``angle_deg``: the dynamometer's torque (rest taken off) plus seeded noise."""
    from .muscle.synth import protocol_commands

    dt = 1.0 / rate
    time = np.arange(int(round(duration / dt)) + 1) * dt
    stim = protocol_commands("isometric", plant.stimulation, time, muscle)
    torque = plant.clamped(math.radians(angle_deg), stim, dt)
    sd = noise_percent / 100.0 * float(np.max(np.abs(torque)))
    meas = torque + rng.normal(0.0, sd, len(torque)) if sd > 0 else torque
    name = f"{plant.name}-isometric-{muscle}-{angle_deg:g}.csv"
    return MuscleRecording(time, stim, np.full(len(time), float(angle_deg)), meas, name)


def free_shank_test(
    plant: Any,
    muscle: str,
    rng: np.random.Generator,
    duration: float = 30.0,
    rate: float = FREE_SHANK_RATE_HZ,
    noise_deg: float = 0.1,
) -> MuscleRecording:
    """The free-shank protocol on the leg from its relaxed rest: the knee angle plus seeded noise."""
    from ..simulation.open_loop import simulate_open_loop
    from .muscle.synth import protocol_commands

    dt = 1.0 / rate
    time = np.arange(int(round(duration / dt)) + 1) * dt
    stim = protocol_commands("free-shank", plant.stimulation, time, muscle)
    rest = math.degrees(plant.rest_angle())
    r = simulate_open_loop(plant, _schedule(stim, dt), duration, theta0_deg=rest, period=dt)
    theta = (
        np.asarray(r.theta_deg) + rng.normal(0.0, noise_deg, len(r.time)) if noise_deg > 0 else np.asarray(r.theta_deg)
    )
    return MuscleRecording(time, stim, theta, None, f"{plant.name}-free-shank-{muscle}.csv")


def run_experiments(
    plant: Any,
    pendulum_s: float = 20.0,
    isometric_s: float = 30.0,
    free_shank_s: float = 30.0,
    noise_deg: float = 0.1,
    noise_percent: float = 1.0,
    seed: int = 0,
    muscles: bool = True,
) -> Experiments:
    """Play every experiment on ``plant`` (an OpenSim plant); ``muscles=False`` skips the stimulated ones.

    Noise is white, Gaussian and seeded: ``noise_deg`` on every angle, ``noise_percent`` of the largest
    torque on the isometric torques (the weighing is a static mean: noise-free).
    """
    rng = np.random.default_rng(seed)
    lo, hi = plant.theta_range_deg
    w_deg = np.unique([*(a for a in WEIGHING_ANGLES_DEG if lo <= a <= hi), max(lo, 0.0), min(hi, 120.0)])
    w_Nm = plant.static_torque(list(w_deg))
    pend = pendulum_test(plant, rng, duration=pendulum_s, noise_deg=noise_deg)
    g_deg = np.arange(max(0.0, math.ceil(lo)), min(120.0, math.floor(hi)) + 1e-9, GEOMETRY_STEP_DEG)
    out = Experiments(w_deg, w_Nm, pend, g_deg, _group_lengths(plant, g_deg))
    if not muscles:
        return out
    ta_deg = np.array([a for a in TORQUE_ANGLE_DEG if lo <= a <= hi])
    for c, (muscle, m) in enumerate(zip(CHANNELS, plant.muscles, strict=True)):
        cmd = np.zeros((2, 3))
        cmd[c] = (float(m.max_current), *TORQUE_ANGLE_STIM)
        level = float(plant.excitations(cmd)[c])
        out.torque_angle[muscle] = (ta_deg, plant.max_isometric_torque(muscle, list(ta_deg), level))
    for muscle in CHANNELS:
        for angle in ISOMETRIC_ANGLES_DEG:
            out.isometric[(muscle, angle)] = isometric_test(
                plant, muscle, angle, rng, isometric_s, noise_percent=noise_percent
            )
        out.free_shank[muscle] = free_shank_test(plant, muscle, rng, free_shank_s, noise_deg=noise_deg)
    return out


def fit_segment(
    exp: Experiments, inclination_deg: float, mass: float, cutoff: float = DEFAULT_CUTOFF_HZ
) -> dict[str, Any]:
    """I and m g l from the weighing and the pendulum (the module docstring), with their residuals.

    I (and a viscosity F_v): linear least squares of I theta'' + F_v theta' = S(theta) over the pendulum
    identification's fit window (:func:`~.pendulum.fit_window`; the angle low-pass filtered and
    differentiated as there), S the weighed static torque (minus the holding torque, a cubic spline
    through the weighing) -- no assumption on how S splits into gravity and passive torque. m g l: least
    squares of S = m g l cos(theta + alpha) - K_e theta (Eq. 11's structure) over the swing's range. A
    relaxed leg cannot tell gravity from a passive torque that depends on the angle alone: the split is
    the structure's.
    """
    from scipy.interpolate import CubicSpline

    a = math.radians(inclination_deg)
    th_w = np.radians(exp.weighing_deg)
    S_w = -np.asarray(exp.weighing_Nm, dtype=float)
    S = CubicSpline(th_w, S_w)
    rec = exp.pendulum
    release = detect_release(rec.time, rec.theta_deg, rec.rate, cutoff)
    th = np.radians(lowpass(rec.theta_deg, rec.rate, cutoff))
    om, ac = derivatives(th, rec.rate)
    i0, i1 = fit_window(rec.time, release, cutoff)
    sl = slice(i0, i1)
    lo, hi = float(th[sl].min()), float(th[sl].max())
    if lo < th_w[0] - SWING_MARGIN or hi > th_w[-1] + SWING_MARGIN:
        raise ValueError(
            f"the pendulum swings over {math.degrees(lo):.0f}-{math.degrees(hi):.0f} deg, beyond the weighing's "
            f"{exp.weighing_deg[0]:g}-{exp.weighing_deg[-1]:g} deg"
        )
    Ap = np.column_stack([ac[sl], om[sl]])
    bp = S(th[sl])
    (inertia, f_v), *_ = np.linalg.lstsq(Ap, bp, rcond=None)
    p_resid = bp - Ap @ np.array([inertia, f_v])
    swing = (th_w >= lo - 1e-9) & (th_w <= hi + 1e-9)
    swing |= np.convolve(swing, [1, 1, 1], mode="same") > 0  # one weighing angle beyond each end
    Aw = np.column_stack([np.cos(th_w[swing] + a), -th_w[swing]])
    (mgl, k_e), *_ = np.linalg.lstsq(Aw, S_w[swing], rcond=None)
    w_resid = S_w[swing] - Aw @ np.array([mgl, k_e])
    g = 9.81  # the subject file's gravity: the model's m g l becomes m l at fesknee's g
    ml = float(mgl) / g
    if not (inertia > 0 and ml > 0):
        raise ValueError(
            f"the weighing and the pendulum give I = {inertia:.4g} kg m^2 and m l = {ml:.4g} kg m: not a shank "
            "(check the angle convention of the OpenSim subject file: flexion_sign, extension_deg)"
        )
    # m is not identified (only m l enters the model): the bodies' mass, or -- when the effective m l (the
    # passive torque the split gives to gravity) needs more -- the least mass a rigid shank of this I and
    # m l can have, I = m l^2 (all of it at the centre of mass)
    m = max(float(mass), ml**2 / float(inertia))
    return {
        "inertia": float(inertia),
        "mass_lever": ml,
        "mass": m,
        "mass_source": "the model's bodies" if m == float(mass) else "(m l)^2 / I: the model's bodies are lighter",
        "com_distance": ml / m,
        "viscosity_linear": float(f_v),
        "stiffness_weighing": float(k_e),
        "weighing_rms_Nm": float(np.sqrt(np.mean(w_resid**2))),
        "weighing_torque_range_Nm": float(np.ptp(S_w[swing])),
        "weighing_angles_deg": [float(x) for x in exp.weighing_deg[swing]],
        "pendulum_residual_rms_Nm": float(np.sqrt(np.mean(p_resid**2))),
        "pendulum_torque_rms_Nm": float(np.sqrt(np.mean(bp**2))),
        "thigh_inclination_deg": float(inclination_deg),
    }


def fit_geometry(exp: Experiments, base: Subject) -> dict[str, Any]:
    """Table 1's geometry from the lengths' changes: the moment arms, Eq. 1-2's derivatives.

    Eq. 1 gives the quadriceps a constant moment arm r: r is the mean of the model's quadriceps moment arm
    (the lengths' slope) over the table. L_ii: least squares of Eq. 4's OH(theta) on the model's hamstrings
    moment arm, with ``base``'s thigh length L_0 (Eq. 4's moment arm peaks at or beyond 90 deg whatever
    L_0; a leg whose hamstrings' arm peaks earlier -- leg6dof9musc's, the hip flexed -- would push L_0 to
    its bound). L_iq sets only the quadriceps length's level, which the lengths of a path from the femur
    over a patella do not give (no single thigh length): it keeps ``base``'s quadriceps length at 90 deg
    (its force-length curve and strain rates are relative to it). The moment arms' RMS residuals come
    with it.
    """
    from scipy.optimize import least_squares

    th = np.radians(exp.length_angles_deg)
    arm_q = np.gradient(exp.lengths["quadriceps"], th)  # the quadriceps lengthen as the knee flexes
    arm_h = -np.gradient(exp.lengths["hamstrings"], th)
    r = float(np.mean(arm_q))
    g0 = base.geometry
    L0 = float(g0.thigh_length)

    def resid(p: np.ndarray) -> np.ndarray:
        return np.asarray(geo.hamstrings_moment_arm(th, (L0, r, g0.quad_insertion, p[0]))) - arm_h

    sol = least_squares(resid, np.array([g0.ham_insertion]), bounds=([0.005], [0.3]))
    Lii = float(sol.x[0])
    d = float(geo.quadriceps_length(math.pi / 2, g0)) - math.sqrt(L0**2 - r**2) - r * math.pi / 2
    if not d > 0:
        raise ValueError(
            f"the base subject's quadriceps length at 90 deg ({float(geo.quadriceps_length(math.pi / 2, g0)):.3f} m) "
            f"is too short for a thigh of {L0:.3f} m and a pulley of {1000 * r:.1f} mm: choose another "
            "[opensim] stimulation subject"
        )
    values = {"thigh_length": L0, "pulley_radius": r, "quad_insertion": math.hypot(d, r), "ham_insertion": Lii}
    return {
        "values": values,
        "moment_arm_rms_mm": {
            "quadriceps": float(1000 * np.sqrt(np.mean((arm_q - r) ** 2))),
            "hamstrings": float(1000 * np.sqrt(np.mean(sol.fun**2))),
        },
        "converged": bool(sol.success),
    }


def fit_torque_angle(angles_deg: np.ndarray, torque: np.ndarray, subject: Subject, muscle: str) -> dict[str, float]:
    """The force-length curve's optimal angle and width (Eq. 12 as :func:`~fesknee.model.knee.force_length_factors`
    applies it) from a maximal isometric torque-angle curve, with ``subject``'s geometry: least squares of
    torque = A r(theta) f_l(theta) (A the maximal force times the stimulation's recruitment and gain)."""
    from scipy.optimize import least_squares

    from ..model.knee import force_length_factors

    th = np.radians(np.asarray(angles_deg, dtype=float))
    arm = (geo.quadriceps_moment_arm if muscle == "quadriceps" else geo.hamstrings_moment_arm)(th, subject.geometry)
    c = CHANNELS.index(muscle)

    def model(p: np.ndarray) -> np.ndarray:
        s = subject.replace(**{f"{muscle}.optimal_angle_deg": p[1], f"{muscle}.force_length_width": p[2]})
        return p[0] * arm * np.asarray(force_length_factors(th, s)[c])

    m0 = getattr(subject, muscle)
    k = int(np.argmax(torque))
    x0 = np.array([float(torque[k] / arm[k]), float(angles_deg[k]), m0.force_length_width])
    sol = least_squares(
        lambda p: model(p) - torque, x0, x_scale=np.abs(x0), bounds=([0, -10, 0.02], [np.inf, 150, 2.0])
    )
    return {
        "force": float(sol.x[0]),
        "optimal_angle_deg": float(sol.x[1]),
        "force_length_width": float(sol.x[2]),
        "rmse_Nm": float(np.sqrt(np.mean(sol.fun**2))),
        "peak_Nm": float(np.max(torque)),
    }


def own_values(plant: Any, angles_deg: tuple[float, ...] = FACT_ANGLES_DEG) -> dict[str, Any]:
    """What the OpenSim model itself says: shank mass, inertia about the knee and m l (from its bodies),
    each channel's moment arm (mean of its muscles' weighted by max isometric force) at ``angles_deg``,
    each channel's maximal isometric torque (full activation, peak over 0-120 deg) and its angle."""
    lo, hi = plant.theta_range_deg
    grid = [float(a) for a in np.arange(max(0.0, math.ceil(lo)), min(120.0, math.floor(hi)) + 1e-9, 5.0)]
    facts = plant.facts(sorted(set(grid) | set(angles_deg)))
    ang = facts["angles_deg"]
    # gravity from the bodies: G = m g l cos(theta + phi), fitted over the grid (exact for a rigid shank)
    A = np.column_stack([np.cos(np.radians(ang)), np.sin(np.radians(ang))])
    (ca, sa), *_ = np.linalg.lstsq(A, np.asarray(facts["gravity_torque"]), rcond=None)
    g = 9.80665
    f0 = facts["max_isometric_force"]
    arms = {}
    for ch in CHANNELS:
        names = getattr(plant.subject.opensim, ch)
        w = np.array([f0[n] for n in names])
        arms[ch] = {
            f"{a:g}": float(np.dot(w, [facts["moment_arms"][n][ang.index(a)] for n in names]) / w.sum())
            for a in angles_deg
        }
    tmax = {}
    for ch in CHANNELS:
        tq = plant.max_isometric_torque(ch, grid)
        k = int(np.argmax(tq))
        tmax[ch] = {"max_Nm": float(tq[k]), "at_deg": grid[k]}
    inertia = np.asarray(facts["inertia"])
    return {
        "mass": facts["carried_mass"],
        "carried_bodies": list(plant.carried_bodies),
        "inertia": float(np.mean(inertia)),
        "inertia_range": [float(inertia.min()), float(inertia.max())],
        "mass_lever": float(math.hypot(ca, sa) / g),
        "gravity_phase_deg": float(math.degrees(math.atan2(-sa, ca))),
        "thigh_inclination_deg": facts["thigh_inclination_deg"],
        "moment_arm_m": arms,
        "max_isometric_force_N": dict(f0),
        "max_isometric_torque": tmax,
    }


def pendulum_rms_deg(subject: Subject, rec: Recording) -> float:
    """RMS difference [deg] between ``subject``'s pendulum (fesknee's plant, released as in ``rec``) and
    ``rec``, from the release to the end."""
    from ..simulation.open_loop import simulate_open_loop

    release = detect_release(rec.time, rec.theta_deg, rec.rate, DEFAULT_CUTOFF_HZ)
    k = int(np.searchsorted(rec.time, release))
    t = rec.time[k:] - rec.time[k]
    period = float(rec.time[1] - rec.time[0])
    res = simulate_open_loop(subject, duration=float(t[-1]), theta0_deg=float(rec.theta_deg[k]), period=period)
    n = min(len(res.theta_deg), len(t))
    return float(np.sqrt(np.mean((np.asarray(res.theta_deg)[:n] - rec.theta_deg[k : k + n]) ** 2)))


def _rel(a: float, b: float) -> float:
    return float((a - b) / b)


def identify_opensim(
    plant: Any, exp: Experiments | None = None, seed: int = 0, muscles: bool = True, max_nfev: int = 60
) -> dict[str, Any]:
    """Run the experiments (unless given) and fit a fesknee subject (the module docstring).

    Returns
    -------
    dict with ``subject`` (the identified :class:`~fesknee.model.params.Subject`), ``json`` (every fit's
    values and residuals beside the model's own values), ``experiments`` and ``warnings``.
    """
    import warnings

    from .checks import IdentificationError
    from .muscle.fit import identify_muscle
    from .workflow import identify_recording

    exp = exp if exp is not None else run_experiments(plant, seed=seed, muscles=muscles)
    own = own_values(plant)
    seg = fit_segment(exp, own["thigh_inclination_deg"], own["mass"])
    notes: list[str] = []
    base = plant.stimulation
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        geom = fit_geometry(exp, base)
        geometry_values = geom["values"]
        base = base.replace(**{f"geometry.{k}": v for k, v in geometry_values.items()})
        torque_angle = {}
        if muscles:
            for ch, f0 in zip(CHANNELS, plant.max_force, strict=True):
                # a stronger muscle has more fibres in parallel: its series and maximal stiffnesses scale with
                # its force (Eq. 6 needs F0 < k_s L_c0); the fit starts from the model's group force
                m = getattr(base, ch)
                r = f0 / m.max_force
                base = base.replace(
                    **{
                        f"{ch}.max_force": f0,
                        f"{ch}.series_stiffness": m.series_stiffness * r,
                        f"{ch}.max_stiffness": m.max_stiffness * r,
                    }
                )
                torque_angle[ch] = fit_torque_angle(*exp.torque_angle[ch], base, ch)
                base = base.replace(
                    **{
                        f"{ch}.optimal_angle_deg": torque_angle[ch]["optimal_angle_deg"],
                        f"{ch}.force_length_width": torque_angle[ch]["force_length_width"],
                    }
                )
        pend = identify_recording(
            exp.pendulum,
            (seg["inertia"], seg["mass"], seg["com_distance"]),
            inclination_deg=seg["thigh_inclination_deg"],
            base=base,
            segment_source=f"{plant.name}: m l from the weighing, I from the pendulum (fesknee identify opensim)",
            inclination_source=f"{plant.name}: hip, knee and ankle in line at full extension",
        )
        subject = pend["subject"]
        fits: dict[str, Any] = {}
        if muscles:
            for ch in CHANNELS:
                per_angle = {}
                got = identify_muscle(exp.isometric[(ch, FIT_ANGLE_DEG)], subject, ch, max_nfev=max_nfev)
                iso_subject = got["subject"]
                for angle in ISOMETRIC_ANGLES_DEG:  # the other angles check the fit: fitted alone, or refused
                    try:
                        other = (
                            got
                            if angle == FIT_ANGLE_DEG
                            else identify_muscle(exp.isometric[(ch, angle)], subject, ch, max_nfev=max_nfev)
                        )
                    except IdentificationError as exc:
                        per_angle[f"{angle:g}"] = {"refused": str(exc)}
                        continue
                    per_angle[f"{angle:g}"] = {
                        "values": other["fit"].values,
                        "rmse_Nm": other["fit"].rmse,
                        "nrmse": other["fit"].nrmse,
                    }
                free = identify_muscle(exp.free_shank[ch], iso_subject, ch, free=FREE_SHANK_FIT, max_nfev=max_nfev)
                subject = subject.replace(**{f"{ch}.{k}": v for k, v in free["fit"].values.items()})
                fits[ch] = {
                    "isometric": per_angle,
                    "free_shank": {
                        "values": free["fit"].values,
                        "rmse_deg": free["fit"].rmse,
                        "nrmse": free["fit"].nrmse,
                    },
                }
    notes += [str(w.message) for w in caught]
    data = subject.model_dump()
    data.update(
        name=f"{plant.name}-identified",
        description=f"fesknee subject identified on the OpenSim leg {plant.name} (fesknee identify opensim)",
    )
    subject = Subject.model_validate(data)
    rms = pendulum_rms_deg(subject, exp.pendulum)
    ident_arms = {
        "quadriceps": {
            f"{a:g}": float(geo.quadriceps_moment_arm(math.radians(a), subject.geometry)) for a in FACT_ANGLES_DEG
        },
        "hamstrings": {
            f"{a:g}": float(geo.hamstrings_moment_arm(math.radians(a), subject.geometry)) for a in FACT_ANGLES_DEG
        },
    }
    payload: dict[str, Any] = {
        "plant": plant.name,
        "model": str(plant.subject.model_path),
        "pendulum_rms_deg": rms,
        "segment": {
            "identified": {"inertia": seg["inertia"], "mass_lever": seg["mass_lever"]},
            "opensim": {"inertia": own["inertia"], "mass_lever": own["mass_lever"]},
            "relative_error": {
                "inertia": _rel(seg["inertia"], own["inertia"]),
                "mass_lever": _rel(seg["mass_lever"], own["mass_lever"]),
            },
            "fit": seg,
        },
        "pendulum": pend["json"],
        "geometry": geom,
        "torque_angle": torque_angle,
        "moment_arm_m": {"identified": ident_arms, "opensim": own["moment_arm_m"]},
        "muscles": fits,
        "opensim": own,
        "structures": list(STRUCTURES),
        "warnings": notes,
    }
    payload["max_isometric_torque"] = {
        "identified": subject_max_torque(subject),
        "opensim": own["max_isometric_torque"],
    }
    payload["side_by_side"] = side_by_side(payload, subject)
    return {"subject": subject, "json": payload, "experiments": exp, "warnings": notes}


def subject_max_torque(subject: Subject) -> dict[str, dict[str, float]]:
    """A fesknee subject's maximal isometric torque per channel on fesknee's plant, as the torque-angle test
    measures it on the leg (maximal current, 500 us, 50 Hz, the plateau of 0.8 s trains every 10 deg)."""
    from ..model.stimulation import OFF, Stim
    from ..simulation.plant import simulate_clamped

    out = {}
    for c, (ch, m) in enumerate(zip(CHANNELS, (subject.quadriceps, subject.hamstrings), strict=True)):
        stim = Stim(float(m.max_current), *TORQUE_ANGLE_STIM)
        tq = []
        for a in TORQUE_ANGLE_DEG:
            r = simulate_clamped(subject, (stim, OFF) if c == 0 else (OFF, stim), 0.8, math.radians(a))
            tq.append(float(np.mean(r.torque[r.time > 0.6, c])))
        k = int(np.argmax(tq))
        out[ch] = {"max_Nm": tq[k], "at_deg": TORQUE_ANGLE_DEG[k]}
    return out


def side_by_side(payload: dict[str, Any], subject: Subject) -> list[dict[str, Any]]:
    """Rows (quantity, unit, identified, opensim, relative difference) of what the model itself says."""
    seg, own = payload["segment"], payload["opensim"]
    rows = [
        ("I, shank and foot about the knee", "kg m^2", seg["identified"]["inertia"], own["inertia"]),
        ("m l", "kg m", seg["identified"]["mass_lever"], own["mass_lever"]),
        ("m, shank and foot", "kg", subject.segment.mass, own["mass"]),
    ]
    arms = payload["moment_arm_m"]
    for ch in CHANNELS:
        for a in FACT_ANGLES_DEG:
            k = f"{a:g}"
            rows.append(
                (f"{ch} moment arm at {k} deg", "mm", 1e3 * arms["identified"][ch][k], 1e3 * arms["opensim"][ch][k])
            )
    for ch in CHANNELS:  # both under the torque-angle test's stimulation (the leg's own maximum at activation 1)
        i, o = payload["max_isometric_torque"]["identified"][ch], payload["max_isometric_torque"]["opensim"][ch]
        ta = payload["torque_angle"].get(ch)
        if ta is None:
            continue
        rows.append(
            (
                f"{ch} maximal isometric torque, maximal current at 500 us and 50 Hz (identified at {i['at_deg']:g} "
                f"deg; the model's own at full activation: {o['max_Nm']:.0f} N m at {o['at_deg']:g} deg)",
                "N m",
                i["max_Nm"],
                ta["peak_Nm"],
            )
        )
    return [
        {"quantity": q, "unit": u, "identified": x, "opensim": y, "relative": (x - y) / y if y else None}
        for q, u, x, y in rows
    ]


def _table(header: tuple[str, ...], *cols: Any) -> str:
    lines = [",".join(header)]
    lines += [",".join(f"{float(v):.9g}" for v in row) for row in zip(*cols, strict=True)]
    return "\n".join(lines) + "\n"


def write_identification(result: dict[str, Any], folder: Path) -> None:
    """Write an identification's files into ``folder`` (a staging folder: :func:`fesknee.files.write_output_dir`):
    ``identification.json``, ``subject.toml``, each experiment's recording in fesknee's formats
    (``weighing.csv``, ``pendulum.csv``, ``lengths.csv``, ``torque_angle.csv``, ``isometric-*.csv``,
    ``free-shank-*.csv``) and ``pendulum.png`` (the leg's pendulum and the identified subject's)."""
    from .._figure import subplots
    from ..files import strict_json
    from ..model.params import subject_to_toml
    from ..simulation.open_loop import simulate_open_loop
    from .muscle.io import muscle_csv

    exp: Experiments = result["experiments"]
    subject: Subject = result["subject"]
    (folder / "identification.json").write_text(strict_json(result["json"]) + "\n")
    lines = [
        f"# {result['json']['plant']}: the identified subject beside the OpenSim model's own values",
        "",
        f"Pendulum (released at {PENDULUM_RELEASE_DEG:g} deg): the identified subject on fesknee's plant against the "
        f"leg, {result['json']['pendulum_rms_deg']:.2f} deg RMS.",
        "",
        "| quantity | unit | identified | OpenSim | relative |",
        "|---|---|---:|---:|---:|",
    ]
    for r in result["json"]["side_by_side"]:
        rel = "-" if r["relative"] is None else f"{100 * r['relative']:+.1f} %"
        lines.append(f"| {r['quantity']} | {r['unit']} | {r['identified']:.4g} | {r['opensim']:.4g} | {rel} |")
    (folder / "identification.md").write_text("\n".join(lines) + "\n")
    (folder / "subject.toml").write_text(subject_to_toml(subject))
    (folder / "weighing.csv").write_text(_table(("theta_deg", "holding_torque_Nm"), exp.weighing_deg, exp.weighing_Nm))
    rec = exp.pendulum
    (folder / "pendulum.csv").write_text(_table(("time", "theta_deg"), rec.time, rec.theta_deg))
    (folder / "lengths.csv").write_text(
        _table(("theta_deg", "L_q", "L_h"), exp.length_angles_deg, exp.lengths["quadriceps"], exp.lengths["hamstrings"])
    )
    if exp.torque_angle:
        ang = exp.torque_angle["quadriceps"][0]
        (folder / "torque_angle.csv").write_text(
            _table(("theta_deg", "quadriceps_Nm", "hamstrings_Nm"), ang, *(exp.torque_angle[c][1] for c in CHANNELS))
        )
    for (ch, angle), r in exp.isometric.items():
        (folder / f"isometric-{ch}-{angle:g}.csv").write_text(muscle_csv(r))
    for ch, r in exp.free_shank.items():
        (folder / f"free-shank-{ch}.csv").write_text(muscle_csv(r))
    release = detect_release(rec.time, rec.theta_deg, rec.rate, DEFAULT_CUTOFF_HZ)
    k = int(np.searchsorted(rec.time, release))
    sim = simulate_open_loop(
        subject, duration=float(rec.time[-1] - rec.time[k]), theta0_deg=float(rec.theta_deg[k]), period=1 / rec.rate
    )
    fig, ax = subplots(figsize=(8, 3.2))
    ax.plot(
        rec.time[k:] - rec.time[k], rec.theta_deg[k:], "k", lw=1.2, label=f"OpenSim leg ({result['json']['plant']})"
    )
    ax.plot(sim.time, sim.theta_deg, "C1--", lw=1.2, label="identified subject on fesknee's plant")
    ax.set(xlabel="time after release [s]", ylabel="knee flexion [deg]")
    ax.set_title(f"pendulum: RMS difference {result['json']['pendulum_rms_deg']:.2f} deg")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(folder / "pendulum.png", dpi=120)


def identify_to_folder(
    subject_file: str | Path,
    out: str | Path,
    subject_out: str | Path | None = None,
    seed: int = 0,
    muscles: bool = True,
) -> tuple[dict[str, Any], list[Path]]:
    """``fesknee identify opensim``: check the outputs, build the plant (refusing what does not fit), run the
    experiments and the fits, write the folder all or nothing (and ``subject_out``). (payload, files)."""
    from ..files import check_output_dir, check_output_file, write_output_dir, write_output_files
    from ..model.params import subject_to_toml
    from ..simulation.opensim.plant import load_opensim_plant

    check_output_dir(out)
    if subject_out is not None:
        check_output_file(subject_out, (".toml",), option="--subject-out")
    plant = load_opensim_plant(subject_file)
    try:
        result = identify_opensim(plant, seed=seed, muscles=muscles)
    finally:
        plant.close()
    files = write_output_dir(out, lambda tmp: write_identification(result, tmp), command="identify opensim")
    if subject_out is not None:
        files += write_output_files({Path(subject_out): subject_to_toml(result["subject"])})
    return result["json"], files
