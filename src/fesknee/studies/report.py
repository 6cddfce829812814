"""``fesknee reproduce``: every study of the chapter, one self-contained HTML report.

Each study is a function returning :class:`Section` objects: figures (drawn interactively with
plotly embedded offline, and as PNG + SVG for papers), tables, and rows of the claims table
(:class:`Claim`: the chapter's claim, what it reports, what we measure, and a verdict computed from
the measurement by the criterion written in the row). A claim that does not hold, is not assessed,
or changes with the calibrated muscle carries one sentence giving the reason with its numbers and
the doc section that explains it (``docs/*.md#anchor``).

The chapter's closed-loop studies (Fig. 8-9 and 12-16, Eq. 26) and the Monte-Carlo sweeps run on
the raw chain (``safety="envelope"``: the stateless stimulation envelope alone, as the chapter's
unsupervised studies), passed explicitly whatever the library's default; every section says which
chain it ran on. Beside the chapter: the physiology card (:mod:`fesknee.studies.physiology`), the
claims that change between a calibrated subject and its ``-v0`` variant (only the studies that
involve the active muscle are re-run), ``pp-classic`` beside ``pp`` for Fig. 15-16 with the poles
used, and the fatigue study when :mod:`fesknee.studies.fatigue` exists. What each section shows and
how claims are numbered: ``docs/report.md``.
"""

from __future__ import annotations

import base64
import dataclasses
import html
import importlib
import importlib.metadata as md
import inspect
import io
import json
import math
import os
import platform
import re
import tempfile
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from ..control.registry import controller_names, make_controller
from ..model.params import PARAM_NAMES, Subject, list_subjects, load_subject, subject_to_toml
from .closed_loop import run_closed_loop
from .figspec import FigureSpec, Panel, Trace, plotly_js, save_static, to_plotly_html
from .open_loop import run_pendulum, run_reduced_vs_full
from .scenarios import load_scenario

SAFETY = "envelope"
"""The chain the chapter's closed-loop studies run on: the stateless envelope alone (no supervisor)."""

SAFETY_TEXT = {
    "envelope": 'raw chain (safety="envelope": the stateless stimulation envelope alone, no supervisor), '
    "as the chapter's unsupervised studies",
    "supervised": 'supervised (safety="supervised": the supervisor of fesknee run — sensor checks, fallback, '
    "slew limit, knee-angle guard — around the envelope)",
    "open loop": "open loop: no controller, so no safety chain (the stimulation is the study's own)",
    "passive": "no stimulation",
}

DOCS = {
    "convention": "docs/model.md#1-convention",
    "pendulum": "docs/model.md#passive-pendulum-eq-11-released-at-rest-from-45-no-stimulation",
    "pendulum-id": "docs/identification.md#least-squares-on-eq-11",
    "geometry": "docs/identification.md#geometry-table-1",
    "force-length": "docs/identification.md#forcelength-eq-12",
    "anthropometry": "docs/identification.md#anthropometry-table-2",
    "reduced": "docs/model.md#reduced-versus-full-model-fig-11",
    "hosm": "docs/control-hosm.md",
    "hosm-chapter": "docs/control-hosm.md#hosm-chapter-the-chapters-exact-form-and-how-it-behaves-on-our-model",
    "mpc": "docs/control-mpc-pp.md#mpc-steps-90---45-deg-at-2-s---60-deg-at-6-s",
    "mpc-robustness": "docs/control-mpc-pp.md#robustness-mpc-steps-plant-parameters-scaled-controller-on-the-"
    "nominal-model",
    "pp": "docs/control-mpc-pp.md#3-pole-placement-pp-pp-classic",
    "claims": "docs/control-mpc-pp.md#5-the-chapters-claims-against-these-figures",
    "sweeps": "docs/robustness.md#definitions",
    "physiology": "docs/model.md#the-card",
    "calibration": "docs/model.md#what-changes-in-the-chapters-studies",
    "report": "docs/report.md",
}
"""The doc sections the claims' reasons link (``path#anchor``, GitHub's heading anchors; tested)."""


@dataclass(frozen=True)
class Claim:
    """One row of the claims table.

    ``id`` numbers the chapter's claims (C1 pendulum, C2 identification, C3 reduced model, C4 HOSM, C5 MPC,
    C6 Fig. 15, C7 Fig. 16; ``docs/report.md``);
    ``reason`` is one sentence with numbers saying why the claim does not hold, is not assessed, or
    changed; ``doc`` the ``docs/*.md#anchor`` section that explains it.
    """

    section: str
    claim: str
    chapter: str
    measured: str
    holds: bool | None  # None: not assessed
    id: str = ""
    reason: str = ""
    doc: str = ""

    @property
    def verdict(self) -> str:
        return {True: "holds", False: "does not hold", None: "not assessed"}[self.holds]


@dataclass(frozen=True)
class Table:
    """A table of a section: caption, column names, rows of cells (text, escaped when written)."""

    caption: str
    columns: list[str]
    rows: list[list]


@dataclass(frozen=True)
class StaticFigure:
    """A figure a study drew itself (matplotlib), rendered once: PNG (shown in the page) and SVG bytes."""

    key: str
    title: str
    png: bytes
    svg: bytes


@dataclass
class Section:
    """One study of the report."""

    key: str
    title: str
    chapter_claim: str
    figures: list
    measured: dict
    claims: list[Claim] = field(default_factory=list)
    note: str = ""
    safety: str = SAFETY
    tables: list[Table] = field(default_factory=list)


def _fmt(v) -> str:
    if v is None:
        return "—"
    if isinstance(v, (bool, np.bool_)):
        return str(bool(v))
    if isinstance(v, (float, np.floating)):
        return "not finite" if not math.isfinite(v) else f"{v:.3g}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    if isinstance(v, dict):
        return ", ".join(f"{k} {_fmt(x)}" for k, x in v.items())
    return str(v)


def _pct(v) -> str:
    return "—" if v is None else f"{100 * v:.1f} %"


def _deg(x) -> np.ndarray:
    return np.degrees(np.asarray(x))


def _angle_panel(outputs: dict, with_ref: bool = True) -> Panel:
    traces = [Trace(f"θ {n}", o.result.time, o.result.theta_deg) for n, o in outputs.items()]
    first = next(iter(outputs.values())).result
    if with_ref and np.any(np.isfinite(first.theta_ref)):
        traces.append(Trace("θ_d", first.time, _deg(first.theta_ref), dash="dash", step=True))
    return Panel("knee flexion [deg]", traces, invert=True)


def _settled(m) -> bool:
    return all(t is not None for t in m["settling_time_s"])


def _available(*names) -> list[str]:
    have = set(controller_names())
    return [n for n in names if n in have]


def _closed(scenario, subject: Subject, controller: str):
    """A closed-loop study run on the raw chain (:data:`SAFETY`), whatever the library's default."""
    return run_closed_loop(scenario, subject, controller=controller, safety=SAFETY)


def default_safety() -> str:
    """The chain a study gets when it does not name one (the library's default)."""
    for fn in (run_closed_loop,):
        p = inspect.signature(fn).parameters.get("safety")
        if p is not None and p.default is not inspect.Parameter.empty:
            return p.default
    from .simulate import simulate_batch

    return inspect.signature(simulate_batch).parameters["safety"].default


def _same_passive(a: Subject, b: Subject) -> bool:
    """Same segment, passive joint and geometry parameters: the passive studies give the same numbers."""
    return a.segment == b.segment and a.passive == b.passive and a.geometry == b.geometry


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
    from ..identification.geometry_fit import cross_validate_geometry, fit_geometry
    from ..identification.io import read_recording, write_c3d
    from ..identification.synth import synth_pendulum
    from ..identification.workflow import identify_recording
    from ..model import geometry as geo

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
    from ..identification.anthropometry import de_leva_shank_foot
    from ..identification.force_length import fit_force_length, isometric_force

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


