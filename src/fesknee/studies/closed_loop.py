"""Closed-loop studies: a scenario, a controller, a plant and the controller's model.

The metrics are :func:`~fesknee.simulation.metrics.tracking_metrics` of the nominal run (and of each
mismatch case); a run whose state goes non-finite raises
:class:`~fesknee.simulation.metrics.NonFiniteRun` rather than giving numbers, and a fault that
would start after the end of the run is refused before simulating.

Examples
--------
>>> from fesknee.model.params import load_subject
>>> from fesknee.studies.scenarios import load_scenario
>>> out = run_closed_loop(load_scenario("extension-45"), load_subject("healthy"), controller="pid", duration=2.0)
>>> sorted(out.metrics)[:3]
['charge_uC', 'co_activation_samples', 'controller']
"""

from __future__ import annotations

import math

import numpy as np

from ..control.registry import make_controller
from ..model.params import Subject
from ..simulation.metrics import fatigue_metrics, muscle_metrics, tracking_metrics
from ..simulation.plants import Plant
from ..simulation.simulate import simulate_closed_loop
from .open_loop import StudyOutput
from .scenarios import Scenario


def check_faults(faults, duration: float) -> tuple:
    """Faults parsed (``KIND@T[:DURATION]`` strings or objects); one starting at or after the end of the
    run (``duration`` s) is refused: it could never act."""
    from ..safety.faults import as_faults

    parsed = as_faults(faults)
    for f in parsed:
        if f.start >= duration:
            raise ValueError(
                f"--fault {f.spec}: starts at {f.start:g} s, at or after the end of the run ({duration:g} s)"
            )
    return parsed


def check_plant_and_model(plant: Plant, model: Subject | None) -> None:
    """Refuse an external plant without a controller's model (it has no fesknee parameters to design on)."""
    if model is None and not isinstance(plant, Subject):
        raise ValueError(
            f"plant '{plant.name}' is an OpenSim model: a controller needs a fesknee model of it -- give "
            "--model-subject (fesknee identify opensim fits one)"
        )


def controller_name(scenario: Scenario, controller: str | None = None) -> str:
    """The controller to run: ``controller``, else the scenario's; a scenario that names none needs one
    (no silent default)."""
    name = controller or scenario.controller
    if not name:
        from ..control.registry import controller_names

        raise ValueError(
            f"scenario '{scenario.name}' names no controller: give one with --controller "
            f"({', '.join(controller_names())})"
        )
    return name


def scenario_inputs(
    scenario: Scenario,
    theta0_deg: float | str | None = None,
    duration: float | None = None,
    model: Subject | None = None,
    plants: list[Plant] | None = None,
) -> dict:
    """The loop's inputs a scenario defines: ``reference`` (t -> rad), ``reference_rate`` (t -> rad/s),
    ``duration`` [s], ``theta0`` [rad] and ``torque`` (t -> N m); the same for one run
    (:func:`run_closed_loop`) and a batch (sweeps).

    A ``"rest"`` reference is ``model``'s passive rest angle (the reference is shared by a batch); a
    ``"rest"`` initial angle is each plant's own: ``theta0`` is then one angle per plant of ``plants``
    (a number when ``plants`` is None: the plant is ``model``).
    """
    from .scenarios import REST, rest_angle_deg

    th0 = scenario.theta0_deg if theta0_deg is None else theta0_deg
    needs_model = scenario.reference_default_deg == REST or (th0 == REST and plants is None)
    if needs_model and model is None:
        raise ValueError(f"scenario '{scenario.name}' uses the rest angle: give the subject (model=)")
    rest = rest_angle_deg(model) if scenario.reference_default_deg == REST else None

    def start(p: Plant | None) -> float:  # None: th0 is a number (needs_model above)
        return math.radians(rest_angle_deg(p) if th0 == REST else float(th0))

    return {
        "reference": lambda t: math.radians(scenario.reference_deg(t, rest)),
        "reference_rate": lambda t: math.radians(scenario.reference_rate_deg_s(t, rest)),
        "duration": duration or scenario.duration,
        "theta0": start(model) if plants is None else [start(p) for p in plants],
        "torque": scenario.torque,
    }


