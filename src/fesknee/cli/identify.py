"""Identification commands: ``fesknee identify ...`` and ``fesknee synth ...``.

``fesknee identify pendulum FILE`` fits the passive pendulum (Eq. 11) to a
pendulum-test recording (C3D or CSV) and writes a JSON of the identified
values and clinical metrics, a subject TOML ready for ``fesknee simulate`` and
a figure of the measured against the re-simulated angle. ``fesknee synth
pendulum`` writes realistic synthetic trials. Input is validated completely
before anything is written; every file is written to a temporary name and
renamed, so a rejected input leaves nothing behind.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Optional

import typer

from ..identification.workflow import identify_recording, subject_from_fit
from . import UserError, app, guarded
from .commands import json_ready

identify_app = typer.Typer(no_args_is_help=True, help="Identify subject parameters from experiments (Section 2.3).")
synth_app = typer.Typer(no_args_is_help=True, help="Write synthetic experiments (for tests and demonstrations).")
app.add_typer(identify_app, name="identify")
app.add_typer(synth_app, name="synth")

ISSUE4_KEYS = (
    "F_v",
    "K_e",
    "F_v_sd_percent",
    "K_e_sd_percent",
    "fit_rmse_deg",
    "first_swing_deg",
    "plateau_deg",
    "relaxation_index",
    "n_oscillations",
)
"""The JSON keys of ``identify pendulum`` with the chapter's structure."""


def _emit_json(payload: dict, out: Path | None) -> None:
    """Print ``payload`` as JSON and, with ``out``, write it there atomically."""
    from ..identification.io import atomic_write

    text = json.dumps(json_ready(payload), indent=2, default=str)
    typer.echo(text)
    if out is not None:
        atomic_write(out, lambda tmp: Path(tmp).write_text(text + "\n"))


def _segment(body_mass, height, sex, inertia, mass, com):
    from ..identification.anthropometry import de_leva_shank_foot

    anthro = body_mass is not None or height is not None
    direct = inertia is not None or mass is not None or com is not None
    if anthro and direct:
        raise UserError("give either --body-mass and --height (de Leva) or --inertia, --mass and --com, not both")
    if anthro:
        if body_mass is None or height is None:
            raise UserError("--body-mass and --height go together (de Leva 1996 needs both)")
        sf = de_leva_shank_foot(body_mass, height, sex)
        src = f"de Leva (1996) from body mass {body_mass:g} kg, height {height:g} m, {sex}"
        return (sf.inertia, sf.mass, sf.com_distance), src
    if direct:
        if None in (inertia, mass, com):
            raise UserError("--inertia, --mass and --com go together")
        for name, v, lo, hi in (("--inertia", inertia, 0, 5), ("--mass", mass, 0, 50), ("--com", com, 0, 1)):
            if not lo < v <= hi:
                raise UserError(f"{name} must be in ({lo}, {hi}], got {v:g}")
        return (inertia, mass, com), "given on the command line"
    raise UserError(
        "give the shank's inertial parameters: --body-mass KG --height M [--sex], or --inertia KG_M2 --mass KG --com M"
    )


def _echo_warnings(caught) -> list[str]:
    out = []
    for w in caught:
        msg = str(w.message)
        if msg not in out:
            out.append(msg)
            typer.echo(f"fesknee: warning: {msg}", err=True)
    return out


