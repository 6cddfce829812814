"""The validation study: every shipped controller, designed on a fesknee subject identified on an OpenSim
leg, run on that leg and on fesknee's own plant of the same subject.

For each controller and each of :data:`SCENARIOS` (the 45 deg extension, the MPC steps and a 60 s hold
at 45 deg), the same controller design runs behind the same supervisor on two plants: the OpenSim leg
and fesknee's plant with the identified subject's parameters (the controller's own model: its nominal
case). The table has each run's RMSE, settling times, overshoot, steady-state error, charge and
co-contraction, and success on the hold (the angle never out of +-5 deg for more than 1 s once there:
:func:`~fesknee.simulation.metrics.time_to_failure`). The verdict per controller (:func:`verdict`):

``holds``     on the OpenSim leg every step settles, the hold succeeds, and each scenario's RMSE is
              within :data:`RMSE_MARGIN` of fesknee's plant's (``RMSE_os <= 1.5 RMSE_fk + 1 deg``);
``degrades``  every step settles and the hold succeeds, but an RMSE is outside that margin;
``fails``     a step never settles on the leg or the hold fails there (``fails on both`` when it also
              fails on fesknee's plant: the leg is not what it fails on).

Runs go in processes (:data:`WORKERS`): each OpenSim run builds its own plant (N = 1).
"""

from __future__ import annotations

import math
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from ..model.params import Subject
from .scenarios import Scenario, load_scenario

__all__ = [
    "SCENARIOS",
    "RMSE_MARGIN",
    "hold_scenario",
    "scenario_named",
    "run_one",
    "run_validation",
    "verdict",
    "validation_table",
]

SCENARIOS = ("extension-45", "mpc-steps", "hold-45-60s")
"""The study's scenarios (``hold-45-60s``: :func:`hold_scenario`)."""

RMSE_MARGIN = (1.5, 1.0)
"""(factor, offset [deg]): an RMSE on the leg within ``factor`` x fesknee's + ``offset`` holds."""

WORKERS = 2
"""Processes the runs are spread over."""

METRICS = (
    "rmse_deg",
    "settling_time_s",
    "overshoot_deg",
    "steady_state_error_deg",
    "max_error_after_transient_deg",
    "input_saturation_fraction",
    "charge_uC",
    "co_activation_samples",
)
"""The tracking metrics kept per run (:data:`~fesknee.simulation.metrics.METRIC_DEFINITIONS`)."""


def hold_scenario() -> Scenario:
    """Hold 45 deg for 60 s from rest at 90 deg with the quadriceps: ``hold-45-fatigue`` without fatigue
    (an OpenSim leg has none) and 60 s long."""
    base = load_scenario("hold-45-fatigue")
    data = base.model_dump()
    data.update(
        name="hold-45-60s",
        description="Hold 45 deg for 60 s from rest at 90 deg (hold-45-fatigue without fatigue, 60 s).",
        duration=60.0,
        fatigue=None,
        controller=None,
    )
    return type(base).model_validate(data)


def scenario_named(name: str) -> Scenario:
    """One of :data:`SCENARIOS`."""
    return hold_scenario() if name == "hold-45-60s" else load_scenario(name)


def run_one(plant_file: str | None, model: Subject, controller: str, scenario: str) -> dict[str, Any]:
    """One run: ``controller`` designed on ``model`` in ``scenario`` on the OpenSim plant of
    ``plant_file`` (None: fesknee's plant with ``model``'s parameters). Metrics and the trajectory."""
    from ..simulation.metrics import NonFiniteRun, time_to_failure
    from ..simulation.plants import load_plant
    from .closed_loop import run_closed_loop

    sc = scenario_named(scenario)
    plant = model if plant_file is None else load_plant(plant_file)
    row: dict[str, Any] = {
        "controller": controller,
        "scenario": scenario,
        "plant": "fesknee" if plant_file is None else "opensim",
    }
    try:
        out = run_closed_loop(sc, plant, controller=controller, model=model)
    except NonFiniteRun as exc:
        row["failure"] = f"non-finite: {exc}"
        return row
    finally:
        if plant_file is not None:
            plant.close()  # type: ignore[union-attr]
    m = out.metrics
    row.update({k: m.get(k) for k in METRICS})
    res = out.result
    t, th, ref = np.asarray(res.time), np.asarray(res.theta_deg), np.degrees(res.theta_ref)
    row["time_to_failure_s"] = time_to_failure(t, th, ref) if scenario == "hold-45-60s" else None
    row["hold_success"] = row["time_to_failure_s"] is None if scenario == "hold-45-60s" else None
    mm = m["muscle"]
    row["co_contraction_time_s"] = mm.get("co_contraction_time_s")
    row["co_contraction_impulse_Ns"] = mm.get("co_contraction_impulse_Ns")
    every = max(1, int(round(0.05 / (t[1] - t[0]))))  # the figure's trace at 20 Hz
    row["trace"] = {"time": t[::every].tolist(), "theta_deg": th[::every].tolist(), "ref_deg": ref[::every].tolist()}
    return row