def run_closed_loop(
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
    safety: str = "supervised",
    **simulate_options,
) -> StudyOutput:
    """Run ``scenario`` with ``controller`` designed on ``model`` (default: the plant's parameters).

    ``controller`` defaults to the scenario's (one of them must name it). ``safety`` is the chain
    between the controller and the muscle (:func:`fesknee.safety.chain.safety_chain`): the supervisor of
    ``fesknee run`` by default, ``"envelope"`` for the stateless envelope alone (the chapter's
    unsupervised studies); injected ``faults`` need the supervisor. With ``mismatch_case`` i, the plant
    is the model scaled by the scenario's i-th mismatch factors (Fig. 14); for a robustness scenario
    without it, every case is run and the worst metrics are reported, the nominal run being the main
    result. Each plant starts at its own rest angle when the scenario's ``theta0_deg`` is ``"rest"``.
    """
    from ..safety.chain import SAFETY_MODES

    if safety not in SAFETY_MODES:
        raise ValueError(f"unknown safety chain '{safety}': use one of {', '.join(SAFETY_MODES)}")
    name = controller_name(scenario, controller)
    check_plant_and_model(plant, model)
    if model is None:
        assert isinstance(plant, Subject)  # checked just above
        model = plant
    plant = scenario.plant(plant)  # fatigue on or off as the scenario says
    T = duration or scenario.duration
    faults = check_faults(faults, T)
    if faults and safety != "supervised":
        raise ValueError(
            "injected faults are caught by the supervisor: --raw (the envelope alone) cannot run them; "
            "drop --raw to inject --fault"
        )
    ctrl = make_controller(name, model)
    if faults:
        from ..safety.envelope import Envelope

        simulate_options = {**simulate_options, "faults": faults, "envelope": Envelope.from_plant(plant)}

    def once(p: Plant, perturbed: bool = True):
        inputs = scenario_inputs(scenario, theta0_deg, duration, model=model, plants=[p])
        run = simulate_closed_loop(
            p,
            ctrl,
            inputs["reference"],
            T,
            theta0=inputs["theta0"][0],
            torque=inputs["torque"] if perturbed else None,
            reference_rate=inputs["reference_rate"],
            noise_deg=noise_deg,
            seed=seed,
            safety=safety,
            **simulate_options,
        )
        metrics = tracking_metrics(run)
        if scenario.fatigue is not None:
            metrics.update(fatigue_metrics(run))
        return run, metrics

    plants: dict[str, Plant] = {"nominal": plant}
    cases = range(len(scenario.mismatch)) if mismatch_case is None else [mismatch_case]
    for i in cases:
        plants[f"case{i}"] = scenario.plant(model.with_scaled(scenario.mismatch[i].factors))
    runs = {k: once(p) for k, p in plants.items()}
    main_run, metrics = runs["nominal"]
    metrics = {
        "controller": name,
        "plant": plant.name,
        "model": model.name,
        "safety": safety,
        "theta0_deg": round(math.degrees(main_run.result.states[0, 4]), 9),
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
    quiet = once(plant, perturbed=False)[0] if scenario.perturbations else None  # the same controller, unperturbed
    metrics["muscle"] = muscle_metrics(main_run, plant, quiet)
    if faults:
        from .fault_matrix import fault_report

        metrics["faults"] = fault_report(
            main_run,
            faults,
            simulate_options["envelope"],
            (plant.passive.extension_stop_deg, plant.passive.flexion_stop_deg)
            if isinstance(plant, Subject)
            else plant.theta_range_deg,
        )
    others = {k: r.result for k, (r, _) in runs.items() if k != "nominal"}
    return StudyOutput(main_run.result, metrics, others, run=main_run)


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