@identify_app.command("pendulum")
@guarded
def identify_pendulum(
    file: Path = typer.Argument(..., help="pendulum-test recording: .c3d, or .csv with markers or time,theta_deg"),
    markers: str = typer.Option("HIP,KNEE,ANKLE", "--markers", help="hip, knee and ankle marker labels"),
    units: str | None = typer.Option(None, "--units", help="marker units, mm or m (default: the C3D's, mm for CSV)"),
    body_mass: float | None = typer.Option(None, "--body-mass", help="body mass (kg) (de Leva 1996)"),
    height: float | None = typer.Option(None, "--height", help="stature (m) (de Leva 1996)"),
    sex: str = typer.Option("male", "--sex", help="male or female (de Leva 1996)"),
    inertia: float | None = typer.Option(None, "--inertia", help="I about the knee (kg m^2)"),
    mass: float | None = typer.Option(None, "--mass", help="shank-and-foot mass (kg)"),
    com: float | None = typer.Option(None, "--com", help="knee to centre of mass (m)"),
    release_time: float | None = typer.Option(None, "--release-time", help="release (s) (default: detected)"),
    out: Path | None = typer.Option(None, "--out", help="JSON of identified values (default: print only)"),
    subject_out: Path | None = typer.Option(None, "--subject-out", help="subject TOML for fesknee simulate"),
    figure: Path | None = typer.Option(
        None, "--figure", help="PNG of measured vs re-simulated angle (default: next to --out)"
    ),
    base_subject: str = typer.Option(
        "healthy", "--base-subject", help="subject whose geometry and muscles the TOML keeps"
    ),
    cutoff: float | None = typer.Option(None, "--cutoff", help="low-pass cutoff (Hz) (default 5)"),
    passive: str = typer.Option(
        "chapter", "--passive", help="passive structure: chapter, rest-angle, baseline-torque, or auto (AIC/BIC)"
    ),
    refine: bool | None = typer.Option(
        None, "--refine/--no-refine", help="trajectory refinement (default: on unless --passive chapter)"
    ),
    criterion: str = typer.Option("bic", "--criterion", help="aic or bic, for --passive auto"),
    thigh_inclination: float | None = typer.Option(
        None,
        "--thigh-inclination",
        help="thigh below horizontal (deg) (default: from the hip and knee markers; 0 for a time,theta_deg file)",
    ),
) -> None:
    """Fit F_v and K_e (Eq. 11) to a pendulum test; print and write the JSON, TOML and figure."""
    from ..identification.io import read_recording
    from ..identification.kinematics import DEFAULT_CUTOFF_HZ
    from ..identification.pendulum import STRUCTURES
    from ..model.params import load_subject

    labels = tuple(m.strip() for m in markers.split(",") if m.strip())
    if len(labels) != 3:
        raise UserError(f"--markers needs three labels (hip, knee, ankle), got '{markers}'")
    if units is not None and units.lower() not in ("mm", "m"):
        raise UserError(f"--units must be mm or m, got '{units}'")
    if sex.lower() not in ("male", "female"):
        raise UserError(f"--sex must be male or female, got '{sex}'")
    if passive != "auto" and passive not in STRUCTURES:
        raise UserError(f"unknown --passive '{passive}': use {', '.join(STRUCTURES)} or auto")
    if criterion.lower() not in ("aic", "bic"):
        raise UserError(f"--criterion must be aic or bic, got '{criterion}'")
    for p in (out, subject_out, figure):
        if p is not None and p.exists() and p.is_dir():
            raise UserError(f"{p} is a directory; give a file name")
    if out is not None and out.suffix.lower() != ".json":
        raise UserError(f"--out must be a .json file, got {out}")
    if subject_out is not None and subject_out.suffix.lower() != ".toml":
        raise UserError(f"--subject-out must be a .toml file, got {subject_out}")
    if figure is not None and figure.suffix.lower() != ".png":
        raise UserError(f"--figure must be a .png file, got {figure}")
    if thigh_inclination is not None and not -45 <= thigh_inclination <= 45:
        raise UserError(f"--thigh-inclination must be within [-45, 45] deg, got {thigh_inclination:g}")
    seg, seg_source = _segment(body_mass, height, sex.lower(), inertia, mass, com)
    base = load_subject(base_subject)
    fc = DEFAULT_CUTOFF_HZ if cutoff is None else cutoff

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rec = read_recording(file, labels, units)
        result = identify_recording(
            rec,
            seg,
            passive=passive,
            release_time=release_time,
            cutoff=fc,
            refine=refine,
            criterion=criterion.lower(),
            inclination_deg=thigh_inclination,
        )
    notes = _echo_warnings(caught)
    fit = result["fit"]
    payload = result["json"]
    if thigh_inclination is not None:
        incl_source = "given with --thigh-inclination"
    elif rec.inclination_deg is not None:
        incl_source = f"median thigh inclination in {file.name} (hip and knee markers)"
    else:
        incl_source = "assumed horizontal (0): a knee-angle file gives no thigh inclination"
    subject = subject_from_fit(base, fit, seg, seg_source, file, incl_source) if subject_out is not None else None
    # all validated: write (each file atomically)
    from ..identification.io import atomic_write

    _emit_json(payload, out)
    if subject_out is not None:
        from ..model.params import subject_to_toml

        header = f"# fesknee subject identified from {file.name} (fesknee identify pendulum)\n" + "".join(
            f"# warning: {n}\n" for n in notes
        )
        toml_text = header + subject_to_toml(subject)
        atomic_write(subject_out, lambda tmp: Path(tmp).write_text(toml_text))
    fig_path = figure if figure is not None else (out.with_suffix(".png") if out is not None else None)
    if fig_path is not None:
        from ..identification.plots import plot_pendulum_fit

        atomic_write(fig_path, lambda tmp: plot_pendulum_fit(result, tmp, title=file.name))


