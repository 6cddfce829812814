"""Identification commands: ``fesknee identify ...`` and ``fesknee synth ...``.

One sub-command per fit. Each parses its options, checks its outputs can be written
(:func:`_planned`), calls one function of :mod:`fesknee.identification.workflow` (which refuses
a fit that identified nothing), and hands everything it writes to :func:`_finish`: every file
rendered first, then written all or nothing (:func:`fesknee.identification.io.write_outputs`).
A rejected input, a refused fit or an output that cannot be written ends with exit code 2, one
line on stderr, and no file left behind.
"""

from __future__ import annotations

import io
import warnings
from pathlib import Path

import typer

from ..files import to_json
from .app import Typer, UserError, app, guarded

identify_app = Typer(no_args_is_help=True, help="Identify subject parameters from experiments (Section 2.3).")
synth_app = Typer(no_args_is_help=True, help="Write synthetic experiments (for tests and demonstrations).")
app.add_typer(identify_app, name="identify")
app.add_typer(synth_app, name="synth")

MAX_SUBJECT_BYTES = 1 * 2**20
"""Largest subject TOML read [bytes]."""


# --------------------------------------------------------------------------- shared by every sub-command


def _planned(**outputs: tuple[Path | None, str]) -> None:
    """Check outputs (option -> (path, suffix)) before any work: suffix, not a folder, folder writable."""
    from ..identification.io import check_outputs

    for option, (path, suffix) in outputs.items():
        if path is not None and path.suffix.lower() not in suffix.split("|"):
            raise UserError(f"--{option.replace('_', '-')} must be a {' or '.join(suffix.split('|'))} file, got {path}")
    check_outputs({f"--{k.replace('_', '-')}": p for k, (p, _) in outputs.items()})


def _json_text(payload: dict) -> str:
    return to_json(payload, nonfinite="null")  # a record: null where nothing could be measured


def _finish(payload: dict, files: dict[Path, bytes | str]) -> None:
    """Write every file (all or nothing), then print the JSON payload."""
    from ..identification.io import write_outputs

    write_outputs({p: (d.encode() if isinstance(d, str) else d) for p, d in files.items()})
    typer.echo(_json_text(payload))


def _echo_warnings(caught) -> list[str]:
    out = []
    for w in caught:
        msg = str(w.message)
        if msg not in out:
            out.append(msg)
            typer.echo(f"fesknee: warning: {msg}", err=True)
    return out


def _subject(name: str):
    """A subject by name or file, a user file read only if it is a regular file of sensible size."""
    from ..identification.inputs import check_input_file
    from ..model.params import load_subject, subject_path

    path = subject_path(name)
    check_input_file(path, MAX_SUBJECT_BYTES, "subject file")
    return load_subject(path)


def _opensim(name: str) -> Path | None:
    """The OpenSim subject file ``name`` names (a TOML with an [opensim] table), or None."""
    from ..model.params import ParameterError, subject_path
    from ..simulation.opensim.subject import is_opensim_file

    try:
        path = subject_path(name)
    except ParameterError:
        return None
    return path if is_opensim_file(path) else None


def _segment(body_mass, height, sex, inertia, mass, com, required: bool = True):
    """((I, m, l), source) from de Leva's anthropometry or given values, checked against the schema."""
    from pydantic import ValidationError

    from ..identification.anthropometry import de_leva_shank_foot
    from ..model.params import Segment, validation_message

    anthro = body_mass is not None or height is not None
    direct = inertia is not None or mass is not None or com is not None
    if anthro and direct:
        raise UserError("give either --body-mass and --height (de Leva) or --inertia, --mass and --com, not both")
    if anthro:
        if body_mass is None or height is None:
            raise UserError("--body-mass and --height go together (de Leva 1996 needs both)")
        sf = de_leva_shank_foot(body_mass, height, sex)
        values = (sf.inertia, sf.mass, sf.com_distance)
        source = f"de Leva (1996) from body mass {body_mass:g} kg, height {height:g} m, {sex}"
    elif direct:
        if None in (inertia, mass, com):
            raise UserError("--inertia, --mass and --com go together")
        values, source = (inertia, mass, com), "given on the command line"
    elif required:
        raise UserError(
            "give the shank's inertial parameters: --body-mass KG --height M [--sex], "
            "or --inertia KG_M2 --mass KG --com M"
        )
    else:
        return None, ""
    try:
        Segment(inertia=float(values[0]), mass=float(values[1]), com_distance=float(values[2]), gravity=9.81)
    except ValidationError as exc:
        text = validation_message("segment", Segment, exc)
        for field, option in (("inertia", "--inertia"), ("mass", "--mass"), ("com_distance", "--com")):
            text = text.replace(f"segment: field '{field}'", option if direct else f"de Leva's {field}")
        raise UserError(text) from None
    return tuple(float(v) for v in values), source