def _settles(row: dict[str, Any]) -> bool:
    if row.get("failure"):
        return False
    if row["scenario"] == "hold-45-60s":
        return bool(row["hold_success"])
    st = row.get("settling_time_s") or []
    return bool(st) and all(s is not None for s in st)


def verdict(rows: list[dict[str, Any]]) -> tuple[str, str]:
    """(verdict, reason) of one controller from its rows on both plants (module docstring)."""
    by = {(r["plant"], r["scenario"]): r for r in rows}
    scen = sorted({r["scenario"] for r in rows}, key=SCENARIOS.index)
    fails_os = [s for s in scen if not _settles(by[("opensim", s)])]
    fails_fk = [s for s in scen if not _settles(by[("fesknee", s)])]
    if fails_os:
        both = [s for s in fails_os if s in fails_fk]
        word = "fails on both" if both and len(both) == len(fails_os) else "fails"
        return word, "on the leg it does not settle or hold in " + ", ".join(fails_os) + (
            f" (nor on fesknee's plant in {', '.join(both)})" if both else ""
        )
    k, c = RMSE_MARGIN
    off = [
        f"{s}: {by[('opensim', s)]['rmse_deg']:.2f} vs {by[('fesknee', s)]['rmse_deg']:.2f} deg"
        for s in scen
        if by[("opensim", s)]["rmse_deg"] > k * by[("fesknee", s)]["rmse_deg"] + c
    ]
    if off:
        return "degrades", "RMSE beyond 1.5 x fesknee's + 1 deg in " + "; ".join(off)
    return "holds", "settles and holds on the leg, RMSE within 1.5 x fesknee's + 1 deg everywhere"


def run_validation(
    plant_file: str | Path,
    model: Subject,
    controllers: list[str],
    scenarios: tuple[str, ...] = SCENARIOS,
    workers: int = WORKERS,
) -> list[dict[str, Any]]:
    """Every (controller, scenario) on both plants, spread over ``workers`` processes (spawned)."""
    jobs = [(p, model, c, s) for c in controllers for s in scenarios for p in (str(plant_file), None)]
    if workers <= 1:
        return [run_one(*j) for j in jobs]
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
        futures = [pool.submit(run_one, *j) for j in jobs]
        return [f.result() for f in futures]


def _fmt(v: Any, digits: int = 2) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, list):
        return ", ".join(_fmt(x, digits) for x in v) or "-"
    if isinstance(v, float):
        return "-" if not math.isfinite(v) else f"{v:.{digits}f}"
    return str(v)


def validation_table(rows: list[dict[str, Any]]) -> tuple[list[dict[str, Any]], str]:
    """(tidy rows for CSV/JSON, the Markdown table with a verdict per controller)."""
    tidy = [{k: v for k, v in r.items() if k != "trace"} for r in rows]
    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    lines = [
        "| controller | scenario | RMSE leg / fesknee [deg] | settling leg / fesknee [s] | overshoot leg / fesknee "
        "[deg] | charge leg / fesknee [uC] | co-contraction leg / fesknee [s] | hold leg / fesknee |",
        "|---|---|---|---|---|---|---|---|",
    ]
    verdicts = []
    for c in controllers:
        mine = [r for r in rows if r["controller"] == c]
        by = {(r["plant"], r["scenario"]): r for r in mine}
        for s in sorted({r["scenario"] for r in mine}, key=SCENARIOS.index):
            o, f = by[("opensim", s)], by[("fesknee", s)]
            cells = [
                f"{_fmt(o.get(k), d)} / {_fmt(f.get(k), d)}"
                for k, d in (
                    ("rmse_deg", 2),
                    ("settling_time_s", 2),
                    ("overshoot_deg", 1),
                    ("charge_uC", 0),
                    ("co_contraction_time_s", 2),
                    ("hold_success", 0),
                )
            ]
            if o.get("failure") or f.get("failure"):
                cells[0] = (
                    f"{o.get('failure') or _fmt(o.get('rmse_deg'))} / {f.get('failure') or _fmt(f.get('rmse_deg'))}"
                )
            lines.append(f"| {c} | {s} | " + " | ".join(cells) + " |")
        v, why = verdict(mine)
        verdicts.append(f"- **{c}**: {v} -- {why}")
    return tidy, "\n".join(lines) + "\n\nVerdicts:\n\n" + "\n".join(verdicts) + "\n"
