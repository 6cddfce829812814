"""``fesknee physiology SUBJECT``: the physiology card, beside its literature bands."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, cast

import typer

from .app import app, guarded

if TYPE_CHECKING:
    from ..model.params import Subject


@app.command("physiology")
@guarded
def physiology(
    subject: str = typer.Argument(..., help="subject name or TOML file (an OpenSim subject file: its leg)"),
    out: Path | None = typer.Option(None, "--out", help="folder for physiology.json, physiology_table.csv, figures"),
    population: str | None = typer.Option(
        None, "--population", help="bands to compare with: able_bodied or sci (default: by subject name)"
    ),
) -> None:
    """Measure the subject's muscles at a simulated dynamometer and compare with the literature."""
    if out is not None:
        from ..files import check_output_dir

        check_output_dir(out)  # before the numerical stack is imported
    from rich.console import Console
    from rich.table import Table

    from ..simulation.plants import load_plant
    from ..studies.physiology import run_physiology

    # an OpenSim plant has what the card asks of a subject: its channels' muscles (the stimulation's), no
    # fatigue, a name, and its own dynamometer (fesknee.simulation.plant.simulate_clamped dispatches to it)
    m, rows = run_physiology(cast("Subject", load_plant(subject)), out, population)
    table = Table(title=f"physiology card: {m.subject} ({rows[0].population} bands)")
    for col in ("property", "value", "unit", "band", "verdict", "source"):
        table.add_column(col, overflow="fold")
    for r in rows:
        table.add_row(r.label, r.value_text, r.unit, f"[{r.low:g}, {r.high:g}]", r.verdict, r.source)
    Console(width=160).print(table)
    n_out = sum(not r.inside for r in rows)
    typer.echo(
        f"{len(rows) - n_out} of {len(rows)} properties inside their band" + (f"; written to {out}" if out else "")
    )