def _read_table(path: Path, columns: tuple[str, ...]):
    import pandas as pd

    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    try:
        df = pd.read_csv(path)
    except Exception as exc:
        raise UserError(f"{path}: not a readable CSV file ({exc})") from None
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise UserError(f"{path}: missing column(s) {', '.join(missing)} (columns: {', '.join(map(str, df.columns))})")
    try:
        return [df[c].to_numpy(dtype=float) for c in columns]
    except ValueError:
        raise UserError(f"{path}: non-numeric values in {', '.join(columns)}") from None


@identify_app.command("geometry")
@guarded
def identify_geometry(
    table: Path = typer.Argument(..., help="CSV with theta_deg, L_q, L_h (m) (muscle-tendon lengths)"),
    out: Path | None = typer.Option(None, "--out", help="JSON of the fitted geometry"),
    folds: int = typer.Option(5, "--folds", help="cross-validation folds"),
) -> None:
    """Fit L_0, r, L_iq, L_ii (Table 1) to muscle lengths by Levenberg-Marquardt, cross-validated."""
    from ..identification.geometry_fit import cross_validate_geometry, fit_geometry

    th, lq, lh = _read_table(table, ("theta_deg", "L_q", "L_h"))
    if not 2 <= folds <= len(th):
        raise UserError(f"--folds must be between 2 and the number of rows ({len(th)}), got {folds}")
    fit = fit_geometry(th, lq, lh)
    payload = {**fit.as_dict(), "cross_validation": cross_validate_geometry(th, lq, lh, folds=folds)}
    _emit_json(payload, out)


@identify_app.command("force-length")
@guarded
def identify_force_length(
    table: Path = typer.Argument(..., help="CSV with theta_deg and force_N (or torque_Nm)"),
    muscle: str = typer.Option("quadriceps", "--muscle", help="quadriceps or hamstrings"),
    subject: str = typer.Option("healthy", "--subject", help="subject whose geometry gives the muscle length"),
    out: Path | None = typer.Option(None, "--out", help="JSON of F_max and b_l"),
) -> None:
    """Fit b_l of Eq. 12 (and F_max) to isometric forces or torques at several knee angles."""
    import pandas as pd

    from ..identification.force_length import fit_force_length
    from ..model.params import load_subject

    if muscle not in ("quadriceps", "hamstrings"):
        raise UserError(f"--muscle must be quadriceps or hamstrings, got '{muscle}'")
    g = load_subject(subject).geometry
    if not table.exists():
        raise FileNotFoundError(f"{table}: no such file")
    cols = list(pd.read_csv(table, nrows=0).columns)
    kind = "force" if "force_N" in cols else "torque" if "torque_Nm" in cols else None
    if kind is None:
        raise UserError(f"{table}: needs theta_deg and force_N or torque_Nm columns (columns: {', '.join(cols)})")
    th, y = _read_table(table, ("theta_deg", "force_N" if kind == "force" else "torque_Nm"))
    payload = {"muscle": muscle, **fit_force_length(th, y, g, muscle, kind=kind)}
    _emit_json(payload, out)


