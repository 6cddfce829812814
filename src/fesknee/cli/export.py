"""``fesknee export``: a run's recording as CSV or C3D."""

from __future__ import annotations

from pathlib import Path

import typer

from .app import app, guarded


@app.command("export")
@guarded
def export(
    run: Path = typer.Argument(..., help="run folder (fesknee run --out), or its recording file"),
    csv: Path | None = typer.Option(None, "--csv", help="write the recording as CSV here"),
    c3d: Path | None = typer.Option(None, "--c3d", help="write angles [deg] and stimulation (mA, us) as C3D here"),
    parquet: Path | None = typer.Option(
        None, "--parquet", help="write the recording as Parquet here (e.g. a killed run's)"
    ),
) -> None:
    """Export a run's recording (also a killed run's, read up to its last period)."""
    import json

    from ..lab.recording import export_c3d, export_csv, read_recording

    if not (csv or c3d or parquet):
        raise ValueError("give --csv FILE, --c3d FILE and/or --parquet FILE")
    for opt, p in (("--csv", csv), ("--c3d", c3d), ("--parquet", parquet)):
        if p is not None and (p.is_dir() or not p.parent.is_dir()):
            raise ValueError(f"{opt} {p}: give a file in an existing folder")
    df = read_recording(run)
    period = 0.01
    meta = (run / "run.json") if run.is_dir() else run.parent / "run.json"
    if meta.is_file():
        period = float(json.loads(meta.read_text()).get("period_s") or period)
    if csv:
        export_csv(df, csv)
    if c3d:
        export_c3d(df, c3d, period)
    if parquet:
        df.to_parquet(parquet, index=False)
    typer.echo(f"{len(df)} periods exported to " + ", ".join(str(p) for p in (csv, c3d, parquet) if p))
