"""The physiology card: what a dynamometer lab measures, measured on the full model.

Every property comes from a simulation of the full model (Eq. 6-10) with the knee held by a
dynamometer (:func:`~fesknee.simulation.plant.simulate_clamped`: isometric clamp, or an imposed
isokinetic extension), under single pulses and trains (:data:`PROTOCOL`): twitch time to peak and
half-relaxation, tetanic rise and relaxation, the force-frequency curve (5-100 Hz), each muscle
group's maximal isometric torque against angle (0-130 deg), the quadriceps torque-velocity curve
(0-300 deg/s), H:Q and the recruitment curve (current and pulse width). Each is set beside its
literature band (``data/physiology_bands.toml``, with sources).

:func:`physiology_card` gives the ``physiology.json`` dictionary (the keys of :data:`CARD_KEYS`);
:func:`measure` everything, :func:`card_rows` the table, :func:`card_figures` the figures,
:func:`physiology_report` both (for ``fesknee reproduce``'s report); :func:`write_card` the files.

Examples
--------
>>> from fesknee.model.params import load_subject
>>> card = physiology_card(load_subject("healthy"))
>>> sorted(card)[:3]
['force_frequency', 'hq_ratio', 'max_torque_h_Nm']
>>> 60 <= card["twitch_time_to_peak_ms"] <= 100
True
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from ..control.base import DEFAULT_PERIOD_S
from ..model.params import ParameterError, Subject, validation_message
from ..model.stimulation import Stim
from ..simulation.plant import simulate_clamped

__all__ = [
    "Protocol",
    "PROTOCOL",
    "CARD_KEYS",
    "Bands",
    "load_bands",
    "Measurement",
    "measure",
    "physiology_card",
    "CardRow",
    "card_rows",
    "format_rows",
    "card_figures",
    "physiology_report",
    "write_card",
    "run_physiology",
    "TIMING_FIELDS",
    "calibrate_timing",
]

CARD_KEYS = (
    "twitch_time_to_peak_ms",
    "twitch_half_relaxation_ms",
    "tetanic_rise_ms",
    "force_frequency",
    "torque_angle_q",
    "torque_angle_h",
    "peak_torque_angle_q_deg",
    "torque_velocity_q",
    "hq_ratio",
    "max_torque_q_Nm",
    "max_torque_h_Nm",
)
"""The keys of ``physiology.json``."""


@dataclass(frozen=True)
class Protocol:
    """How the card stimulates and measures (all at the dynamometer, knee clamped unless moving).

    Maximal stimulation is each muscle's ``max_current`` at ``max_pulse_width_us`` (RehaStim2's
    500 us). Plateaus are means over a whole number of stimulation periods.
    """

    timing_angle_deg: float = 60.0
    """knee angle of the twitch, tetanus, force-frequency and recruitment tests [deg]"""
    max_pulse_width_us: float = 500.0
    """pulse width of maximal stimulation [us]"""
    torque_frequency_hz: float = 50.0
    """frequency of the torque-angle and torque-velocity tests [Hz]"""
    tetanus_frequency_hz: float = 40.0
    """frequency of the tetanic rise and relaxation [Hz]"""
    tetanus_s: float = 1.0
    """length of the tetanus [s]"""
    frequencies_hz: tuple[float, ...] = (5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 40.0, 50.0, 60.0, 80.0, 100.0)
    """force-frequency: train frequencies; the force is relative to the last one's [Hz]"""
    train_s: float = 2.0
    """force-frequency: train length; the mean force of its second half counts [s]"""
    angles_deg: tuple[float, ...] = tuple(float(a) for a in range(0, 135, 5))
    """torque-angle: isometric test angles [deg]"""
    hold_s: float = 0.8
    """torque-angle: train length; the mean of its last 0.2 s counts [s]"""
    velocities_deg_s: tuple[float, ...] = (
        0.0,
        30.0,
        60.0,
        90.0,
        120.0,
        150.0,
        172.0,
        180.0,
        210.0,
        240.0,
        270.0,
        300.0,
    )
    """torque-velocity: extension speeds [deg/s]"""
    preactivation_s: float = 0.5
    """torque-velocity: isometric build-up before the motion starts [s]"""
    approach_s: float = 0.25
    """torque-velocity: motion before the measured angle is crossed [s]"""
    recruitment_currents_mA: tuple[float, ...] = tuple(float(i) for i in range(0, 131, 5))
    """recruitment curve against current (at ``recruitment_pulse_width_us``) [mA]"""
    recruitment_pulse_width_us: float = 300.0
    """pulse width of the current sweep [us]"""
    recruitment_pulse_widths_us: tuple[float, ...] = tuple(float(w) for w in range(0, 501, 25))
    """recruitment curve against pulse width (at ``recruitment_current_mA``) [us]"""
    recruitment_current_mA: float = 60.0
    """current of the pulse-width sweep [mA]"""
    recruitment_frequency_hz: float = 40.0
    """frequency of the recruitment tests [Hz]"""
    fatigue_frequency_hz: float = 33.0
    """fatigue curve (subjects with a ``[fatigue]`` table): frequency of the continuous maximal train [Hz]"""
    fatigue_s: float = 130.0
    """fatigue curve: length of the train [s]"""


