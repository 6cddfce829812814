"""Core commands: subjects, scenarios, simulate, reproduce."""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.table import Table

from ..model.params import PARAM_NAMES, Subject, list_subjects, load_subject
from ..studies.scenarios import list_scenarios, load_scenario
from . import UserError, app, guarded

console = Console()


@app.command("subjects")
@guarded
def subjects(name: str | None = typer.Argument(None, help="subject name or TOML file to show")) -> None:
    """List the shipped subjects, or show one with units and sources."""
    if name is None:
        for n in list_subjects():
            typer.echo(f"{n}\t{load_subject(n).description}")
        return
    s = load_subject(name)
    table = Table(title=f"{s.name}: {s.description}")
    for col in ("parameter", "value", "unit", "meaning", "source"):
        table.add_column(col, overflow="fold")
    for full in PARAM_NAMES:
        part, field = full.split(".")
        info = type(getattr(s, part)).model_fields[field]
        unit = (info.json_schema_extra or {}).get("unit", "")
        meaning = (info.description or "").rsplit(" [", 1)[0]
        table.add_row(full, f"{s.get(full):g}", unit, meaning, s.sources.get(full, "-"))
    console.print(table)


@app.command("scenarios")
@guarded
def scenarios() -> None:
    """List the scenarios."""
    for n in list_scenarios():
        sc = load_scenario(n)
        typer.echo(f"{n}\t{sc.kind}\t{sc.description}")