# --------------------------------------------------------------------------- controllers


def _late(times, limit: float) -> str:
    """The steps whose time is missing or above ``limit``, as text ('step 2: never; step 3: 1.8 s')."""
    bad = [
        f"step {i + 1}: {'never' if t is None else f'{t:.2f} s'}" for i, t in enumerate(times) if t is None or t > limit
    ]
    return "; ".join(bad) or "none"


def study_hosm(subject: Subject) -> Section:
    """Fig. 8–9 (C4): ``hosm`` and ``hosm-chapter`` on the steps of Eq. 26."""
    sc = load_scenario("hosm-steps")
    outs = {n: _closed(sc, subject, n) for n in ("hosm", "hosm-chapter")}
    o = outs["hosm"]
    r, m, mc = o.result, o.metrics, outs["hosm-chapter"].metrics
    figs = [
        FigureSpec(
            "fig8",
            "Fig. 8 — HOSM steps (Eq. 26): angle and sliding variable",
            [
                _angle_panel(outs),
                Panel("s [rad/s]", [Trace(f"s {n}", x.result.time, x.result.extra["s"]) for n, x in outs.items()]),
            ],
        ),
        FigureSpec(
            "fig9",
            "Fig. 9 — HOSM: stimulation currents and control u",
            [
                Panel(
                    "current [mA]",
                    [
                        Trace("I_q", r.time, r.stim[:, 0, 0], step=True),
                        Trace("I_h", r.time, r.stim[:, 1, 0], step=True),
                    ],
                ),
                Panel(
                    "u",
                    [
                        Trace("u hosm", r.time, o.run.info["u"]),
                        Trace("u hosm-chapter", r.time, outs["hosm-chapter"].run.info["u"]),
                    ],
                ),
            ],
        ),
    ]
    sliding, settling = m["sliding_time_s"], m["settling_time_s"]
    claims = [
        Claim(
            "§4 HOSM",
            "s converges in finite time, about 1 s after each step (flexion and extension)",
            "≈1 s",
            f"hosm: {_fmt(sliding)} s (|s| within 10 % of its peak); hosm-chapter: {_fmt(mc['sliding_time_s'])} s",
            all(t is not None and t <= 1.5 for t in sliding),
            "C4.1",
            f"hosm's |s| reaches 10 % of its peak late or never ({_late(sliding, 1.5)}; criterion 1.5 s)",
            DOCS["hosm"],
        ),
        Claim(
            "§4 HOSM",
            "θ reaches θ_d (2° band) within 1.5 s of each step",
            "curves match once s = 0",
            f"hosm settling {_fmt(settling)} s; hosm-chapter {_fmt(mc['settling_time_s'])} s",
            all(t is not None and t <= 1.5 for t in settling),
            "C4.2",
            f"hosm settles late or never ({_late(settling, 1.5)}; criterion 1.5 s in the 2° band)",
            DOCS["hosm"],
        ),
        Claim(
            "§4 HOSM",
            "no overshoot (< 1°)",
            "no overshoot",
            f"hosm {m['overshoot_deg']:.2f}°; hosm-chapter {mc['overshoot_deg']:.1f}°",
            m["overshoot_deg"] < 1.0,
            "C4.3",
            f"hosm overshoots by {m['overshoot_deg']:.2f}° (criterion 1°)",
            DOCS["hosm"],
        ),
        Claim(
            "§4 HOSM",
            "the chapter's gains and mapping (λ=10, λ1=20, ρ=0.7, V_M=1, I=|u|/u_nom·I_max) converge",
            "converge in ≈1 s",
            f"hosm-chapter RMSE {mc['rmse_deg']:.1f}°, settling {_fmt(mc['settling_time_s'])}",
            _settled(mc) and mc["rmse_deg"] < 15,
            "C4.4",
            f"hosm-chapter limit-cycles (RMSE {mc['rmse_deg']:.1f}°, overshoot {mc['overshoot_deg']:.0f}°, "
            f"{sum(t is None for t in mc['settling_time_s'])} of {len(mc['settling_time_s'])} steps never settle): "
            "Eq. 21 switches u̇, so with relative degree 2 and the ≈60 ms force lag the loop is a relay behind two "
            "integrators and a lag, and |u| < 0.1 recruits nothing",
            DOCS["hosm-chapter"],
        ),
        Claim(
            "§4 HOSM",
            "never both muscles at once",
            "sign of u picks the muscle",
            f"{m['co_activation_samples']} samples with both",
            m["co_activation_samples"] == 0,
            "C4.5",
            f"hosm stimulates both muscles in {m['co_activation_samples']} samples",
            DOCS["hosm"],
        ),
    ]
    return Section(
        "hosm",
        "HOSM on the steps of Eq. 26 (Fig. 8–9)",
        "Finite-time convergence of s in about 1 s in flexion and extension, no overshoot, reduced chattering.",
        figs,
        {"hosm": m, "hosm-chapter": mc},
        claims,
    )


def study_mpc(subject: Subject) -> Section | None:
    """Fig. 12–13 (C5.1–C5.4): MPC on ``mpc-steps`` and its solve time per step."""
    if "mpc" not in controller_names():
        return None
    sc = load_scenario("mpc-steps")
    o = _closed(sc, subject, "mpc")
    r, m = o.result, o.metrics
    info = o.run.info
    figs = [
        FigureSpec(
            "fig12",
            "Fig. 12 — MPC: 45° from 2 s, 60° from 6 s",
            [
                _angle_panel({"mpc": o}),
                Panel(
                    "α",
                    [
                        Trace("α_q delivered", r.time, r.alpha[:, 0]),
                        Trace("α requested", r.time, info.get("alpha", r.alpha[:, 0]), dash="dot"),
                    ],
                ),
                Panel("pulse width [µs]", [Trace("PW_q", r.time, r.stim[:, 0, 1], step=True)]),
            ],
        ),
        FigureSpec(
            "fig13",
            "Fig. 13 — MPC optimisation time per step",
            [Panel("solve time [ms]", [Trace("solve", r.time, info["solve_time_ms"])])],
        ),
    ]
    after = r.time >= 2.0
    th = r.theta_deg[after]
    st = m["solve_time_ms"]
    a_lo, a_hi = float(r.alpha.min()), float(r.alpha.max())
    claims = [
        Claim(
            "§5 MPC",
            "α stays in [0, 1]",
            "input kept within its limits",
            f"α ∈ [{r.alpha[:, 0].min():.3f}, {r.alpha[:, 0].max():.3f}]",
            bool(a_lo >= 0 and a_hi <= 1),
            "C5.1",
            f"α reaches [{a_lo:.3f}, {a_hi:.3f}], outside [0, 1]",
            DOCS["mpc"],
        ),
        Claim(
            "§5 MPC",
            "θ stays in [0°, 90°] once the extension has started",
            "output constraint respected",
            f"θ ∈ [{th.min():.2f}°, {th.max():.2f}°] after 2 s",
            bool(th.min() >= -1e-6 and th.max() <= 90.5),
            "C5.2",
            f"θ leaves [0°, 90°] after 2 s: [{th.min():.2f}°, {th.max():.2f}°] (0.5° allowed above 90° for the rest "
            "position)",
            DOCS["mpc"],
        ),
        Claim(
            "§5 MPC",
            "both targets (45°, 60°) reached within 2 s",
            "converges in finite time",
            f"settling {_fmt(m['settling_time_s'])} s",
            all(t is not None and t <= 2.0 for t in m["settling_time_s"]),
            "C5.3",
            f"late or never in the 2° band: {_late(m['settling_time_s'], 2.0)} (criterion 2 s)",
            DOCS["mpc"],
        ),
        Claim(
            "§5 MPC",
            "optimisation time per step",
            "≈20 ms (MATLAB)",
            f"median {st['median']:.3f} ms, p99 {st['p99']:.3f} ms, max {st['max']:.2f} ms",
            st["median"] < 20,
            "C5.4",
            f"median solve time {st['median']:.1f} ms, above the chapter's 20 ms",
            DOCS["mpc"],
        ),
    ]
    return Section(
        "mpc",
        "MPC on the steps of Fig. 12–13",
        "Converges in finite time within the input and output constraints; ≈20 ms per optimisation in MATLAB.",
        figs,
        m,
        claims,
        note="Solve times are wall-clock times of this run on this machine (a loaded machine gives a larger max).",
    )