def _options(sex: str, markers: str) -> tuple[str, tuple[str, ...]]:
    labels = tuple(m.strip() for m in markers.split(",") if m.strip())
    if len(labels) != 3 or len({m.lower() for m in labels}) != 3:
        raise UserError(f"--markers needs three distinct labels (hip, knee, ankle), got '{markers}'")
    if sex.lower() not in ("male", "female"):
        raise UserError(f"--sex must be male or female, got '{sex}'")
    return sex.lower(), labels


# --------------------------------------------------------------------------- identify pendulum


def _subject_toml(subject, source: Path, notes: list[str], command: str = "pendulum") -> str:
    """The identified subject as TOML, the header's comments escaped, checked by reading it back."""
    import tomllib

    from ..identification.io import comment
    from ..model.params import Subject, subject_to_toml

    header = [comment(f"fesknee subject identified from {source.name} (fesknee identify {command})")]
    header += [comment(f"warning: {n}") for n in notes]
    text = "\n".join(header) + "\n" + subject_to_toml(subject)
    if Subject.model_validate(tomllib.loads(text)) != subject:  # pragma: no cover - a writer bug, not user input
        raise RuntimeError("the subject TOML does not read back as the identified subject")
    return text


@identify_app.command("pendulum")
@guarded
def identify_pendulum(
    file: Path = typer.Argument(..., help="pendulum-test recording: .c3d, or .csv with markers or time,theta_deg"),
    markers: str = typer.Option("HIP,KNEE,ANKLE", "--markers", help="hip, knee and ankle marker labels"),
    units: str | None = typer.Option(None, "--units", help="marker units, mm or m (default: the C3D's, mm for CSV)"),
    body_mass: float | None = typer.Option(None, "--body-mass", help="body mass [kg] (de Leva 1996)"),
    height: float | None = typer.Option(None, "--height", help="stature [m] (de Leva 1996)"),
    sex: str = typer.Option("male", "--sex", help="male or female (de Leva 1996)"),
    inertia: float | None = typer.Option(None, "--inertia", help="I, shank and foot about the knee [kg m^2]"),
    mass: float | None = typer.Option(None, "--mass", help="m, shank-and-foot mass [kg]"),
    com: float | None = typer.Option(None, "--com", help="com, knee to centre of mass [m] (the chapter's l)"),
    release_time: float | None = typer.Option(
        None, "--release-time-s", help="time of the release [s] (default: detected)"
    ),
    out: Path | None = typer.Option(None, "--out", help="JSON of identified values (default: print only)"),
    subject_out: Path | None = typer.Option(None, "--subject-out", help="subject TOML for fesknee simulate"),
    figure: Path | None = typer.Option(
        None, "--figure", help="PNG of measured vs re-simulated angle (default: next to --out)"
    ),
    base_subject: str = typer.Option(
        "healthy",
        "--subject",
        help="the subject the fit starts from: name or TOML path; --subject-out keeps its geometry and muscles",
    ),
    cutoff: float | None = typer.Option(None, "--cutoff", help="low-pass cutoff [Hz] (default 5)"),
    passive: str = typer.Option(
        "auto",
        "--passive",
        help="passive structure: auto (every one, best BIC/AIC; the default), chapter, rest-angle, baseline-torque",
    ),
    refine: bool | None = typer.Option(
        None, "--refine/--no-refine", help="trajectory refinement (default: on unless --passive chapter)"
    ),
    criterion: str = typer.Option("bic", "--criterion", help="aic or bic, for --passive auto"),
    thigh_inclination: float | None = typer.Option(
        None,
        "--thigh-inclination-deg",
        help="thigh below horizontal [deg] (default: from the hip and knee markers; 0 for a time,theta_deg file)",
    ),
) -> None:
    """Fit the passive pendulum (Eq. 11 or another structure) to a pendulum test; print and write the results."""
    from ..identification.kinematics import DEFAULT_CUTOFF_HZ
    from ..identification.pendulum.io import read_recording
    from ..identification.workflow import identify_recording
    from ..model.passive import STRUCTURES

    sex, labels = _options(sex, markers)
    if units is not None and units.lower() not in ("mm", "m"):
        raise UserError(f"--units must be mm or m, got '{units}'")
    if passive != "auto" and passive not in STRUCTURES:
        raise UserError(f"unknown --passive '{passive}': use auto, {', '.join(STRUCTURES)}")
    if criterion.lower() not in ("aic", "bic"):
        raise UserError(f"--criterion must be aic or bic, got '{criterion}'")
    if thigh_inclination is not None and not -45 <= thigh_inclination <= 45:
        raise UserError(f"--thigh-inclination-deg must be within [-45, 45] deg, got {thigh_inclination:g}")
    fig_path = figure if figure is not None else (out.with_suffix(".png") if out is not None else None)
    _planned(out=(out, ".json"), subject_out=(subject_out, ".toml"), figure=(fig_path, ".png"))
    seg, seg_source = _segment(body_mass, height, sex, inertia, mass, com)
    base = _subject(base_subject)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rec = read_recording(file, labels, units)
        result = identify_recording(
            rec,
            seg,
            passive=passive,
            release_time=release_time,
            cutoff=DEFAULT_CUTOFF_HZ if cutoff is None else cutoff,
            refine=refine,
            criterion=criterion.lower(),
            inclination_deg=thigh_inclination,
            base=base,
            segment_source=seg_source,
            inclination_source="given with --thigh-inclination-deg" if thigh_inclination is not None else "",
        )
    notes = _echo_warnings(caught)
    files: dict[Path, bytes | str] = {}
    if out is not None:
        files[out] = _json_text(result["json"]) + "\n"
    if subject_out is not None:
        files[subject_out] = _subject_toml(result["subject"], file, notes)
    if fig_path is not None:
        from ..identification.io import printable
        from ..identification.pendulum.plots import plot_pendulum_fit

        png = io.BytesIO()
        plot_pendulum_fit(result, png, title=printable(file.name))
        files[fig_path] = png.getvalue()
    _finish(result["json"], files)


