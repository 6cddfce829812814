"""The validation study: every shipped controller, designed on a fesknee subject identified on an OpenSim
leg, run on that leg and on fesknee's own plant of the same subject.

For each controller and each of :data:`SCENARIOS` (the 45 deg extension, the MPC steps and a 60 s hold
at 45 deg), the same controller design runs behind the same supervisor on two plants: the OpenSim leg
and fesknee's plant with the identified subject's parameters (the controller's own model: its nominal
case). The table has each run's RMSE, settling times, overshoot, steady-state error, charge and
co-contraction, and success on the hold (the angle never out of +-5 deg for more than 1 s once there:
:func:`~fesknee.simulation.metrics.time_to_failure`). The verdict per controller (:func:`verdict`):

- ``holds``: on the OpenSim leg every step settles, the hold succeeds, and each scenario's RMSE is
  within :data:`RMSE_MARGIN` of fesknee's plant's (``RMSE_os <= 1.5 RMSE_fk + 1 deg``);
- ``degrades``: every step settles and the hold succeeds, but an RMSE is outside that margin;
- ``fails``: a step never settles on the leg or the hold fails there (``fails on both`` when it also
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


def _code_version() -> str:
    """The git commit of the source tree (and ``+changes`` when it differs), else the package version."""
    import subprocess

    import fesknee

    root = Path(__file__).resolve().parents[3]
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10)
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return f"fesknee {fesknee.__version__}"
    if head.returncode != 0:
        return f"fesknee {fesknee.__version__}"
    return head.stdout.strip() + ("+changes" if dirty.stdout.strip() else "")


def _figures(rows: list[dict[str, Any]], folder: Path) -> list[str]:
    from .._figure import subplots

    names = []
    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    for s in SCENARIOS:
        mine = [r for r in rows if r["scenario"] == s and "trace" in r]
        if not mine:
            continue
        cols = 2
        nrows = math.ceil(len(controllers) / cols)
        fig, axes = subplots(nrows, cols, figsize=(10, 1.9 * nrows + 0.6), sharex=True, squeeze=False)
        for i, c in enumerate(controllers):
            ax = axes[i // cols][i % cols]
            for r in mine:
                if r["controller"] != c:
                    continue
                tr = r["trace"]
                style = ("k", "OpenSim leg") if r["plant"] == "opensim" else ("C1--", "fesknee plant")
                ax.plot(tr["time"], tr["theta_deg"], style[0], lw=1.0, label=style[1])
                ref = tr["ref_deg"]
            ax.plot(tr["time"], ref, ":", color="0.5", lw=1.0, label="reference")
            ax.set_title(c, fontsize=9)
            ax.set_ylabel("theta [deg]", fontsize=8)
        for j in range(len(controllers), nrows * cols):
            axes[j // cols][j % cols].axis("off")
        axes[0][0].legend(fontsize=7)
        for ax in axes[-1]:
            ax.set_xlabel("time [s]")
        fig.suptitle(f"{s}: the same controller on the OpenSim leg and on fesknee's plant", fontsize=10)
        fig.tight_layout()
        fig.savefig(folder / f"validation-{s}.png", dpi=110)
        names.append(f"validation-{s}.png")
    return names


def validate_to_folder(
    subject_file: str | Path,
    out: str | Path,
    model_subject: str | Path | None = None,
    controllers: str | None = None,
    workers: int = WORKERS,
) -> dict[str, Any]:
    """``fesknee validate opensim``: check everything, identify the leg unless ``model_subject`` is given, run the
    study and write ``validation.md``, ``validation.csv``, ``validation.json``, ``model.toml`` and a figure per
    scenario into ``out`` (all or nothing)."""
    import csv
    import io

    from ..control.registry import controller_names
    from ..files import check_output_dir, strict_json, write_output_dir
    from ..model.params import load_subject, subject_to_toml
    from ..simulation.opensim.plant import load_opensim_plant
    from .compare import parse_controllers

    check_output_dir(out)
    if not (isinstance(workers, int) and 1 <= workers <= 16):
        raise ValueError(f"--workers must be an integer from 1 to 16, got {workers!r}")
    names = parse_controllers(controllers) if controllers else controller_names()
    model = load_subject(model_subject) if model_subject is not None else None
    plant = load_opensim_plant(subject_file)  # refuses a file that does not fit its model, before the work
    ident = None
    try:
        if model is None:
            from ..identification.opensim import identify_opensim

            ident = identify_opensim(plant)
            model = ident["subject"]
        plant_name = plant.name
    finally:
        plant.close()
    rows = run_validation(subject_file, model, names, workers=workers)
    tidy, md = validation_table(rows)
    version = _code_version()
    head = (
        f"# Validation on the OpenSim leg {plant_name}\n\n"
        f"Plant: {Path(subject_file)} ({Path(str(load_opensim_plant_path(subject_file))).name}); controllers' model: "
        f"{model.name} ({'identified here' if ident else model_subject}); code: {version}.\n\n"
        "Each controller is designed on the model and runs behind the supervisor on the OpenSim leg and on "
        "fesknee's plant of the model (leg / fesknee in each cell). Settling: per step [s] (- never); hold: "
        "the 60 s hold succeeds (never out of +-5 deg for more than 1 s).\n\n"
    )
    verdicts = {
        c: verdict([r for r in rows if r["controller"] == c]) for c in dict.fromkeys(r["controller"] for r in rows)
    }

    def write(tmp: Path) -> None:
        (tmp / "validation.md").write_text(head + md)
        keys = list(dict.fromkeys(k for r in tidy for k in r))
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=keys)
        w.writeheader()
        for r in tidy:
            w.writerow({k: (";".join(map(str, v)) if isinstance(v, list) else v) for k, v in r.items()})
        (tmp / "validation.csv").write_text(buf.getvalue())
        payload = {
            "plant": str(subject_file),
            "model": model.name,
            "code": version,
            "rows": tidy,
            "verdicts": {c: {"verdict": v, "reason": why} for c, (v, why) in verdicts.items()},
        }
        if ident is not None:
            payload["identification"] = ident["json"]
        (tmp / "validation.json").write_text(strict_json(payload) + "\n")
        (tmp / "model.toml").write_text(subject_to_toml(model))
        _figures(rows, tmp)

    files = write_output_dir(out, write, command="validate opensim")
    summary = "\n".join(f"{c}: {v} ({why})" for c, (v, why) in verdicts.items())
    return {"files": files, "rows": tidy, "verdicts": verdicts, "summary": summary}


def load_opensim_plant_path(subject_file: str | Path) -> Path:
    """The .osim file an OpenSim subject file names."""
    from ..simulation.opensim.subject import load_opensim_subject

    return load_opensim_subject(subject_file).model_path
