"""``fesknee robustness``: a Monte-Carlo sweep of the plant's parameters (see ``docs/robustness.md``)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from . import app, guarded


@app.command("robustness")
@guarded
def robustness(
    controller: str = typer.Option(..., "--controller", help="controller name (hosm, hosm-chapter, mpc, pp, pid)"),
    scenario: str = typer.Option(..., "--scenario", help="closed-loop scenario name or TOML file"),
    n: int = typer.Option(..., "--n", help="number of runs"),
    spread: float = typer.Option(
        0.25, "--spread", help="half-width (uniform) or sd (normal) of the factors, in (0, 0.9]"
    ),
    params: str = typer.Option(
        "m,com,I,F_v",
        "--params",
        help="comma-separated parameters to vary: aliases m, com, I, F_v, K_e, F0_q, F0_h or 'table.field'",
    ),
    distribution: str = typer.Option("uniform", "--distribution", help="uniform or normal"),
    seed: int = typer.Option(0, "--seed", help="the sweep's seed: run i draws from child i of SeedSequence(seed)"),
    workers: int | None = typer.Option(None, "--workers", help="local worker processes (default: CPU count)"),
    scheduler: str | None = typer.Option(None, "--scheduler", help="Dask scheduler tcp://HOST:PORT"),
    out: Path = typer.Option(..., "--out", help="output directory (runs.parquet, summary.json, figures)"),
) -> None:
    """Monte-Carlo robustness: run the scenario on N plants drawn around the controller's model.

    Writes DIR/runs.parquet (one row per run), DIR/summary.json and PNG figures. An interrupted sweep
    resumes from DIR/.partial when rerun with the same arguments.
    """
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    from ..studies.robustness import SweepFailed, SweepSpec, check_backend, run_sweep

    check_backend(workers, scheduler)
    names = tuple(p.strip() for p in params.split(",") if p.strip())
    spec = SweepSpec(
        controller=controller, scenario=scenario, n=n, spread=spread, params=names, distribution=distribution, seed=seed
    )
    spec.validate()  # every argument checked before anything is written

    with Progress(
        TextColumn("robustness"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        transient=False,
    ) as bar:
        task = bar.add_task("runs", total=n)

        def progress(done: int, total: int) -> None:
            bar.update(task, completed=done, total=total)

        try:
            res = run_sweep(spec, out, workers=workers, scheduler=scheduler, progress=progress)
        except SweepFailed as exc:
            bar.stop()
            typer.echo(f"fesknee: error: {exc}; the finished runs are kept in {out}/.partial", err=True)
            raise typer.Exit(code=1) from None
    s = res.summary
    if s["errors"] == s["runs"]:
        first = res.table["error"].iloc[0]
        typer.echo(f"fesknee: error: every run failed (first: {first}); see {out}/runs.parquet", err=True)
        raise typer.Exit(code=1)
    rmse = s["rmse_deg"]
    typer.echo(
        f"{s['successes']}/{s['runs']} runs succeeded ({100 * s['success_rate']:.1f} %); "
        f"RMSE median {rmse['median']:.3g} deg, p95 {rmse['p95']:.3g} deg; "
        f"{res.computed} computed, {res.reused} resumed, {s['total_time_s']:.1f} s"
    )
    if s["errors"]:
        typer.echo(f"{s['errors']} run(s) could not be simulated: see the 'error' column", err=True)
    typer.echo(f"wrote {out}/runs.parquet, summary.json, rmse_hist.png, settling_hist.png, params_vs_rmse.png")