def study_robustness(subject: Subject) -> Section | None:
    """Fig. 14 (C5.5): MPC with the plant 20–25 % away from its model."""
    if "mpc" not in controller_names():
        return None
    sc = load_scenario("robustness")
    o = _closed(sc, subject, "mpc")
    cases = o.metrics["mismatch"]
    traces = [Trace("nominal", o.result.time, o.result.theta_deg)]
    for i, (_, res) in enumerate(o.others.items()):
        label = ", ".join(f"{p}×{f:g}" for p, f in sc.mismatch[i].factors.items())
        traces.append(Trace(label, res.time, res.theta_deg, dash="dot"))
    traces.append(Trace("θ_d", o.result.time, _deg(o.result.theta_ref), dash="dash", step=True))
    fig = FigureSpec(
        "fig14",
        "Fig. 14 — MPC robustness: plant m, l, I, F_v 20–25 % away from the model",
        [Panel("knee flexion [deg]", traces, invert=True)],
    )
    sse = [c["steady_state_error_deg"] for c in cases]
    settled = [all(t is not None for t in c["settling_time_s"]) for c in cases]
    bad = [
        f"case {i + 1} ({_fmt(c['factors'])}): error {e:.2f}°{'' if s else ', never settles'}"
        for i, (c, e, s) in enumerate(zip(cases, sse, settled, strict=True))
        if not (e < 1.0 and s)
    ]
    claims = [
        Claim(
            "§5 MPC",
            "robust to 20–25 % mismatch of m, l, I, F_v (steady-state error < 1°)",
            "satisfactory robustness",
            f"steady-state error per case {_fmt(sse)}°, settling {_fmt([c['settling_time_s'] for c in cases])}",
            all(e < 1.0 for e in sse) and all(settled),
            "C5.5",
            "; ".join(bad),
            DOCS["mpc-robustness"],
        )
    ]
    return Section(
        "fig14",
        "MPC robustness (Fig. 14)",
        "MPC stays satisfactory with 20–25 % parameter errors.",
        [fig],
        {"cases": cases},
        claims,
    )


PP_NAMES = ("pp", "pp-classic")
"""The pole placements judged for C6 and C7: ours (``pp``) and the chapter's classical one (``pp-classic``)."""


def _poles_text(poles) -> str:
    out, seen = [], set()
    for p in poles:
        p = complex(p)
        if p.imag < 0 and p.conjugate() in seen:
            continue
        seen.add(p)
        out.append(f"{p.real:g} ± {abs(p.imag):g}j" if p.imag else f"{p.real:g}")
    return ", ".join(out) + " 1/s"


def pp_design(subject: Subject, name: str) -> dict:
    """The poles (continuous, 1/s), observer poles, operating point and disturbance state of a PP design."""
    cfg = make_controller(name, subject).config
    pair = [complex(p) for p in cfg.poles if complex(p).imag > 0]
    wn = [abs(p) for p in pair]
    return {
        "poles": [str(complex(p)) for p in cfg.poles],
        "observer_poles": [str(complex(p)) for p in cfg.observer_poles],
        "poles_text": _poles_text(cfg.poles),
        "observer_poles_text": _poles_text(cfg.observer_poles),
        "natural_frequency_rad_s": wn,
        "damping_ratio": [-p.real / abs(p) for p in pair],
        "operating_deg": None if cfg.operating is None else math.degrees(cfg.operating),
        "disturbance_state": bool(cfg.disturbance),
    }


def _pp_text(name: str, d: dict) -> str:
    zeta = ", ".join(
        f"ζ {z:.2f} at ω_n {w:.1f} rad/s" for z, w in zip(d["damping_ratio"], d["natural_frequency_rad_s"], strict=True)
    )
    where = (
        "re-linearised at each reference"
        if d["operating_deg"] is None
        else f"one design at {d['operating_deg']:g}°, no re-linearisation"
    )
    dist = "with" if d["disturbance_state"] else "without"
    return (
        f"{name}: poles {d['poles_text']} ({zeta}), observer {d['observer_poles_text']} {dist} a disturbance "
        f"state, {where}"
    )


def _sensitivity(outputs: dict) -> tuple[dict, str]:
    """Input sensitivity per controller, and what it is: the muscle metric (low-passed α minus the same
    controller's unperturbed run) when every run has it, else the largest change of α_q − α_h."""
    fair = {n: (o.metrics.get("muscle") or {}).get("input_sensitivity") for n, o in outputs.items()}
    if all(v is not None for v in fair.values()):
        return fair, "input sensitivity (low-passed α minus the same controller's unperturbed run)"
    dev = {n: o.metrics["perturbation_input_deviation"] for n, o in outputs.items()}
    return dev, "max |Δ(α_q−α_h)| from its mean before the push (the controller's own switching included)"