# --------------------------------------------------------------------------- identify geometry, force-length


@identify_app.command("geometry")
@guarded
def identify_geometry(
    table: Path = typer.Argument(..., help="CSV with theta_deg [deg], L_q, L_h [m] (muscle-tendon lengths)"),
    out: Path | None = typer.Option(None, "--out", help="JSON of the fitted geometry"),
    folds: int = typer.Option(5, "--folds", help="cross-validation folds"),
) -> None:
    """Fit L_0, r, L_iq, L_ii (Table 1) to muscle lengths by Levenberg-Marquardt, cross-validated."""
    from ..identification.io import read_table
    from ..identification.workflow import identify_geometry as fit

    _planned(out=(out, ".json"))
    cols = read_table(table, ("theta_deg", "L_q", "L_h"), gaps=("L_q", "L_h"))
    if not 2 <= folds <= len(cols["theta_deg"]):
        raise UserError(f"--folds must be between 2 and the number of rows ({len(cols['theta_deg'])}), got {folds}")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        payload = fit(cols["theta_deg"], cols["L_q"], cols["L_h"], folds=folds, source=str(table))
    _echo_warnings(caught)
    _finish(payload, {out: _json_text(payload) + "\n"} if out is not None else {})


@identify_app.command("force-length")
@guarded
def identify_force_length(
    table: Path = typer.Argument(..., help="CSV with theta_deg [deg] and force_N [N] (or torque_Nm [N m])"),
    muscle: str = typer.Option("quadriceps", "--muscle", help="quadriceps or hamstrings"),
    subject: str = typer.Option(
        "healthy", "--subject", help="the subject the fit starts from: its geometry gives the muscle length"
    ),
    out: Path | None = typer.Option(None, "--out", help="JSON of F_max and b_l"),
) -> None:
    """Fit b_l of Eq. 12 (and F_max) to isometric forces or torques at several knee angles."""
    from ..identification.io import read_table
    from ..identification.workflow import identify_force_length as fit

    if muscle not in ("quadriceps", "hamstrings"):
        raise UserError(f"--muscle must be quadriceps or hamstrings, got '{muscle}'")
    _planned(out=(out, ".json"))
    base = _subject(subject)
    cols = read_table(table, ("theta_deg",), choose=("force_N", "torque_Nm"))
    kind = "force" if "force_N" in cols else "torque"
    values = cols["force_N" if kind == "force" else "torque_Nm"]
    result = fit(cols["theta_deg"], values, base.geometry, muscle, kind=kind, source=str(table), base=base)
    payload = {"muscle": muscle, **result}
    _finish(payload, {out: _json_text(payload) + "\n"} if out is not None else {})


