"""``fesknee robustness``: a Monte-Carlo sweep of the plant's parameters (see ``docs/robustness.md``)."""

from __future__ import annotations

from pathlib import Path

import typer

from .app import RAW_HELP, SET_HELP, UserError, app, controllers_help, guarded

OPENSIM_PARAMS = (
    "shank_mass,quadriceps_max_isometric_force,quadriceps_optimal_fiber_length,quadriceps_tendon_slack_length"
)
"""``--params`` on an OpenSim leg when none are given: the segment's mass and the quadriceps' architecture."""


@app.command("robustness")
@guarded
def robustness(
    controller: str = typer.Option(..., "--controller", help=controllers_help("a registered controller")),
    scenario: str = typer.Option(..., "--scenario", help="closed-loop scenario: a shipped name or a TOML file path"),
    n: int = typer.Option(..., "--n", help="number of runs"),
    subject: str = typer.Option(
        "healthy",
        "--subject",
        help="the controller's model (a shipped name or a TOML path): plants are drawn around it; or an OpenSim "
        "subject file: the plants are that leg with its own parameters drawn (then give --model-subject)",
    ),
    model_subject: str | None = typer.Option(
        None, "--model-subject", help="the controller's model when --subject is an OpenSim leg (name or TOML path)"
    ),
    spread: float = typer.Option(
        0.25, "--spread", help="half-width (uniform) or sd (normal) of the factors, in (0, 0.9] [1]"
    ),
    params: str | None = typer.Option(
        None,
        "--params",
        help="comma-separated parameters to vary: aliases m, com, I, F_v, K_e, F0_q, F0_h or 'table.field' "
        "(default m,com,I,F_v); on an OpenSim leg its [opensim.scale] names (default shank_mass and the "
        "quadriceps' max_isometric_force, optimal_fiber_length, tendon_slack_length)",
    ),
    distribution: str = typer.Option("uniform", "--distribution", help="uniform or normal"),
    seed: int = typer.Option(0, "--seed", help="the sweep's seed: run i draws from child i of SeedSequence(seed)"),
    workers: int | None = typer.Option(None, "--workers", help="local worker processes (default: CPU count)"),
    batch: int = typer.Option(
        250, "--batch", help="runs simulated together in lockstep per task (the results do not depend on it)"
    ),
    scheduler: str | None = typer.Option(
        None,
        "--scheduler",
        help="Dask scheduler: tls://HOST:PORT (with the --tls-* files), or tcp://127.0.0.1:PORT on this machine",
    ),
    tls_ca_file: Path | None = typer.Option(None, "--tls-ca-file", help="tls://: CA certificate (PEM) to trust"),
    tls_cert: Path | None = typer.Option(None, "--tls-cert", help="tls://: this client's certificate (PEM)"),
    tls_key: Path | None = typer.Option(None, "--tls-key", help="tls://: this client's private key (PEM)"),
    insecure: bool = typer.Option(
        False,
        "--insecure",
        help="allow a plain tcp:// scheduler on another machine (whoever answers there can run code here; "
        "refused without this)",
    ),
    out: Path = typer.Option(..., "--out", help="output folder (runs.parquet, summary.json, figures)"),
    raw: bool = typer.Option(False, "--raw", help=RAW_HELP),
    settings: list[str] = typer.Option([], "--set", help=SET_HELP),
) -> None:
    """Monte-Carlo robustness: run the scenario on N plants drawn around the controller's model.

    Writes DIR/runs.parquet (one row per run), DIR/summary.json and PNG figures. An interrupted sweep
    resumes from DIR/.partial when rerun with the same arguments.
    """
    import warnings

    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    from ..files import check_output_dir

    check_output_dir(out)  # before the numerical stack is imported
    from ..studies.robustness.backends import check_backend
    from ..studies.robustness.spec import SchedulerSecurityWarning, SweepFailed, SweepSpec, distribution_name
    from ..studies.robustness.sweep import run_sweep

    security = {"ca_file": tls_ca_file, "cert": tls_cert, "key": tls_key}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", SchedulerSecurityWarning)
        check_backend(workers, scheduler, security, insecure)
    for w in caught:
        typer.echo(f"fesknee: warning: {w.message}", err=True)
    from ..model.params import ParameterError, subject_path
    from ..simulation.opensim.subject import is_opensim_file

    try:
        leg = subject if is_opensim_file(subject_path(subject)) else None
    except ParameterError:
        leg = None  # an unknown name: SweepSpec.validate says so
    if leg is None and model_subject is not None:
        raise UserError("--model-subject is for an OpenSim --subject: otherwise --subject is the controller's model")
    if leg is not None:
        if model_subject is None:
            raise UserError(
                f"--subject {subject} is an OpenSim leg: the controller needs a fesknee model of it -- give "
                "--model-subject (fesknee identify opensim fits one)"
            )
        subject = str(model_subject)
    default = OPENSIM_PARAMS if leg is not None else "m,com,I,F_v"
    names = tuple(p.strip() for p in (params or default).split(",") if p.strip())
    spec = SweepSpec(
        controller=controller,
        scenario=scenario,
        n=n,
        spread=spread,
        params=names,
        distribution=distribution_name(distribution),
        seed=seed,
        subject=subject,
        safety="envelope" if raw else "supervised",
        plant=leg,
        controller_options=tuple(settings),
    )
    if batch < 1:
        raise UserError(f"--batch must be a positive number of runs, got {batch}")
    spec.validate()  # every argument checked before anything is written
    check_output_dir(out)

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
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", SchedulerSecurityWarning)  # already said
                res = run_sweep(
                    spec,
                    out,
                    workers=workers,
                    scheduler=scheduler,
                    progress=progress,
                    security=security,
                    batch=batch,
                    insecure=insecure,
                )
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
    causes = ", ".join(f"{k} {v}" for k, v in s["failures"]["by_cause"].items() if v) or "none"
    median = f"{rmse['median']:.3g}" if rmse["median"] is not None else "-"
    p95 = f"{rmse['p95']:.3g}" if rmse["p95"] is not None else "-"
    typer.echo(
        f"{spec.controller} ({s['safety']}): {s['successes']}/{s['runs']} runs succeeded "
        f"({100 * s['success_rate']:.1f} %); failures by cause: {causes}; "
        f"RMSE median {median} deg, p95 {p95} deg; "
        f"{res.computed} computed, {res.reused} resumed, {s['total_time_s']:.1f} s"
    )
    if s["invalid_plants"]:
        valid = s["success_rate_valid_plants"]
        typer.echo(
            f"{s['invalid_plants']} drawn plant(s) refused by the subject schema (not simulated); "
            f"{'-' if valid is None else f'{100 * valid:.1f} %'} of the valid plants succeeded",
            err=True,
        )
    if s["errors"]:
        typer.echo(f"{s['errors']} run(s) could not be simulated: see the 'error' column", err=True)
    typer.echo(f"wrote {out}/" + ", ".join(f.name for f in res.files))
