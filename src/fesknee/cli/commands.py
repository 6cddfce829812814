"""Core commands: subjects, scenarios, simulate, compare, reproduce (each parses, calls one library
function, prints)."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from ..model.params import PARAM_NAMES, list_subjects, load_subject
from ..studies.scenarios import list_scenarios, load_scenario
from . import app, guarded

console = Console()


@app.command("subjects")
@guarded
def subjects(name: str | None = typer.Argument(None, help="a shipped subject's name, or a TOML file path")) -> None:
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
    """``value`` with numpy scalars as Python numbers and NaN / infinity as null.

    Kept for ``fesknee identify``; new outputs use :func:`fesknee.files.strict_json`, which refuses
    a non-finite number instead of hiding it as null."""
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


@app.command("simulate")
@guarded
def simulate(
    scenario: str = typer.Option(..., "--scenario", help="scenario: a shipped name, or a TOML file given as a path"),
    subject: str = typer.Option("healthy", "--subject", help="plant subject: a shipped name, or a TOML file path"),
    out: Path = typer.Option(..., "--out", help="output folder (new, empty, or an earlier fesknee output)"),
    theta0: float | None = typer.Option(None, "--theta0", help="initial knee angle [deg], -10 to 160"),
    duration: float | None = typer.Option(None, "--duration", help="simulated time [s], at most 600"),
    controller: str | None = typer.Option(None, "--controller", help="closed loop: a registered controller name"),
    model_subject: str | None = typer.Option(
        None, "--model-subject", help="controller's model: name or TOML path (default: the plant's)"
    ),
    seed: int = typer.Option(0, "--seed", help="seed of the measurement noise"),
    noise: float = typer.Option(0.0, "--noise-deg", help="measurement noise sd [deg], 0 to 10"),
    fault: list[str] = typer.Option(
        [], "--fault", help="inject KIND@T[:DURATION] [s] (repeatable), e.g. sensor-nan@2:0.5"
    ),
) -> None:
    """Simulate a scenario; write trajectory.csv, metrics.json and figure.png into OUT."""
    from ..studies.outputs import simulate_to_folder

    done = simulate_to_folder(
        out,
        scenario=scenario,
        subject=subject,
        controller=controller,
        model_subject=model_subject,
        theta0_deg=theta0,
        duration=duration,
        seed=seed,
        noise_deg=noise,
        faults=fault,
    )
    typer.echo(f"wrote {out}/" + ", ".join(f.name for f in done.files))


@app.command("compare")
@guarded
def compare(
    scenario: str = typer.Option(..., "--scenario", help="closed-loop scenario: a shipped name or a TOML path"),
    controllers: str = typer.Option("pp,mpc,hosm", "--controllers", help="comma-separated controller names"),
    subject: str = typer.Option("healthy", "--subject", help="plant subject: a shipped name or a TOML path"),
    model_subject: str | None = typer.Option(None, "--model-subject", help="controllers' model: name or TOML path"),
    out: Path = typer.Option(..., "--out", help="output folder (new, empty, or an earlier fesknee output)"),
) -> None:
    """Run several controllers on one scenario: overlay figures and tidy metrics tables (CSV, Markdown)."""
    from ..studies.compare import compare_controllers

    files = compare_controllers(scenario, subject, controllers, out, model=model_subject)
    typer.echo(f"wrote {out}/" + ", ".join(f.name for f in files))


@app.command("reproduce")
@guarded
def reproduce(
    out: Path = typer.Option(Path("fesknee-report"), "--out", help="report directory"),
    subject: str = typer.Option("healthy", "--subject", help="subject: a shipped name or a TOML file path"),
) -> None:
    """Run the chapter's studies and write the report into OUT."""
    from ..studies.report import build_report

    index = build_report(out, load_subject(subject), subject_arg=subject)
    typer.echo(f"report: {index}")