# --------------------------------------------------------------------------- synth pendulum


@synth_app.command("pendulum")
@guarded
def synth_pendulum_cmd(
    subject: str = typer.Option(
        "healthy", "--subject", help="subject name or TOML file (an OpenSim subject file: its leg)"
    ),
    theta0: float = typer.Option(45.0, "--theta0-deg", help="release angle [deg]"),
    noise_mm: float = typer.Option(1.0, "--noise-mm", help="marker noise sd per coordinate [mm]"),
    rate: float = typer.Option(50.0, "--rate", help="sampling rate [Hz]"),
    out: Path = typer.Option(..., "--out", help="output file: .c3d or .csv"),
    duration: float = typer.Option(20.0, "--duration-s", help="swing recorded after release [s]"),
    seed: int = typer.Option(0, "--seed", help="random seed"),
    gaps: int = typer.Option(0, "--gaps", help="number of marker gaps"),
    gap_frames: int = typer.Option(3, "--gap-frames", help="frames per gap"),
    markers: str = typer.Option("HIP,KNEE,ANKLE", "--markers", help="marker labels"),
    passive: str = typer.Option("chapter", "--passive", help="chapter, rest-angle or baseline-torque"),
    viscosity: float | None = typer.Option(None, "--viscosity", help="F_v [N m s/rad] (default: subject's)"),
    stiffness: float | None = typer.Option(None, "--stiffness", help="K_e [N m/rad] (default: subject's)"),
    rest_angle: float | None = typer.Option(None, "--rest-angle-deg", help="theta_r [deg] (rest-angle)"),
    baseline_torque: float | None = typer.Option(None, "--baseline-torque", help="tau_0 [N m] (baseline-torque)"),
    thigh_inclination: float = typer.Option(0.0, "--thigh-inclination-deg", help="thigh below horizontal [deg]"),
    body_mass: float | None = typer.Option(None, "--body-mass", help="shank from de Leva: body mass [kg]"),
    height: float | None = typer.Option(None, "--height", help="shank from de Leva: stature [m]"),
    sex: str = typer.Option("male", "--sex", help="male or female (de Leva 1996)"),
    inertia: float | None = typer.Option(
        None, "--inertia", help="I, shank and foot about the knee [kg m^2] (default: subject's)"
    ),
    mass: float | None = typer.Option(None, "--mass", help="m, shank-and-foot mass [kg] (default: subject's)"),
    com: float | None = typer.Option(None, "--com", help="com, knee to centre of mass [m] (default: subject's)"),
) -> None:
    """Write a synthetic pendulum test (full model, markers with noise, optional gaps) as C3D or CSV.

    It prints the segment (I, m, l) the shank had: identify the trial with the same values.
    """
    import math

    from ..identification.pendulum.io import write_c3d, write_csv
    from ..identification.pendulum.synth import synth_pendulum
    from ..model.passive import STRUCTURES

    if out.suffix.lower() not in (".c3d", ".csv"):
        raise UserError(f"--out must end in .c3d or .csv, got {out}")
    for name, v, lo, hi, unit in (
        ("--theta0-deg", theta0, -10, 160, "deg"),
        ("--noise-mm", noise_mm, 0, 50, "mm"),
        ("--rate", rate, 5, 2000, "Hz"),
        ("--thigh-inclination-deg", thigh_inclination, -45, 45, "deg"),
    ):
        if not lo <= v <= hi:
            raise UserError(f"{name} must be within [{lo}, {hi}] {unit}, got {v:g}")
    if not 0 < duration <= 600:
        raise UserError(f"--duration-s must be within (0, 600] s, got {duration:g}")
    if gaps < 0 or gap_frames < 1:
        raise UserError("--gaps must be >= 0 and --gap-frames >= 1")
    sex, labels = _options(sex, markers)
    if passive not in STRUCTURES:
        raise UserError(f"unknown --passive '{passive}': use {', '.join(STRUCTURES)}")
    _planned(out=(out, ".c3d|.csv"))
    if _opensim(subject):
        given = {
            "--viscosity": viscosity, "--stiffness": stiffness, "--rest-angle-deg": rest_angle,
            "--baseline-torque": baseline_torque, "--inertia": inertia, "--mass": mass, "--com": com,
            "--body-mass": body_mass, "--height": height,
        }  # fmt: skip
        bad = [k for k, v in given.items() if v is not None] + (["--passive"] if passive != "chapter" else [])
        bad += ["--thigh-inclination-deg"] if thigh_inclination != 0 else []
        bad += ["--gaps"] if gaps else []
        if bad:
            raise UserError(
                f"{', '.join(bad)}: fesknee's pendulum model's options; an OpenSim leg swings as its model does"
            )
        if out.suffix.lower() != ".csv":
            raise UserError(
                f"an OpenSim leg's pendulum is a knee-angle recording: --out must be a .csv file, got {out}"
            )
        from ..identification.opensim import pendulum_test
        from ..simulation.opensim.plant import load_opensim_plant

        plant = load_opensim_plant(_opensim(subject))  # type: ignore[arg-type]
        import numpy as np

        rec = pendulum_test(plant, np.random.default_rng(seed), theta0, duration, rate, noise_deg=0.0)
        plant.close()
        text = "time,theta_deg\n" + "".join(
            f"{t:.9g},{th:.9g}\n" for t, th in zip(rec.time, rec.theta_deg, strict=True)
        )
        _finish_quiet({out: text})
        typer.echo(
            f"wrote {out} ({len(rec.time)} samples at {rate:g} Hz, the knee coordinate of {plant.name}, noise-free; "
            "released at 1 s): identify it with fesknee identify opensim (the leg's segment comes from its weighing)"
        )
        return
    s = _subject(subject)
    seg, seg_source = _segment(body_mass, height, sex, inertia, mass, com, required=False)
    if seg is not None:
        s = s.replace(**{"segment.inertia": seg[0], "segment.mass": seg[1], "segment.com_distance": seg[2]})
    given = {
        "F_v": s.passive.viscosity if viscosity is None else viscosity,
        "K_e": s.passive.stiffness if stiffness is None else stiffness,
        "theta_r": None if rest_angle is None else math.radians(rest_angle),
        "tau_0": baseline_torque,
    }
    option = {"theta_r": "--rest-angle-deg DEG", "tau_0": "--baseline-torque NM"}
    st = STRUCTURES[passive]
    missing = [option[p] for p in st.params if given[p] is None]
    if missing:
        raise UserError(f"--passive {passive} needs {' and '.join(missing)}")
    chosen = [given[p] for p in st.params]
    params = tuple(x for x in chosen if x is not None)  # every one given (checked above)
    trial = synth_pendulum(
        s, theta0, noise_mm, rate, duration, seed, gaps, gap_frames, passive, params, thigh_inclination, labels=labels
    )
    (write_c3d if out.suffix.lower() == ".c3d" else write_csv)(trial, out)
    g = s.segment
    typer.echo(f"wrote {out} ({len(trial.time)} frames at {rate:g} Hz, release at {trial.truth['release_time']:g} s)")
    typer.echo(
        f"segment: I {g.inertia:g} kg m^2, m {g.mass:g} kg, com {g.com_distance:g} m ({seg_source or s.name}); "
        f"identify with --inertia {g.inertia:g} --mass {g.mass:g} --com {g.com_distance:g}"
        + (f" or --body-mass {body_mass:g} --height {height:g} --sex {sex}" if body_mass is not None else "")
    )


