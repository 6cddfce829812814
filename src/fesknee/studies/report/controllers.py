"""The controllers' sections: HOSM (Fig. 8-9), MPC (Fig. 12-13), MPC robustness (Fig. 14) and the
comparison with the pole-placement designs (Fig. 15-16).
"""

from __future__ import annotations

import math

import numpy as np

from ...control.registry import controller_names, make_controller
from ...model.params import Subject
from ..closed_loop import run_closed_loop
from ..figspec import FigureSpec, Panel, Trace
from ..scenarios import load_scenario
from .base import DOCS, Claim, Section, Table, _angle_panel, _available, _closed, _deg, _fmt, _settled

__all__ = ["MPC", "study_hosm", "study_mpc", "study_robustness", "PP_NAMES", "pp_design", "study_comparison"]

MPC = "mpc-q"
"""The chapter's MPC (Section 4: the quadriceps alone), whose claims C5-C7 judge (``mpc`` drives both muscles)."""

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
    if MPC not in controller_names():
        return None
    sc = load_scenario("mpc-steps")
    o = _closed(sc, subject, MPC)
    r, m = o.result, o.metrics
    info = o.run.info
    figs = [
        FigureSpec(
            "fig12",
            "Fig. 12 — MPC: 45° from 2 s, 60° from 6 s",
            [
                _angle_panel({MPC: o}),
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
    if MPC not in controller_names():
        return None
    sc = load_scenario("robustness")
    o = _closed(sc, subject, MPC)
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


PP_NAMES = ("pp-q", "pp-classic")
"""The pole placements judged for C6 and C7: ours (``pp-q``, the quadriceps alone as the chapter's) and the
chapter's classical one (``pp-classic``)."""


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
    """Fig. 15–16 (C6, C7): PP (``pp-q`` and ``pp-classic``), MPC (``mpc-q``) and HOSM on the 45° extension and
    under a push. The verdicts are the raw chain's (the section's); C6's measurements on the supervised chain
    are given beside them, since the order of the settling times depends on the chain."""
    names = _available(*PP_NAMES, MPC, "hosm")
    ext = {n: _closed(load_scenario("extension-45"), subject, n) for n in names}
    sup = {n: run_closed_loop(load_scenario("extension-45"), subject, controller=n, safety="supervised") for n in names}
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
    st_sup = {n: o.metrics["settling_time_s"][0] for n, o in sup.items()}
    ov_sup = {n: o.metrics["overshoot_deg"] for n, o in sup.items()}
    sat_sup = {n: o.metrics["input_saturation_fraction"] for n, o in sup.items()}
    s_sup = {k: (math.inf if v is None else v) for k, v in st_sup.items()}

    def on_sup(text: str, holds: bool) -> str:
        return f"; supervised chain: {text} ({'holds' if holds else 'does not hold'} there)"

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
    have_all = {MPC, "hosm"} <= set(names) and pps
    if have_all:
        for k, n in zip("ab", pps, strict=False):
            d = design[n]
            others = {x: s[x] for x in (MPC, "hosm")}
            faster = ", ".join(f"{x} {_fmt(st[x])} s" for x, v in others.items() if v > s[n]) or "none"
            slowest_sup = s_sup[n] >= max(s_sup[x] for x in (MPC, "hosm"))
            claims15.append(
                Claim(
                    "§6 comparison",
                    f"PP is the slowest to settle — {n}",
                    "PP takes the longest",
                    f"settling {_fmt(st)} s" + on_sup(f"settling {_fmt(st_sup)} s", slowest_sup),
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
                    f"fraction of samples saturated {_fmt(sat)}; largest request |u| {_fmt(u_max)}"
                    + on_sup(f"fraction saturated {_fmt(sat_sup)}", sat_sup[n] > 0),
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
                f"settling {_fmt(st)} s" + on_sup(f"settling {_fmt(st_sup)} s", s_sup[MPC] < s_sup["hosm"]),
                s[MPC] < s["hosm"],
                "C6.3",
                f"{MPC} settles in {_fmt(st[MPC])} s, hosm in {_fmt(st['hosm'])} s",
                DOCS["claims"],
            ),
            Claim(
                "§6 comparison",
                "HOSM without overshoot (< 1°)",
                "no overshoot",
                f"overshoot {_fmt(ov)}°" + on_sup(f"overshoot {_fmt(ov_sup)}°", ov_sup["hosm"] < 1.0),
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
            trio = {n: sens[n], MPC: sens[MPC], "hosm": sens["hosm"]}
            known = all(v is not None for v in trio.values())
            order = " > ".join(f"{x} {v:.3g}" for x, v in sorted(trio.items(), key=lambda kv: -kv[1])) if known else ""
            claims16.append(
                Claim(
                    "§6 comparison",
                    f"input sensitivity to the perturbation PP > MPC > HOSM — {n}",
                    "PP most sensitive, HOSM least",
                    f"{sens_what}: {_fmt(trio)}",
                    (sens[n] > sens[MPC] > sens["hosm"]) if known else None,
                    f"C7.2{k}",
                    (
                        f"measured order {order}: {n} (poles {design[n]['poles_text']}) moves its input "
                        f"{'least' if sens[n] == min(trio.values()) else 'less than the chapter says'} and lets the "
                        f"angle go {push[n]:.1f}° from 45° under the push ({MPC} {push[MPC]:.1f}°, "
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
        "control.place at one operating point, static pre-gain, observer without a disturbance state); pp-q is ours "
        "(offset-free, re-linearised like the MPC), the quadriceps alone as the chapter's (pp, mpc and nmpc drive "
        "both muscles: docs/control-mpc-pp.md 3d). Claims about PP are judged for each (rows a: pp-q, "
        "b: pp-classic). The verdicts are the raw chain's; C6's rows give the supervised chain's figures beside "
        "them: the supervisor's slew limit slows pp-q's first rise."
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
