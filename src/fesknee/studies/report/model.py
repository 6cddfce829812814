"""The model's sections: the pendulum test, the identification (Fig. 4), the full against the reduced
model (Fig. 11).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from ...model.params import Subject, load_subject
from ..figspec import FigureSpec, Panel, Trace
from ..open_loop import run_pendulum, run_reduced_vs_full
from ..scenarios import load_scenario
from .base import DOCS, Claim, Section, _fmt, _same_passive

__all__ = ["study_pendulum", "study_identification", "study_reduced_vs_full"]

# --------------------------------------------------------------------------- model studies


def study_pendulum(subject: Subject) -> Section:
    """The passive pendulum released from 45° (C1)."""
    out = run_pendulum(load_scenario("pendulum"), subject)
    m = out.metrics
    fig = FigureSpec(
        "pendulum",
        "Passive pendulum released at rest from 45° (Eq. 11)",
        [Panel("knee flexion [deg]", [Trace("θ", out.result.time, out.result.theta_deg)], invert=True)],
    )
    swing_ok = abs(m["first_swing_peak_deg"] - 127) < 3 and abs(m["first_swing_time_s"] - 0.43) < 0.03
    energy_ok = m["max_energy_increase_J"] < 1e-6
    assessed = subject.name == "healthy" or _same_passive(subject, load_subject("healthy"))
    holds = (swing_ok and energy_ok) if assessed else None
    if holds is None:
        reason = (
            f"the ≈127° at ≈0.43 s figure is for the healthy subject's Tables 2–3; this subject's segment or "
            f"passive parameters differ (first swing {m['first_swing_peak_deg']:.1f}° at "
            f"{m['first_swing_time_s']:.2f} s)"
        )
    elif not holds:
        reason = (
            f"first swing {m['first_swing_peak_deg']:.1f}° at {m['first_swing_time_s']:.2f} s against ≈127° at ≈0.43 s "
            f"(criterion ±3°, ±0.03 s), energy rise {m['max_energy_increase_J']:.1e} J (criterion < 1e-6 J)"
        )
    else:
        reason = ""
    claims = [
        Claim(
            "§1 convention",
            "released from 45°, the healthy shank overshoots to ≈127° at ≈0.43 s and "
            "oscillates lightly damped around a little under 90°",
            "≈127° at ≈0.43 s (Tables 2–3, Eq. 11 in the flexion convention)",
            f"{m['first_swing_peak_deg']:.1f}° at {m['first_swing_time_s']:.2f} s, rest {m['rest_angle_deg']:.2f}°,"
            f" energy never increases (max rise {m['max_energy_increase_J']:.1e} J)",
            holds,
            "C1",
            reason,
            DOCS["pendulum"],
        )
    ]
    return Section(
        "pendulum",
        "Passive pendulum (Eq. 11)",
        "θ = 90° is a stable rest; the shank swings, lightly damped.",
        [fig],
        m,
        claims,
        safety="passive",
    )


def study_identification(subject: Subject) -> Section:
    """Fig. 4 and Tables 1, 3 (C2): identification on a synthetic trial and synthetic muscle lengths.

    A pendulum trial of ``subject`` (50 Hz, 1 mm marker noise, seed 1) is written as C3D, read back
    and fitted (Eq. 11, linear least squares); geometry is fitted by Levenberg-Marquardt to
    Eq. 1-2 lengths of Table 1 with 1 mm noise and a 2 mm path deviation, cross-validated.
    """
    from ...identification.geometry_fit import cross_validate_geometry, fit_geometry
    from ...identification.pendulum.io import read_recording, write_c3d
    from ...identification.pendulum.synth import synth_pendulum
    from ...identification.workflow import identify_recording
    from ...model import geometry as geo

    with tempfile.TemporaryDirectory() as d:
        c3d = write_c3d(
            synth_pendulum(subject, theta0_deg=45.0, noise_mm=1.0, rate=50.0, seed=1), Path(d) / "trial.c3d"
        )
        rec = read_recording(c3d)
    res = identify_recording(rec, subject.segment, passive="chapter")  # the chapter's method: linear, Eq. 11
    fit, js = res["fit"], res["json"]
    true_fv, true_ke = subject.passive.viscosity, subject.passive.stiffness
    err_fv, err_ke = 100 * (js["F_v"] / true_fv - 1), 100 * (js["K_e"] / true_ke - 1)
    rng = np.random.default_rng(1)
    th = np.arange(0.0, 121.0, 5.0)
    g = subject.geometry
    lq = geo.quadriceps_length(np.radians(th), g) + 0.002 * np.sin(np.radians(th)) + rng.normal(0, 1e-3, th.size)
    lh = geo.hamstrings_length(np.radians(th), g) + rng.normal(0, 1e-3, th.size)
    gfit = fit_geometry(th, lq, lh)
    cv = cross_validate_geometry(th, lq, lh)
    lq_fit = geo.quadriceps_length(np.radians(th), gfit.values)
    lh_fit = geo.hamstrings_length(np.radians(th), gfit.values)
    from ...identification.anthropometry import de_leva_shank_foot
    from ...identification.force_length import fit_force_length, isometric_force

    th_iso = np.arange(20.0, 111.0, 15.0)
    b_true = subject.quadriceps.force_length_width
    f_iso = isometric_force(th_iso, g, "quadriceps", subject.quadriceps.max_force, b_true)
    fl = fit_force_length(th_iso, f_iso * (1 + rng.normal(0, 0.01, th_iso.size)), g, "quadriceps")
    dl = de_leva_shank_foot(80.0, 1.75, "male")
    figs = [
        FigureSpec(
            "fig4-pendulum-id",
            "Fig. 4 — pendulum test (synthetic C3D, 50 Hz, 1 mm noise): measured vs re-simulated angle",
            [
                Panel(
                    "knee flexion [deg]",
                    [
                        Trace("measured", fit.time, fit.theta_meas),
                        Trace("re-simulated", fit.time, fit.theta_sim, dash="dash"),
                    ],
                    invert=True,
                )
            ],
        ),
        FigureSpec(
            "fig4-geometry",
            "Geometry (Table 1): Eq. 1–2 fitted by Levenberg–Marquardt",
            [
                Panel("L_q [m]", [Trace("lengths", th, lq), Trace("Eq. 1 fitted", th, lq_fit, dash="dash")]),
                Panel("L_h [m]", [Trace("lengths", th, lh), Trace("Eq. 2 fitted", th, lh_fit, dash="dash")]),
            ],
            xlabel="knee flexion [deg]",
        ),
    ]
    measured = {
        "force_length": fl,
        "pendulum": js,
        "F_v_error_percent": err_fv,
        "K_e_error_percent": err_ke,
        "geometry": gfit.as_dict(),
        "geometry_cross_validation": cv,
    }
    geo_ok = gfit.converged and max(gfit.sd_percent) < 4
    bl_ok = abs(fl["b_l"] / b_true - 1) < 0.25
    seg = subject.segment
    claims = [
        Claim(
            "§7 identification",
            "F_v and K_e by linear least squares on Eq. 11 from a 50 Hz pendulum test, with sd in percent (Table 3)",
            "healthy: F_v 0.0838 (sd 6.5 %), K_e 0.17 (sd 2.3 %)",
            f"F_v {js['F_v']:.4f} ({err_fv:+.1f} %, sd {js['F_v_sd_percent']:.1f} %), K_e {js['K_e']:.4f} "
            f"({err_ke:+.1f} %, sd {js['K_e_sd_percent']:.1f} %); re-simulated RMSE {js['fit_rmse_deg']:.2f}°",
            abs(err_fv) < 10 and abs(err_ke) < 10,
            "C2.1",
            f"the fit misses the subject's own values by {err_fv:+.1f} % (F_v) and {err_ke:+.1f} % (K_e), "
            "beyond the 10 % criterion",
            DOCS["pendulum-id"],
        ),
        Claim(
            "§7 identification",
            "geometry L_0, r, L_iq, L_ii by Levenberg–Marquardt, sd < 4 %, cross-validated",
            "sd 0.3–3.2 % (Table 1)",
            f"sd {_fmt(list(gfit.sd_percent))} %, cross-validated RMSE {cv['rmse_mm']:.2f} mm",
            geo_ok,
            "C2.2",
            f"largest sd {max(gfit.sd_percent):.1f} % (criterion 4 %), converged {gfit.converged}",
            DOCS["geometry"],
        ),
        Claim(
            "§7 identification",
            "b_l of Eq. 12 from isometric forces at several angles",
            "identified (value not given)",
            f"b_l {fl['b_l']:.3f} from 7 angles with 1 % force noise (true {b_true}; sd {fl['b_l_sd_percent']:.1f} %)",
            bl_ok,
            "C2.3",
            f"b_l {fl['b_l']:.3f} against the true {b_true:g} ({100 * (fl['b_l'] / b_true - 1):+.0f} %, criterion "
            "25 %): the quadriceps' length changes by about ±7 % over 20–110°, which barely excites Eq. 12",
            DOCS["force-length"],
        ),
        Claim(
            "§7 identification",
            "shank-and-foot m, I, l from body mass and height by de Leva (1996) (Table 2)",
            "Table 2 (body mass and height not given)",
            f"80 kg, 1.75 m male: m {dl.mass:.2f} kg, I {dl.inertia:.3f} kg m², l {dl.com_distance:.3f} m",
            None,
            "C2.4",
            f"Table 2's m {seg.mass:.3g} kg and l {seg.com_distance:.3g} m do not follow from one body mass and height "
            f"(80 kg, 1.75 m gives {dl.mass:.2f} kg and {dl.com_distance:.3f} m), and the chapter gives neither",
            DOCS["anthropometry"],
        ),
    ]
    return Section(
        "identification",
        "Identification (Fig. 4, Tables 1 and 3)",
        "Parameters identified with "
        "standard deviations below 4 % (geometry) and of a few percent (F_v, K_e); cross-validation "
        "on data not used in the fit.",
        figs,
        measured,
        claims,
        note="Synthetic data: the subject's own parameters generate the trial, so the errors measure "
        "the method, not the chapter's subjects.",
        safety="passive",
    )


def study_reduced_vs_full(subject: Subject) -> Section:
    """Fig. 11 (C3): the same constant stimulation on the full and the reduced model."""
    out = run_reduced_vs_full(load_scenario("reduced-vs-full"), subject)
    m = out.metrics
    red, chap, fine = out.others["reduced"], out.others["reduced_chapter_sv"], out.others["full_1kHz"]
    fig = FigureSpec(
        "fig11",
        "Fig. 11 — full (pulse train, 1 kHz samples) vs reduced model, constant stimulation",
        [
            Panel(
                "F_q [N]",
                [
                    Trace("full", fine.time, fine.force_q),
                    Trace("reduced", red.time, red.force_q, dash="dash"),
                    Trace("reduced, chapter's s_v", chap.time, chap.force_q, dash="dot"),
                ],
            ),
            Panel(
                "knee flexion [deg]",
                [
                    Trace("full", fine.time, fine.theta_deg),
                    Trace("reduced", red.time, red.theta_deg, dash="dash"),
                    Trace("reduced, chapter's s_v", chap.time, chap.theta_deg, dash="dot"),
                ],
                invert=True,
            ),
        ],
    )
    dth, dF = m["max_angle_difference_deg"], m["max_force_difference_percent"]
    peak, f_stim = m["ripple_peak_hz"], m["stimulation_frequency_hz"]
    claims = [
        Claim(
            "§3 reduced model",
            "reduced and full model agree in force and angle (Fig. 11)",
            "agree well",
            f"max |Δθ| {dth:.2f}°, max |ΔF| {dF:.1f} % "
            f"(chapter's s_v = −1 form: {m['max_angle_difference_deg_chapter_sv']:.2f}°, "
            f"{m['max_force_difference_percent_chapter_sv']:.1f} %)",
            dth < 5 and dF < 10,
            "C3.1",
            f"the reduced model is {dth:.2f}° and {dF:.1f} % away from the full one (criteria 5° and 10 %)",
            DOCS["reduced"],
        ),
        Claim(
            "§3 reduced model",
            "the full model shows force ripple at the stimulation frequency",
            "oscillations from the contraction–relaxation cycle",
            f"peak at {peak:.1f} Hz, {m['ripple_percent_of_force']:.1f} % of the force",
            abs(peak - f_stim) < 2,
            "C3.2",
            f"the force spectrum peaks at {peak:.1f} Hz, not at the {f_stim:g} Hz of the pulses (criterion ±2 Hz)",
            DOCS["reduced"],
        ),
    ]
    return Section(
        "fig11",
        "Full vs reduced model (Fig. 11)",
        "The reduced model (Eq. 29) fits the full one in "
        "force and angle; the full model oscillates at the stimulation frequency.",
        [fig],
        m,
        claims,
        safety="open loop",
    )