def study_comparison(subject: Subject) -> tuple[Section, Section]:
    """Fig. 15–16 (C6, C7): PP (``pp`` and ``pp-classic``), MPC and HOSM on the 45° extension and under a push."""
    names = _available("pp", "pp-classic", "mpc", "hosm")
    ext = {n: _closed(load_scenario("extension-45"), subject, n) for n in names}
    per = {n: _closed(load_scenario("perturbation"), subject, n) for n in names}
    pps = [n for n in PP_NAMES if n in names]
    design = {n: pp_design(subject, n) for n in pps}
    fig15 = FigureSpec(
        "fig15",
        "Fig. 15 — 45° extension: " + ", ".join(names),
        [
            _angle_panel(ext),
            Panel(
                "α_q − α_h",
                [Trace(n, o.result.time, o.result.alpha[:, 0] - o.result.alpha[:, 1]) for n, o in ext.items()],
            ),
        ],
    )
    first = next(iter(per.values())).result
    fig16 = FigureSpec(
        "fig16",
        "Fig. 16 — external flexion torque (3 N m, 0.2 s at 5 s): " + ", ".join(names),
        [
            _angle_panel(per),
            Panel(
                "α_q − α_h",
                [Trace(n, o.result.time, o.result.alpha[:, 0] - o.result.alpha[:, 1]) for n, o in per.items()],
            ),
            Panel("τ_ext [N m]", [Trace("τ_ext", first.time, first.tau_ext, step=True)]),
        ],
    )
    st = {n: o.metrics["settling_time_s"][0] for n, o in ext.items()}
    ov = {n: o.metrics["overshoot_deg"] for n, o in ext.items()}
    sat = {n: o.metrics["input_saturation_fraction"] for n, o in ext.items()}
    u_max = {n: float(np.nanmax(np.abs(o.run.info["u"]))) for n, o in ext.items()}
    hold = {n: float(np.mean(o.result.alpha[o.result.time >= o.result.time[-1] - 0.5, 0])) for n, o in ext.items()}
    sens, sens_what = _sensitivity(per)
    rec = {n: float(np.max(np.abs(o.result.theta_deg[o.result.time > 7.0] - 45.0))) for n, o in per.items()}
    push = {
        n: float(np.max(np.abs(o.result.theta_deg[(o.result.time >= 5.0) & (o.result.time <= 7.0)] - 45.0)))
        for n, o in per.items()
    }
    inf = lambda d: {k: (math.inf if v is None else v) for k, v in d.items()}  # noqa: E731
    s = inf(st)
    claims15, claims16 = [], []
    have_all = {"mpc", "hosm"} <= set(names) and pps
    if have_all:
        for k, n in zip("ab", pps, strict=False):
            d = design[n]
            others = {x: s[x] for x in ("mpc", "hosm")}
            faster = ", ".join(f"{x} {_fmt(st[x])} s" for x, v in others.items() if v > s[n]) or "none"
            claims15.append(
                Claim(
                    "§6 comparison",
                    f"PP is the slowest to settle — {n}",
                    "PP takes the longest",
                    f"settling {_fmt(st)} s",
                    s[n] >= max(others.values()),
                    f"C6.1{k}",
                    f"{n} settles in {_fmt(st[n])} s, before {faster}: its poles {d['poles_text']} (ζ "
                    f"{d['damping_ratio'][0]:.2f}) only damp the shank's own pendulum, and the chapter gives no poles",
                    DOCS["claims"],
                )
            )
        for k, n in zip("ab", pps, strict=False):
            claims15.append(
                Claim(
                    "§6 comparison",
                    f"PP saturates its input in the transient — {n}",
                    "input saturation",
                    f"fraction of samples saturated {_fmt(sat)}; largest request |u| {_fmt(u_max)}",
                    sat[n] > 0,
                    f"C6.2{k}",
                    f"{n} asks for at most α = {u_max[n]:.2f} (0 samples saturated) against the {hold[n]:.2f} that "
                    f"holds 45°: poles {design[n]['poles_text']} are within the plant's own bandwidth, so the "
                    "transient needs little recruitment",
                    DOCS["claims"],
                )
            )
        claims15 += [
            Claim(
                "§6 comparison",
                "MPC settles faster than HOSM",
                "MPC fastest",
                f"settling {_fmt(st)} s",
                s["mpc"] < s["hosm"],
                "C6.3",
                f"mpc settles in {_fmt(st['mpc'])} s, hosm in {_fmt(st['hosm'])} s",
                DOCS["claims"],
            ),
            Claim(
                "§6 comparison",
                "HOSM without overshoot (< 1°)",
                "no overshoot",
                f"overshoot {_fmt(ov)}°",
                ov["hosm"] < 1.0,
                "C6.4",
                f"hosm overshoots by {ov['hosm']:.2f}° (criterion 1°)",
                DOCS["hosm"],
            ),
        ]
        late = ", ".join(f"{n} {v:.2f}°" for n, v in rec.items() if not v < 2.0)
        claims16.append(
            Claim(
                "§6 comparison",
                "every controller recovers from the perturbation (|e| < 2° after 7 s)",
                "all converge",
                f"max |e| after 7 s {_fmt(rec)}°",
                all(v < 2.0 for v in rec.values()),
                "C7.1",
                f"still off after 7 s: {late} (criterion 2°)",
                DOCS["claims"],
            )
        )
        for k, n in zip("ab", pps, strict=False):
            trio = {n: sens[n], "mpc": sens["mpc"], "hosm": sens["hosm"]}
            known = all(v is not None for v in trio.values())
            order = " > ".join(f"{x} {v:.3g}" for x, v in sorted(trio.items(), key=lambda kv: -kv[1])) if known else ""
            claims16.append(
                Claim(
                    "§6 comparison",
                    f"input sensitivity to the perturbation PP > MPC > HOSM — {n}",
                    "PP most sensitive, HOSM least",
                    f"{sens_what}: {_fmt(trio)}",
                    (sens[n] > sens["mpc"] > sens["hosm"]) if known else None,
                    f"C7.2{k}",
                    (
                        f"measured order {order}: {n} (poles {design[n]['poles_text']}) moves its input "
                        f"{'least' if sens[n] == min(trio.values()) else 'less than the chapter says'} and lets the "
                        f"angle go {push[n]:.1f}° from 45° under the push (mpc {push['mpc']:.1f}°, "
                        f"hosm {push['hosm']:.1f}°)"
                    )
                    if known
                    else "a controller has no perturbation window to measure",
                    DOCS["claims"],
                )
            )
    poles_note = "; ".join(_pp_text(n, design[n]) for n in pps)
    note = (
        f"The chapter gives no poles. {poles_note}. pp-classic is the chapter's classical reference (fixed gains by "
        "control.place at one operating point, static pre-gain, observer without a disturbance state); pp is ours "
        "(offset-free, re-linearised like the MPC). Claims about PP are judged for each (rows a: pp, b: pp-classic)."
    )
    table = Table(
        "Pole placement designs used",
        ["controller", "poles [1/s]", "ζ, ω_n", "observer poles [1/s]", "operating point", "disturbance state"],
        [
            [
                n,
                d["poles_text"],
                ", ".join(
                    f"{z:.2f}, {w:.2f} rad/s"
                    for z, w in zip(d["damping_ratio"], d["natural_frequency_rad_s"], strict=True)
                ),
                d["observer_poles_text"],
                "re-linearised per reference" if d["operating_deg"] is None else f"{d['operating_deg']:g}°",
                "yes" if d["disturbance_state"] else "no",
            ]
            for n, d in design.items()
        ],
    )
    s15 = Section(
        "fig15",
        "Comparison on the 45° extension (Fig. 15)",
        "PP slowest and saturating; MPC fastest; HOSM without overshoot.",
        [fig15],
        {"metrics": {n: o.metrics for n, o in ext.items()}, "pp_designs": design},
        claims15,
        note=note,
        tables=[table] if design else [],
    )
    s16 = Section(
        "fig16",
        "External perturbation (Fig. 16)",
        "All recover; input sensitivity PP > MPC > HOSM.",
        [fig16],
        {
            "metrics": {n: o.metrics for n, o in per.items()},
            "input_sensitivity": sens,
            "sensitivity_metric": sens_what,
            "max_push_excursion_deg": push,
        },
        claims16,
        note=f"Input sensitivity here: {sens_what}. " + (f"Poles: {poles_note}." if pps else ""),
    )
    return s15, s16


# --------------------------------------------------------------------------- robustness at scale

SWEEP_CONTROLLERS = ("mpc", "hosm", "pp", "pp-classic", "pid")
"""The controllers of the report's Monte-Carlo sweeps."""