def json_ready(value):
    """``value`` with numpy scalars as Python numbers and NaN / infinity as null (strict JSON)."""
    import math

    import numpy as np

    if isinstance(value, dict):
        return {str(k): json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def write_outputs(
    out: Path, result, metrics: dict, title: str, others: dict | None = None, extra_columns: tuple[str, ...] = ()
) -> None:
    """Write trajectory.csv, metrics.json and figure.png into ``out`` atomically (all or nothing)."""
    from ..studies.figures import plot_trajectory

    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".fesknee-", dir=out.parent))
    try:
        result.resample(max(1, int(round(0.01 / (result.time[1] - result.time[0]))))).write_csv(
            tmp / "trajectory.csv", extra_columns
        )
        (tmp / "metrics.json").write_text(json.dumps(json_ready(metrics), indent=2, allow_nan=False))
        for name, other in (others or {}).items():
            if len(other.time) > 1 and other.time[1] - other.time[0] >= 0.0099:
                other.write_csv(tmp / f"trajectory_{name}.csv")
        plot_trajectory(
            result, title, {k: v for k, v in (others or {}).items() if not k.endswith("kHz")}, tmp / "figure.png"
        )
        out.mkdir(parents=True, exist_ok=True)
        for f in tmp.iterdir():
            f.replace(out / f.name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def run_scenario(scenario_name: str, subject: Subject, theta0: float | None, duration: float | None, **options):
    """Run a scenario by kind; returns the study output."""
    from ..studies import open_loop

    sc = load_scenario(scenario_name)
    if sc.kind == "open-loop":
        return sc, open_loop.run_pendulum(sc, subject, theta0, duration)
    if sc.kind == "reduced-vs-full":
        return sc, open_loop.run_reduced_vs_full(sc, subject, theta0, duration)
    from ..studies.closed_loop import run_closed_loop

    return sc, run_closed_loop(sc, subject, theta0_deg=theta0, duration=duration, **options)


@app.command("simulate")
@guarded
def simulate(
    scenario: str = typer.Option(..., "--scenario", help="scenario name or TOML file"),
    subject: str = typer.Option("healthy", "--subject", help="plant subject: name or TOML file"),
    out: Path = typer.Option(..., "--out", help="output directory"),
    theta0: float | None = typer.Option(None, "--theta0", help="initial knee angle [deg]"),
    duration: float | None = typer.Option(None, "--duration", help="simulated time [s]"),
    controller: str | None = typer.Option(None, "--controller", help="closed loop: hosm, hosm-chapter, mpc, pp, pid"),
    model_subject: str | None = typer.Option(
        None, "--model-subject", help="controller's model: name or TOML (default: the plant's)"
    ),
    seed: int = typer.Option(0, "--seed", help="seed of the measurement noise"),
    noise: float = typer.Option(0.0, "--noise-deg", help="measurement noise sd [deg]"),
    fault: list[str] = typer.Option([], "--fault", help="inject KIND@T[:DURATION] (repeatable), e.g. sensor-nan@2:0.5"),
) -> None:
    """Simulate a scenario; write trajectory.csv, metrics.json and figure.png into OUT."""
    _check_run_args(theta0, duration, noise)
    from ..safety.faults import parse_fault

    faults = [parse_fault(f) for f in fault]
    plant = load_subject(subject)
    model = load_subject(model_subject) if model_subject else None
    sc = load_scenario(scenario)
    if sc.kind != "closed-loop" and (controller or model_subject or faults):
        raise UserError(f"scenario '{sc.name}' is open loop: --controller, --model-subject and --fault do not apply")
    options = (
        dict(controller=controller, model=model, seed=seed, noise_deg=noise, faults=faults)
        if sc.kind == "closed-loop"
        else {}
    )
    _check_controller(controller)
    sc, output = run_scenario(scenario, plant, theta0, duration, **options)
    extra = ("s",) if "s" in output.result.extra else ()
    write_outputs(out, output.result, output.metrics, f"{sc.name} — {plant.name}", output.others, extra)
    typer.echo(f"wrote {out}/trajectory.csv, metrics.json, figure.png")


def _check_run_args(theta0, duration, noise=0.0):
    if duration is not None and not duration > 0:
        raise UserError(f"--duration must be > 0 s, got {duration}")
    if theta0 is not None and not -10 <= theta0 <= 160:
        raise UserError(f"--theta0 must be within [-10, 160] deg, got {theta0}")
    if not 0 <= noise <= 10:
        raise UserError(f"--noise-deg must be within [0, 10] deg, got {noise}")


def _check_controller(name):
    from ..control.registry import controller_names

    if name is not None and name not in controller_names():
        raise UserError(f"unknown controller '{name}': use one of {', '.join(controller_names())}")


@app.command("compare")
@guarded
def compare(
    scenario: str = typer.Option(..., "--scenario", help="closed-loop scenario name or TOML file"),
    controllers: str = typer.Option("pp,mpc,hosm", "--controllers", help="comma-separated controller names"),
    subject: str = typer.Option("healthy", "--subject", help="plant subject"),
    model_subject: str | None = typer.Option(None, "--model-subject", help="controllers' model"),
    out: Path = typer.Option(..., "--out", help="output directory"),
) -> None:
    """Run several controllers on one scenario: overlay figures and a metrics table (CSV, Markdown)."""
    from ..studies.compare import compare_controllers

    names = [c.strip() for c in controllers.split(",") if c.strip()]
    for n in names:
        _check_controller(n)
    sc = load_scenario(scenario)
    if sc.kind != "closed-loop":
        raise UserError(f"scenario '{sc.name}' is not closed loop")
    plant = load_subject(subject)
    model = load_subject(model_subject) if model_subject else None
    files = compare_controllers(sc, plant, names, out, model=model)
    typer.echo("wrote " + ", ".join(str(f) for f in files))


@app.command("reproduce")
@guarded
def reproduce(
    out: Path = typer.Option(Path("fesknee-report"), "--out", help="report directory"),
    subject: str = typer.Option("healthy", "--subject", help="subject name or TOML file"),
) -> None:
    """Run the chapter's studies and write the report into OUT."""
    from ..studies.report import build_report

    index = build_report(out, load_subject(subject), subject_arg=subject)
    typer.echo(f"report: {index}")
