"""The fatigue study: the fatigue model beside its sources, time to failure per controller, ILC learning.

- :func:`calibration_rows` / :func:`calibration_figures`: the plant (full model at a dynamometer, knee
  clamped at 60 deg, :func:`~fesknee.simulation.plant.simulate_clamped` with the fitness state) under
  the published protocols, each figure beside its source: Ding et al. 2003's model (cocofest's
  ``ding2003_with_fatigue`` parameters, :func:`~fesknee.model.fatigue.ding2003_force`) for continuous
  and 1 s on / 1 s off 33 Hz trains, Bickel et al. 2004 (180 contractions: 44 % loss able-bodied, 67 %
  chronic SCI) and Bickel, Gregory & Azuero 2012 (matched torque: half the loss at low frequency).
  :func:`calibrate_fatigue` is the least-squares fit that gave the subjects' ``[fatigue]`` values.
- :func:`hold_study`: ``hold-45-fatigue`` with PP, PID, HOSM, MPC and the fatigue-aware MPC on one
  subject: time to failure, charge, fitness at the end (:func:`hold_figures`: angle and fitness).
- :func:`ilc_study`: ``repeated-extension`` with ILC with and without fatigue, and PID: RMSE per trial
  (:func:`ilc_figure`).
- :func:`fatigue_section_data` gives the report's fatigue section its figure-ready arrays and tables (no
  matplotlib); :func:`fatigue_report` gathers figures and tables; ``python -m fesknee.studies.fatigue
  OUT`` writes them (CSV, Markdown, PNG) into the folder OUT.

Examples
--------
>>> ding_reference()["continuous_33Hz"]["half_time_s"]
29.0
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ..control.base import DEFAULT_PERIOD_S
from ..model.fatigue import DING2003, ding2003_force, fitness_curve, force_frequency_gain
from ..model.params import Subject, load_subject
from ..model.stimulation import Stim
from ..simulation.plant import simulate_clamped

__all__ = [
    "CLAMP_ANGLE_DEG",
    "SOURCES",
    "Target",
    "TARGETS",
    "ding_reference",
    "protocol_values",
    "calibration_rows",
    "calibration_figures",
    "calibrate_fatigue",
    "HOLD_CONTROLLERS",
    "hold_study",
    "hold_figures",
    "ilc_study",
    "ilc_figure",
    "fatigue_section_data",
    "fatigue_report",
    "write_fatigue_study",
]

CLAMP_ANGLE_DEG = 60.0
"""Knee angle of the isometric fatigue protocols [deg] (the card's timing angle)."""

SAMPLE_S = DEFAULT_PERIOD_S
"""Output grid of the protocols and the fitness update interval [s] (the loop's period)."""

SOURCES = {
    "ding2003": "Ding, Wexler & Binder-Macleod 2003 (J Electromyogr Kinesiol 13:575), simulated with cocofest's "
    "ding2003_with_fatigue parameters (fesknee.model.fatigue.DING2003)",
    "bickel2004": "Bickel, Slade, VanHiel, Warren & Dudley 2004 (J Rehabil Res Dev 41:33): 180 contractions of six "
    "pulses 70 ms apart, 50 % duty (one contraction a second assumed)",
    "bickel2012": "Bickel, Gregory & Azuero 2012 (J Rehabil Res Dev 49:323): initial torque matched at 25 % MVIC, "
    "low frequency 25 +- 14 % loss vs 50 +- 13 % (frequencies assumed 12 and 50 Hz; 1 s on / 1 s off, 180 s)",
}
"""The calibration sources, as the study cites them."""


@dataclass(frozen=True)
class Target:
    """One published figure the fatigue model is set beside."""

    key: str
    label: str
    unit: str
    value: float
    low: float
    high: float
    source: str
    population: str


_C33, _I33, _B = "continuous 33 Hz", "1 s on / 1 s off 33 Hz", "180 contractions (Bickel)"
TARGETS = (
    Target("continuous_half_time_s", f"{_C33}: time to 50 % force", "s", 29.0, 25.0, 35.0, "ding2003", "able_bodied"),
    Target("continuous_120s", f"{_C33}: force at 120 s / initial", "1", 0.196, 0.15, 0.25, "ding2003", "able_bodied"),
    Target("intermittent_half_time_s", f"{_I33}: time to 50 % force", "s", 68.0, 60.0, 80.0, "ding2003", "able_bodied"),
    Target("intermittent_180s", f"{_I33}: force at 180 s / initial", "1", 0.354, 0.30, 0.42, "ding2003", "able_bodied"),
    Target("bickel_loss", f"{_B}: peak torque loss", "1", 0.44, 0.38, 0.50, "bickel2004", "able_bodied"),
    Target("bickel_loss", f"{_B}: peak torque loss", "1", 0.67, 0.60, 0.74, "bickel2004", "sci"),
    Target(
        "frequency_loss_ratio", "matched torque: loss 12 Hz / 50 Hz", "1", 0.50, 0.35, 0.65, "bickel2012", "able_bodied"
    ),
)
"""The figures of the calibration, with the band a model value must fall in."""


def _envelope(t, f, starts, width):
    """The peak force in each window [s, s + width)."""
    return np.array(
        [f[(t >= s) & (t < s + width)].max() if np.any((t >= s) & (t < s + width)) else 0.0 for s in starts]
    )


def _crossing(times, ratio, level) -> float:
    below = np.flatnonzero(ratio < level)
    return float(times[below[0]]) if len(below) else math.inf


@lru_cache(maxsize=1)
def ding_reference() -> dict:
    """Ding 2003's curves and values under the two 33 Hz protocols (a few seconds, cached)."""
    out = {}
    t, f, _ = ding2003_force(np.arange(0.0, 130.0, 1 / 33.0), 130.0, DING2003, sample=SAMPLE_S)
    starts = np.arange(0.0, 129.0, 1.0)
    env = _envelope(t, f, starts, 1.0)
    ratio = env / env[:5].max()
    out["continuous_33Hz"] = {
        "time": starts,
        "ratio": ratio,
        "half_time_s": _crossing(starts, ratio, 0.5),
        "at_120_s": float(ratio[120]),
    }
    pulses = np.concatenate([np.arange(2.0 * k, 2.0 * k + 1.0 - 1e-9, 1 / 33.0) for k in range(90)])
    t, f, _ = ding2003_force(pulses, 180.0, DING2003, sample=SAMPLE_S)
    starts = np.arange(0.0, 180.0, 2.0)
    ratio = _envelope(t, f, starts, 1.2)
    ratio = ratio / ratio[0]
    out["intermittent_33Hz"] = {
        "time": starts,
        "ratio": ratio,
        "half_time_s": _crossing(starts, ratio, 0.5),
        "at_180_s": float(ratio[-1]),
    }
    return out


def _max_stim(subject: Subject, frequency: float, alpha: float | None = None) -> Stim:
    """Full recruitment (the quadriceps' current limit at 500 us), or the current recruiting ``alpha`` at 500 us."""
    from ..model.stimulation import current_for

    q = subject.quadriceps
    current = q.max_current if alpha is None else min(q.max_current, current_for(alpha, 500.0, q))
    return Stim(float(current), 500.0, float(frequency))


def _clamp(subject: Subject, stim: Stim, duration: float, on=None):
    return simulate_clamped(
        subject.with_fatigue(True), (stim, Stim()), duration, math.radians(CLAMP_ANGLE_DEG), sample=SAMPLE_S, on=on
    )


def protocol_values(subject: Subject) -> dict:
    """The plant under each calibration protocol: values (:data:`TARGETS`' keys) and curves.

    The subject's ``[fatigue]`` table is switched on for the protocols (30-40 s of computing).
    """
    vals, curves = {}, {}
    r = _clamp(subject, _max_stim(subject, 33.0), 130.0)
    starts = np.arange(0.0, 129.0, 1.0)
    env = _envelope(r.time, r.force[:, 0], starts, 1.0)
    ratio = env / env[:5].max()
    vals["continuous_half_time_s"] = _crossing(starts, ratio, 0.5)
    vals["continuous_120s"] = float(ratio[120])
    curves["continuous_33Hz"] = (starts, ratio, r.time, r.fitness[:, 0])
    r = _clamp(subject, _max_stim(subject, 33.0), 180.0, on=lambda t: (t % 2.0) < 1.0 - 1e-9)
    starts = np.arange(0.0, 180.0, 2.0)
    ratio = _envelope(r.time, r.force[:, 0], starts, 1.2)
    ratio = ratio / ratio[0]
    vals["intermittent_half_time_s"] = _crossing(starts, ratio, 0.5)
    vals["intermittent_180s"] = float(ratio[-1])
    curves["intermittent_33Hz"] = (starts, ratio, r.time, r.fitness[:, 0])
    r = _clamp(subject, _max_stim(subject, 1.0 / 0.07), 180.0, on=lambda t: (t % 1.0) < 0.42 - 1e-9)
    starts = np.arange(0.0, 180.0, 1.0)
    peaks = _envelope(r.time, r.force[:, 0], starts, 1.0)
    vals["bickel_loss"] = float(1.0 - peaks[-1] / peaks[0])
    curves["bickel"] = (starts, peaks / peaks[0], r.time, r.fitness[:, 0])
    q = subject.quadriceps
    losses = {}
    for f in (12.0, 50.0):
        alpha = 0.25 * force_frequency_gain(q, 100.0) / force_frequency_gain(q, f)
        r = _clamp(subject, _max_stim(subject, f, alpha), 180.0, on=lambda t: (t % 2.0) < 1.0 - 1e-9)
        starts = np.arange(0.0, 180.0, 2.0)
        peaks = _envelope(r.time, r.force[:, 0], starts, 1.2)
        losses[f] = float(1.0 - peaks[-1] / peaks[0])
        curves[f"matched_{f:g}Hz"] = (starts, peaks / peaks[0], r.time, r.fitness[:, 0])
    vals["frequency_loss_ratio"] = losses[12.0] / losses[50.0]
    vals["loss_12Hz"], vals["loss_50Hz"] = losses[12.0], losses[50.0]
    return {"values": vals, "curves": curves}


def _population(subject: Subject) -> str:
    return "sci" if "paraplegic" in subject.name else "able_bodied"


def calibration_rows(subject: Subject, measured: dict | None = None, population: str | None = None) -> list[dict]:
    """One row per published figure of the subject's population: the model's value beside the source's.

    The Ding 2003 values are those of its model simulated here (:func:`ding_reference`), which match the
    figures quoted in the literature (50 % at 29 s, 20 % at 120 s; 50 % at 68 s, 35 % at 180 s).
    """
    measured = measured if measured is not None else protocol_values(subject)
    pop = population or _population(subject)
    ding = ding_reference()
    ding_values = {
        "continuous_half_time_s": ding["continuous_33Hz"]["half_time_s"],
        "continuous_120s": ding["continuous_33Hz"]["at_120_s"],
        "intermittent_half_time_s": ding["intermittent_33Hz"]["half_time_s"],
        "intermittent_180s": ding["intermittent_33Hz"]["at_180_s"],
    }
    rows = []
    for tg in TARGETS:
        if tg.population != pop:
            continue
        v = float(measured["values"][tg.key])
        rows.append(
            {
                "subject": subject.name,
                "property": tg.label,
                "unit": tg.unit,
                "model": v,
                "source_value": ding_values.get(tg.key, tg.value),
                "band_low": tg.low,
                "band_high": tg.high,
                "verdict": "in" if math.isfinite(v) and tg.low <= v <= tg.high else "OUT",
                "source": SOURCES[tg.source],
            }
        )
    return rows


def calibration_figures(subjects: dict[str, dict]) -> dict:
    """{name: Figure}: each protocol's force (peak per contraction / initial) on the model, beside its source.

    ``subjects`` maps a subject's name to its :func:`protocol_values`.
    """
    from matplotlib.figure import Figure

    ding = ding_reference()
    figs = {}
    fig = Figure(figsize=(10, 3.6))
    axes = fig.subplots(1, 2)
    for ax, key, title in (
        (axes[0], "continuous_33Hz", "continuous 33 Hz, full recruitment"),
        (axes[1], "intermittent_33Hz", "1 s on / 1 s off, 33 Hz"),
    ):
        ax.plot(ding[key]["time"], ding[key]["ratio"], "k--", lw=1.5, label="Ding 2003 (its model)")
        for name, m in subjects.items():
            t, ratio, tt, mu = m["curves"][key]
            ax.plot(t, ratio, lw=1.2, label=f"{name}: force")
            ax.plot(tt, mu, lw=0.8, ls=":", label=f"{name}: fitness mu")
        ax.axhline(0.5, color="0.7", lw=0.6)
        ax.set(xlabel="time [s]", ylabel="peak force / initial", title=title, ylim=(0, 1.05))
        ax.legend(fontsize=7)
    fig.tight_layout()
    figs["fatigue_vs_ding2003"] = fig

    fig = Figure(figsize=(10, 3.6))
    ax1, ax2 = fig.subplots(1, 2)
    for name, m in subjects.items():
        t, ratio, _, _ = m["curves"]["bickel"]
        ax1.plot(t, ratio, lw=1.2, label=f"{name}")
    for tg in TARGETS:
        if tg.key == "bickel_loss":
            ax1.axhline(1 - tg.value, ls="--", lw=1, color="k" if tg.population == "sci" else "0.5")
            ax1.text(
                2, 1 - tg.value + 0.01, f"Bickel 2004 {tg.population.replace('_', '-')}: -{tg.value:.0%}", fontsize=7
            )
    ax1.set(xlabel="contraction", ylabel="peak torque / first", title="180 contractions (Bickel 2004)", ylim=(0, 1.05))
    ax1.legend(fontsize=7)
    for name, m in subjects.items():
        for f, ls in ((12.0, "-"), (50.0, "--")):
            t, ratio, _, _ = m["curves"][f"matched_{f:g}Hz"]
            ax2.plot(t, ratio, ls=ls, lw=1.2, label=f"{name}: {f:g} Hz")
    ax2.axhline(0.75, color="0.5", lw=0.8, ls=":")
    ax2.axhline(0.50, color="0.5", lw=0.8, ls=":")
    ax2.text(2, 0.76, "Bickel 2012 low Hz: -25 %", fontsize=7)
    ax2.text(2, 0.51, "Bickel 2012 high Hz: -50 %", fontsize=7)
    ax2.set(xlabel="time [s]", ylabel="peak torque / first", title="matched initial torque (25 %)", ylim=(0, 1.05))
    ax2.legend(fontsize=7)
    fig.tight_layout()
    figs["fatigue_vs_bickel"] = fig
    return figs


def calibrate_fatigue(subject: Subject, population: str = "able_bodied", start=(0.2, 30.0, 100.0, 0.5)) -> dict:
    """The least-squares fit of (min_fitness, fatigue_time, recovery_time, frequency_weight) to
    :data:`TARGETS` of ``population`` on the fitness model alone (:func:`~fesknee.model.fatigue.fitness_curve`,
    the plant's own update, at the protocols' activations), as it gave the ``healthy`` values; the SCI
    subjects keep min_fitness and frequency_weight and fit fatigue_time to Bickel's chronic SCI loss
    with recovery_time 300 s (:func:`scipy.optimize.brentq`). About 20 s.
    """
    from scipy.optimize import brentq, least_squares

    q = subject.quadriceps
    base = subject.fatigue if subject.fatigue is not None else load_subject("healthy").fatigue
    if base is None:
        raise ValueError("calibrate_fatigue: the shipped 'healthy' subject has lost its [fatigue] table")

    def values(x) -> dict:
        fat = base.model_copy(
            update=dict(min_fitness=x[0], fatigue_time=x[1], recovery_time=x[2], frequency_weight=x[3])
        )
        out = {}
        t, mu = fitness_curve(lambda t: True, 130.0, 1.0, 33.0, q, fat)
        out["continuous_half_time_s"] = _crossing(t, mu, 0.5)
        out["continuous_120s"] = float(mu[12000])
        t, mu = fitness_curve(lambda t: (t % 2.0) < 1.0 - 1e-9, 185.0, 1.0, 33.0, q, fat)
        out["intermittent_half_time_s"] = _crossing(t, mu, 0.5)
        t, mu = fitness_curve(lambda t: (t % 1.0) < 0.42 - 1e-9, 180.0, 1.0, 1 / 0.07, q, fat)
        out["bickel_loss"] = 1.0 - float(mu[17900])
        a = 0.25 * force_frequency_gain(q, 100.0)
        loss = {}
        for f in (12.0, 50.0):
            _, mu = fitness_curve(lambda t: (t % 2.0) < 1.0 - 1e-9, 180.0, a / force_frequency_gain(q, f), f, q, fat)
            loss[f] = 1.0 - float(mu[-1])
        out["frequency_loss_ratio"] = loss[12.0] / loss[50.0]
        return out

    if population == "sci":
        x0 = (base.min_fitness, None, 300.0, base.frequency_weight)
        loss = next(tg.value for tg in TARGETS if tg.key == "bickel_loss" and tg.population == "sci")
        tf = brentq(lambda tf: values((x0[0], tf, x0[2], x0[3]))["bickel_loss"] - loss, 3.0, 60.0, xtol=0.05)
        x = (x0[0], tf, x0[2], x0[3])
    else:
        targets = [tg for tg in TARGETS if tg.population == population and tg.key != "intermittent_180s"]

        def residuals(x):
            v = values(x)
            return [(v[tg.key] - tg.value) / (tg.high - tg.low) if math.isfinite(v[tg.key]) else 10.0 for tg in targets]

        x = least_squares(residuals, start, bounds=([0.01, 5, 5, 0], [0.6, 200, 1000, 1]), diff_step=1e-3).x
    names = ("min_fitness", "fatigue_time", "recovery_time", "frequency_weight")
    return {"parameters": dict(zip(names, map(float, x), strict=True)), "values": values(x)}


# ---------------------------------------------------------------- control under fatigue

HOLD_CONTROLLERS = ("pp", "pid", "hosm", "mpc", "fatigue-mpc")
"""The controllers compared on ``hold-45-fatigue``."""


def hold_study(
    subject: str | Subject = "paraplegic1",
    controllers=HOLD_CONTROLLERS,
    duration: float | None = None,
    target_deg: float | None = None,
):
    """(rows, outputs): ``hold-45-fatigue`` with each controller on ``subject`` (plant = model), one row each:
    time to failure, charge, fitness at the end and the tracking before failure. ``duration`` [s] and
    ``target_deg`` [deg] override the scenario's (an extended hold, another angle)."""
    from .closed_loop import run_closed_loop
    from .scenarios import load_scenario

    subject = load_subject(subject) if isinstance(subject, str) else subject
    sc = load_scenario("hold-45-fatigue")
    if target_deg is not None:
        sc = sc.model_copy(update={"reference_default_deg": float(target_deg), "name": f"hold-{target_deg:g}-fatigue"})
    rows, outputs = [], {}
    for name in controllers:
        out = run_closed_loop(sc, subject, controller=name, duration=duration)
        m = out.metrics
        res = out.result
        if res.fitness is None:  # the scenario sets fatigue = true: its plant always fatigues
            raise ValueError(f"scenario '{sc.name}' on '{subject.name}' has no fitness state: no [fatigue] table")
        ttf = m["time_to_failure_s"]
        end = len(res.time) if ttf is None else int(np.searchsorted(res.time, ttf))
        settle = int(np.searchsorted(res.time, 5.0))
        err = np.abs(res.theta_deg - np.degrees(res.theta_ref))[settle:end]
        f = res.stim[:, 0, 2]
        rows.append(
            {
                "controller": name,
                "subject": subject.name,
                "time_to_failure_s": ttf,
                "held_s": float(res.time[-1]) if ttf is None else ttf,
                "charge_uC": m["charge_uC"],
                "fitness_end_q": m["fitness_end"]["quadriceps"],
                "mean_abs_error_before_failure_deg": float(err.mean()) if len(err) else math.nan,
                "alpha_end_q": float(res.alpha[-1, 0]),
                "mean_frequency_Hz": float(f[f > 0].mean()) if np.any(f > 0) else 0.0,
                "time_to_fitness_0.2_s": _first_time(res.time, res.fitness[:, 0] < 0.2),
            }
        )
        outputs[name] = out
    return rows, outputs


def _first_time(t, mask) -> float | None:
    i = np.flatnonzero(mask)
    return float(t[i[0]]) if len(i) else None


def hold_figures(outputs: dict, title: str = "hold-45-fatigue") -> dict:
    """{name: Figure}: angle, quadriceps fitness (true and, for the fatigue-aware MPC, estimated) and
    stimulation frequency over time, one line per controller."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 7))
    ax1, ax2, ax3 = fig.subplots(3, 1, sharex=True)
    for i, (name, out) in enumerate(outputs.items()):
        r = out.result
        c = f"C{i}"
        ax1.plot(r.time, r.theta_deg, color=c, lw=1, label=name)
        ax2.plot(r.time, r.fitness[:, 0], color=c, lw=1.2, label=name)
        if out.run is not None and "fitness_estimate" in out.run.info:
            ax2.plot(r.time, out.run.info["fitness_estimate"], color=c, lw=0.8, ls="--", label=f"{name} (estimate)")
        ax3.plot(r.time, r.stim[:, 0, 2], color=c, lw=1, label=name)
        ttf = out.metrics.get("time_to_failure_s")
        if ttf is not None:
            for ax in (ax1, ax2):
                ax.axvline(ttf, color=c, lw=0.6, ls=":")
    first = next(iter(outputs.values())).result
    ax1.plot(first.time, np.degrees(first.theta_ref), "k--", lw=0.8, label="θ_d")
    ax1.fill_between(first.time, np.degrees(first.theta_ref) - 5, np.degrees(first.theta_ref) + 5, color="0.9")
    ax1.set(ylabel="knee flexion [deg] (0 = extended)", title=title)
    ax1.invert_yaxis()
    ax2.set(ylabel="quadriceps fitness μ", ylim=(0, 1.05))
    ax3.set(ylabel="stimulation frequency [Hz]", xlabel="time [s]")
    for ax in (ax1, ax2, ax3):
        ax.legend(fontsize=7, ncol=3)
    fig.tight_layout()
    return {"hold_45_fatigue": fig}


def ilc_study(subject: str | Subject = "paraplegic1") -> tuple[list[dict], dict]:
    """(rows, curves): ``repeated-extension`` with ILC without and with fatigue, and PID with fatigue: the
    RMSE of each trial [deg] (one row per trial) and {case: RMSE list}."""
    from .closed_loop import run_closed_loop
    from .scenarios import load_scenario

    subject = load_subject(subject) if isinstance(subject, str) else subject
    sc = load_scenario("repeated-extension")
    cases = {
        "ilc, no fatigue": (sc.model_copy(update={"fatigue": False}), "ilc"),
        "ilc, fatigue": (sc, "ilc"),
        "pid, fatigue": (sc, "pid"),
    }
    curves, fitness = {}, {}
    for case, (scenario, name) in cases.items():
        out = run_closed_loop(scenario, subject, controller=name)
        curves[case] = out.metrics["trial_rmse_deg"]
        fe = out.metrics["fitness_end"]
        fitness[case] = fe["quadriceps"] if fe else None
    n = max(len(v) for v in curves.values())
    rows = [{"trial": k + 1, **{case: (v[k] if k < len(v) else None) for case, v in curves.items()}} for k in range(n)]
    return rows, {"rmse": curves, "fitness_end": fitness}


def ilc_figure(curves: dict, title: str = "repeated-extension") -> dict:
    """{name: Figure}: the RMSE of each trial, per case, with half of trial 1's."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.5, 3.8))
    ax = fig.subplots()
    for case, v in curves["rmse"].items():
        ax.plot(np.arange(1, len(v) + 1), v, "o-", ms=3, label=case)
    first = curves["rmse"].get("ilc, no fatigue")
    if first:
        ax.axhline(0.5 * first[0], color="0.6", ls=":", lw=1, label="half of trial 1 (no fatigue)")
    ax.set(xlabel="trial", ylabel="RMSE per trial [deg]", title=f"ILC learning curve — {title}", yscale="log")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return {"ilc_learning": fig}


def _decimated(out, step_s: float) -> dict:
    """The run's signals every ``step_s`` s (figure-ready, a few thousand points)."""
    r = out.result
    k = max(1, round(step_s / float(np.median(np.diff(r.time)))))
    sig = {
        "time_s": r.time[::k],
        "theta_deg": r.theta_deg[::k],
        "theta_ref_deg": np.degrees(r.theta_ref)[::k],
        "fitness_q": r.fitness[::k, 0],
        "frequency_Hz": r.stim[::k, 0, 2],
        "alpha_q": r.alpha[::k, 0],
    }
    if out.run is not None and "fitness_estimate" in out.run.info:
        sig["fitness_estimate_q"] = np.asarray(out.run.info["fitness_estimate"], float)[::k]
    return sig


def fatigue_section_data(
    subject: str | Subject = "paraplegic1",
    calibration_subjects=("healthy",),
    step_s: float = 0.1,
    hard_hold_deg: float | None = None,
    hard_hold_s: float = 300.0,
) -> dict:
    """The report's fatigue section as plain arrays and table rows (numpy and Python types, no figures).

    Runs the calibration protocols on ``calibration_subjects`` and ``subject``, ``hold-45-fatigue`` with
    :data:`HOLD_CONTROLLERS` and ``repeated-extension`` (ILC with and without fatigue, PID) on ``subject``:
    about 1 min of CPU (6 min of wall time on the shared 2-core machine at load 10).

    Returns
    -------
    dict
        ``subject``; ``calibration``: {``rows``: :func:`calibration_rows` of each subject, ``curves``:
        {protocol: {``time_s``, ``reference`` (the source's curve or None), ``<subject>``: {``time_s``,
        ``force_ratio``}}}}; ``hold``: {``rows``: :func:`hold_study`'s (time to failure, charge, fitness at
        the end per controller), ``signals``: {controller: {``time_s``, ``theta_deg``, ``theta_ref_deg``,
        ``fitness_q``, ``frequency_Hz``, ``alpha_q`` [, ``fitness_estimate_q``]} every ``step_s`` s},
        ``band_deg``: 5.0}; ``ilc``: {``rows`` (one per trial), ``trial``, ``rmse_deg``: {case: array},
        ``half_of_first_deg``, ``first_under_half``: {case: trial or None}, ``fitness_end``: {case: mu}};
        with ``hard_hold_deg``, ``hard_hold``: the same as ``hold`` for a hold at that angle lasting
        ``hard_hold_s`` s (30 deg: beyond the force the fatigued muscle has at its floor); ``runtime_s``.

    Examples
    --------
    >>> d = fatigue_section_data()  # doctest: +SKIP
    >>> [r["controller"] for r in d["hold"]["rows"]]  # doctest: +SKIP
    ['pp', 'pid', 'hosm', 'mpc', 'fatigue-mpc']
    """
    import time as _time

    from ..simulation.metrics import FAILURE_BAND_DEG

    t0 = _time.perf_counter()
    subject = load_subject(subject) if isinstance(subject, str) else subject
    subjects = [load_subject(n) if isinstance(n, str) else n for n in calibration_subjects]
    if subject.name not in [s.name for s in subjects]:
        subjects.append(subject)
    measured = {s.name: protocol_values(s) for s in subjects}
    ding = ding_reference()
    curves: dict = {}
    for key in ("continuous_33Hz", "intermittent_33Hz", "bickel", "matched_12Hz", "matched_50Hz"):
        entry: dict = {"reference": None}
        if key in ding:
            entry["reference"] = {
                "time_s": np.asarray(ding[key]["time"]),
                "force_ratio": np.asarray(ding[key]["ratio"]),
            }
        for name, m in measured.items():
            t, ratio, tt, mu = m["curves"][key]
            entry[name] = {
                "time_s": np.asarray(t),
                "force_ratio": np.asarray(ratio),
                "fitness_time_s": tt[::10],
                "fitness_q": mu[::10],
            }
        curves[key] = entry
    calib = [row for s in subjects for row in calibration_rows(s, measured[s.name])]
    hold_rows, outputs = hold_study(subject)
    extra = {}
    if hard_hold_deg is not None:
        rows, outs = hold_study(subject, duration=hard_hold_s, target_deg=hard_hold_deg)
        extra["hard_hold"] = {
            "rows": rows,
            "signals": {name: _decimated(out, step_s) for name, out in outs.items()},
            "band_deg": float(FAILURE_BAND_DEG),
        }
    ilc_rows, ilc = ilc_study(subject)
    rmse = {case: np.asarray(v, float) for case, v in ilc["rmse"].items()}
    half = {case: 0.5 * float(v[0]) for case, v in rmse.items() if len(v)}
    under = {}
    for case, v in rmse.items():
        idx = np.flatnonzero(v < half[case]) if len(v) else np.zeros(0, dtype=np.intp)
        under[case] = int(idx[0]) + 1 if len(idx) else None
    return {
        "subject": subject.name,
        "calibration": {"rows": calib, "curves": curves},
        "hold": {
            "rows": hold_rows,
            "signals": {name: _decimated(out, step_s) for name, out in outputs.items()},
            "band_deg": float(FAILURE_BAND_DEG),
        },
        "ilc": {
            "rows": ilc_rows,
            "trial": np.arange(1, max(len(v) for v in rmse.values()) + 1),
            "rmse_deg": rmse,
            "half_of_first_deg": half,
            "first_under_half": under,
            "fitness_end": ilc["fitness_end"],
        },
        **extra,
        "runtime_s": _time.perf_counter() - t0,
    }


def fatigue_report(subjects=("healthy", "paraplegic1"), hold_subject: str = "paraplegic1") -> dict:
    """Everything the report's fatigue section shows: ``{"figures": {...}, "tables": {...}}`` (a few minutes)."""
    measured = {n: protocol_values(load_subject(n)) for n in subjects}
    calib = [row for n in subjects for row in calibration_rows(load_subject(n), measured[n])]
    hold_rows, outputs = hold_study(hold_subject)
    ilc_rows, curves = ilc_study(hold_subject)
    figures = {**calibration_figures(measured), **hold_figures(outputs, f"hold-45-fatigue — {hold_subject}")}
    figures.update(ilc_figure(curves, f"repeated-extension — {hold_subject}"))
    return {"figures": figures, "tables": {"calibration": calib, "time_to_failure": hold_rows, "ilc": ilc_rows}}


def _markdown(rows: list[dict]) -> str:
    if not rows:
        return ""
    cols = list(rows[0])

    def fmt(v):
        if v is None:
            return "null"
        return f"{v:.4g}" if isinstance(v, float) else str(v)

    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(fmt(r.get(c)) for c in cols) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def write_fatigue_study(out) -> list:
    """Run :func:`fatigue_report` and write its tables (CSV and ``fatigue.md``) and figures (PNG) into the
    folder ``out`` (checked first, written all or nothing). Returns the paths."""
    import pandas as pd

    from ..files import check_output_dir, write_output_dir

    out = check_output_dir(out)
    report = fatigue_report()

    def write(tmp) -> None:
        md = []
        for name, rows in report["tables"].items():
            pd.DataFrame(rows).to_csv(tmp / f"{name}.csv", index=False)
            md.append(f"## {name}\n\n" + _markdown(rows))
        (tmp / "fatigue.md").write_text("\n".join(md))
        for name, fig in report["figures"].items():
            fig.savefig(tmp / f"{name}.png", dpi=110)

    return write_output_dir(out, write, command="fatigue-study")


if __name__ == "__main__":  # python -m fesknee.studies.fatigue OUT
    import sys

    if len(sys.argv) != 2:
        print("usage: python -m fesknee.studies.fatigue OUT_FOLDER", file=sys.stderr)
        raise SystemExit(2)
    for p in write_fatigue_study(sys.argv[1]):
        print(p)