# --------------------------------------------------------------------------- identify muscle, synth muscle


@identify_app.command("muscle")
@guarded
def identify_muscle_cmd(
    file: Path = typer.Argument(
        ..., help="stimulated-muscle recording (.csv: time, stimulation, theta_deg[, torque_Nm])"
    ),
    muscle: str = typer.Option("auto", "--muscle", help="quadriceps, hamstrings, or auto (the stimulated channel)"),
    base_subject: str = typer.Option(
        "healthy",
        "--subject",
        help="the subject the fit starts from: name or TOML path; the model and --subject-out keep its other values",
    ),
    fit: str | None = typer.Option(
        None, "--fit", help="comma-separated muscle fields to fit (default: recruitment, F0, u_c, u_r, tau_d)"
    ),
    out: Path | None = typer.Option(None, "--out", help="JSON of identified values (default: print only)"),
    subject_out: Path | None = typer.Option(None, "--subject-out", help="subject TOML for fesknee simulate"),
    figure: Path | None = typer.Option(
        None, "--figure", help="PNG of measured vs re-simulated (default: next to --out)"
    ),
) -> None:
    """Fit the recruitment curve, F0 and the chemical input to isometric torque or a free shank's angle."""
    from ..identification.muscle.fit import FITTABLE, identify_muscle
    from ..identification.muscle.io import read_muscle_recording

    if muscle not in ("auto", "quadriceps", "hamstrings"):
        raise UserError(f"--muscle must be quadriceps, hamstrings or auto, got '{muscle}'")
    free = None
    if fit is not None:
        free = tuple(f.strip() for f in fit.split(",") if f.strip())
        unknown = [f for f in free if f not in FITTABLE]
        if unknown or not free:
            raise UserError(
                f"--fit: unknown field(s) {', '.join(unknown) or '(none given)'}; choose among {', '.join(FITTABLE)}"
            )
    fig_path = figure if figure is not None else (out.with_suffix(".png") if out is not None else None)
    _planned(out=(out, ".json"), subject_out=(subject_out, ".toml"), figure=(fig_path, ".png"))
    base = _subject(base_subject)
    rec = read_muscle_recording(file)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = identify_muscle(rec, base, None if muscle == "auto" else muscle, free)
    notes = _echo_warnings(caught)
    files: dict[Path, bytes | str] = {}
    if out is not None:
        files[out] = _json_text(result["json"]) + "\n"
    if subject_out is not None:
        files[subject_out] = _subject_toml(result["subject"], file, notes, command="muscle")
    if fig_path is not None:
        from ..identification.io import printable
        from ..identification.muscle.plots import plot_muscle_fit

        png = io.BytesIO()
        plot_muscle_fit(rec, result["fit"], png, title=printable(file.name))
        files[fig_path] = png.getvalue()
    _finish(result["json"], files)