def study_sweeps(subject_arg: str, n: int, folder: Path) -> Section | None:
    """A Monte-Carlo sweep (±25 % on m, com, I, F_v) of each controller on ``mpc-steps``, written under
    ``folder``: success rate (over every drawn plant and over the valid ones), failures by cause, RMSE."""
    from .robustness import FAILURE_CAUSES, SweepSpec, run_sweep

    names = _available(*SWEEP_CONTROLLERS)
    figs, measured, rows, used = [], {}, [], set()
    for name in names:
        spec = SweepSpec(
            controller=name, scenario="mpc-steps", n=n, spread=0.25, seed=0, subject=subject_arg, safety=SAFETY
        )
        res = run_sweep(spec, folder / name, workers=1)
        table, summary = res.table, res.summary
        used.add(summary.get("safety", SAFETY))
        by_cause = summary["failures"]["by_cause"]
        measured[name] = {
            k: summary[k]
            for k in ("runs", "successes", "invalid_plants", "success_rate", "success_rate_valid_plants", "rmse_deg")
            if k in summary
        } | {"failures_by_cause": by_cause}
        rmse = summary["rmse_deg"]
        rows.append(
            [
                name,
                summary["runs"],
                summary["successes"],
                summary["invalid_plants"],
                _pct(summary["success_rate"]),
                _pct(summary["success_rate_valid_plants"]),
                *[by_cause.get(c, 0) for c in FAILURE_CAUSES],
                _fmt(rmse.get("median")),
                _fmt(rmse.get("p95")),
            ]
        )
        figs.append(
            FigureSpec(
                f"sweep-{name}",
                f"Monte-Carlo ±25 % ({n} runs) — {name}: RMSE distribution",
                [Panel("count", [Trace("RMSE [deg]", [], table["rmse_deg"].to_numpy())])],
                xlabel="RMSE [deg]",
                kind="hist",
            )
        )
    if not names:
        return None
    results = Table(
        f"Success and failure causes, {n} plants per controller (m, com, I, F_v uniform within ±25 %, seed 0)",
        ["controller", "runs", "successes", "invalid plants", "success rate", "success rate (valid plants)"]
        + [f"failed: {c}" for c in FAILURE_CAUSES]
        + ["RMSE median [deg]", "RMSE p95 [deg]"],
        rows,
    )
    causes = Table(
        "Failure causes (the first that applies is the run's)",
        ["cause", "meaning"],
        list(map(list, FAILURE_CAUSES.items())),
    )
    safety = used.pop() if len(used) == 1 else SAFETY
    return Section(
        "sweeps",
        f"Robustness at scale ({n}-run sweeps)",
        "Robustness to parameter spread.",
        figs,
        measured,
        note="A run succeeds when its plant is valid, it stays finite, it has a step, every step settles within the "
        "settling band and the steady-state error is small (docs/robustness.md#definitions). The success rate over "
        "valid plants leaves out the drawn parameter sets the subject schema refuses (no rigid shank). Each sweep's "
        f"runs.parquet and summary.json are in sweeps/CONTROLLER/. Reproduce one: fesknee robustness --controller "
        f"NAME --scenario mpc-steps --n {n} --spread 0.25 --seed 0 --subject {subject_arg}"
        + (" --raw" if safety == "envelope" else "")
        + " --out DIR.",
        safety=safety,
        tables=[results, causes],
    )


# --------------------------------------------------------------------------- beside the chapter


def _render(key: str, title: str, fig) -> StaticFigure:
    """A matplotlib figure rendered once as PNG and SVG (picklable, drawn the same in the page and the files)."""
    png, svg = io.BytesIO(), io.BytesIO()
    fig.savefig(png, format="png", dpi=100)
    fig.savefig(svg, format="svg")
    return StaticFigure(key, title, png.getvalue(), svg.getvalue())


def study_physiology(subject: Subject) -> Section:
    """The physiology card (:mod:`fesknee.studies.physiology`): each property beside its literature band."""
    from .physiology import physiology_report

    figs, rows = physiology_report(subject)
    n_in = sum(r.inside for r in rows)
    table = Table(
        f"Physiology card of {subject.name}: {n_in} of {len(rows)} properties inside their band",
        ["property", "value", "unit", "band", "population", "in/out", "source"],
        [[r.label, r.value_text, r.unit, f"[{r.low:g}, {r.high:g}]", r.population, r.verdict, r.source] for r in rows],
    )
    static = [
        _render(f"physiology-{k}", f"Physiology card — {k.replace('_', ' ')} ({subject.name})", f)
        for k, f in figs.items()
    ]
    return Section(
        "physiology",
        "Physiology card (the active muscle against the literature)",
        "The chapter gives no active-muscle figures; these are the literature's bands for an FES-driven quadriceps "
        "and hamstrings.",
        static,
        {"rows": [dataclasses.asdict(r) | {"verdict": r.verdict} for r in rows], "in_band": n_in},
        note=f"Full model at an isometric clamp, isokinetic drive, single pulses and trains. The same with "
        f"`fesknee physiology {subject.name} --out DIR` (physiology.json, table and figures); bands and sources in "
        f"one data file ({DOCS['physiology']}).",
        safety="open loop",
        tables=[table],
    )


def counterpart(name: str) -> str | None:
    """The shipped subject to compare ``name`` with: ``X`` ↔ ``X-v0`` (the muscle before calibration)."""
    shipped = set(list_subjects())
    if name not in shipped:
        return None
    other = name[:-3] if name.endswith("-v0") else f"{name}-v0"
    return other if other in shipped else None


def _paired(fig, subject_name: str):
    """A copy of a study's figure for the calibration section: its key and title name the subject."""
    return dataclasses.replace(fig, key=f"pair-{subject_name}-{fig.key}", title=f"{fig.title} — {subject_name}")


def study_calibration(subject: Subject, other: Subject, sections: list[Section], studies) -> Section:
    """The claims of the muscle's studies on ``subject`` and on ``other`` (its ``-v0`` or calibrated pair):
    every claim's figures on both, and both figures of each study whose verdict changes.

    ``sections`` are the report's sections on ``subject``; ``studies`` the (key, study) pairs that involve the
    active muscle, re-run here on ``other`` (the passive studies are re-run only if the passive parameters differ).
    """
    other_is_v0 = other.name.endswith("-v0")
    cal, v0 = (subject.name, other.name) if other_is_v0 else (other.name, subject.name)
    mine = {c.id: (c, s) for s in sections for c in s.claims}
    theirs: dict[str, tuple[Claim, Section]] = {}
    rerun = []
    for label, fn, muscle in studies:
        if not muscle and _same_passive(subject, other):
            continue
        rerun.append(label)
        for s in fn(other):
            if s is not None:
                for c in s.claims:
                    theirs[c.id] = (c, s)
    rows, changed, figs = [], [], []
    for cid, (c, s) in mine.items():
        if cid not in theirs:
            continue
        o = theirs[cid][0]
        on_cal, on_v0 = (c, o) if other_is_v0 else (o, c)
        flip = c.holds != o.holds
        rows.append(
            [
                cid,
                c.claim,
                on_v0.measured,
                on_v0.verdict,
                on_cal.measured,
                on_cal.verdict,
                "changes" if flip else "same",
            ]
        )
        if flip:
            changed.append(cid)
            figs += [_paired(f, subject.name) for f in s.figures]
            figs += [_paired(f, other.name) for f in theirs[cid][1].figures]
    # a figure once even when several claims of its study change
    seen, unique = set(), []
    for f in figs:
        if f.key not in seen:
            seen.add(f.key)
            unique.append(f)
    table = Table(
        f"The chapter's claims on {v0} (fesknee 0.1's muscle) and {cal} (calibrated to the physiology card)",
        ["id", "claim", f"measured on {v0}", "verdict", f"measured on {cal}", "verdict", "verdict change"],
        rows,
    )
    skipped = [label for label, _, muscle in studies if label not in rerun]
    summary = (
        f"{len(changed)} of {len(rows)} claims change their verdict ({', '.join(changed)})"
        if changed
        else f"No verdict of the {len(rows)} claims compared changes"
    )
    return Section(
        "calibration",
        f"Calibrated muscle against the previous one ({cal} vs {v0})",
        "The chapter does not give the active muscle; its values are ours (docs/model.md). The claims are judged on "
        "both parameter sets.",
        unique,
        {"changed": changed, "rerun_on": other.name, "studies_rerun": rerun},
        note=f"{summary}; both figures of each study whose verdict changes are shown. Re-run on {other.name}: "
        f"{', '.join(rerun)} (the studies that involve the active muscle)"
        + (f"; not re-run: {', '.join(skipped)} (no active muscle, identical passive parameters)" if skipped else "")
        + f". What moves and why: {DOCS['calibration']}.",
        tables=[table],
    )


