"""Open-loop studies: the passive pendulum and the reduced-versus-full comparison (Fig. 11).

Examples
--------
>>> from fesknee.model.params import load_subject
>>> from fesknee.studies.scenarios import load_scenario
>>> out = run_pendulum(load_scenario("pendulum"), load_subject("healthy"))
>>> round(out.metrics["first_swing_peak_deg"]), round(out.metrics["first_swing_deg"]), out.metrics["first_swing_time_s"]
(127, 82, 0.43)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..model.params import Subject
from ..model.passive import mechanical_energy, passive_equilibrium
from ..model.state import F_Q, K_Q, OMEGA, THETA
from ..model.stimulation import recruitment
from ..simulation.open_loop import simulate_open_loop
from ..simulation.reduced_sim import simulate_reduced
from ..simulation.result import SimulationResult
from .scenarios import Scenario


@dataclass(frozen=True)
class StudyOutput:
    """What a study produced: the main result, named extra results and its metrics."""

    result: SimulationResult
    metrics: dict
    others: dict[str, SimulationResult] = field(default_factory=dict)
    run: object = None
    """The closed-loop run (with the controller's logged values), for closed-loop studies."""


def run_pendulum(
    scenario: Scenario, subject: Subject, theta0_deg: float | str | None = None, duration: float | None = None
) -> StudyOutput:
    """Release the shank at rest from ``theta0_deg`` with no stimulation."""
    th0 = scenario.initial_angle_deg(subject, theta0_deg)
    res = simulate_open_loop(
        subject, scenario.schedule(), duration or scenario.duration, theta0_deg=th0, torque=scenario.torque
    )
    th = res.theta_deg
    sign = 1.0 if th0 <= 90 else -1.0
    i = int(np.argmax(sign * th)) if th0 != 90 else 0
    # first extremum after release
    d = np.diff(th)
    turns = np.where(np.sign(d[1:]) != np.sign(d[:-1]))[0] + 1
    i = int(turns[0]) if len(turns) else i
    energy = mechanical_energy(res.states[:, THETA], res.states[:, OMEGA], subject)
    metrics = {
        "theta0_deg": th0,
        "first_swing_peak_deg": float(th[i]),
        "first_swing_deg": float(abs(th[i] - th0)),
        "first_swing_time_s": float(round(res.time[i], 6)),
        "final_deg": float(th[-1]),
        "rest_angle_deg": float(np.degrees(passive_equilibrium(subject))),
        "energy_lost_J": float(energy[0] - energy[-1]),
        "max_energy_increase_J": float(max(0.0, np.max(np.diff(energy)))),
    }
    return StudyOutput(res, metrics)


def run_reduced_vs_full(
    scenario: Scenario, subject: Subject, theta0_deg: float | str | None = None, duration: float | None = None
) -> StudyOutput:
    """Fig. 11: the same constant quadriceps stimulation on both models."""
    th0 = scenario.initial_angle_deg(subject, theta0_deg)
    T = duration or scenario.duration
    q = scenario.quadriceps
    if q is None:  # refused when the scenario is read (Scenario._consistent); a scenario built otherwise
        raise ValueError("a reduced-vs-full scenario needs [quadriceps] stimulation")
    full_fine = simulate_open_loop(subject, scenario.schedule(), T, theta0_deg=th0, period=0.001)
    full = full_fine.resample(10)
    alpha = recruitment(q.current, q.pulse_width, subject.quadriceps)
    metrics = {"alpha": alpha, "stimulation_frequency_hz": q.frequency}
    others = {"full_1kHz": full_fine}
    for sv, key in (("resolved", "reduced"), ("chapter", "reduced_chapter_sv")):
        t, xr = simulate_reduced(
            subject,
            lambda tt: alpha if q.start <= tt < q.stop else 0.0,
            T,
            theta0_deg=th0,
            frequency=q.frequency,
            sv=sv,
        )
        n = len(t)
        states = np.zeros((n, 6))
        states[:, [K_Q, F_Q, THETA, OMEGA]] = xr
        others[key] = SimulationResult(t, states, full.stim[:n], full.alpha[:n], np.full(n, np.nan), np.zeros(n))
        dth = np.abs(full.theta_deg - others[key].theta_deg)
        settled = t >= 0.5
        f_full, f_red = full.force_q[settled], others[key].force_q[settled]
        suffix = "" if sv == "resolved" else "_chapter_sv"
        metrics |= {
            f"max_angle_difference_deg{suffix}": float(dth.max()),
            f"rms_angle_difference_deg{suffix}": float(np.sqrt(np.mean(dth**2))),
            f"max_force_difference_percent{suffix}": float(100 * np.max(np.abs(f_full - f_red)) / np.mean(f_red)),
        }
    # ripple: the full model's force minus its one-period moving average, last second at 1 kHz
    last = full_fine.time >= T - 1.0
    f = full_fine.force_q[last]
    w = int(round(1000 / q.frequency))
    hp = f - np.convolve(f, np.ones(w) / w, mode="same")
    hp = hp[w:-w]
    spec = np.abs(np.fft.rfft(hp))
    freqs = np.fft.rfftfreq(len(hp), 0.001)
    metrics |= {
        "ripple_peak_hz": float(freqs[1:][np.argmax(spec[1:])]),
        "ripple_amplitude_N": float(np.ptp(hp)),
        "ripple_percent_of_force": float(100 * np.ptp(hp) / f.mean()),
    }
    return StudyOutput(full, metrics, others)