@identify_app.command("opensim")
@guarded
def identify_opensim_cmd(
    subject_file: Path = typer.Argument(..., help="OpenSim subject file: a TOML with an [opensim] table"),
    out: Path = typer.Option(..., "--out", help="output folder (new, empty, or an earlier fesknee output)"),
    subject_out: Path | None = typer.Option(None, "--subject-out", help="also write the identified subject TOML here"),
    seed: int = typer.Option(0, "--seed", help="seed of the recordings' noise"),
    muscles: bool = typer.Option(
        True, "--muscles/--no-muscles", help="run the stimulated protocols (--no-muscles: segment and passive only)"
    ),
) -> None:
    """Run a lab's experiments on an OpenSim leg (weighing, pendulum, torque-angle, isometric, free shank) and
    fit a fesknee subject to them; write the recordings, identification.json, subject.toml, pendulum.png."""
    from ..identification.opensim import identify_to_folder

    payload, files = identify_to_folder(subject_file, out, subject_out, seed=seed, muscles=muscles)
    seg = payload["segment"]
    for key, label, unit in (("inertia", "I", "kg m^2"), ("mass_lever", "m l", "kg m")):
        typer.echo(
            f"{label}: identified {seg['identified'][key]:.4g} {unit}, OpenSim's bodies {seg['opensim'][key]:.4g} "
            f"{unit} ({100 * seg['relative_error'][key]:+.1f} %)"
        )
    typer.echo(f"pendulum: identified subject vs the OpenSim leg, {payload['pendulum_rms_deg']:.2f} deg RMS")
    typer.echo(f"wrote {out}/ ({len(files)} files)")


