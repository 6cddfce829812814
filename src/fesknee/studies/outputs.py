"""One simulation as a command runs it: inputs checked, the scenario dispatched by kind, outputs written.

:func:`simulate_to_folder` is what ``fesknee simulate`` calls: every input is validated
(subject and scenario files, run options against the schema's ranges, the controller's
name, faults inside the run) and the output folder checked *before* the simulation;
a run that goes non-finite is refused (:class:`~fesknee.simulation.metrics.NonFiniteRun`);
the files -- ``trajectory.csv``, ``metrics.json`` (with a ``definitions`` block),
``figure.png`` -- are written all or nothing by :func:`fesknee.files.write_output_dir`.

Examples
--------
>>> import tempfile, pathlib
>>> out = pathlib.Path(tempfile.mkdtemp()) / "run"
>>> done = simulate_to_folder(out, scenario="pendulum", duration=1.0)
>>> sorted(p.name for p in done.files)
['figure.png', 'metrics.json', 'trajectory.csv']
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..control.base import DEFAULT_PERIOD_S
from ..control.options import ControllerSpec
from ..files import check_output_dir, strict_json, write_output_dir
from ..model.params import Subject, load_subject
from ..model.state import THETA
from ..safety.chain import DEFAULT_SAFETY
from ..simulation.metrics import METRIC_DEFINITIONS, check_finite
from ..simulation.plants import Plant
from .closed_loop import ScenarioRun, controller_name, run_described, scenario_run
from .open_loop import StudyOutput
from .scenarios import RunOptions, Scenario, load_scenario

__all__ = [
    "SimulationDone",
    "describe_study",
    "run_study",
    "run_scenario",
    "simulate_to_folder",
    "definitions_of",
    "DEFINITIONS",
]

DEFINITIONS: dict[str, str] = {
    **METRIC_DEFINITIONS,
    "controller": "the controller's name",
    "controller_options": "the options the controller was designed with beyond its defaults (--set KEY=VALUE; "
    "groups nested: {'actuation': {'frequency': 20}}); {} for the defaults",
    "plant": "the simulated subject (the plant)",
    "model": "the subject the controller was designed on",
    "safety": "the chain between the controller and the muscle: 'supervised' (the supervisor of fesknee run: "
    "sensor checks, fault fallback, slew limit, knee-angle guard, envelope; the default) or 'envelope' (the "
    "stateless envelope alone, --raw: the chapter's unsupervised studies)",
    "mismatch": "the scenario's mismatch cases: each case's factors and metrics (plant = model x factors)",
    "perturbation_input_deviation": "largest change of alpha_q - alpha_h from its mean over the 0.5 s before the "
    "first perturbation, during it and 1 s after [1]; null without a perturbation",
    "muscle": "the muscle side (fesknee.simulation.metrics.muscle_metrics): co_contraction_time_s and "
    "co_contraction_impulse_Ns (both forces above 5 % of the plant's F0), antagonist_switches_per_s, "
    "alpha_total_variation_per_s, alpha_dominant_frequency_hz and alpha_oscillation_amplitude (above 2 Hz; "
    "null below 1e-3), input_sensitivity (low-passed alpha minus the unperturbed run's; null without a push)",
    "faults": "per injected fault: when it was detected, by which event, and whether the envelope held",
    "theta0_deg": 'initial knee angle [deg] (the plant\'s passive rest angle when the scenario says "rest")',
    "first_swing_peak_deg": "the knee angle at the first extremum after release (an absolute angle) [deg]",
    "first_swing_deg": "the first swing's excursion: |first_swing_peak_deg - theta0_deg|, "
    "as identify pendulum reports it [deg]",
    "first_swing_time_s": "time of that extremum [s]",
    "final_deg": "the angle at the end of the run [deg]",
    "rest_angle_deg": "the passive equilibrium: gravity balancing the passive torque [deg]",
    "energy_lost_J": "mechanical energy at the start minus at the end [J]",
    "max_energy_increase_J": "largest rise of mechanical energy between samples (0 for a passive knee) [J]",
    "alpha": "recruitment of the constant quadriceps stimulation [1]",
    "stimulation_frequency_hz": "its pulse frequency [Hz]",
    "max_angle_difference_deg": "largest |theta_full - theta_reduced| [deg]",
    "rms_angle_difference_deg": "root mean square of theta_full - theta_reduced [deg]",
    "max_force_difference_percent": "largest |F_full - F_reduced| after 0.5 s, in % of the reduced model's mean",
    "ripple_peak_hz": "dominant frequency of the full model's force ripple, last second [Hz]",
    "ripple_amplitude_N": "peak-to-peak force ripple, last second [N]",
    "ripple_percent_of_force": "that ripple in % of the mean force",
}
"""What every key of a ``metrics.json`` means; each file carries the definitions of its own keys
(``_chapter_sv`` variants mean the same, computed with the chapter's s_v)."""


def definitions_of(metrics: dict) -> dict[str, str]:
    """The definitions of the keys of ``metrics`` (a ``_chapter_sv`` key means its base key, computed with
    the chapter's s_v). A key without a definition is left out here; the tests require every key that
    the shipped scenarios produce to have one."""
    out = {}
    for key in metrics:
        base = key.removesuffix("_chapter_sv")
        if base in DEFINITIONS:
            out[key] = DEFINITIONS[base] + (" (with the chapter's s_v)" if base != key else "")
    return out


@dataclass(frozen=True)
class SimulationDone:
    """What :func:`simulate_to_folder` did: the scenario, the study's output and the files written."""

    scenario: Scenario
    output: StudyOutput
    files: list[Path] = field(default_factory=list)


def describe_study(
    scenario: Scenario,
    subject: Plant,
    options: RunOptions,
    controller: str | None = None,
    model: Subject | None = None,
    faults=(),
    safety: str = DEFAULT_SAFETY,
    settings: Sequence[str] = (),
) -> ScenarioRun | None:
    """Every check of :func:`run_scenario`, once: a closed-loop scenario's described run
    (:func:`~fesknee.studies.closed_loop.scenario_run`), None for an open-loop one (whose options
    are ``options``'s, checked when they were made). ``settings`` are the controller's design options
    as ``KEY=VALUE`` strings (``--set``), checked against its config."""
    if scenario.kind != "closed-loop":
        if not isinstance(subject, Subject):
            raise ValueError(
                f"scenario '{scenario.name}' is {scenario.kind}, fesknee's own model's study: an OpenSim plant runs "
                "closed-loop scenarios (its pendulum test is fesknee identify opensim's)"
            )
        if controller or model is not None or faults or safety != DEFAULT_SAFETY or settings:
            raise ValueError(
                f"scenario '{scenario.name}' is open loop: --controller, --model-subject, --fault, --raw "
                "and --set do not apply"
            )
        return None
    controller_options = ControllerSpec.parse(controller_name(scenario, controller), settings).options
    return scenario_run(
        scenario,
        subject,
        controller,
        model,
        options.theta0_deg,
        options.duration,
        options.seed,
        options.noise_deg,
        faults=faults,
        safety=safety,
        controller_options=controller_options,
    )


def run_study(scenario: Scenario, subject: Plant, options: RunOptions, run: ScenarioRun | None) -> StudyOutput:
    """Run what :func:`describe_study` described (nothing checked again); the result is checked finite
    (:class:`~fesknee.simulation.metrics.NonFiniteRun` otherwise)."""
    from . import open_loop

    if run is not None:
        out = run_described(run)
    elif not isinstance(subject, Subject):  # describe_study refused it
        raise TypeError(f"an external plant cannot run the {scenario.kind} scenario '{scenario.name}'")
    elif scenario.kind == "open-loop":
        out = open_loop.run_pendulum(scenario, subject, options.theta0_deg, options.duration)
    else:
        out = open_loop.run_reduced_vs_full(scenario, subject, options.theta0_deg, options.duration)
    check_finite(out.result)
    for other in out.others.values():
        check_finite(other)
    return out


def run_scenario(
    scenario: Scenario,
    subject: Plant,
    options: RunOptions | None = None,
    controller: str | None = None,
    model: Subject | None = None,
    faults=(),
    safety: str = DEFAULT_SAFETY,
    settings: Sequence[str] = (),
) -> StudyOutput:
    """Run ``scenario`` on ``subject`` by its kind (open loop, reduced vs full, closed loop); the result
    is checked finite (:class:`~fesknee.simulation.metrics.NonFiniteRun` otherwise). ``safety`` is the
    closed loop's chain (:func:`~fesknee.studies.closed_loop.run_closed_loop`), ``settings`` the
    controller's ``--set`` options (:func:`describe_study`)."""
    options = options or RunOptions()
    return run_study(
        scenario,
        subject,
        options,
        describe_study(scenario, subject, options, controller, model, faults, safety, settings),
    )


def start_note(scenario: Scenario, plant: Plant, theta0_deg: float) -> str:
    """One sentence on where a run starts: at the plant's passive rest angle, or how far from it and why."""
    from .scenarios import rest_angle_deg

    try:
        rest = rest_angle_deg(plant)
    except ValueError:
        return f"Starts at {theta0_deg:.1f}°."
    if abs(theta0_deg - rest) <= 0.05:
        return f"Starts at the plant's passive rest angle, {rest:.1f}°."
    if scenario.kind == "open-loop":
        return f"Released at {theta0_deg:.1f}°; the plant's passive rest angle is {rest:.1f}°."
    return (
        f"Starts at {theta0_deg:.1f}° (the scenario's theta0_deg, as in the chapter), {abs(theta0_deg - rest):.1f}° "
        f"from this plant's passive rest angle {rest:.1f}°: the shank first sags towards its rest."
    )


def safety_note(safety: str | None) -> str:
    """One sentence naming the safety chain a run ran behind ('' for an open-loop run)."""
    if safety == "supervised":
        return "Safety: the supervisor of fesknee run (sensor checks, fallback, slew limit, angle guard)."
    if safety == "envelope":
        return "Safety: the stateless envelope alone (--raw), no supervisor."
    return ""


def figure_text(scenario: Scenario, plant: Plant, output: StudyOutput) -> tuple[str, str]:
    """(title, caption) of a run's figure: the scenario, the controller and the plant in the title; the
    start angle against the plant's passive rest angle and the safety chain in the caption."""
    m = output.metrics
    who = m.get("controller")
    title = f"{scenario.name}: {who} on {plant.name}" if who else f"{scenario.name}: {plant.name} (open loop)"
    if who and m.get("model") not in (None, plant.name):
        title += f" (designed on {m['model']})"
    th0 = float(np.degrees(output.result.states[0, THETA]))
    caption = " ".join(x for x in (start_note(scenario, plant, th0), safety_note(m.get("safety"))) if x)
    return title, caption


def _write(tmp: Path, output: StudyOutput, title: str, caption: str = "", faults=()) -> None:
    from .figures import plot_trajectory, windows_of

    result, others = output.result, output.others
    extra = ("s",) if "s" in result.extra else ()
    every = max(1, int(round(DEFAULT_PERIOD_S / (result.time[1] - result.time[0])))) if len(result.time) > 1 else 1
    result.resample(every).write_csv(tmp / "trajectory.csv", extra)
    metrics = {"definitions": definitions_of(output.metrics), **output.metrics}
    (tmp / "metrics.json").write_text(strict_json(metrics) + "\n")
    for name, other in others.items():
        if len(other.time) > 1 and other.time[1] - other.time[0] >= 0.0099:
            other.write_csv(tmp / f"trajectory_{name}.csv")
    shown = {k: v for k, v in others.items() if not k.endswith("kHz")}
    plot_trajectory(result, title, shown, tmp / "figure.png", windows=windows_of(result, faults), caption=caption)


def simulate_to_folder(
    out: str | Path,
    scenario: str | Path = "pendulum",
    subject: str | Path = "healthy",
    controller: str | None = None,
    model_subject: str | Path | None = None,
    theta0_deg: float | str | None = None,
    duration: float | None = None,
    seed: int = 0,
    noise_deg: float = 0.0,
    faults=(),
    safety: str = DEFAULT_SAFETY,
    settings: Sequence[str] = (),
) -> SimulationDone:
    """Check everything, simulate ``scenario`` on ``subject`` and write the outputs into ``out``.

    Parameters
    ----------
    out : output folder (new, empty, or an earlier fesknee output, which is replaced)
    scenario, subject, model_subject : shipped names or files given as paths
    controller : closed loop: the controller's name (default: the scenario's; one of them must name it)
    theta0_deg, duration : override the scenario's initial angle [deg] (or ``"rest"``) and duration [s]
    seed, noise_deg : seed and standard deviation [deg] of the measurement noise
    faults : ``KIND@T[:DURATION]`` strings to inject (closed loop; they need the supervisor)
    safety : ``"supervised"`` (the supervisor of ``fesknee run``) or ``"envelope"`` (the envelope alone)
    settings : the controller's design options as ``KEY=VALUE`` strings (``--set``; nested keys dotted),
        checked against its config before anything runs
    """
    from ..simulation.plants import opensim_plant

    options = RunOptions.checked(theta0_deg=theta0_deg, duration=duration, noise_deg=noise_deg, seed=seed)
    model = load_subject(model_subject) if model_subject is not None else None
    sc = load_scenario(scenario)
    plant = opensim_plant(subject) or load_subject(subject)
    run = describe_study(sc, plant, options, controller, model, faults, safety, settings)
    check_output_dir(out)
    output = run_study(sc, plant, options, run)
    faults = run.nominal.faults if run is not None else ()
    title, caption = figure_text(sc, plant, output)
    files = write_output_dir(out, lambda tmp: _write(tmp, output, title, caption, faults), command="simulate")
    return SimulationDone(sc, output, files)


# --------------------------------------------------------------------------- what the commands print


def subject_toml(subject: Subject) -> str:
    """``subject`` as a TOML file to edit and load with ``--subject FILE.toml`` (``fesknee subjects NAME
    --toml``): every value with its meaning, unit and allowed range; it reads back as ``subject``."""
    from ..model.params import annotated_toml

    return annotated_toml(
        subject,
        (
            f"fesknee subject '{subject.name}' (fesknee subjects {subject.name} --toml).",
            "Edit any value -- each line gives its unit and allowed range, docs/files.md lists every field --",
            "then load the file with --subject FILE.toml (a path). Give it a name of its own, and update",
            "[sources] for what you change.",
        ),
    )


def _deg(v) -> str:
    return f"{v:g} deg"


def describe_scenario(sc: Scenario) -> list[tuple[str, str]]:
    """(what, description) lines of a scenario, in words and units (``fesknee scenarios NAME``)."""
    from ..control.registry import controller_names
    from .scenarios import REST, MinJerk, Ramp, Step

    rows = [("kind", sc.kind), ("duration", f"{sc.duration:g} s")]
    start = (
        "rest: the plant's passive rest angle (fesknee.model.passive; 88.4 deg for healthy)"
        if sc.theta0_deg == REST
        else _deg(sc.theta0_deg)
    )
    rows.append(("starts at", start))
    for name in ("quadriceps", "hamstrings"):
        s = getattr(sc, name)
        if s is not None:
            off = "" if s.stop == float("inf") else f" until {s.stop:g} s"
            rows.append(
                (
                    f"stimulation ({name})",
                    f"{s.current:g} mA, {s.pulse_width:g} us, {s.frequency:g} Hz from {s.start:g} s{off}",
                )
            )
    if sc.reference_default_deg is not None:
        d = sc.reference_default_deg
        rows.append(("reference", "the passive rest angle of the controller's model" if d == REST else _deg(d)))

    def until(w: Step | Ramp | MinJerk) -> str:
        return "" if w.stop == float("inf") else f", until {w.stop:g} s"

    for s in sc.steps:
        rows.append(("step", f"at {s.start:g} s to {_deg(s.value_deg)}{until(s)}"))
    for kind, moves in (("ramp", sc.ramps), ("minimum-jerk move", sc.min_jerk)):
        for m in moves:
            frm = "the reference before" if m.from_deg is None else _deg(m.from_deg)
            rows.append((kind, f"at {m.start:g} s from {frm} to {_deg(m.to_deg)} in {m.duration:g} s{until(m)}"))
    for w in sc.sines:
        rows.append(
            (
                "sinusoid",
                f"{_deg(w.mean_deg)} +- {_deg(w.amplitude_deg)} at {w.frequency:g} Hz (phase {w.phase_deg:g} deg) "
                f"from {w.start:g} s to {w.stop:g} s",
            )
        )
    if sc.reference_file is not None:
        rows.append(("reference file", str(sc.reference_file)))
    for p in sc.perturbations:
        rows.append(("external torque", f"{p.torque:g} N m (positive flexes) at {p.start:g} s for {p.duration:g} s"))
    for i, case in enumerate(sc.mismatch):
        rows.append((f"mismatch case {i}", ", ".join(f"{k} x {v:g}" for k, v in case.factors.items())))
    if sc.kind == "closed-loop":
        rows.append(
            (
                "controller",
                sc.controller if sc.controller else f"none: give --controller ({', '.join(controller_names())})",
            )
        )
    return rows


def summary_line(output: StudyOutput) -> str:
    """One line saying what a run did (``fesknee simulate`` prints it)."""
    m = output.metrics
    if "controller" in m:
        settling = m.get("settling_time_s") or []
        if settling:
            never = sum(s is None for s in settling)
            steps = ", ".join("never" if s is None else f"{s:.2f}" for s in settling)
            settled = f"settling per step [s]: {steps}" + (f" ({never} never settled)" if never else "")
        else:
            settled = "no step"
        clamps = sum(m.get("envelope_clamps", {}).values())
        events = sum(m.get("events", {}).values())
        return (
            f"{m['controller']} on {m['plant']} ({m['safety']}): RMSE {m['rmse_deg']:.3g} deg; {settled}; "
            f"{clamps} envelope clamps, {events} other events"
        )
    if "first_swing_deg" in m:
        return (
            f"released at {m['theta0_deg']:g} deg: first swing to {m['first_swing_peak_deg']:.1f} deg at "
            f"{m['first_swing_time_s']:g} s; rest angle {m['rest_angle_deg']:.1f} deg"
        )
    if "max_angle_difference_deg" in m:
        return (
            f"full vs reduced model: largest angle difference {m['max_angle_difference_deg']:.3g} deg; force ripple "
            f"{m['ripple_percent_of_force']:.2g} % at {m['ripple_peak_hz']:g} Hz"
        )
    return ""
