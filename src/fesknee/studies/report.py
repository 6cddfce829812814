"""``fesknee reproduce``: every study of the chapter, one self-contained HTML report.

Each study is a function returning a :class:`Section`: figures (drawn
interactively with plotly embedded offline, and as PNG + SVG for papers), the
chapter's claim beside our measured figures, and rows of the claims table
(claim, what the chapter reports, what we measure, holds or not). The verdicts
are computed from the measurements by explicit criteria, written in each row.
"""

from __future__ import annotations

import html
import importlib.metadata as md
import json
import platform
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from ..control.registry import controller_names
from ..model.params import PARAM_NAMES, Subject, subject_to_toml
from .closed_loop import run_closed_loop
from .figspec import FigureSpec, Panel, Trace, plotly_js, save_static, to_plotly_html
from .open_loop import run_pendulum, run_reduced_vs_full
from .scenarios import load_scenario


@dataclass(frozen=True)
class Claim:
    """One row of the claims table."""

    section: str
    claim: str
    chapter: str
    measured: str
    holds: bool | None  # None: not assessed

    @property
    def verdict(self) -> str:
        return {True: "holds", False: "does not hold", None: "not assessed"}[self.holds]


@dataclass
class Section:
    """One study of the report."""

    key: str
    title: str
    chapter_claim: str
    figures: list[FigureSpec]
    measured: dict
    claims: list[Claim] = field(default_factory=list)
    note: str = ""


def _fmt(v) -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        return f"{v:.3g}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    if isinstance(v, dict):
        return ", ".join(f"{k} {_fmt(x)}" for k, x in v.items())
    return str(v)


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


# --------------------------------------------------------------------------- model studies


def study_pendulum(subject: Subject) -> Section:
    """The passive pendulum released from 45° (docs/conventions.md)."""
    out = run_pendulum(load_scenario("pendulum"), subject)
    m = out.metrics
    fig = FigureSpec(
        "pendulum",
        "Passive pendulum released at rest from 45° (Eq. 11)",
        [Panel("knee flexion [deg]", [Trace("θ", out.result.time, out.result.theta_deg)], invert=True)],
    )
    ok = abs(m["first_swing_peak_deg"] - 127) < 3 and abs(m["first_swing_time_s"] - 0.43) < 0.03
    claims = [
        Claim(
            "§1 convention",
            "released from 45°, the healthy shank overshoots to ≈127° at ≈0.43 s and "
            "oscillates lightly damped around a little under 90°",
            "docs/conventions.md: ≈127° at ≈0.43 s",
            f"{m['first_swing_peak_deg']:.1f}° at {m['first_swing_time_s']:.2f} s, rest {m['rest_angle_deg']:.2f}°,"
            f" energy never increases (max rise {m['max_energy_increase_J']:.1e} J)",
            ok and m["max_energy_increase_J"] < 1e-6 if subject.name == "healthy" else None,
        )
    ]
    return Section(
        "pendulum",
        "Passive pendulum (Eq. 11)",
        "θ = 90° is a stable rest; the shank swings, lightly damped.",
        [fig],
        m,
        claims,
    )