@synth_app.command("muscle")
@guarded
def synth_muscle_cmd(
    subject: str = typer.Option(
        "healthy",
        "--subject",
        help="subject name or TOML file (its muscle is the truth; an OpenSim subject file: its leg)",
    ),
    protocol: str = typer.Option("isometric", "--protocol", help="isometric (dynamometer) or free-shank"),
    out: Path = typer.Option(..., "--out", help="output CSV"),
    muscle: str = typer.Option("quadriceps", "--muscle", help="the stimulated muscle: quadriceps or hamstrings"),
    duration: float = typer.Option(30.0, "--duration-s", help="recording length [s]; the protocol scales with it"),
    rate: float | None = typer.Option(
        None, "--rate", help="sampling rate [Hz] (default 500 isometric, 100 free-shank)"
    ),
    noise_percent: float = typer.Option(
        2.0, "--noise-percent", help="torque noise sd [%] of the largest torque (isometric)"
    ),
    noise_deg: float = typer.Option(0.5, "--noise-deg", help="angle noise sd [deg] (free-shank)"),
    angle: float = typer.Option(60.0, "--theta-deg", help="the dynamometer's knee angle [deg] (isometric)"),
    seed: int = typer.Option(0, "--seed", help="random seed of the noise"),
) -> None:
    """Write a synthetic stimulated-muscle recording (CSV) from any subject, with seeded noise."""
    from ..identification.muscle.io import muscle_csv
    from ..identification.muscle.synth import DEFAULT_RATE_HZ, PROTOCOLS, synth_muscle

    if protocol not in PROTOCOLS:
        raise UserError(f"--protocol must be {' or '.join(PROTOCOLS)}, got '{protocol}'")
    if muscle not in ("quadriceps", "hamstrings"):
        raise UserError(f"--muscle must be quadriceps or hamstrings, got '{muscle}'")
    rate = DEFAULT_RATE_HZ[protocol] if rate is None else rate
    for name, v, lo, hi, unit in (
        ("--duration-s", duration, 1, 600, "s"),
        ("--rate", rate, 50, 5000, "Hz"),
        ("--noise-percent", noise_percent, 0, 50, "%"),
        ("--noise-deg", noise_deg, 0, 20, "deg"),
        ("--theta-deg", angle, 0, 140, "deg"),
    ):
        if not lo <= v <= hi:
            raise UserError(f"{name} must be within [{lo}, {hi}] {unit}, got {v:g}")
    _planned(out=(out, ".csv"))
    if _opensim(subject):
        import numpy as np

        from ..identification.opensim import free_shank_test, isometric_test
        from ..simulation.opensim.plant import load_opensim_plant

        plant = load_opensim_plant(_opensim(subject))  # type: ignore[arg-type]
        rng = np.random.default_rng(seed)
        if protocol == "isometric":
            rec = isometric_test(plant, muscle, angle, rng, duration, rate, noise_percent)
        else:
            rec = free_shank_test(plant, muscle, rng, duration, rate, noise_deg)
        plant.close()
        _finish_quiet({out: muscle_csv(rec)})
        typer.echo(
            f"wrote {out} ({len(rec.time)} samples at {rate:g} Hz, {protocol}, {muscle} of the OpenSim leg "
            f"{plant.name})"
        )
        return
    s = _subject(subject)
    rec = synth_muscle(s, protocol, duration, rate, noise_percent, noise_deg, seed, angle, muscle)
    _finish_quiet({out: muscle_csv(rec)})
    m = getattr(s, muscle)
    truth = ", ".join(
        f"{f} {getattr(m, f):g}"
        for f in (
            "threshold_charge",
            "saturation_charge",
            "inverse_chronaxie",
            "max_force",
            "contraction_rate",
            "relaxation_rate",
            "activation_decay",
        )
    )
    typer.echo(f"wrote {out} ({len(rec.time)} samples at {rate:g} Hz, {protocol}, {muscle} of {s.name}): {truth}")


def _finish_quiet(files: dict[Path, bytes | str]) -> None:
    """Write every file, all or nothing, without printing a payload."""
    from ..identification.io import write_outputs

    write_outputs({p: (d.encode() if isinstance(d, str) else d) for p, d in files.items()})
