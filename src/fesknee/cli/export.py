"""``fesknee export``: a run's recording as CSV, C3D or Parquet."""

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
    stamp) beside the file, as NAME.samples.csv / NAME.samples.parquet. The run folder is checked
    first (run.json, the recording, the samples table agree: docs/reliability.md); the files are
    written all or nothing.
    """
    from ..files import OutputError, check_output_file, write_output_files
    from ..lab.recording import export_c3d, export_csv
    from ..lab.run_data import read_run

    if not (csv or c3d or parquet):
        raise ValueError("give --csv FILE, --c3d FILE and/or --parquet FILE")
    for opt, p, suffix in (("--csv", csv, ".csv"), ("--c3d", c3d, ".c3d"), ("--parquet", parquet, ".parquet")):
        if p is not None:
            if not (p.parent if str(p.parent) else Path(".")).is_dir():
                raise ValueError(f"{opt} {p}: give a file in an existing folder")
            try:
                check_output_file(p, (suffix,), option=opt)
            except OutputError as exc:
                raise ValueError(str(exc)) from None
    data = read_run(run)
    df, samples = data.recording, data.samples
    targets: dict = {}
    if csv:
        targets[csv] = lambda tmp: export_csv(df, tmp)
        if samples is not None:
            targets[csv.with_name(f"{csv.stem}.samples.csv")] = lambda tmp: export_csv(samples, tmp)
    if c3d:
        targets[c3d] = lambda tmp: export_c3d(df, tmp, data.period_s)
    if parquet:
        targets[parquet] = lambda tmp: df.to_parquet(tmp, index=False)
        if samples is not None:
            targets[parquet.with_name(f"{parquet.stem}.samples.parquet")] = lambda tmp: samples.to_parquet(
                tmp, index=False
            )
    try:
        written = write_output_files(targets)
    except OutputError as exc:
        typer.echo(f"fesknee: error: {exc}", err=True)
        raise typer.Exit(code=1) from None
    n = "" if samples is None else f" and {len(samples)} sensor samples"
    typer.echo(f"{len(df)} periods{n} exported to " + ", ".join(str(p) for p in written))
