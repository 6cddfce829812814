"""The pendulum-test workflow: fit one or every passive structure to a recording, make a subject.

The CLI's ``fesknee identify pendulum`` is a thin layer over :func:`identify_recording`.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from .pendulum import STRUCTURES, clinical_metrics, fit_linear
from .pendulum import refine as refine_fit


def identify_recording(
    rec,
    segment,
    passive: str = "chapter",
    release_time=None,
    cutoff: float = 5.0,
    refine: bool | None = None,
    criterion: str = "bic",
    inclination_deg=None,
) -> dict:
    """Fit one or all passive structures to a :class:`~fesknee.identification.io.Recording`.

    Parameters
    ----------
    rec : the recording (time, knee angle, thigh inclination when markers give it)
    segment : Segment or (I, m, l)
    passive : a structure of :data:`~fesknee.identification.pendulum.STRUCTURES`, or ``"auto"``
    release_time : [s], detected when None
    cutoff : low-pass cutoff [Hz]
    refine : trajectory refinement; default: on unless ``passive == "chapter"``
    criterion : ``"aic"`` or ``"bic"`` for ``auto``
    inclination_deg : thigh inclination [deg]; default: median of the markers' (0 without markers)

    Returns
    -------
    dict with ``fit`` (the chosen PendulumFit), ``fits`` (every structure tried), ``json`` (the
    payload ``identify pendulum`` prints) and ``recording``.
    """

    if inclination_deg is not None:
        incl = float(inclination_deg)
    elif rec.inclination_deg is not None:
        incl = float(np.median(rec.inclination_deg))
    else:
        incl = 0.0
    names = list(STRUCTURES) if passive == "auto" else [passive]
    do_refine = (passive != "chapter") if refine is None else refine
    fits = {}
    for name in names:
        f = fit_linear(rec.time, rec.theta_deg, segment, name, release_time, cutoff, inclination_deg=incl)
        if do_refine:
            f = refine_fit(f, segment)
        fits[name] = f
    release = next(iter(fits.values())).release_time
    if passive == "auto":
        key = "aic" if criterion == "aic" else "bic"
        chosen = min(fits, key=lambda n: getattr(fits[n], key))
        ranked = sorted(fits, key=lambda n: getattr(fits[n], key))
        reason = (
            f"{chosen} has the lowest {key.upper()} ({getattr(fits[chosen], key):.1f}; "
            + ", ".join(f"{n} {getattr(fits[n], key):.1f}" for n in ranked[1:])
            + f"); fit_rmse_deg {fits[chosen].fit_rmse_deg:.2f}"
        )
    else:
        chosen, reason = passive, "given with --passive"
    fit = fits[chosen]
    if abs(incl) > 3:
        warnings.warn(
            f"thigh inclined {incl:.1f} deg below the horizontal: gravity acts on the shank's angle to "
            "the vertical, m g l cos(theta + inclination); the subject TOML carries the inclination",
            UserWarning,
            stacklevel=2,
        )
    metrics = clinical_metrics(rec.time, rec.theta_deg, release, cutoff)
    p = fit.params
    sd = fit.sd_percent
    payload = {
        "F_v": p["F_v"],
        "K_e": p.get("K_e", 0.0),
        "F_v_sd_percent": sd["F_v"],
        "K_e_sd_percent": sd.get("K_e", float("nan")),
        "fit_rmse_deg": fit.fit_rmse_deg,
        **metrics,
    }
    extended = passive != "chapter" or do_refine
    if extended:
        payload.update(
            structure=fit.structure,
            equation=STRUCTURES[fit.structure].equation,
            params={k: (float(np.degrees(v)) if k == "theta_r" else v) for k, v in p.items()},
            params_units={
                k: ("deg" if k == "theta_r" else u)
                for k, u in zip(STRUCTURES[fit.structure].params, STRUCTURES[fit.structure].units)
            },
            sd_percent=sd,
            converged=fit.converged,
            method=fit.method,
            selection={"criterion": criterion.upper() if passive == "auto" else None, "reason": reason},
            structures={
                n: {
                    "fit_rmse_deg": f.fit_rmse_deg,
                    "aic": f.aic,
                    "bic": f.bic,
                    "converged": f.converged,
                    "params": {k: (float(np.degrees(v)) if k == "theta_r" else v) for k, v in f.params.items()},
                }
                for n, f in fits.items()
            },
            thigh_inclination_deg=incl,
            release_time=release,
            cutoff_hz=cutoff,
        )
    return {"fit": fit, "fits": fits, "json": payload, "recording": rec}


def subject_from_fit(base, fit, seg, seg_source: str, file: Path, incl_source: str = ""):
    """The base subject with the identified segment and passive terms, sources saying so.

    The structure is carried by ``passive.rest_angle_deg`` and ``passive.baseline_torque``
    (both 0 for the chapter's Eq. 11) and the thigh's inclination by
    ``segment.thigh_inclination_deg``; ``fesknee simulate`` uses them.
    """
    from ..model.params import ParameterError

    I, m, l = seg
    p, sd = fit.params, fit.sd_percent
    how = (
        f"pendulum test {file.name}, {'trajectory fit' if fit.method == 'trajectory' else 'linear least squares'}"
        f" ({fit.structure}: {STRUCTURES[fit.structure].equation}; fesknee identify pendulum)"
    )

    def sd_text(name):
        v = sd.get(name)
        return f"; sd {v:.2f} %" if v is not None and np.isfinite(v) else ""

    values = {
        "segment.inertia": I,
        "segment.mass": m,
        "segment.com_distance": l,
        "segment.thigh_inclination_deg": round(float(np.degrees(fit.inclination)), 3),
        "passive.viscosity": p["F_v"],
        "passive.stiffness": p.get("K_e", 0.0),
        "passive.rest_angle_deg": float(np.degrees(p.get("theta_r", 0.0))),
        "passive.baseline_torque": p.get("tau_0", 0.0),
    }
    sources = dict(base.sources)
    sources.update(
        {
            "segment.inertia": seg_source,
            "segment.mass": seg_source,
            "segment.com_distance": seg_source,
            "segment.thigh_inclination_deg": incl_source or f"median thigh inclination in {file.name}",
            "passive.viscosity": how + sd_text("F_v"),
            "passive.stiffness": (how + sd_text("K_e")) if "K_e" in p else f"0: structure {fit.structure} has no K_e",
            "passive.rest_angle_deg": (how + sd_text("theta_r")) if "theta_r" in p else f"0: structure {fit.structure}",
            "passive.baseline_torque": (how + sd_text("tau_0")) if "tau_0" in p else f"0: structure {fit.structure}",
        }
    )
    if values["passive.viscosity"] < 0 or values["passive.stiffness"] < 0:
        raise ValueError(
            f"identified a negative viscosity or stiffness (F_v {values['passive.viscosity']:.4g}, "
            f"K_e {values['passive.stiffness']:.4g}): the recording does not look like a passive "
            f"pendulum with structure '{fit.structure}' (try --passive auto)"
        )
    try:
        subject = base.replace(**values)
        data = subject.model_dump()
        data.update(name=file.stem, description=f"identified from {file.name} (base: {base.name})", sources=sources)
        return type(subject).model_validate(data)
    except (ParameterError, ValueError) as exc:
        raise ValueError(f"the identified values do not make a valid subject: {exc}") from None