def _fatigue_module():
    """:mod:`fesknee.studies.fatigue`, or None where this fesknee has no fatigue model."""
    try:
        return importlib.import_module("fesknee.studies.fatigue")
    except ModuleNotFoundError as exc:
        if exc.name in ("fesknee.studies.fatigue", "fesknee.model.fatigue"):
            return None
        raise


def _rows_table(caption: str, rows: list[dict]) -> Table:
    cols = list(rows[0]) if rows else []
    return Table(caption, cols, [[_fmt(r.get(c)) for c in cols] for r in rows])


FATIGUE_PROTOCOLS = {
    "continuous_33Hz": ("continuous 33 Hz, full recruitment", "time [s]"),
    "intermittent_33Hz": ("1 s on / 1 s off, 33 Hz", "time [s]"),
    "bickel": ("180 contractions (Bickel 2004)", "contraction"),
    "matched_12Hz": ("matched initial torque, 12 Hz", "time [s]"),
    "matched_50Hz": ("matched initial torque, 50 Hz", "time [s]"),
}
"""The calibration protocols of the fatigue study drawn in the report: title and x axis."""


def _fatigue_figures(d: dict) -> list[FigureSpec]:
    figs = []
    for key, entry in d["calibration"]["curves"].items():
        title, xlabel = FATIGUE_PROTOCOLS.get(key, (key.replace("_", " "), "time [s]"))
        traces = [
            Trace(f"{name}: force", c["time_s"], c["force_ratio"]) for name, c in entry.items() if name != "reference"
        ]
        if entry.get("reference") is not None:
            ref = entry["reference"]
            traces.append(Trace("source (Ding 2003's model)", ref["time_s"], ref["force_ratio"], dash="dash"))
        figs.append(
            FigureSpec(
                f"fatigue-{key}",
                f"Fatigue model beside its source — {title}",
                [Panel("force / initial", traces)],
                xlabel=xlabel,
            )
        )
    hold = d["hold"]["signals"]
    first = next(iter(hold.values()))
    fitness = [Trace(n, g["time_s"], g["fitness_q"]) for n, g in hold.items()]
    fitness += [
        Trace(f"{n} (estimate)", g["time_s"], g["fitness_estimate_q"], dash="dot")
        for n, g in hold.items()
        if "fitness_estimate_q" in g
    ]
    figs.append(
        FigureSpec(
            "fatigue-hold",
            f"hold-45-fatigue — {d['subject']}: angle, quadriceps fitness, stimulation frequency",
            [
                Panel(
                    "knee flexion [deg]",
                    [Trace(n, g["time_s"], g["theta_deg"]) for n, g in hold.items()]
                    + [Trace("θ_d", first["time_s"], first["theta_ref_deg"], dash="dash")],
                    invert=True,
                ),
                Panel("fitness μ_q", fitness),
                Panel("frequency [Hz]", [Trace(n, g["time_s"], g["frequency_Hz"], step=True) for n, g in hold.items()]),
            ],
        )
    )
    ilc = d["ilc"]
    figs.append(
        FigureSpec(
            "fatigue-ilc",
            f"repeated-extension — {d['subject']}: RMSE per trial (ILC learning curve)",
            [Panel("RMSE [deg]", [Trace(case, np.arange(1, len(v) + 1), v) for case, v in ilc["rmse_deg"].items()])],
            xlabel="trial",
        )
    )
    return figs


def study_fatigue(subject: str = "paraplegic1") -> Section:
    """The fatigue section, from :func:`fesknee.studies.fatigue.fatigue_section_data` on ``subject``, or a
    note where this fesknee has no fatigue study."""
    mod = _fatigue_module()
    title = "Fatigue (beyond the chapter: its studies run without fatigue)"
    claim = "The chapter's conclusion: avoid hyperstimulation and defer muscular fatigue."
    if mod is None or not hasattr(mod, "fatigue_section_data"):
        return Section(
            "fatigue",
            title,
            claim,
            [],
            {"skipped": "fesknee.studies.fatigue is not part of this fesknee"},
            note="Skipped: this fesknee has no fatigue study (fesknee.studies.fatigue.fatigue_section_data).",
            safety="passive",
        )
    d = mod.fatigue_section_data(subject)
    ilc = d["ilc"]
    ilc_rows = [
        [
            case,
            _fmt(float(v[0])) if len(v) else "—",
            _fmt(float(v[-1])) if len(v) else "—",
            _fmt(ilc["half_of_first_deg"].get(case)),
            _fmt(ilc["first_under_half"].get(case)) if ilc["first_under_half"].get(case) else "never",
            _fmt(ilc["fitness_end"].get(case)),
        ]
        for case, v in ilc["rmse_deg"].items()
    ]
    tables = [
        _rows_table("The fatigue model beside its published figures", d["calibration"]["rows"]),
        _rows_table(
            f"hold-45-fatigue on {d['subject']}: time to failure (angle out of ±{d['hold']['band_deg']:g}° for more "
            "than 1 s; — = held to the end), charge, fitness at the end",
            d["hold"]["rows"],
        ),
        Table(
            f"repeated-extension on {d['subject']}: ILC learning",
            [
                "case",
                "RMSE trial 1 [deg]",
                "RMSE last trial [deg]",
                "half of trial 1",
                "first trial under half",
                "fitness at the end",
            ],
            ilc_rows,
        ),
    ]
    chain = default_safety()
    return Section(
        "fatigue",
        title,
        claim,
        _fatigue_figures(d),
        {"calibration": d["calibration"]["rows"], "hold": d["hold"]["rows"], "ilc": d["ilc"]["rows"]},
        note=f"fesknee.studies.fatigue.fatigue_section_data('{d['subject']}') (its own subjects, whatever --subject; "
        f"{d.get('runtime_s', float('nan')):.0f} s). Its closed loops run on the library's default chain: {chain}. "
        "The model, its sources and the choices: docs/fatigue.md.",
        safety=chain,
        tables=tables,
    )


# --------------------------------------------------------------------------- page

_CSS = """body{font-family:system-ui,sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:1em 0;font-size:.9em}td,th{border:1px solid #ccc;padding:.3em .5em;
vertical-align:top}th{background:#f3f3f3}.holds{background:#e6f4e6}.fails{background:#fbe6e6}
.na{background:#f3f3f3}section{border-top:2px solid #ddd;margin-top:2em}code{background:#f5f5f5;padding:0 .2em}
.claim{background:#f8f8ff;border-left:4px solid #88a;padding:.4em .8em}figure{margin:1em 0}
.chain{font-size:.9em;color:#555}.why{font-size:.9em}img{max-width:100%}"""

_ROW_CLASS = {True: "holds", False: "fails", None: "na"}

REPOSITORY = Path(__file__).resolve().parents[3]
"""The source checkout this fesknee runs from (its ``docs/`` exist only in a checkout)."""


def doc_link(doc: str, page_dir: Path | None) -> str:
    """``docs/x.md#anchor`` as HTML: a link relative to the page when the repository's file exists, else text."""
    path, _, anchor = doc.partition("#")
    target = REPOSITORY / path
    text = f"<code>{html.escape(doc)}</code>"
    if page_dir is None or not target.is_file():
        return text
    href = os.path.relpath(target, Path(page_dir).resolve()) + (f"#{anchor}" if anchor else "")
    return f"<a href='{html.escape(href)}'>{text}</a>"


def _why(c: Claim, page_dir: Path | None) -> str:
    if c.holds is True or not c.reason:
        return ""
    return f"{html.escape(c.reason)} — {doc_link(c.doc, page_dir)}" if c.doc else html.escape(c.reason)