def study_identification(subject: Subject) -> Section:
    """Fig. 4 and Tables 1, 3: identification on a synthetic trial and synthetic muscle lengths.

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
    claims = [
        Claim(
            "§7 identification",
            "F_v and K_e by linear least squares on Eq. 11 from a 50 Hz pendulum test, with sd in percent (Table 3)",
            "healthy: F_v 0.0838 (sd 6.5 %), K_e 0.17 (sd 2.3 %)",
            f"F_v {js['F_v']:.4f} ({err_fv:+.1f} %, sd {js['F_v_sd_percent']:.1f} %), K_e {js['K_e']:.4f} "
            f"({err_ke:+.1f} %, sd {js['K_e_sd_percent']:.1f} %); re-simulated RMSE {js['fit_rmse_deg']:.2f}°",
            abs(err_fv) < 10 and abs(err_ke) < 10,
        ),
        Claim(
            "§7 identification",
            "geometry L_0, r, L_iq, L_ii by Levenberg–Marquardt, sd < 4 %, cross-validated",
            "sd 0.3–3.2 % (Table 1)",
            f"sd {_fmt(list(gfit.sd_percent))} %, cross-validated RMSE {cv['rmse_mm']:.2f} mm",
            gfit.converged and max(gfit.sd_percent) < 4,
        ),
        Claim(
            "§7 identification",
            "b_l of Eq. 12 from isometric forces at several angles",
            "identified (value not given)",
            f"b_l {fl['b_l']:.3f} from 7 angles with 1 % force noise (true {b_true}; sd "
            f"{fl['b_l_sd_percent']:.1f} %): the ±7 % length change of the quadriceps barely excites it",
            abs(fl["b_l"] / b_true - 1) < 0.25,
        ),
        Claim(
            "§7 identification",
            "shank-and-foot m, I, l from body mass and height by de Leva (1996) (Table 2)",
            "Table 2 (body mass and height not given)",
            f"80 kg, 1.75 m male: m {dl.mass:.2f} kg, I "
            f"{dl.inertia:.3f} kg m², l {dl.com_distance:.3f} m; Table 2's m and l do not follow from one "
            "body mass and height (see docs/identification.md)",
            None,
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
    )


def study_reduced_vs_full(subject: Subject) -> Section:
    """Fig. 11: the same constant stimulation on the full and the reduced model."""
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
    claims = [
        Claim(
            "§3 reduced model",
            "reduced and full model agree in force and angle (Fig. 11)",
            "agree well",
            f"max |Δθ| {m['max_angle_difference_deg']:.2f}°, max |ΔF| {m['max_force_difference_percent']:.1f} % "
            f"(chapter's s_v = −1 form: {m['max_angle_difference_deg_chapter_sv']:.2f}°, "
            f"{m['max_force_difference_percent_chapter_sv']:.1f} %)",
            m["max_angle_difference_deg"] < 5 and m["max_force_difference_percent"] < 10,
        ),
        Claim(
            "§3 reduced model",
            "the full model shows force ripple at the stimulation frequency",
            "oscillations from the contraction–relaxation cycle",
            f"peak at {m['ripple_peak_hz']:.1f} Hz, {m['ripple_percent_of_force']:.1f} % of the force",
            abs(m["ripple_peak_hz"] - m["stimulation_frequency_hz"]) < 2,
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
    )


# --------------------------------------------------------------------------- controllers


def study_hosm(subject: Subject) -> Section:
    """Fig. 8–9: ``hosm`` and ``hosm-chapter`` on the steps of Eq. 26."""
    sc = load_scenario("hosm-steps")
    outs = {n: run_closed_loop(sc, subject, controller=n) for n in ("hosm", "hosm-chapter")}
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
    within = [t is not None and t <= 1.5 for t in m["settling_time_s"]]
    claims = [
        Claim(
            "§4 HOSM",
            "s converges in finite time, about 1 s after each step (flexion and extension)",
            "≈1 s",
            f"hosm: {_fmt(m['sliding_time_s'])} s (|s| within 10 % of its peak); hosm-chapter: "
            f"{_fmt(mc['sliding_time_s'])} s",
            all(t is not None and t <= 1.5 for t in m["sliding_time_s"]),
        ),
        Claim(
            "§4 HOSM",
            "θ reaches θ_d (2° band) within 1.5 s of each step",
            "curves match once s = 0",
            f"hosm settling {_fmt(m['settling_time_s'])} s; hosm-chapter {_fmt(mc['settling_time_s'])} s",
            all(within),
        ),
        Claim(
            "§4 HOSM",
            "no overshoot (< 1°)",
            "no overshoot",
            f"hosm {m['overshoot_deg']:.2f}°; hosm-chapter {mc['overshoot_deg']:.1f}°",
            m["overshoot_deg"] < 1.0,
        ),
        Claim(
            "§4 HOSM",
            "the chapter's gains and mapping (λ=10, λ1=20, ρ=0.7, V_M=1, I=|u|/u_nom·I_max) converge",
            "converge in ≈1 s",
            f"hosm-chapter RMSE {mc['rmse_deg']:.1f}°, settling {_fmt(mc['settling_time_s'])}",
            _settled(mc) and mc["rmse_deg"] < 15,
        ),
        Claim(
            "§4 HOSM",
            "never both muscles at once",
            "sign of u picks the muscle",
            f"{m['co_activation_samples']} samples with both",
            m["co_activation_samples"] == 0,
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


def _available(*names) -> list[str]:
    have = set(controller_names())
    return [n for n in names if n in have]


def study_mpc(subject: Subject) -> Section | None:
    """Fig. 12–13: MPC on ``mpc-steps`` and its solve time per step."""
    if "mpc" not in controller_names():
        return None
    sc = load_scenario("mpc-steps")
    o = run_closed_loop(sc, subject, controller="mpc")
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
            "Fig. 13 — MPC optimisation time per step (OSQP)",
            [Panel("solve time [ms]", [Trace("solve", r.time, info["solve_time_ms"])])],
        ),
    ]
    after = r.time >= 2.0
    th = r.theta_deg[after]
    st = m["solve_time_ms"]
    claims = [
        Claim(
            "§5 MPC",
            "α stays in [0, 1]",
            "input kept within its limits",
            f"α ∈ [{r.alpha[:, 0].min():.3f}, {r.alpha[:, 0].max():.3f}]",
            bool(r.alpha.min() >= 0 and r.alpha.max() <= 1),
        ),
        Claim(
            "§5 MPC",
            "θ stays in [0°, 90°] once the extension has started",
            "output constraint respected",
            f"θ ∈ [{th.min():.2f}°, {th.max():.2f}°] after 2 s",
            bool(th.min() >= -1e-6 and th.max() <= 90.5),
        ),
        Claim(
            "§5 MPC",
            "both targets (45°, 60°) reached within 2 s",
            "converges in finite time",
            f"settling {_fmt(m['settling_time_s'])} s",
            all(t is not None and t <= 2.0 for t in m["settling_time_s"]),
        ),
        Claim(
            "§5 MPC",
            "optimisation time per step",
            "≈20 ms (MATLAB)",
            f"median {st['median']:.3f} ms, p99 {st['p99']:.3f} ms, max {st['max']:.2f} ms",
            st["median"] < 20,
        ),
    ]
    return Section(
        "mpc",
        "MPC on the steps of Fig. 12–13",
        "Converges in finite time within the input and output constraints; ≈20 ms per optimisation in MATLAB.",
        figs,
        m,
        claims,
    )


def study_robustness(subject: Subject) -> Section | None:
    """Fig. 14: MPC with the plant 20–25 % away from its model."""
    if "mpc" not in controller_names():
        return None
    sc = load_scenario("robustness")
    o = run_closed_loop(sc, subject, controller="mpc")
    cases = o.metrics["mismatch"]
    traces = [Trace("nominal", o.result.time, o.result.theta_deg)]
    for i, (k, res) in enumerate(o.others.items()):
        label = ", ".join(f"{p}×{f:g}" for p, f in sc.mismatch[i].factors.items())
        traces.append(Trace(label, res.time, res.theta_deg, dash="dot"))
    traces.append(Trace("θ_d", o.result.time, _deg(o.result.theta_ref), dash="dash", step=True))
    fig = FigureSpec(
        "fig14",
        "Fig. 14 — MPC robustness: plant m, l, I, F_v 20–25 % away from the model",
        [Panel("knee flexion [deg]", traces, invert=True)],
    )
    sse = [c["steady_state_error_deg"] for c in cases]
    claims = [
        Claim(
            "§5 MPC",
            "robust to 20–25 % mismatch of m, l, I, F_v (steady-state error < 1°)",
            "satisfactory robustness",
            f"steady-state error per case {_fmt(sse)}°, settling {_fmt([c['settling_time_s'] for c in cases])}",
            all(e < 1.0 for e in sse) and all(all(t is not None for t in c["settling_time_s"]) for c in cases),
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


def study_comparison(subject: Subject) -> tuple[Section, Section]:
    """Fig. 15–16: PP, MPC and HOSM on the 45° extension and under a perturbation."""
    names = _available("pp", "mpc", "hosm")
    ext = {n: run_closed_loop(load_scenario("extension-45"), subject, controller=n) for n in names}
    per = {n: run_closed_loop(load_scenario("perturbation"), subject, controller=n) for n in names}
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
    fig16 = FigureSpec(
        "fig16",
        "Fig. 16 — external flexion torque (3 N m, 0.2 s at 5 s)",
        [
            _angle_panel(per),
            Panel(
                "α_q − α_h",
                [Trace(n, o.result.time, o.result.alpha[:, 0] - o.result.alpha[:, 1]) for n, o in per.items()],
            ),
            Panel(
                "τ_ext [N m]",
                [
                    Trace(
                        "τ_ext",
                        next(iter(per.values())).result.time,
                        next(iter(per.values())).result.tau_ext,
                        step=True,
                    )
                ],
            ),
        ],
    )
    st = {n: o.metrics["settling_time_s"][0] for n, o in ext.items()}
    ov = {n: o.metrics["overshoot_deg"] for n, o in ext.items()}
    sat = {n: o.metrics["input_saturation_fraction"] for n, o in ext.items()}
    dev = {n: o.metrics["perturbation_input_deviation"] for n, o in per.items()}
    rec = {n: float(np.max(np.abs(o.result.theta_deg[o.result.time > 7.0] - 45.0))) for n, o in per.items()}
    big = lambda d: {k: (np.inf if v is None else v) for k, v in d.items()}  # noqa: E731
    claims15, claims16 = [], []
    if {"pp", "mpc", "hosm"} <= set(names):
        s = big(st)
        claims15 += [
            Claim(
                "§6 comparison",
                "PP is the slowest to settle",
                "PP takes the longest",
                f"settling {_fmt(st)} s",
                s["pp"] >= max(s["mpc"], s["hosm"]),
            ),
            Claim(
                "§6 comparison",
                "PP saturates its input in the transient",
                "input saturation",
                f"fraction of samples saturated {_fmt(sat)}",
                sat["pp"] > 0,
            ),
            Claim(
                "§6 comparison",
                "MPC settles faster than HOSM",
                "MPC fastest",
                f"settling {_fmt(st)} s",
                s["mpc"] < s["hosm"],
            ),
            Claim(
                "§6 comparison",
                "HOSM without overshoot (< 1°)",
                "no overshoot",
                f"overshoot {_fmt(ov)}°",
                ov["hosm"] < 1.0,
            ),
        ]
        claims16 += [
            Claim(
                "§6 comparison",
                "every controller recovers from the perturbation (|e| < 2° after 7 s)",
                "all converge",
                f"max |e| after 7 s {_fmt(rec)}°",
                all(v < 2.0 for v in rec.values()),
            ),
            Claim(
                "§6 comparison",
                "input deviation to the perturbation PP > MPC > HOSM",
                "PP most sensitive, HOSM least",
                f"max |Δ(α_q−α_h)| {_fmt(dev)}",
                dev["pp"] > dev["mpc"] > dev["hosm"],
            ),
        ]
    s15 = Section(
        "fig15",
        "Comparison on the 45° extension (Fig. 15)",
        "PP slowest and saturating; MPC fastest; HOSM without overshoot.",
        [fig15],
        {n: o.metrics for n, o in ext.items()},
        claims15,
    )
    s16 = Section(
        "fig16",
        "External perturbation (Fig. 16)",
        "All recover; input sensitivity PP > MPC > HOSM.",
        [fig16],
        {n: o.metrics for n, o in per.items()},
        claims16,
    )
    return s15, s16


def study_sweeps(subject_arg: str, n: int, folder: Path) -> Section | None:
    """A small Monte-Carlo sweep (±25 %) of each controller on ``mpc-steps``, written under ``folder``."""
    from .robustness import SweepSpec, run_sweep

    names = _available("mpc", "hosm", "pp", "pid")
    figs, measured = [], {}
    for name in names:
        spec = SweepSpec(controller=name, scenario="mpc-steps", n=n, spread=0.25, seed=0, subject=subject_arg)
        res = run_sweep(spec, folder / name, workers=1)
        table, summary = res.table, res.summary
        measured[name] = {k: summary[k] for k in ("success_rate", "rmse_deg") if k in summary}
        figs.append(
            FigureSpec(
                f"sweep-{name}",
                f"Monte-Carlo ±25 % ({n} runs) — {name}: RMSE distribution",
                [Panel("count", [Trace("RMSE [deg]", [], table["rmse_deg"].to_numpy())])],
                xlabel="RMSE [deg]",
                kind="hist",
            )
        )
    return Section("sweeps", f"Robustness at scale ({n}-run sweeps)", "Robustness to parameter spread.", figs, measured)


# --------------------------------------------------------------------------- page

_CSS = """body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:1em 0;font-size:.9em}td,th{border:1px solid #ccc;padding:.3em .5em;
vertical-align:top}th{background:#f3f3f3}.holds{background:#e6f4e6}.fails{background:#fbe6e6}
.na{background:#f3f3f3}section{border-top:2px solid #ddd;margin-top:2em}code{background:#f5f5f5;padding:0 .2em}
.claim{background:#f8f8ff;border-left:4px solid #88a;padding:.4em .8em}figure{margin:1em 0}"""


def _claims_table(claims: list[Claim]) -> str:
    rows = "".join(
        f"<tr class='{ {True: 'holds', False: 'fails', None: 'na'}[c.holds] }'><td>{html.escape(c.section)}</td>"
        f"<td>{html.escape(c.claim)}</td><td>{html.escape(c.chapter)}</td><td>{html.escape(c.measured)}</td>"
        f"<td>{c.verdict}</td></tr>"
        for c in claims
    )
    return (
        "<table id='claims'><tr><th>section</th><th>claim</th><th>the chapter reports</th><th>we measure</th>"
        f"<th>verdict</th></tr>{rows}</table>"
    )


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


def write_page(out: Path, subject: Subject, sections: list[Section], command: str, elapsed_s: float) -> Path:
    """Write ``index.html`` (plotly.js embedded once) and return its path."""
    claims = [c for s in sections for c in s.claims]
    n_hold = sum(c.holds is True for c in claims)
    body = [
        f"<h1>fesknee — the chapter's study, subject <code>{html.escape(subject.name)}</code></h1>",
        f"<p>Regenerate with <code>{html.escape(command)}</code> (took {elapsed_s:.0f} s). Every figure is also "
        "in <code>figures/</code> as PNG and SVG.</p>",
        f"<h2>Claims</h2><p>{n_hold} of {len(claims)} claims hold on our model.</p>",
        _claims_table(claims),
    ]
    for s in sections:
        figs = "".join(
            f"<figure data-figure='{f.key}'>{to_plotly_html(f)}<figcaption>{html.escape(f.title)} — static: "
            f"<a href='figures/{f.key}.png'>PNG</a>, <a href='figures/{f.key}.svg'>SVG</a></figcaption></figure>"
            for f in s.figures
        )
        rows = "".join(
            f"<tr><td>{html.escape(c.claim)}</td><td>{html.escape(c.measured)}</td><td>{c.verdict}</td></tr>"
            for c in s.claims
        )
        body.append(
            f"<section id='{s.key}'><h2>{html.escape(s.title)}</h2><p class='claim'>Chapter: "
            f"{html.escape(s.chapter_claim)}</p>{figs}"
            + (f"<table><tr><th>claim</th><th>we measure</th><th>verdict</th></tr>{rows}</table>" if rows else "")
            + (f"<p>{html.escape(s.note)}</p>" if s.note else "")
            + _measured_html(s.measured)
            + "</section>"
        )
    body.append("<section id='parameters'><h2>Parameters used</h2>" + _params_table(subject) + "</section>")
    versions = "".join(f"<tr><td>{k}</td><td>{v}</td></tr>" for k, v in _versions().items())
    body.append(f"<section id='versions'><h2>Versions</h2><table>{versions}</table></section>")
    page = (
        "<!doctype html><html lang='en'><head><meta charset='utf-8'><title>fesknee report</title>"
        f"<style>{_CSS}</style><script>{plotly_js()}</script></head><body>" + "".join(body) + "</body></html>"
    )
    index = out / "index.html"
    index.write_text(page, encoding="utf-8")
    return index


MARKER = ".fesknee-report"
"""File that marks a directory as a report fesknee may overwrite."""


def build_report(
    out: Path, subject: Subject, subject_arg: str = "healthy", sweep_n: int = 20, progress: bool = True
) -> Path:
    """Run every study on ``subject`` and write ``out/index.html`` (all or nothing); return its path."""
    from ..files import write_output_dir

    out = Path(out)
    start = time.perf_counter()

    def fill(tmp: Path) -> None:
        steps = [
            ("pendulum", lambda: [study_pendulum(subject)]),
            ("identification (Fig. 4)", lambda: [study_identification(subject)]),
            ("full vs reduced (Fig. 11)", lambda: [study_reduced_vs_full(subject)]),
            ("HOSM (Fig. 8–9)", lambda: [study_hosm(subject)]),
            ("MPC (Fig. 12–13)", lambda: [study_mpc(subject)]),
            ("MPC robustness (Fig. 14)", lambda: [study_robustness(subject)]),
            ("comparison (Fig. 15–16)", lambda: list(study_comparison(subject))),
            ("Monte-Carlo sweeps", lambda: [study_sweeps(subject_arg, sweep_n, tmp / "sweeps")]),
        ]
        sections: list[Section] = []
        with Progress(
            TextColumn("{task.description:<28}"), BarColumn(), TimeElapsedColumn(), disable=not progress
        ) as bar:
            task = bar.add_task("studies", total=len(steps))
            for label, step in steps:
                bar.update(task, description=label)
                sections += [s for s in step() if s is not None]
                bar.advance(task)
        for s in sections:
            for f in s.figures:
                save_static(f, tmp / "figures")
        claims = [c.__dict__ | {"verdict": c.verdict} for s in sections for c in s.claims]
        (tmp / "claims.json").write_text(json.dumps(claims, indent=1))
        (tmp / "subject.toml").write_text(subject_to_toml(subject))
        command = f"fesknee reproduce --out {out} --subject {subject_arg}"
        write_page(tmp, subject, sections, command, time.perf_counter() - start)
        (tmp / MARKER).write_text("written by fesknee reproduce\n")

    # the folder is checked before the studies run, and replaced all or nothing when they are done
    write_output_dir(out, fill, command="reproduce")
    return out / "index.html"