PROTOCOL = Protocol()


# ---------------------------------------------------------------- bands


class _Band(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")
    label: str
    unit: str
    able_bodied: tuple[float, float]
    sci: tuple[float, float]
    source: str = Field(min_length=1)
    note: str = ""

    @model_validator(mode="after")
    def _ordered(self) -> _Band:
        for name in ("able_bodied", "sci"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(f"{name} must be a finite [low, high] with low < high, got {[lo, hi]}")
        return self


class Bands(BaseModel):
    """The literature bands of ``data/physiology_bands.toml``: per property, per population."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    populations: dict[str, Literal["able_bodied", "sci"]]
    bands: dict[str, _Band]

    def population_of(self, subject: Subject) -> str:
        """The population whose bands apply to ``subject`` (by its name; able_bodied if unknown)."""
        return self.populations.get(subject.name, "able_bodied")


def load_bands(path: str | Path | None = None) -> Bands:
    """The bands file (the shipped one by default), validated; a bad file raises :class:`ParameterError`."""
    src = Path(path) if path is not None else resources.files("fesknee") / "data" / "physiology_bands.toml"
    try:
        data = tomllib.loads(src.read_text())
        return Bands.model_validate(data)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ParameterError(f"{src}: not valid TOML: {exc}") from None
    except ValidationError as exc:
        raise ParameterError(validation_message(str(src), Bands, exc)) from None


# ---------------------------------------------------------------- measurement


@dataclass(frozen=True)
class Measurement:
    """Everything the card measured on one subject (curves for the figures, values for the table)."""

    subject: str
    card: dict
    extra: dict
    curves: dict = field(repr=False)


def _max_stim(muscle, frequency: float, protocol: Protocol) -> Stim:
    return Stim(float(muscle.max_current), protocol.max_pulse_width_us, float(frequency))


def _pair(channel: int, stim: Stim) -> tuple[Stim, Stim]:
    return (stim, Stim()) if channel == 0 else (Stim(), stim)


def _plateau(r, channel: int, start: float, end: float, what: str = "torque") -> float:
    y = getattr(r, what)[:, channel]
    sel = (r.time > start + 1e-9) & (r.time <= end + 1e-9)
    return float(np.mean(y[sel]))


def _crossing(t: np.ndarray, y: np.ndarray, level: float, rising: bool = True) -> float:
    """First time ``y`` crosses ``level`` (linear interpolation); NaN if never."""
    hit = y >= level if rising else y <= level
    if not np.any(hit):
        return math.nan
    i = int(np.argmax(hit))
    if i == 0:
        return float(t[0])
    y0, y1 = y[i - 1], y[i]
    return float(t[i - 1] + (level - y0) / (y1 - y0) * (t[i] - t[i - 1]))


def _peak(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """(x, y) of the maximum, refined by the parabola through the best sample and its neighbours."""
    i = int(np.argmax(y))
    if 0 < i < len(y) - 1:
        y0, y1, y2 = y[i - 1], y[i], y[i + 1]
        den = y0 - 2 * y1 + y2
        if den < 0:
            d = 0.5 * (y0 - y2) / den
            return float(x[i] + d * (x[i + 1] - x[i])), float(y1 - 0.25 * (y0 - y2) * d)
    return float(x[i]), float(y[i])


def _twitch(
    subject: Subject, protocol: Protocol
) -> tuple[tuple[dict[str, float], dict[str, tuple[np.ndarray, np.ndarray]]], float]:
    """((the twitch's values, its curve), its peak force [N])."""
    q = subject.quadriceps
    th = np.radians(protocol.timing_angle_deg)
    r = simulate_clamped(subject, (_max_stim(q, 1.0, protocol), Stim()), 0.6, th, stim_end=0.5e-3, sample=0.5e-3)
    f = r.force[:, 0]
    t_pk, f_pk = _peak(r.time, f)
    after = r.time >= t_pk
    t_half = _crossing(r.time[after], f[after], 0.5 * f_pk, rising=False)
    return (
        {"twitch_time_to_peak_ms": 1e3 * t_pk, "twitch_half_relaxation_ms": 1e3 * (t_half - t_pk)},
        {"twitch": (r.time, f)},
    ), f_pk


def _tetanus(subject: Subject, protocol: Protocol) -> tuple[dict, dict]:
    q = subject.quadriceps
    f_hz, T = protocol.tetanus_frequency_hz, protocol.tetanus_s
    th = np.radians(protocol.timing_angle_deg)
    r = simulate_clamped(subject, (_max_stim(q, f_hz, protocol), Stim()), T + 0.6, th, stim_end=T)
    f = r.force[:, 0]
    period = 1.0 / f_hz
    plateau = _plateau(r, 0, T - 0.25, T, "force")
    k = int(round(period / (r.time[1] - r.time[0])))
    mean = np.convolve(f, np.ones(k) / k, mode="valid")  # one-period moving mean, ending at each sample
    tm = r.time[k - 1 :]
    rise = _crossing(tm, mean, 0.9 * plateau) - _crossing(tm, mean, 0.1 * plateau)
    last_pulse = period * math.ceil(T / period - 1e-9) - period
    after = r.time >= last_pulse
    relax = _crossing(r.time[after], f[after], 0.5 * plateau, rising=False) - last_pulse
    return {"tetanic_rise_ms": 1e3 * rise, "tetanic_half_relaxation_ms": 1e3 * relax}, {
        "tetanus": (r.time, f),
        "tetanus_plateau_N": plateau,
    }


def _force_frequency(subject: Subject, protocol: Protocol) -> tuple[dict, dict]:
    q = subject.quadriceps
    th = np.radians(protocol.timing_angle_deg)
    T = protocol.train_s
    means, traces = {}, {}
    for f_hz in protocol.frequencies_hz:
        r = simulate_clamped(subject, (_max_stim(q, f_hz, protocol), Stim()), T, th)
        means[f_hz] = _plateau(r, 0, T / 2, T, "force")
        traces[f_hz] = (r.time, r.force[:, 0])
    ref = means[protocol.frequencies_hz[-1]]
    return {_key(f): m / ref for f, m in means.items()}, {"trains": traces}


def _key(x: float) -> str:
    return f"{x:g}"


def _torque_angle(subject: Subject, protocol: Protocol) -> dict:
    out = {}
    for c, m in enumerate((subject.quadriceps, subject.hamstrings)):
        stim = _max_stim(m, protocol.torque_frequency_hz, protocol)
        T = protocol.hold_s
        out[c] = np.array(
            [
                _plateau(simulate_clamped(subject, _pair(c, stim), T, np.radians(a)), c, T - 0.2, T)
                for a in protocol.angles_deg
            ]
        )
    return out


def _torque_velocity(subject: Subject, protocol: Protocol, angle_deg: float) -> dict:
    q = subject.quadriceps
    f_hz = protocol.torque_frequency_hz
    stim = (_max_stim(q, f_hz, protocol), Stim())
    pre, app = protocol.preactivation_s, protocol.approach_s
    out, traces = {}, {}
    iso = _plateau(simulate_clamped(subject, stim, pre + app, np.radians(angle_deg)), 0, pre + app - 0.2, pre + app)
    for v in protocol.velocities_deg_s:
        if v == 0:
            out[v] = 1.0
            continue
        start = angle_deg + v * app
        r = simulate_clamped(subject, stim, pre + app + 0.05, np.radians(start), omega=-np.radians(v), move_start=pre)
        t_cross = pre + app
        sel = np.abs(r.time - t_cross) <= 0.5 / f_hz + 1e-9  # one stimulation period centred on the angle
        out[v] = float(np.mean(r.torque[sel, 0])) / iso
        traces[v] = (np.degrees(r.theta), r.torque[:, 0])
    return {"ratio": out, "isometric_Nm": iso, "traces": traces}


def _recruitment(subject: Subject, protocol: Protocol) -> dict:
    """Fused isometric torque against current and against pulse width, relative to saturation."""
    th = np.radians(protocol.timing_angle_deg)
    f_hz, T = protocol.recruitment_frequency_hz, 0.6

    def plateau(i_mA: float, pw_us: float) -> float:
        if not (i_mA > 0 and pw_us > 0):
            return 0.0
        r = simulate_clamped(subject, (Stim(i_mA, pw_us, f_hz), Stim()), T, th)
        return _plateau(r, 0, T - 0.2, T)

    full = plateau(1e4, protocol.max_pulse_width_us)  # far past saturation: every fibre
    by_i = np.array([plateau(i, protocol.recruitment_pulse_width_us) for i in protocol.recruitment_currents_mA]) / full
    by_pw = np.array([plateau(protocol.recruitment_current_mA, w) for w in protocol.recruitment_pulse_widths_us]) / full
    cur = np.asarray(protocol.recruitment_currents_mA)
    return {
        "by_current": (cur, by_i),
        "by_pulse_width": (np.asarray(protocol.recruitment_pulse_widths_us), by_pw),
        "recruitment_threshold_mA": _crossing(cur, by_i, 0.01),
        "recruitment_half_mA": _crossing(cur, by_i, 0.5),
        "recruitment_saturation_mA": _crossing(cur, by_i, 0.95),
    }


def _fatigue(subject: Subject, protocol: Protocol) -> dict | None:
    """The fatigue curve: peak quadriceps force per second of a continuous maximal train, relative to the
    first seconds', with the fitness state on (``docs/fatigue.md``); None without a ``[fatigue]`` table."""
    if subject.fatigue is None:
        return None
    stim = _max_stim(subject.quadriceps, protocol.fatigue_frequency_hz, protocol)
    r = simulate_clamped(
        subject.with_fatigue(True),
        (stim, Stim()),
        protocol.fatigue_s,
        math.radians(protocol.timing_angle_deg),
        sample=DEFAULT_PERIOD_S,
    )
    starts = np.arange(0.0, math.floor(protocol.fatigue_s) - 1.0 + 1e-9, 1.0)
    if r.fitness is None:  # with_fatigue(True) on a subject with a [fatigue] table: the plant fatigues
        raise ValueError(f"subject '{subject.name}': the fatigue protocol ran without a fitness state")
    f = r.force[:, 0]
    peaks = np.array([f[(r.time >= a) & (r.time < a + 1.0)].max() for a in starts])
    ratio = peaks / peaks[: min(5, len(peaks))].max()
    below = np.flatnonzero(ratio < 0.5)
    return {
        "time": starts,
        "ratio": ratio,
        "fitness": (r.time, r.fitness[:, 0]),
        "frequency_hz": protocol.fatigue_frequency_hz,
        "half_time_s": float(starts[below[0]]) if len(below) else math.inf,
        "at_120_s": float(ratio[120]) if len(ratio) > 120 else math.nan,
    }


def measure(subject: Subject, protocol: Protocol = PROTOCOL) -> Measurement:
    """Run every test of the card on ``subject`` (a few seconds)."""
    (twitch, tw_curve), twitch_peak = _twitch(subject, protocol)
    tet, tet_curve = _tetanus(subject, protocol)
    ff, ff_curve = _force_frequency(subject, protocol)
    ta = _torque_angle(subject, protocol)
    angles = np.asarray(protocol.angles_deg)
    peak_q_deg, max_q = _peak(angles, ta[0])
    _, max_h = _peak(angles, ta[1])
    max_q, max_h = max(max_q, float(ta[0].max())), max(max_h, float(ta[1].max()))
    tv = _torque_velocity(subject, protocol, peak_q_deg)
    rec = _recruitment(subject, protocol)
    fatigue = _fatigue(subject, protocol)
    card = {
        **twitch,
        "tetanic_rise_ms": tet["tetanic_rise_ms"],
        "force_frequency": ff,
        "torque_angle_q": {_key(a): float(v) for a, v in zip(angles, ta[0], strict=True)},
        "torque_angle_h": {_key(a): float(v) for a, v in zip(angles, ta[1], strict=True)},
        "peak_torque_angle_q_deg": peak_q_deg,
        "torque_velocity_q": {_key(v): float(r) for v, r in tv["ratio"].items()},
        "hq_ratio": max_h / max_q,
        "max_torque_q_Nm": max_q,
        "max_torque_h_Nm": max_h,
    }
    extra = {
        "tetanic_half_relaxation_ms": tet["tetanic_half_relaxation_ms"],
        "torque_ratio_q_0_to_peak": float(ta[0][0]) / max_q,
        "twitch_tetanus_ratio": twitch_peak / ff_curve["trains"][protocol.frequencies_hz[-1]][1][-1]
        if protocol.frequencies_hz
        else math.nan,
        "recruitment_threshold_mA": rec["recruitment_threshold_mA"],
        "recruitment_half_mA": rec["recruitment_half_mA"],
        "recruitment_saturation_mA": rec["recruitment_saturation_mA"],
        "peak_torque_angle_h_deg": _peak(angles, ta[1])[0],
    }
    if fatigue is not None:
        extra["fatigue_half_time_s"] = fatigue["half_time_s"]
        extra["fatigue_force_120s"] = fatigue["at_120_s"]
    curves = {
        **tw_curve,
        **tet_curve,
        **ff_curve,
        "torque_angle": (angles, ta[0], ta[1]),
        "torque_velocity": tv,
        "recruitment": rec,
    }
    if fatigue is not None:
        curves["fatigue"] = fatigue
    return Measurement(subject.name, card, extra, curves)


def physiology_card(subject: Subject, protocol: Protocol = PROTOCOL) -> dict:
    """The card of ``subject`` as ``physiology.json`` holds it: exactly the keys of :data:`CARD_KEYS`."""
    card = measure(subject, protocol).card
    return {k: card[k] for k in CARD_KEYS}


# ---------------------------------------------------------------- table


@dataclass(frozen=True)
class CardRow:
    """One line of the card's table: a measured property beside its literature band."""

    key: str
    label: str
    value: float
    unit: str
    low: float
    high: float
    source: str
    population: str

    @property
    def inside(self) -> bool:
        """True when the value is finite and inside [low, high]."""
        return bool(math.isfinite(self.value) and self.low <= self.value <= self.high)

    @property
    def verdict(self) -> str:
        """``"in"`` or ``"OUT"``."""
        return "in" if self.inside else "OUT"

    @property
    def value_text(self) -> str:
        """The value to print: 3 significant digits, or "not reached" (e.g. a recruitment level never met)."""
        return f"{self.value:.3g}" if math.isfinite(self.value) else "not reached"


def _lookup(m: Measurement, key: str) -> float:
    base, _, sub = key.partition(".")
    v = m.card.get(base, m.extra.get(base, math.nan))
    if sub:
        v = v.get(sub, math.nan) if isinstance(v, dict) else math.nan
    return float(v)


def card_rows(m: Measurement, bands: Bands | None = None, population: str | None = None) -> list[CardRow]:
    """The table: every property that has a band, with its value, band, source and verdict."""
    bands = bands or load_bands()
    pop = population or bands.populations.get(m.subject, "able_bodied")
    if pop not in ("able_bodied", "sci"):
        raise ValueError(f"population must be 'able_bodied' or 'sci', got {pop!r}")
    rows = []
    for key, b in bands.bands.items():
        low, high = b.able_bodied if pop == "able_bodied" else b.sci
        rows.append(CardRow(key, b.label, _lookup(m, key), b.unit, low, high, b.source, pop))
    return rows


def format_rows(rows: list[CardRow]) -> str:
    """The table as plain text (one line per property)."""
    w = max(len(r.label) for r in rows)
    lines = [f"{'property':<{w}}  {'value':>11}  {'band':>15}  verdict  source"]
    for r in rows:
        lines.append(f"{r.label:<{w}}  {r.value:>9.3g}  {f'[{r.low:g}, {r.high:g}]':>15}  {r.verdict:<7}  {r.source}")
    return "\n".join(lines)


# ---------------------------------------------------------------- figures


def card_figures(m: Measurement) -> dict:
    """{name: matplotlib Figure}: twitch and tetanus, force-frequency, torque-angle, torque-velocity, recruitment."""
    from matplotlib.figure import Figure

    c = m.curves
    figs = {}
    fig = Figure(figsize=(8, 3.5))
    ax1, ax2 = fig.subplots(1, 2)
    t, f = c["twitch"]
    ax1.plot(1e3 * t, f)
    ax1.set(xlabel="time [ms]", ylabel="quadriceps force [N]", title="single pulse (twitch)")
    t, f = c["tetanus"]
    ax2.plot(t, f)
    ax2.set(xlabel="time [s]", ylabel="quadriceps force [N]", title="40 Hz tetanus")
    fig.suptitle(m.subject)
    fig.tight_layout()
    figs["twitch_tetanus"] = fig

    fig = Figure(figsize=(8, 3.5))
    ax1, ax2 = fig.subplots(1, 2)
    ff = m.card["force_frequency"]
    ax1.plot([float(k) for k in ff], list(ff.values()), "o-")
    ax1.set(xlabel="frequency [Hz]", ylabel="mean force / 100 Hz", title="force-frequency", ylim=(0, 1.05))
    for f_hz, (t, y) in c["trains"].items():
        if f_hz in (10.0, 20.0, 30.0, 100.0):
            ax2.plot(t, y, label=f"{f_hz:g} Hz", lw=0.8)
    ax2.set(xlabel="time [s]", ylabel="force [N]", title="trains")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    figs["force_frequency"] = fig

    fig = Figure(figsize=(5, 3.5))
    ax = fig.subplots()
    angles, tq, th = c["torque_angle"]
    ax.plot(angles, tq, "o-", label="quadriceps (extension)")
    ax.plot(angles, th, "s-", label="hamstrings (flexion)")
    ax.set(xlabel="knee flexion [deg]", ylabel="maximal isometric torque [N m]", title="torque-angle")
    ax.legend(fontsize=8)
    fig.tight_layout()
    figs["torque_angle"] = fig

    fig = Figure(figsize=(5, 3.5))
    ax = fig.subplots()
    tv = m.card["torque_velocity_q"]
    ax.plot([float(k) for k in tv], list(tv.values()), "o-")
    ax.set(xlabel="extension speed [deg/s]", ylabel="torque / isometric", title="quadriceps torque-velocity")
    ax.set_ylim(0, 1.05)
    fig.tight_layout()
    figs["torque_velocity"] = fig

    fig = Figure(figsize=(8, 3.5))
    ax1, ax2 = fig.subplots(1, 2)
    x, y = c["recruitment"]["by_current"]
    ax1.plot(x, y, "o-")
    ax1.set(xlabel="current [mA] at 300 us", ylabel="torque / maximal", title="recruitment vs current")
    x, y = c["recruitment"]["by_pulse_width"]
    ax2.plot(x, y, "o-")
    ax2.set(xlabel="pulse width [us] at 60 mA", ylabel="torque / maximal", title="recruitment vs pulse width")
    fig.tight_layout()
    figs["recruitment"] = fig
    if "fatigue" in c:
        figs["fatigue"] = _fatigue_figure(m)
    return figs


def _fatigue_figure(m: Measurement):
    """The fatigue curve (``fesknee.studies.fatigue`` sets it beside Ding et al. 2003's model)."""
    from matplotlib.figure import Figure

    c = m.curves["fatigue"]
    fig = Figure(figsize=(6, 3.6))
    ax = fig.subplots()
    ax.plot(c["time"], c["ratio"], label="peak force / initial")
    ax.plot(*c["fitness"], ls=":", label="fitness μ")
    ax.axhline(0.5, color="0.7", lw=0.6)
    ax.set(
        xlabel="time [s]",
        ylabel="force / initial",
        title=f"{m.subject}: continuous maximal {c['frequency_hz']:g} Hz train, 50 % at {c['half_time_s']:.0f} s",
        ylim=(0, 1.05),
    )
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def physiology_report(subject: Subject, protocol: Protocol = PROTOCOL, population: str | None = None):
    """(figures, rows) of ``subject``'s card: what a report section shows."""
    m = measure(subject, protocol)
    return card_figures(m), card_rows(m, population=population)


def write_card(m: Measurement, rows: list[CardRow], out) -> list:
    """Write ``physiology.json``, ``physiology_table.csv`` and the figures (PNG) into the folder ``out``.

    The caller makes the folder (atomically, e.g. through a temporary folder). Returns the paths.
    """
    import csv
    from pathlib import Path

    from ..files import OutputError, strict_json

    out = Path(out)
    card = {k: m.card[k] for k in CARD_KEYS}
    try:
        text = strict_json(card)
    except OutputError as exc:
        raise ValueError(f"the card of '{m.subject}' is not finite: {exc}") from None
    paths = [out / "physiology.json"]
    paths[0].write_text(text + "\n")
    with open(out / "physiology_table.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["property", "label", "value", "unit", "band_low", "band_high", "population", "verdict", "source"])
        for r in rows:
            value = f"{r.value:.6g}" if math.isfinite(r.value) else "not reached"
            w.writerow([r.key, r.label, value, r.unit, r.low, r.high, r.population, r.verdict, r.source])
    paths.append(out / "physiology_table.csv")
    for name, fig in card_figures(m).items():
        p = out / f"{name}.png"
        fig.savefig(p, dpi=100)
        paths.append(p)
    return paths


def run_physiology(subject: Subject, out=None, population: str | None = None, protocol: Protocol = PROTOCOL):
    """The command's work: measure ``subject``, and write the card into the folder ``out`` if given.

    ``out`` is checked before the simulations (:func:`fesknee.files.check_output_dir`: an existing file,
    a pseudo-filesystem, a non-empty folder that is not a fesknee output are refused) and written all or
    nothing (:func:`fesknee.files.write_output_dir`). Returns (measurement, rows).
    """
    from ..files import check_output_dir, write_output_dir

    if population is not None and population not in ("able_bodied", "sci"):
        raise ValueError(f"--population must be 'able_bodied' or 'sci', got {population!r}")
    bands = load_bands()
    if out is not None:
        out = check_output_dir(out)
    m = measure(subject, protocol)
    rows = card_rows(m, bands, population)
    if out is not None:
        write_output_dir(out, lambda tmp: write_card(m, rows, tmp), command="physiology")
    return m, rows


TIMING_FIELDS = (
    "contraction_window",
    "activation_decay",
    "activation_saturation",
    "contraction_rate",
    "relaxation_rate",
)
"""The chemical input's parameters that :func:`calibrate_timing` chooses (both muscles alike)."""

_TIMING_KEYS = (
    "twitch_time_to_peak_ms",
    "twitch_half_relaxation_ms",
    "tetanic_rise_ms",
    "tetanic_half_relaxation_ms",
    "force_frequency.10",
    "force_frequency.20",
    "force_frequency.30",
)


def _timing_values(subject: Subject, protocol: Protocol) -> dict:
    (tw, _), _ = _twitch(subject, protocol)
    tet, _ = _tetanus(subject, protocol)
    ff, _ = _force_frequency(subject, protocol)
    return {**tw, **tet, **{f"force_frequency.{k}": v for k, v in ff.items()}}


def calibrate_timing(
    subject: Subject, population: str, start=None, bands: Bands | None = None, max_evaluations: int = 400
) -> tuple[dict, dict]:
    """Choose the chemical input (:data:`TIMING_FIELDS`) so that the twitch, tetanus and force-frequency
    properties sit as deep inside their bands as they can (Nelder-Mead on the smallest relative margin).

    Deterministic (no random start). The same values go to both muscles (no separate band for the
    hamstrings). Returns ({field: value}, {property: value}); the shipped subjects' timing came from
    ``calibrate_timing(load_subject("healthy-v0"), "able_bodied", start=...)`` (``docs/model.md`` 11).
    """
    from scipy.optimize import minimize

    bands = bands or load_bands()
    protocol = Protocol(frequencies_hz=(10.0, 20.0, 30.0, 100.0), train_s=1.6)
    lims = {k: getattr(bands.bands[k], population) for k in _TIMING_KEYS}
    x0 = np.log(np.asarray(start if start is not None else (1e-3, 0.06, 0.05, 16.0, 150.0), dtype=float))

    def subject_of(z) -> Subject:
        v = dict(zip(TIMING_FIELDS, np.exp(z).tolist(), strict=True))
        return subject.replace(**{f"{m}.{f}": x for m in ("quadriceps", "hamstrings") for f, x in v.items()})

    def objective(z) -> float:
        try:
            vals = _timing_values(subject_of(z), protocol)
        except (ValueError, ParameterError):
            return 10.0
        margins = [min(vals[k] - lo, hi - vals[k]) / (hi - lo) for k, (lo, hi) in lims.items()]
        if not all(math.isfinite(m) for m in margins):
            return 10.0
        return -min(margins) - 0.1 * float(np.mean(margins))

    res = minimize(objective, x0, method="Nelder-Mead", options={"maxfev": max_evaluations, "xatol": 1e-4})
    best = dict(zip(TIMING_FIELDS, np.exp(res.x).tolist(), strict=True))
    return best, _timing_values(subject_of(res.x), protocol)
