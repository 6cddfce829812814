"""Closed-loop studies: a scenario, a controller, a plant and the controller's model.

:func:`scenario_run` is the studies' boundary: it checks the arguments once and describes the
run (:class:`ScenarioRun`: the nominal :class:`~fesknee.simulation.run.RunDescription`, one per
mismatch case, the unperturbed twin), ``"rest"`` resolved there and nowhere else below;
:func:`run_described` runs it without checking again. The metrics are
:func:`~fesknee.simulation.metrics.tracking_metrics` of the nominal run (and of each mismatch case); a
run whose state goes non-finite raises :class:`~fesknee.simulation.metrics.NonFiniteRun` rather than
giving numbers.

Examples
--------
>>> from fesknee.model.params import load_subject
>>> from fesknee.studies.scenarios import load_scenario
>>> out = run_closed_loop(load_scenario("extension-45"), load_subject("healthy"), controller="pid", duration=2.0)
>>> sorted(out.metrics)[:3]
['charge_uC', 'co_activation_samples', 'controller']
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..control.options import ControllerSpec
from ..control.registry import controller_names
from ..model.params import Subject
from ..model.state import THETA
from ..safety.chain import DEFAULT_SAFETY, check_safety
from ..safety.envelope import Envelope
from ..simulation.metrics import fatigue_metrics, muscle_metrics, tracking_metrics
from ..simulation.plants import Plant
from ..simulation.run import RunDescription, describe
from ..simulation.simulate import run_description
from .open_loop import StudyOutput
from .scenarios import Scenario

__all__ = [
    "ScenarioRun",
    "check_controller",
    "check_plant_and_model",
    "controller_name",
    "scenario_description",
    "scenario_run",
    "run_described",
    "run_closed_loop",
    "input_deviation",
]


def check_controller(name: str | None) -> None:
    """Raise :class:`ValueError` unless ``name`` is None or a registered controller."""
    if name is not None and name not in controller_names():
        raise ValueError(f"unknown controller '{name}': use one of {', '.join(controller_names())}")


def check_plant_and_model(plant: Plant, model: Subject | None) -> None:
    """Refuse an external plant without a controller's model (it has no fesknee parameters to design on)."""
    if model is None and not isinstance(plant, Subject):
        raise ValueError(
            f"plant '{plant.name}' is an OpenSim model: a controller needs a fesknee model of it -- give "
            "--model-subject (fesknee identify opensim fits one)"
        )


def controller_name(scenario: Scenario, controller: str | None = None) -> str:
    """The controller to run, checked: ``controller``, else the scenario's; a scenario that names none
    needs one (no silent default)."""
    check_controller(controller)
    name = controller or scenario.controller
    if not name:
        raise ValueError(
            f"scenario '{scenario.name}' names no controller: give one with --controller "
            f"({', '.join(controller_names())})"
        )
    return name


def scenario_description(
    scenario: Scenario,
    plants: Sequence[Plant],
    model: Subject,
    controller: Any,
    theta0_deg: float | str | None = None,
    duration: float | None = None,
    perturbed: bool = True,
    **options: Any,
) -> RunDescription:
    """The run of ``scenario`` on ``plants`` (a batch shares its reference): ``"rest"`` resolved here --
    the reference's by ``model`` (the controller's), each plant's initial angle by the plant --, the
    scenario's period unless ``options`` give one, its torque pulses unless not ``perturbed``; the
    other ``options`` are :func:`~fesknee.simulation.run.describe`'s (checked there)."""
    rest = scenario.reference_rest_deg(model)
    options.setdefault("period", scenario.period_s)
    return describe(
        plants,
        controller,
        lambda t: math.radians(scenario.reference_deg(t, rest)),
        duration or scenario.duration,
        theta0=[math.radians(scenario.initial_angle_deg(p, theta0_deg)) for p in plants],
        torque=scenario.torque if perturbed else None,
        reference_rate=lambda t: math.radians(scenario.reference_rate_deg_s(t, rest)),
        **options,
    )


@dataclass(frozen=True)
class ScenarioRun:
    """A closed-loop scenario's run, described and checked once (:func:`scenario_run`).

    Attributes
    ----------
    scenario, controller : the scenario and the controller's name
    controller_options : the controller's design options beyond its defaults, as plain nested values
        (``--set``; ``{}`` for the defaults)
    plant, model : the nominal plant (fatigue as the scenario says) and the controller's model
    runs : ``"nominal"`` and one ``"case<i>"`` per mismatch case run
    quiet : the nominal run without the torque pulses (the input deviation, Fig. 16), or None
    envelope : the envelope the injected faults are judged against, or None without faults
    """

    scenario: Scenario
    controller: str
    plant: Plant
    model: Subject
    runs: Mapping[str, RunDescription]
    quiet: RunDescription | None
    envelope: Envelope | None
    controller_options: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def nominal(self) -> RunDescription:
        """The nominal run."""
        return self.runs["nominal"]


