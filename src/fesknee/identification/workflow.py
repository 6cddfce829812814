"""The identification workflows: recording or table in, checked result out (what ``fesknee identify`` calls).

- :func:`identify_recording`: the pendulum test. Fits every candidate passive structure
  (:data:`~fesknee.model.passive.STRUCTURES`; ``auto`` by default, the chapter's Eq. 11 among
  them), refuses the ones that identified nothing (:mod:`.checks`), keeps the best by BIC (or
  AIC) preferring fewer parameters when the criterion cannot tell them apart, warns when the
  chosen model or the segment do not match the motion, and builds the subject.
- :func:`identify_geometry`: Table 1's geometry from muscle lengths (Eq. 1-2), checked.
- :func:`identify_force_length`: Eq. 12's b_l from isometric forces, checked.

Each returns the JSON payload the CLI prints and writes; each raises
:class:`~.checks.IdentificationError` (a ``ValueError``) with the file and the reason when the
data do not identify the parameters.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from ..model.passive import STRUCTURES, PassiveTerms, passive_equilibrium
from .checks import MIN_SWING_DEG, REFUSE_NRMSE, WARN_NRMSE, nrmse, refuse, schema_problems, sd_problems
from .inputs import printable
from .kinematics import detect_release, lowpass
from .pendulum.fit import clinical_metrics, fit_linear
from .pendulum.fit import refine as refine_fit

__all__ = [
    "identify_recording",
    "subject_from_fit",
    "identify_geometry",
    "identify_force_length",
    "PARSIMONY_MARGIN",
    "SEGMENT_STIFFNESS_WARN",
]

PARSIMONY_MARGIN = 2.0
"""Information-criterion difference below which the structure with fewer parameters is kept
(Kass & Raftery 1995: a BIC difference under 2 is 'not worth more than a bare mention')."""

SEGMENT_STIFFNESS_WARN = 0.5
"""Warn when the identified K_e exceeds this fraction of gravity's stiffness at rest, m g l sin(θ + α):
a passive knee is much softer than gravity (Table 3: 1-2 %), so such a K_e usually stands in for a
segment (I, m, l) that does not match the leg (the period depends on (m g l + K_e) / I)."""


def _segment_tuple(segment) -> tuple[float, float, float]:
    if hasattr(segment, "inertia"):
        return float(segment.inertia), float(segment.mass), float(segment.com_distance)
    inertia, mass, com = (float(v) for v in segment[:3])
    return inertia, mass, com


def _pre_checks(rec, release: float, cutoff: float, incl: float, source: str) -> None:
    """Refuse a recording with no swing after the release, or a rest angle no hanging shank has."""
    th = lowpass(rec.theta_deg, rec.rate, cutoff)
    after = th[np.searchsorted(rec.time, release) :]
    swing = float(np.ptp(after)) if len(after) else 0.0
    if swing < MIN_SWING_DEG:
        refuse(
            source,
            "passive pendulum",
            [f"no swing after the release at {release:g} s: the angle moves by only {swing:.1f} deg"],
            f"a pendulum test swings by tens of degrees (at least {MIN_SWING_DEG:g}); "
            "check the file and --release-time-s",
        )
    rest = float(np.mean(th[rec.time >= rec.time[-1] - 1.5]))
    if rest < -10.0 or rest > 180.0:
        hint = (
            "the angle looks negated (opposite sign convention): fesknee's knee angle is 0 at full extension and "
            f"grows with flexion, a hanging shank rests near {90 - incl:.0f} deg; negate it"
            if rest < 0
            else "check the angle's convention (0 = full extension, growing with flexion)"
        )
        refuse(source, "passive pendulum", [f"the shank rests at {rest:.1f} deg"], hint)


def _problems(fit, base, seg, source) -> list[str]:
    """Why ``fit`` identified nothing usable (empty when it did)."""
    out = []
    if not fit.converged:
        out.append(f"the trajectory fit did not converge ({fit.message})")
    e = nrmse(fit.fit_rmse_deg, fit.theta_meas)
    if not e <= REFUSE_NRMSE:
        out.append(
            f"the re-simulated angle misses the recording by {fit.fit_rmse_deg:.3g} deg RMS, "
            f"{100 * e:.0f} % of the motion's sd ({np.std(fit.theta_meas):.1f} deg; at most {100 * REFUSE_NRMSE:g} %)"
        )
    out += sd_problems(fit.sd_percent)
    values = STRUCTURES[fit.structure].subject_values(fit.vector())
    values.update(_segment_values(seg, fit.inclination))
    out += schema_problems(base, values)
    return out


def _segment_values(seg, inclination: float) -> dict[str, float]:
    inertia, mass, lever = seg
    return {
        "segment.inertia": inertia,
        "segment.mass": mass,
        "segment.com_distance": lever,
        "segment.thigh_inclination_deg": round(math.degrees(inclination), 3),
    }


def _choose(fits, problems, criterion: str, passive: str, source: str) -> tuple[str, str]:
    ok = [n for n in fits if not problems[n]]
    if not ok:
        detail = [f"{n}: {', '.join(problems[n])}" for n in fits] if passive == "auto" else problems[passive]
        refuse(source, "passive pendulum", detail, _PENDULUM_HINT)
    if passive != "auto":
        return passive, "given with --passive"

    def score(n):
        return getattr(fits[n], criterion)

    best = min(ok, key=score)
    near = [n for n in ok if score(n) - score(best) <= PARSIMONY_MARGIN]
    chosen = min(near, key=lambda n: (len(fits[n].params), score(n)))
    key = criterion.upper()
    others = ", ".join(f"{n} {score(n):.1f}" for n in sorted(ok, key=score) if n != chosen)
    rejected = [n for n in fits if problems[n]]
    if chosen == best:
        reason = f"{chosen} has the lowest {key} ({score(chosen):.1f}" + (f"; {others}" if others else "") + ")"
    else:
        reason = (
            f"{chosen} is within {PARSIMONY_MARGIN:g} of the lowest {key} ({score(chosen):.1f}; {others}) "
            f"with fewer parameters"
        )
    reason += f"; fit_rmse_deg {fits[chosen].fit_rmse_deg:.2f}"
    if rejected:
        reason += "; not identified: " + ", ".join(rejected)
    return chosen, reason


_PENDULUM_HINT = (
    "check that the file is a passive pendulum test (knee flexion angle, shank let go and swinging to rest) "
    "and that the segment's I, m, l belong to this leg"
)


def _warnings(fit, rec, seg, seg_source, incl) -> list[str]:
    out = []
    e = nrmse(fit.fit_rmse_deg, fit.theta_meas)
    if e > WARN_NRMSE:
        out.append(
            f"the {fit.structure} model describes the recording only roughly: {fit.fit_rmse_deg:.2f} deg RMS, "
            f"{100 * e:.0f} % of the motion's sd (warning above {100 * WARN_NRMSE:g} %); check the segment "
            f"({seg_source}) and the recording"
        )
    inertia, mass, lever = seg
    mgl = mass * 9.81 * lever
    values = STRUCTURES[fit.structure].subject_values(fit.vector())
    K_e = values["passive.stiffness"]
    try:
        segment = SimpleNamespace(mass=mass, gravity=9.81, com_distance=lever, thigh_inclination_deg=math.degrees(incl))
        terms = PassiveTerms(
            values["passive.viscosity"], K_e, values["passive.rest_angle_deg"], values["passive.baseline_torque"]
        )
        rest = passive_equilibrium(None, segment, terms)
        k_grav = mgl * math.sin(rest + incl)
    except ValueError:
        k_grav = mgl
    if k_grav > 0 and K_e > SEGMENT_STIFFNESS_WARN * k_grav:
        out.append(
            f"the identified stiffness K_e = {K_e:.3g} N m/rad is {100 * K_e / k_grav:.0f} % of gravity's stiffness "
            f"at rest ({k_grav:.3g} N m/rad with I {inertia:.4g} kg m^2, m {mass:.4g} kg, com {lever:.4g} m: "
            f"{seg_source}); a passive "
            "knee is much softer than gravity, so the segment probably does not match this leg (the swing's period "
            "depends on (m g l + K_e) / I): give the leg's own --inertia, --mass and --com, or check its body mass "
            "and height"
        )
    release_angle = float(np.interp(fit.release_time, rec.time, rec.theta_deg))
    plateau = float(np.mean(rec.theta_deg[rec.time >= rec.time[-1] - 1.5]))
    if release_angle > plateau + MIN_SWING_DEG:
        out.append(
            f"the shank was released at {release_angle:.0f} deg, flexed beyond its rest at {plateau:.0f} deg; a "
            "pendulum test releases it raised (extended). If the angle is 180 deg at full extension, convert it: "
            "flexion = 180 - angle"
        )
    if abs(math.degrees(incl)) > 3:
        out.append(
            f"thigh inclined {math.degrees(incl):.1f} deg below the horizontal: gravity acts on the shank's angle to "
            "the vertical, m g l cos(theta + inclination); the subject TOML carries the inclination"
        )
    return out


def identify_recording(
    rec,
    segment,
    passive: str = "auto",
    release_time=None,
    cutoff: float = 5.0,
    refine: bool | None = None,
    criterion: str = "bic",
    inclination_deg=None,
    base=None,
    segment_source: str = "given",
    inclination_source: str = "",
) -> dict:
    """Fit the passive structures to a :class:`~fesknee.identification.pendulum.io.Recording`, checked.

    Parameters
    ----------
    rec : the recording (time, knee angle, thigh inclination when markers give it)
    segment : Segment or (I, m, l)
    passive : a structure of :data:`~fesknee.model.passive.STRUCTURES`, or ``"auto"`` (all of them)
    release_time : [s], detected when None
    cutoff : low-pass cutoff [Hz]
    refine : trajectory refinement; default: on unless ``passive == "chapter"``
    criterion : ``"aic"`` or ``"bic"`` for ``auto``
    inclination_deg : thigh inclination [deg]; default: median of the markers' (0 without markers)
    base : subject whose geometry and muscles the identified subject keeps (default: ``healthy``)
    segment_source, inclination_source : where the segment and the inclination come from (for the TOML)

    Returns
    -------
    dict with ``fit`` (the chosen PendulumFit), ``fits`` (every structure tried), ``json`` (the
    payload ``identify pendulum`` prints), ``recording``, ``subject`` (the identified subject) and
    ``warnings`` (also issued as ``UserWarning``).

    Raises
    ------
    IdentificationError
        no swing, an implausible rest angle, or no structure that identified its parameters
        (residual, sd, convergence, schema ranges: :mod:`.checks`).
    """
    from ..model.params import load_subject

    if criterion not in ("aic", "bic"):
        raise ValueError(f"criterion must be 'aic' or 'bic', got '{criterion}'")
    if passive != "auto" and passive not in STRUCTURES:
        raise ValueError(f"unknown passive structure '{passive}': use {', '.join(STRUCTURES)} or auto")
    base = load_subject("healthy") if base is None else base
    source = str(rec.source)
    seg = _segment_tuple(segment)
    name = printable(Path(source).name)
    if inclination_deg is not None:
        incl, incl_source = float(inclination_deg), inclination_source or "given"
    elif rec.inclination_deg is not None:
        incl = float(np.median(rec.inclination_deg))
        incl_source = f"median thigh inclination in {name} (hip and knee markers)"
    else:
        incl, incl_source = 0.0, "assumed horizontal (0): a knee-angle file gives no thigh inclination"
    if release_time is None:
        release_time = detect_release(rec.time, rec.theta_deg, rec.rate, cutoff)
    elif not rec.time[0] <= release_time < rec.time[-1]:
        raise ValueError(
            f"release time {release_time:g} s is outside the recording ({rec.time[0]:g} to {rec.time[-1]:g} s)"
        )
    _pre_checks(rec, release_time, cutoff, incl, source)
    names = list(STRUCTURES) if passive == "auto" else [passive]
    do_refine = (passive != "chapter") if refine is None else refine
    fits, problems = {}, {}
    for name in names:
        f = fit_linear(rec.time, rec.theta_deg, seg, name, release_time, cutoff, inclination_deg=incl)
        if do_refine:
            f = refine_fit(f, seg)
        fits[name] = f
        problems[name] = _problems(f, base, seg, source)
    chosen, reason = _choose(fits, problems, criterion, passive, source)
    fit = fits[chosen]
    notes = _warnings(fit, rec, seg, segment_source, fit.inclination)
    for w in notes:
        warnings.warn(w, UserWarning, stacklevel=2)
    metrics = clinical_metrics(rec.time, rec.theta_deg, release_time, cutoff)
    p, sd = fit.params, fit.sd_percent
    payload: dict[str, Any] = {
        "F_v": p["F_v"],
        "K_e": p.get("K_e", 0.0),
        "F_v_sd_percent": sd["F_v"],
        "K_e_sd_percent": sd.get("K_e", float("nan")),
        "fit_rmse_deg": fit.fit_rmse_deg,
        **metrics,
    }
    if passive != "chapter" or do_refine:
        st = STRUCTURES[fit.structure]
        payload.update(
            structure=fit.structure,
            equation=st.equation,
            params=_degrees(p),
            params_units={k: ("deg" if k == "theta_r" else u) for k, u in zip(st.params, st.units, strict=True)},
            sd_percent=sd,
            converged=fit.converged,
            method=fit.method,
            selection={"criterion": criterion.upper() if passive == "auto" else None, "reason": reason},
            structures={
                n: {
                    "fit_rmse_deg": f.fit_rmse_deg,
                    "nrmse": nrmse(f.fit_rmse_deg, f.theta_meas),
                    "aic": f.aic,
                    "bic": f.bic,
                    "converged": f.converged,
                    "params": _degrees(f.params),
                    "sd_percent": f.sd_percent,
                    "problems": problems[n],
                }
                for n, f in fits.items()
            },
            nrmse=nrmse(fit.fit_rmse_deg, fit.theta_meas),
            warnings=notes,
            thigh_inclination_deg=incl,
            release_time=float(release_time),
            cutoff_hz=cutoff,
        )
    subject = subject_from_fit(base, fit, seg, segment_source, Path(source), incl_source)
    return {"fit": fit, "fits": fits, "json": payload, "recording": rec, "subject": subject, "warnings": notes}


def _degrees(params: dict) -> dict:
    return {k: (math.degrees(v) if k == "theta_r" else v) for k, v in params.items()}


def subject_from_fit(base, fit, seg, seg_source: str, file: Path, incl_source: str = ""):
    """The base subject with the identified segment and passive terms, sources saying so.

    The structure is carried by ``passive.rest_angle_deg`` and ``passive.baseline_torque``
    (both 0 for the chapter's Eq. 11) and the thigh's inclination by
    ``segment.thigh_inclination_deg``; ``fesknee simulate`` uses them.
    """
    from ..model.params import ParameterError

    st = STRUCTURES[fit.structure]
    sd = fit.sd_percent
    name = printable(file.name)
    how = (
        f"pendulum test {name}, {'trajectory fit' if fit.method == 'trajectory' else 'linear least squares'}"
        f" ({fit.structure}: {st.equation}; fesknee identify pendulum)"
    )

    def source(name):
        v = sd.get(name)
        if name not in fit.params:
            return f"0: structure {fit.structure} has no {name}"
        return how + (f"; sd {v:.2f} %" if v is not None and np.isfinite(v) else "")

    values = {**_segment_values(_segment_tuple(seg), fit.inclination), **st.subject_values(fit.vector())}
    sources = dict(base.sources)
    sources.update({f"segment.{k}": seg_source for k in ("inertia", "mass", "com_distance")})
    sources["segment.thigh_inclination_deg"] = incl_source or f"median thigh inclination in {name}"
    for field, name in (
        ("viscosity", "F_v"),
        ("stiffness", "K_e"),
        ("rest_angle_deg", "theta_r"),
        ("baseline_torque", "tau_0"),
    ):
        sources[f"passive.{field}"] = source(name)
    try:
        subject = base.replace(**values)
        data = subject.model_dump()
        data.update(
            name=printable(file.stem), description=f"identified from {name} (base: {base.name})", sources=sources
        )
        return type(subject).model_validate(data)
    except (ParameterError, ValueError) as exc:
        raise ValueError(f"the identified values do not make a valid subject: {exc}") from None


# --------------------------------------------------------------------------- geometry and force-length


def identify_geometry(theta_deg, L_q, L_h, folds: int = 5, source: str = "lengths", base=None) -> dict:
    """Table 1's geometry from muscle-tendon lengths (:func:`~.geometry_fit.fit_geometry`), checked.

    Refused (:class:`~.checks.IdentificationError`) when the lengths do not change with the angle,
    the fit does not converge, the residual is large relative to the lengths' variation, an sd is
    not finite or above 100 %, or a value is outside the schema (e.g. an insertion not beyond r).
    A fit with an sd above 4 % (the chapter's Table 1 fit is below) is kept with a warning.
    """
    from ..model.params import load_subject
    from .geometry_fit import GEOMETRY_NAMES, cross_validate_geometry, fit_geometry

    base = load_subject("healthy") if base is None else base
    th, lq, lh = (np.asarray(v, dtype=float) for v in (theta_deg, L_q, L_h))
    problems = []
    for name, L in (("quadriceps", lq), ("hamstrings", lh)):
        spread = float(np.nanmax(L) - np.nanmin(L)) if np.isfinite(L).any() else 0.0
        if spread < 1e-3:
            problems.append(
                f"the {name} length changes by {1000 * spread:.2g} mm over {np.ptp(th):.0f} deg "
                "(Eq. 1-2 need lengths that change with the angle: the moment arm is dL/dtheta)"
            )
    if problems:
        refuse(source, "geometry", problems)
    if not 2 <= folds <= len(th):
        raise ValueError(f"folds must be between 2 and the number of rows ({len(th)}), got {folds}")
    fit = fit_geometry(th, lq, lh)
    if not fit.converged:
        problems.append("Levenberg-Marquardt did not converge")
    sd = dict(zip(GEOMETRY_NAMES, fit.sd_percent, strict=True))
    problems += sd_problems(sd)
    spread_mm = 1000 * float(np.nanstd(np.concatenate([lq - np.nanmean(lq), lh - np.nanmean(lh)])))
    if not fit.rmse_mm <= REFUSE_NRMSE * spread_mm:
        problems.append(f"residual {fit.rmse_mm:.3g} mm against {spread_mm:.3g} mm of length variation")
    problems += schema_problems(base, {f"geometry.{k}": v for k, v in zip(GEOMETRY_NAMES, fit.values, strict=True)})
    if problems:
        refuse(source, "geometry", problems)
    notes = [f"sd of {k} is {v:.2f} % (the chapter's Table 1 fit is below 4 %)" for k, v in sd.items() if v > 4]
    for w in notes:
        warnings.warn(w, UserWarning, stacklevel=2)
    return {
        **fit.as_dict(),
        "cross_validation": cross_validate_geometry(th, lq, lh, folds=folds),
        "warnings": notes,
    }


def identify_force_length(
    theta_deg, values, geometry, muscle: str, kind: str = "force", source: str = "forces", base=None
) -> dict:
    """Eq. 12's b_l (and F_max) from isometric forces or torques (:func:`~.force_length.fit_force_length`), checked.

    Refused when the force does not change with the angle, the fit does not converge, the residual is
    large relative to the forces' variation, an sd is not finite or above 100 %, or b_l or F_max fall
    outside the schema's ranges for the muscle (``force_length_width``, ``max_force``).
    """
    from ..model.params import load_subject
    from .force_length import fit_force_length, muscle_forces

    base = load_subject("healthy") if base is None else base
    y = np.asarray(values, dtype=float)
    rel = float(np.ptp(np.abs(y)) / np.max(np.abs(y))) if y.size and np.max(np.abs(y)) > 0 else 0.0
    if rel < 0.01:
        refuse(
            source,
            "force-length width b_l",
            [f"the {kind} changes by only {100 * rel:.2g} % over {np.ptp(theta_deg):.0f} deg"],
            "b_l is the width of the fall-off of force with length (Eq. 12): measure at angles where the force "
            "falls, or over a wider range of angles",
        )
    fit = fit_force_length(theta_deg, y, geometry, muscle, kind=kind)
    problems = [] if fit["converged"] else ["the least squares did not converge"]
    problems += sd_problems({"F_max": fit["F_max_sd_percent"], "b_l": fit["b_l_sd_percent"]})
    F = muscle_forces(theta_deg, y, geometry, muscle, kind)
    if not fit["rmse_N"] <= REFUSE_NRMSE * float(np.std(F)):
        problems.append(f"residual {fit['rmse_N']:.3g} N against {np.std(F):.3g} N of force variation")
    problems += schema_problems(base, {f"{muscle}.force_length_width": fit["b_l"], f"{muscle}.max_force": fit["F_max"]})
    if problems:
        refuse(source, "force-length width b_l", problems)
    return fit
