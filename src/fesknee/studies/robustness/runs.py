"""A sweep's runs: one alone (:func:`run_one`), or a batch of them in lockstep in the one loop
(:func:`run_batch`, each run's numbers those of :func:`run_one`).
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING

from ...model.params import Subject, load_subject
from ..scenarios import Scenario, load_scenario

if TYPE_CHECKING:
    from ...simulation.opensim.plant import OpenSimPlant
    from ...simulation.plants import Plant
from .spec import SweepSpec, draw_factors, run_seed, sweep_row

__all__ = ["run_one", "DEFAULT_BATCH", "run_batch", "batches"]


def run_one(spec: SweepSpec, i: int, scenario: Scenario | None = None, model: Subject | None = None) -> dict:
    """Run ``i`` of the sweep and return its row (see ``docs/robustness.md`` for the columns).

    ``scenario`` and ``model`` default to the files ``spec`` names; a sweep loads them once and hands
    the same objects to every run. A plant the schema refuses, a run that goes non-finite or raises
    gives a row with NaN metrics, ``success`` False, its cause in ``failure`` and the reason in ``error``.
    """
    from ...simulation.metrics import NonFiniteRun
    from ..closed_loop import run_closed_loop

    t0 = time.perf_counter()
    scenario = scenario if scenario is not None else load_scenario(spec.scenario)
    model = model if model is not None else load_subject(spec.subject)
    error, cause, m = "", None, None
    try:
        plant: Plant = model.with_scaled(draw_factors(spec, i)) if spec.plant is None else _leg(spec, i)
    except ValueError as exc:  # ParameterError: physically inconsistent or not integrable
        error, cause = _reason(exc), "invalid_plant"
    else:
        try:
            m = run_closed_loop(
                scenario,
                plant,
                controller=spec.controller,
                model=model,
                seed=run_seed(spec, i),
                safety=spec.safety,
                controller_options=spec.controller_spec().options,
            ).metrics
        except NonFiniteRun as exc:
            error, cause = _reason(exc), "non_finite"
        except Exception as exc:  # a failed run is a result of the sweep, not the end of it
            error, cause = _reason(exc), "error"
        finally:
            if not isinstance(plant, Subject):
                plant.close()
    return sweep_row(spec, i, m, error, cause, t0)


def _leg(spec: SweepSpec, i: int) -> OpenSimPlant:
    """Run ``i``'s OpenSim plant: the leg of ``spec.plant`` with its own parameters drawn (a worker process)."""
    from ...simulation.opensim.plant import OpenSimPlant
    from ...simulation.opensim.subject import load_opensim_subject

    return OpenSimPlant(load_opensim_subject(spec.plant or "").with_scaled(draw_factors(spec, i)))


DEFAULT_BATCH = 250
"""Runs simulated together in one batch of the loop (one task of a worker process or a Dask worker)."""


def run_batch(spec: SweepSpec, indices, scenario: Scenario | None = None, model: Subject | None = None) -> list[dict]:
    """Runs ``indices`` of the sweep in lockstep, one batch of the one loop; row i is :func:`run_one`'s.

    The plants the schema refuses get their row at once; the others run together
    (:func:`fesknee.simulation.simulate.run_description`, each with its own seed). If the batch raises
    (a controller failing on one plant), each of its runs is run alone, so that one run cannot take
    the others with it.
    """
    from ...simulation.metrics import NonFiniteRun, fatigue_metrics, tracking_metrics
    from ...simulation.simulate import run_description
    from ..closed_loop import scenario_description

    t0 = time.perf_counter()
    scenario = scenario if scenario is not None else load_scenario(spec.scenario)
    model = model if model is not None else load_subject(spec.subject)
    indices = [int(i) for i in indices]
    if spec.plant is not None:  # an OpenSim plant runs alone (N = 1): the batch's runs one after the other
        return [run_one(spec, i, scenario, model) for i in indices]
    rows: dict[int, dict] = {}
    plants, idx = [], []
    for i in indices:
        try:
            plants.append(scenario.plant(model.with_scaled(draw_factors(spec, i))))
            idx.append(i)
        except ValueError as exc:  # ParameterError: physically inconsistent or not integrable
            rows[i] = sweep_row(spec, i, None, _reason(exc), "invalid_plant", t0)
    if plants:
        try:  # the spec was checked (SweepSpec.validate): the batch is described, not checked again
            ctrl = spec.controller_spec().build(model)
            seeds = [run_seed(spec, i) for i in idx]
            b = run_description(scenario_description(scenario, plants, model, ctrl, seeds=seeds, safety=spec.safety))
        except Exception:  # one run failing must not sink its batch: each alone, as run_one does
            return [rows[i] if i in rows else run_one(spec, i, scenario, model) for i in indices]
        share = (time.perf_counter() - t0) / len(indices)
        for j, i in enumerate(idx):
            error, cause, m = "", None, None
            try:
                m = tracking_metrics(b.run(j))
                if scenario.fatigue is not None:  # as run_closed_loop: the fatigue scenarios' metrics
                    m.update(fatigue_metrics(b.run(j)))
            except NonFiniteRun as exc:
                error, cause = _reason(exc), "non_finite"
            rows[i] = sweep_row(spec, i, m, error, cause)
            rows[i]["wall_time_s"] = share
    return [rows[i] for i in indices]


def _run_batch_dict(spec_dict: dict, indices: list[int], scenario: Scenario, model: Subject) -> list[dict]:
    """Picklable entry point of :func:`run_batch` for worker processes and Dask workers."""
    return run_batch(SweepSpec(**spec_dict), indices, scenario, model)


def batches(todo: list[int], size: int, workers: int) -> list[list[int]]:
    """``todo`` cut into batches of at most ``size`` runs, at least one per worker when there are enough.

    >>> batches(list(range(10)), 4, 2)
    [[0, 1, 2, 3], [4, 5, 6, 7], [8, 9]]
    >>> batches(list(range(10)), 250, 2)
    [[0, 1, 2, 3, 4], [5, 6, 7, 8, 9]]
    """
    size = max(1, min(int(size), math.ceil(len(todo) / max(1, workers))))
    return [todo[k : k + size] for k in range(0, len(todo), size)]


def _reason(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"[:300]