def scenario_run(
    scenario: Scenario,
    plant: Plant,
    controller: str | None = None,
    model: Subject | None = None,
    theta0_deg: float | str | None = None,
    duration: float | None = None,
    seed: int = 0,
    noise_deg: float = 0.0,
    mismatch_case: int | None = None,
    faults=(),
    safety: str = DEFAULT_SAFETY,
    controller_options: Mapping[str, Any] | None = None,
    **simulate_options: Any,
) -> ScenarioRun:
    """Check every argument of :func:`run_closed_loop` once and describe its runs (see there)."""
    check_safety(safety)
    name = controller_name(scenario, controller)
    spec = ControllerSpec(name, dict(controller_options or {}))
    check_plant_and_model(plant, model)
    if model is None:
        assert isinstance(plant, Subject)  # checked just above
        model = plant
    plant = scenario.plant(plant)  # fatigue on or off as the scenario says
    envelope = None
    if faults:
        envelope = Envelope.from_plant(plant)
        simulate_options = {**simulate_options, "envelope": envelope}
    nominal = scenario_description(
        scenario,
        [plant],
        model,
        spec.build(model),
        theta0_deg,
        duration,
        seeds=seed,
        noise_deg=noise_deg,
        faults=faults,
        safety=safety,
        faults_need_supervisor=True,
        **simulate_options,
    )

    def on(p: Plant) -> RunDescription:
        return dataclasses.replace(
            nominal, plants=(p,), theta0=(math.radians(scenario.initial_angle_deg(p, theta0_deg)),)
        )

    cases = range(len(scenario.mismatch)) if mismatch_case is None else [mismatch_case]
    runs = {"nominal": nominal}
    for i in cases:
        runs[f"case{i}"] = on(scenario.plant(model.with_scaled(scenario.mismatch[i].factors)))
    quiet = dataclasses.replace(nominal, torque=None) if scenario.perturbations else None
    return ScenarioRun(scenario, name, plant, model, runs, quiet, envelope, spec.to_json()["options"])


def run_described(run: ScenarioRun) -> StudyOutput:
    """Run ``run`` (already checked: :func:`scenario_run`) and compute its metrics."""
    scenario = run.scenario

    def once(desc: RunDescription):
        result = run_description(desc).run(0)
        metrics = tracking_metrics(result)
        if scenario.fatigue is not None:
            metrics.update(fatigue_metrics(result))
        return result, metrics

    runs = {k: once(d) for k, d in run.runs.items()}
    main_run, metrics = runs["nominal"]
    metrics = {
        "controller": run.controller,
        "controller_options": dict(run.controller_options),
        "plant": run.plant.name,
        "model": run.model.name,
        "safety": run.nominal.safety,
        "theta0_deg": round(math.degrees(main_run.result.states[0, THETA]), 9),
        **metrics,
    }
    if len(runs) > 1:
        metrics["mismatch"] = [
            {
                "factors": scenario.mismatch[int(k[4:])].factors,
                **{m: v for m, v in met.items() if m not in ("envelope_clamps",)},
            }
            for k, (_, met) in runs.items()
            if k != "nominal"
        ]
    metrics["perturbation_input_deviation"] = input_deviation(main_run, scenario)
    quiet = once(run.quiet)[0] if run.quiet is not None else None  # the same controller, unperturbed
    metrics["muscle"] = muscle_metrics(main_run, run.plant, quiet)
    if run.nominal.faults:
        from .fault_matrix import fault_report

        assert run.envelope is not None  # set with the faults (scenario_run)
        metrics["faults"] = fault_report(
            main_run,
            run.nominal.faults,
            run.envelope,
            (run.plant.passive.extension_stop_deg, run.plant.passive.flexion_stop_deg)
            if isinstance(run.plant, Subject)
            else run.plant.theta_range_deg,
        )
    others = {k: r.result for k, (r, _) in runs.items() if k != "nominal"}
    return StudyOutput(main_run.result, metrics, others, run=main_run)


def run_closed_loop(
    scenario: Scenario, plant: Plant, controller: str | None = None, model: Subject | None = None, **options: Any
) -> StudyOutput:
    """Run ``scenario`` with ``controller`` designed on ``model`` (default: the plant's parameters).

    ``controller`` defaults to the scenario's (one of them must name it). ``safety`` is the chain
    between the controller and the muscle (:func:`fesknee.safety.chain.safety_chain`): the supervisor of
    ``fesknee run`` by default, ``"envelope"`` for the stateless envelope alone (the chapter's
    unsupervised studies); injected ``faults`` need the supervisor. ``controller_options`` are the
    controller's design options as plain nested values (:class:`~fesknee.control.options.ControllerSpec`,
    ``--set``), recorded in the metrics. With ``mismatch_case`` i, the plant
    is the model scaled by the scenario's i-th mismatch factors (Fig. 14); for a robustness scenario
    without it, every case is run and the worst metrics are reported, the nominal run being the main
    result. Each plant starts at its own rest angle when the scenario's ``theta0_deg`` is ``"rest"``.
    ``options`` are :func:`scenario_run`'s (``theta0_deg``, ``duration``, ``seed``, ``noise_deg``,
    ``mismatch_case``, ``faults``, ``safety``, ``controller_options`` and the simulation's own); the run
    is :func:`scenario_run` (every check, once) then :func:`run_described`.
    """
    return run_described(scenario_run(scenario, plant, controller, model, **options))


def input_deviation(run, scenario: Scenario) -> float | None:
    """Largest change of the delivered recruitment (quadriceps minus hamstrings) from its
    value just before the first perturbation, during and 1 s after it (Fig. 16)."""
    if not scenario.perturbations:
        return None
    p = scenario.perturbations[0]
    t = run.result.time
    v = run.result.alpha[:, 0] - run.result.alpha[:, 1]
    before = (t >= p.start - 0.5) & (t < p.start)
    window = (t >= p.start) & (t < p.start + p.duration + 1.0)
    if not before.any() or not window.any():
        return None
    return float(np.max(np.abs(v[window] - np.mean(v[before]))))
