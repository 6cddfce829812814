"""Core commands: subjects, scenarios, simulate, compare, reproduce (each parses, calls one library
function, prints)."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from ..files import check_output_dir
from ..safetext import rich_text
from .app import RAW_HELP, SET_HELP, angle_or_rest, app, controllers_help, echo, guarded

console = Console()


@app.command("subjects")
@guarded
def subjects(
    name: str | None = typer.Argument(None, help="a shipped subject's name, or a TOML file path"),
    toml: bool = typer.Option(
        False, "--toml", help="print the subject as a TOML file to edit and load (--subject FILE.toml)"
    ),
) -> None:
    """List the shipped subjects, or show one with units and sources (--toml: a loadable copy)."""
    from ..model.params import PARAM_NAMES, list_subjects, load_subject

    if name is None:
        if toml:
            raise ValueError("--toml needs a subject: fesknee subjects NAME --toml > me.toml")
        for n in list_subjects():
            echo(f"{n}\t{load_subject(n).description}")
        return
    s = load_subject(name)
    if toml:
        from ..studies.outputs import subject_toml

        echo(subject_toml(s), nl=False)
        return
    table = Table(title=rich_text(f"{s.name}: {s.description}"))
    for col in ("parameter", "value", "unit", "meaning", "source"):
        table.add_column(col, overflow="fold")
    for full in PARAM_NAMES:
        part, field = full.split(".")
        info = type(getattr(s, part)).model_fields[field]
        unit = (info.json_schema_extra or {}).get("unit", "")
        meaning = (info.description or "").rsplit(" [", 1)[0]
        table.add_row(full, f"{s.get(full):g}", unit, meaning, rich_text(s.sources.get(full, "-")))
    console.print(table)
    echo(f"fesknee subjects {name} --toml > me.toml writes a copy to edit; docs/files.md lists every field")


@app.command("scenarios")
@guarded
def scenarios(
    name: str | None = typer.Argument(None, help="a shipped scenario's name, or a TOML file path"),
    toml: bool = typer.Option(False, "--toml", help="print the scenario's TOML file (a copy to edit and load)"),
) -> None:
    """List the scenarios, or show one: its kind, start, reference, controller (--toml: the file)."""
    from ..studies.outputs import describe_scenario
    from ..studies.scenarios import list_scenarios, load_scenario, scenario_path

    if name is None:
        if toml:
            raise ValueError("--toml needs a scenario: fesknee scenarios NAME --toml > mine.toml")
        for n in list_scenarios():
            sc = load_scenario(n)
            echo(f"{n}\t{sc.kind}\t{sc.description}")
        return
    sc = load_scenario(name)
    if toml:
        echo(scenario_path(name).read_text(), nl=False)
        return
    table = Table(title=rich_text(f"{sc.name} ({sc.kind}): {sc.description}"), show_header=True)
    for col in ("", "value"):
        table.add_column(col, overflow="fold")
    for key, text in describe_scenario(sc):
        table.add_row(key, rich_text(text))
    console.print(table)
    echo(f"fesknee scenarios {name} --toml > mine.toml writes a copy to edit; docs/files.md lists every field")


@app.command("simulate")
@guarded
def simulate(
    scenario: str = typer.Option(..., "--scenario", help="scenario: a shipped name, or a TOML file given as a path"),
    subject: str = typer.Option("healthy", "--subject", help="plant subject: a shipped name, or a TOML file path"),
    out: Path = typer.Option(..., "--out", help="output folder (new, empty, or an earlier fesknee output)"),
    theta0: str | None = typer.Option(
        None,
        "--theta0-deg",
        help="initial knee flexion angle [deg], -10 to 160, or rest (the plant's passive rest angle); "
        "default: the scenario's",
    ),
    duration: float | None = typer.Option(
        None, "--duration-s", help="simulated time [s], at most 3600; default: the scenario's"
    ),
    controller: str | None = typer.Option(
        None, "--controller", help=controllers_help("closed loop, default: the scenario's; one of")
    ),
    model_subject: str | None = typer.Option(
        None, "--model-subject", help="controller's model: name or TOML path (default: the plant's)"
    ),
    seed: int = typer.Option(0, "--seed", help="seed of the measurement noise"),
    noise: float = typer.Option(0.0, "--noise-deg", help="measurement noise sd [deg], 0 to 10"),
    fault: list[str] = typer.Option(
        [], "--fault", help="inject KIND@T[:DURATION], times [s] (repeatable), e.g. sensor-nan@2:0.5"
    ),
    raw: bool = typer.Option(False, "--raw", help=RAW_HELP),
    settings: list[str] = typer.Option([], "--set", help=SET_HELP),
) -> None:
    """Simulate a scenario; write trajectory.csv, metrics.json and figure.png into OUT."""
    check_output_dir(out)  # before the numerical stack is imported
    from ..studies.outputs import simulate_to_folder, summary_line

    done = simulate_to_folder(
        out,
        scenario=scenario,
        subject=subject,
        controller=controller,
        model_subject=model_subject,
        theta0_deg=angle_or_rest(theta0, "--theta0-deg"),
        duration=duration,
        seed=seed,
        noise_deg=noise,
        faults=fault,
        safety="envelope" if raw else "supervised",
        settings=settings,
    )
    echo(summary_line(done.output))
    echo(f"wrote {out}/" + ", ".join(f.name for f in done.files))


@app.command("compare")
@guarded
def compare(
    scenario: str = typer.Option(..., "--scenario", help="closed-loop scenario: a shipped name or a TOML path"),
    controllers: str = typer.Option("pp,mpc,hosm", "--controllers", help=controllers_help("comma-separated, from")),
    subject: str = typer.Option("healthy", "--subject", help="plant subject: a shipped name or a TOML path"),
    model_subject: str | None = typer.Option(
        None, "--model-subject", help="controllers' model: name or TOML path (default: the plant's)"
    ),
    out: Path = typer.Option(..., "--out", help="output folder (new, empty, or an earlier fesknee output)"),
    raw: bool = typer.Option(False, "--raw", help=RAW_HELP),
    settings: list[str] = typer.Option(
        [], "--set", help=SET_HELP + "; NAME:KEY=VALUE sets one compared controller's, KEY=VALUE every one's"
    ),
) -> None:
    """Run several controllers on one scenario: figure.png (all signals), overlay figures and tidy metrics
    tables (CSV, Markdown)."""
    check_output_dir(out)
    from ..studies.compare import compare_controllers

    files = compare_controllers(
        scenario,
        subject,
        controllers,
        out,
        model=model_subject,
        safety="envelope" if raw else "supervised",
        settings=settings,
    )
    echo(f"wrote {out}/" + ", ".join(f.name for f in files))


@app.command("reproduce")
@guarded
def reproduce(
    out: Path = typer.Option(Path("fesknee-report"), "--out", help="report directory"),
    subject: str = typer.Option("healthy", "--subject", help="subject: a shipped name or a TOML file path"),
) -> None:
    """Run the chapter's studies and write the report into OUT."""
    check_output_dir(out)
    from ..model.params import load_subject
    from ..studies.report.build import build_report

    index = build_report(out, load_subject(subject), subject_arg=subject)
    echo(f"report: {index}")