def claim_order(c: Claim) -> tuple:
    """Sort key of a claim id: C2.10 after C2.9, C6.1a before C6.1b."""
    return tuple(int(p) if p.isdigit() else p for p in re.findall(r"\d+|[a-z]+", c.id))


def _claims_table(claims: list[Claim], page_dir: Path | None = None) -> str:
    claims = sorted(claims, key=claim_order)
    rows = "".join(
        f"<tr class='{_ROW_CLASS[c.holds]}' data-claim='{html.escape(c.id)}'><td>{html.escape(c.id)}</td>"
        f"<td>{html.escape(c.section)}</td><td>{html.escape(c.claim)}</td><td>{html.escape(c.chapter)}</td>"
        f"<td>{html.escape(c.measured)}</td><td>{c.verdict}</td><td class='why'>{_why(c, page_dir)}</td></tr>"
        for c in claims
    )
    return (
        "<table id='claims'><tr><th>id</th><th>section</th><th>claim</th><th>the chapter reports</th>"
        "<th>we measure</th><th>verdict</th><th>why it does not hold (and where it is explained)</th></tr>"
        f"{rows}</table>"
    )


def claims_text(claims: list[Claim]) -> str:
    """The claims table as plain text (Markdown), as ``claims.md`` and the closing notes carry it."""
    esc = lambda s: str(s).replace("|", "\\|")  # noqa: E731
    lines = ["| id | claim | we measure | verdict | why (doc) |", "|---|---|---|---|---|"]
    for c in sorted(claims, key=claim_order):
        why = "" if c.holds is True or not c.reason else f"{c.reason} ({c.doc})"
        lines.append(f"| {c.id} | {esc(c.claim)} | {esc(c.measured)} | {c.verdict} | {esc(why)} |")
    return "\n".join(lines) + "\n"


def _table_html(t: Table) -> str:
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in t.columns)
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(_fmt(v) if not isinstance(v, str) else v)}</td>" for v in r) + "</tr>"
        for r in t.rows
    )
    return f"<table><caption>{html.escape(t.caption)}</caption><tr>{head}</tr>{body}</table>"


def _params_table(subject: Subject) -> str:
    rows = []
    for full in PARAM_NAMES:
        part, fieldname = full.split(".")
        info = type(getattr(subject, part)).model_fields[fieldname]
        unit = (info.json_schema_extra or {}).get("unit", "")
        rows.append(
            f"<tr><td>{full}</td><td>{subject.get(full):g}</td><td>{html.escape(unit)}</td>"
            f"<td>{html.escape(subject.sources.get(full, '—'))}</td></tr>"
        )
    return "<table><tr><th>parameter</th><th>value</th><th>unit</th><th>source</th></tr>" + "".join(rows) + "</table>"


def _versions() -> dict:
    names = [
        "fesknee",
        "numpy",
        "scipy",
        "casadi",
        "osqp",
        "daqp",
        "control",
        "pydantic",
        "matplotlib",
        "plotly",
        "pandas",
        "pyarrow",
        "dask",
        "distributed",
        "ezc3d",
        "typer",
        "rich",
    ]
    out = {"python": platform.python_version()}
    for n in names:
        try:
            out[n] = md.version(n)
        except md.PackageNotFoundError:
            out[n] = "not installed"
    return out


def _measured_html(measured: dict) -> str:
    return (
        "<details><summary>measured figures (JSON)</summary><pre>"
        + html.escape(json.dumps(measured, indent=1, default=_fmt))
        + "</pre></details>"
    )


def _figure_html(f) -> str:
    if isinstance(f, StaticFigure):
        img = base64.b64encode(f.png).decode("ascii")
        body = f"<img alt='{html.escape(f.title)}' src='data:image/png;base64,{img}'>"
    else:
        body = to_plotly_html(f)
    return (
        f"<figure data-figure='{f.key}'>{body}<figcaption>{html.escape(f.title)} — static: "
        f"<a href='figures/{f.key}.png'>PNG</a>, <a href='figures/{f.key}.svg'>SVG</a></figcaption></figure>"
    )


def save_figure(f, folder: Path) -> None:
    """Write ``key.png`` and ``key.svg`` of a figure of the report into ``folder``."""
    if isinstance(f, StaticFigure):
        folder.mkdir(parents=True, exist_ok=True)
        (folder / f"{f.key}.png").write_bytes(f.png)
        (folder / f"{f.key}.svg").write_bytes(f.svg)
    else:
        save_static(f, folder)


def write_page(
    out: Path,
    subject: Subject,
    sections: list[Section],
    command: str,
    elapsed_s: float,
    timings: dict | None = None,
    page_dir: Path | None = None,
) -> Path:
    """Write ``index.html`` (plotly.js embedded once) into ``out`` and return its path.

    ``page_dir`` is where the page will live (links to ``docs/`` are relative to it); ``timings`` the
    seconds each study took.
    """
    claims = [c for s in sections for c in s.claims]
    n_hold = sum(c.holds is True for c in claims)
    n_fail = sum(c.holds is False for c in claims)
    chains = sorted({s.safety for s in sections if s.safety in ("envelope", "supervised")})
    body = [
        f"<h1>fesknee — the chapter's study, subject <code>{html.escape(subject.name)}</code></h1>",
        f"<p>Regenerate with <code>{html.escape(command)}</code> (took {elapsed_s:.0f} s). Every figure is also "
        "in <code>figures/</code> as PNG and SVG; the claims as <code>claims.json</code> and "
        "<code>claims.md</code>.</p>",
        "<p class='chain'>Safety chain: the chapter's closed-loop studies and the sweeps run on the "
        f"{html.escape(SAFETY_TEXT[SAFETY])}; each section names its chain"
        + (f" (used here: {', '.join(chains)})" if chains else "")
        + ".</p>",
        f"<h2>Claims</h2><p>{n_hold} of {len(claims)} claims hold on our model, {n_fail} do not, "
        f"{len(claims) - n_hold - n_fail} are not assessed. What each section is and how the claims are numbered: "
        f"{doc_link(DOCS['report'], page_dir)}.</p>",
        _claims_table(claims, page_dir),
    ]
    for s in sections:
        figs = "".join(_figure_html(f) for f in s.figures)
        rows = "".join(
            f"<tr class='{_ROW_CLASS[c.holds]}'><td>{html.escape(c.id)}</td><td>{html.escape(c.claim)}</td>"
            f"<td>{html.escape(c.measured)}</td><td>{c.verdict}</td><td class='why'>{_why(c, page_dir)}</td></tr>"
            for c in s.claims
        )
        body.append(
            f"<section id='{s.key}'><h2>{html.escape(s.title)}</h2><p class='claim'>Chapter: "
            f"{html.escape(s.chapter_claim)}</p><p class='chain'>Chain: "
            f"{html.escape(SAFETY_TEXT.get(s.safety, s.safety))}</p>"
            + (f"<p>{html.escape(s.note)}</p>" if s.note else "")
            + "".join(_table_html(t) for t in s.tables)
            + figs
            + (
                "<table class='section-claims'><tr><th>id</th><th>claim</th><th>we measure</th><th>verdict</th>"
                f"<th>why</th></tr>{rows}</table>"
                if rows
                else ""
            )
            + _measured_html(s.measured)
            + "</section>"
        )
    body.append("<section id='parameters'><h2>Parameters used</h2>" + _params_table(subject) + "</section>")
    if timings:
        rows = "".join(f"<tr><td>{html.escape(k)}</td><td>{v:.1f}</td></tr>" for k, v in timings.items())
        body.append(
            "<section id='timings'><h2>Time per study</h2><table><tr><th>study</th><th>wall time [s]</th></tr>"
            f"{rows}</table></section>"
        )
    versions = "".join(f"<tr><td>{k}</td><td>{v}</td></tr>" for k, v in _versions().items())
    body.append(f"<section id='versions'><h2>Versions</h2><table>{versions}</table></section>")
    page = (
        "<!doctype html><html lang='en'><head><meta charset='utf-8'><title>fesknee report</title>"
        f"<style>{_CSS}</style><script>{plotly_js()}</script></head><body>" + "".join(body) + "</body></html>"
    )
    index = out / "index.html"
    index.write_text(page, encoding="utf-8")
    return index


