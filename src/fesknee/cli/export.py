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
    """Export a run's recording (also a killed run's, read up to its last period).

    --csv and --parquet also write the run's samples table (every sensor sample with its own time
    stamp) beside the file, as NAME.samples.csv / NAME.samples.parquet.
    """
    import json

    from ..control.base import DEFAULT_PERIOD_S  # here, not at the top: fesknee --help imports no model
    from ..lab.recording import export_c3d, export_csv, read_recording, read_samples

    if not (csv or c3d or parquet):
        raise ValueError("give --csv FILE, --c3d FILE and/or --parquet FILE")
    for opt, p in (("--csv", csv), ("--c3d", c3d), ("--parquet", parquet)):
        if p is not None and (p.is_dir() or not p.parent.is_dir()):
            raise ValueError(f"{opt} {p}: give a file in an existing folder")
    df = read_recording(run)
    folder = run if run.is_dir() else run.parent
    try:
        samples = read_samples(folder)
    except ValueError:  # a recording from before the samples table
        samples = None
    written = []
    period = DEFAULT_PERIOD_S
    meta = (run / "run.json") if run.is_dir() else run.parent / "run.json"
    if meta.is_file():
        period = float(json.loads(meta.read_text()).get("period_s") or period)
    if csv:
        export_csv(df, csv)
        written.append(csv)
        if samples is not None:
            written.append(export_csv(samples, csv.with_name(f"{csv.stem}.samples.csv")))
    if c3d:
        export_c3d(df, c3d, period)
        written.append(c3d)
    if parquet:
        df.to_parquet(parquet, index=False)
        written.append(parquet)
        if samples is not None:
            out = parquet.with_name(f"{parquet.stem}.samples.parquet")
            samples.to_parquet(out, index=False)
            written.append(out)
    n = "" if samples is None else f" and {len(samples)} sensor samples"
    typer.echo(f"{len(df)} periods{n} exported to " + ", ".join(str(p) for p in written))
