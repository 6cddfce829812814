"""``fesknee validate opensim``: every controller, designed on an identified subject, on the OpenSim leg."""

from __future__ import annotations

from pathlib import Path

import typer

from .app import Typer, app, controllers_help, guarded

validate_app = Typer(no_args_is_help=True, help="Validate the controllers on a plant fesknee did not write.")
app.add_typer(validate_app, name="validate")


@validate_app.command("opensim")
@guarded
def validate_opensim_cmd(
    subject_file: Path = typer.Argument(..., help="OpenSim subject file: a TOML with an [opensim] table"),
    out: Path = typer.Option(..., "--out", help="output folder (new, empty, or an earlier fesknee output)"),
    model_subject: str | None = typer.Option(
        None,
        "--model-subject",
        help="the controllers' model: a subject fitted to this leg (fesknee identify opensim --subject-out); "
        "default: identify it first",
    ),
    controllers: str | None = typer.Option(
        None, "--controllers", help=controllers_help("comma-separated, default all of")
    ),
    workers: int = typer.Option(2, "--workers", help="processes the runs are spread over, 1 to 16"),
) -> None:
    """Run each controller (designed on the identified subject) for extension-45, mpc-steps and a 60 s hold on
    the OpenSim leg and on fesknee's plant; write validation.md, validation.csv, validation.json, figures."""
    from ..studies.validation import validate_to_folder

    done = validate_to_folder(subject_file, out, model_subject, controllers, workers)
    typer.echo(done["summary"])
    typer.echo(f"wrote {out}/ ({len(done['files'])} files)")