def check_claims(claims: list[Claim]) -> None:
    """Every claim has a unique id; every claim that does not hold or is not assessed gives its reason and doc."""
    ids = [c.id for c in claims]
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup or not all(ids):
        raise ValueError(f"claims need unique ids: duplicated {dup}, {ids.count('')} without an id")
    bare = [c.id for c in claims if c.holds is not True and not (c.reason and c.doc)]
    if bare:
        raise ValueError(f"claims {bare} do not hold or are not assessed, and give no reason with its doc section")


# --------------------------------------------------------------------------- the report


def _one(fn: Callable[[Subject], Section | None]) -> Callable[[Subject], list[Section]]:
    return lambda s: [x for x in [fn(s)] if x is not None]


CHAPTER_STUDIES: tuple[tuple[str, str, bool], ...] = (
    ("pendulum", "pendulum", False),
    ("identification", "identification (Fig. 4)", False),
    ("fig11", "full vs reduced (Fig. 11)", True),
    ("hosm", "HOSM (Fig. 8–9)", True),
    ("mpc", "MPC (Fig. 12–13)", True),
    ("fig14", "MPC robustness (Fig. 14)", True),
    ("comparison", "comparison (Fig. 15–16)", True),
)
"""The chapter's studies: (key, label, involves the active muscle). The last tells which are re-run on a
subject's ``-v0`` pair."""

STEPS = tuple(k for k, _, _ in CHAPTER_STUDIES) + ("sweeps", "physiology", "calibration", "fatigue")
"""Every part of the report, in its order (``build_report(only=...)`` picks some)."""


def _chapter_study(key: str) -> Callable[[Subject], list[Section]]:
    """The study function of ``key``, looked up when called (so that it can be replaced, e.g. in tests)."""

    def run(subject: Subject) -> list[Section]:
        g = globals()
        if key == "comparison":
            return list(g["study_comparison"](subject))
        fn = {
            "pendulum": "study_pendulum",
            "identification": "study_identification",
            "fig11": "study_reduced_vs_full",
            "hosm": "study_hosm",
            "mpc": "study_mpc",
            "fig14": "study_robustness",
        }[key]
        return [x for x in [g[fn](subject)] if x is not None]

    return run


def _timed_fatigue() -> tuple[Section, float]:
    t0 = time.perf_counter()
    return study_fatigue(), time.perf_counter() - t0


def build_report(
    out: Path,
    subject: Subject,
    subject_arg: str = "healthy",
    sweep_n: int = 20,
    progress: bool = True,
    workers: int = 2,
    only: Iterable[str] | None = None,
) -> Path:
    """Run every study on ``subject`` and write ``out/index.html`` (all or nothing); return its path.

    Parameters
    ----------
    out : the report's folder (checked before the studies run, replaced only when they are done)
    subject : the subject of the chapter's studies
    subject_arg : how the user named it (a shipped name gets its ``-v0`` pair compared)
    sweep_n : runs per controller in the Monte-Carlo sweeps
    progress : show a progress bar
    workers : with 2 or more, the fatigue study runs in a second process meanwhile
    only : the parts to run, keys of :data:`STEPS` (default: all)
    """
    from ..files import check_output_dir, write_output_dir

    selected = set(STEPS if only is None else only)
    unknown = selected - set(STEPS)
    if unknown:
        raise ValueError(f"unknown report part(s) {sorted(unknown)}: use {', '.join(STEPS)}")
    out = Path(out)
    check_output_dir(out)
    final_dir = Path(os.path.abspath(out))
    start = time.perf_counter()

    def fill(tmp: Path) -> None:
        timings: dict[str, float] = {}
        sections: list[Section] = []
        pool = future = None
        if "fatigue" in selected and workers > 1 and _fatigue_module() is not None:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor

            pool = ProcessPoolExecutor(max_workers=1, mp_context=mp.get_context("spawn"))
            future = pool.submit(_timed_fatigue)
        try:
            chapter = [(k, label, muscle) for k, label, muscle in CHAPTER_STUDIES if k in selected]

            def chapter_step(k: str) -> Callable[[], list[Section]]:
                return lambda: _chapter_study(k)(subject)

            steps: list[tuple[str, Callable[[], list[Section]]]] = [(label, chapter_step(k)) for k, label, _ in chapter]
            if "sweeps" in selected:
                steps.append(
                    (
                        "Monte-Carlo sweeps",
                        lambda: _one(lambda _s: study_sweeps(subject_arg, sweep_n, tmp / "sweeps"))(subject),
                    )
                )
            if "physiology" in selected:
                steps.append(("physiology card", lambda: [study_physiology(subject)]))
            pair = counterpart(subject_arg) if "calibration" in selected else None
            if pair is not None:
                studies = [(label, _chapter_study(k), muscle) for k, label, muscle in chapter]
                steps.append(
                    (
                        f"calibrated vs v0 ({pair})",
                        lambda: [study_calibration(subject, load_subject(pair), list(sections), studies)],
                    )
                )
            if "fatigue" in selected and future is None:
                steps.append(("fatigue", lambda: [study_fatigue()]))
            with Progress(
                TextColumn("{task.description:<32}"), BarColumn(), TimeElapsedColumn(), disable=not progress
            ) as bar:
                task = bar.add_task("studies", total=len(steps) + (future is not None))
                for label, step in steps:
                    bar.update(task, description=label)
                    t0 = time.perf_counter()
                    sections += step()
                    timings[label] = time.perf_counter() - t0
                    bar.advance(task)
                if future is not None:
                    bar.update(task, description="fatigue (second process)")
                    t0 = time.perf_counter()
                    section, seconds = future.result()
                    sections.append(section)
                    timings["fatigue (second process, in parallel)"] = seconds
                    timings["waiting for the fatigue study"] = time.perf_counter() - t0
                    bar.advance(task)
        finally:
            if pool is not None:
                pool.shutdown(cancel_futures=True)
        if "calibration" in selected and pair is None:
            sections.append(
                Section(
                    "calibration",
                    "Calibrated muscle against the previous one",
                    "The claims judged on the calibrated muscle and on fesknee 0.1's.",
                    [],
                    {"skipped": f"{subject_arg} has no -v0 pair"},
                    note=f"Skipped: '{subject_arg}' is not a shipped subject with a -v0 (or calibrated) pair.",
                )
            )
        claims = [c for s in sections for c in s.claims]
        check_claims(claims)
        for s in sections:
            for f in s.figures:
                save_figure(f, tmp / "figures")
        (tmp / "claims.json").write_text(
            json.dumps([c.__dict__ | {"verdict": c.verdict} for c in claims], indent=1, ensure_ascii=False)
        )
        (tmp / "claims.md").write_text(claims_text(claims))
        (tmp / "subject.toml").write_text(subject_to_toml(subject))
        command = f"fesknee reproduce --out {out} --subject {subject_arg}"
        write_page(tmp, subject, sections, command, time.perf_counter() - start, timings, final_dir)
        (tmp / MARKER).write_text("written by fesknee reproduce\n")

    # the folder is checked before the studies run, and replaced all or nothing when they are done
    write_output_dir(out, fill, command="reproduce")
    return out / "index.html"


MARKER = ".fesknee-report"
"""File that marks a directory as a report fesknee may overwrite."""