@synth_app.command("pendulum")
@guarded
def synth_pendulum_cmd(
    subject: str = typer.Option("healthy", "--subject", help="subject name or TOML file"),
    theta0: float = typer.Option(45.0, "--theta0", help="release angle (deg)"),
    noise_mm: float = typer.Option(1.0, "--noise-mm", help="marker noise sd per coordinate (mm)"),
    rate: float = typer.Option(50.0, "--rate", help="sampling rate (Hz)"),
    out: Path = typer.Option(..., "--out", help="output file: .c3d or .csv"),
    duration: float = typer.Option(20.0, "--duration", help="swing recorded after release (s)"),
    seed: int = typer.Option(0, "--seed", help="random seed"),
    gaps: int = typer.Option(0, "--gaps", help="number of marker gaps"),
    gap_frames: int = typer.Option(3, "--gap-frames", help="frames per gap"),
    markers: str = typer.Option("HIP,KNEE,ANKLE", "--markers", help="marker labels"),
    passive: str = typer.Option("chapter", "--passive", help="chapter, rest-angle or baseline-torque"),
    viscosity: float | None = typer.Option(None, "--viscosity", help="F_v (N m s/rad) (default: subject's)"),
    stiffness: float | None = typer.Option(None, "--stiffness", help="K_e (N m/rad) (default: subject's)"),
    rest_angle: float | None = typer.Option(None, "--rest-angle", help="theta_r (deg) (rest-angle)"),
    baseline_torque: float | None = typer.Option(None, "--baseline-torque", help="tau_0 (N m) (baseline-torque)"),
    thigh_inclination: float = typer.Option(0.0, "--thigh-inclination", help="thigh below horizontal (deg)"),
) -> None:
    """Write a synthetic pendulum test (markers with noise, optional gaps) as C3D or CSV."""
    import numpy as np

    from ..identification.io import write_c3d, write_csv
    from ..identification.synth import synth_pendulum
    from ..model.params import load_subject

    if out.suffix.lower() not in (".c3d", ".csv"):
        raise UserError(f"--out must end in .c3d or .csv, got {out}")
    if not -10 <= theta0 <= 160:
        raise UserError(f"--theta0 must be within [-10, 160] deg, got {theta0:g}")
    if not 0 <= noise_mm <= 50:
        raise UserError(f"--noise-mm must be within [0, 50] mm, got {noise_mm:g}")
    if not 5 <= rate <= 2000:
        raise UserError(f"--rate must be within [5, 2000] Hz, got {rate:g}")
    if not 0 < duration <= 600:
        raise UserError(f"--duration must be within (0, 600] s, got {duration:g}")
    if gaps < 0 or gap_frames < 1:
        raise UserError("--gaps must be >= 0 and --gap-frames >= 1")
    if not -45 <= thigh_inclination <= 45:
        raise UserError(f"--thigh-inclination must be within [-45, 45] deg, got {thigh_inclination:g}")
    labels = tuple(m.strip() for m in markers.split(",") if m.strip())
    if len(labels) != 3 or len(set(labels)) != 3:
        raise UserError(f"--markers needs three distinct labels, got '{markers}'")
    s = load_subject(subject)
    Fv = s.passive.viscosity if viscosity is None else viscosity
    Ke = s.passive.stiffness if stiffness is None else stiffness
    if passive == "chapter":
        params = (Fv, Ke)
    elif passive == "rest-angle":
        if rest_angle is None:
            raise UserError("--passive rest-angle needs --rest-angle DEG")
        params = (Fv, Ke, np.radians(rest_angle))
    elif passive == "baseline-torque":
        if baseline_torque is None:
            raise UserError("--passive baseline-torque needs --baseline-torque NM")
        params = (Fv, baseline_torque)
    else:
        raise UserError(f"unknown --passive '{passive}': use chapter, rest-angle or baseline-torque")
    trial = synth_pendulum(
        s, theta0, noise_mm, rate, duration, seed, gaps, gap_frames, passive, params, thigh_inclination, labels=labels
    )
    (write_c3d if out.suffix.lower() == ".c3d" else write_csv)(trial, out)
    typer.echo(f"wrote {out} ({len(trial.time)} frames at {rate:g} Hz, release at {trial.truth['release_time']:g} s)")
