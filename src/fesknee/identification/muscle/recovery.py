"""How well ``identify muscle`` recovers a hidden muscle: the table of ``docs/identification.md``.

``python -m fesknee.identification.muscle.recovery [--subjects healthy,...] [--seed N]`` regenerates
it. For each subject and protocol: the subject's quadriceps is perturbed by +-20 % in every field
the fit identifies (:data:`~.fit.DEFAULT_FREE`; the signs drawn from ``seed``), that hidden subject
plays the 30 s protocol (:mod:`fesknee.identification.muscle.synth`: isometric torque with 2 % noise
at 500 Hz, or a free shank's angle with 0.5 deg noise at 100 Hz), and the fit starts from the
unperturbed subject. It prints, per field: the truth, the start, the identified value, its error and
its reported sd.

``--calibration N``: the same hidden subject under N noise seeds (100 .. 100 + N - 1): per field,
the mean error (bias), its scatter and the mean reported sd -- is the sd a calibrated confidence?
``--kept``: a value the fit keeps from the base subject is off in the hidden one (K +-20 %, lambda
0.8, theta_opt + 5 deg, c_v + 20 %): the errors it causes and whether the fit notices.

Examples -------- >>> h = hidden_subject(__import__("fesknee.model.params",
fromlist=["x"]).load_subject("healthy"), seed=0) >>> round(h.quadriceps.max_force / 1000.0, 2) in
(0.8, 1.2) True"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

from .fit import DEFAULT_FREE

__all__ = [
    "PERTURBATION",
    "KEPT_CASES",
    "hidden_subject",
    "recovery_rows",
    "calibration_rows",
    "kept_rows",
    "markdown",
    "main",
]

PERTURBATION = 0.20
"""Relative perturbation of each identified field of the hidden subject."""


def hidden_subject(base, seed: int = 0, muscle: str = "quadriceps", fields=DEFAULT_FREE):
    """``base`` with each of ``muscle``'s ``fields`` multiplied by 1 +- :data:`PERTURBATION` (signs from ``seed``)."""
    signs = np.random.default_rng(seed).choice([-1.0, 1.0], size=len(fields))
    m = getattr(base, muscle)
    return base.replace(
        **{f"{muscle}.{f}": getattr(m, f) * (1.0 + PERTURBATION * sg) for f, sg in zip(fields, signs, strict=True)}
    )


def recovery_rows(subjects=("healthy",), seed: int = 0, protocols=("isometric", "free-shank")) -> list[dict]:
    """One row per subject, protocol and identified field (truth, start, value, error %, sd %)."""
    from ...model.params import load_subject
    from .fit import identify_muscle
    from .synth import synth_muscle

    rows = []
    for name in subjects:
        base = load_subject(name)
        hidden = hidden_subject(base, seed)
        for protocol in protocols:
            rec = synth_muscle(hidden, protocol, seed=seed)
            t0 = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                fit = identify_muscle(rec, base)["fit"]
            seconds = time.perf_counter() - t0
            for f, v in fit.values.items():
                truth = getattr(hidden.quadriceps, f)
                rows.append(
                    {
                        "subject": name,
                        "protocol": protocol,
                        "field": f,
                        "truth": truth,
                        "start": fit.start[f],
                        "value": v,
                        "error_percent": 100.0 * (v / truth - 1.0),
                        "sd_percent": fit.sd_percent[f],
                        "rmse": fit.rmse,
                        "unit": fit.unit,
                        "seconds": seconds,
                    }
                )
    return rows


def calibration_rows(subject: str = "healthy", seeds: int = 20, seed: int = 0, protocols=("isometric", "free-shank")):
    """Per protocol and field: bias, scatter and largest |error| over ``seeds`` noise seeds, mean reported sd [%]."""
    from ...model.params import load_subject
    from .fit import identify_muscle
    from .synth import synth_muscle

    base = load_subject(subject)
    hidden = hidden_subject(base, seed)
    rows = []
    for protocol in protocols:
        errors, sds = [], []
        for k in range(seeds):
            rec = synth_muscle(hidden, protocol, seed=100 + k)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                fit = identify_muscle(rec, base)["fit"]
            errors.append([100.0 * (v / getattr(hidden.quadriceps, f) - 1.0) for f, v in fit.values.items()])
            sds.append(list(fit.sd_percent.values()))
        e, sd = np.array(errors), np.array(sds)
        for j, f in enumerate(fit.values):
            rows.append(
                {
                    "protocol": protocol,
                    "field": f,
                    "bias": float(e[:, j].mean()),
                    "scatter": float(e[:, j].std(ddof=1)),
                    "reported": float(sd[:, j].mean()),
                    "max_abs": float(np.abs(e[:, j]).max()),
                    "n": seeds,
                }
            )
    return rows


KEPT_CASES = (
    ("K x 1.2", {"activation_saturation": 1.2}),
    ("K x 0.8", {"activation_saturation": 0.8}),
    ("lambda 0.8", {"recruitment_smoothness": 0.8}),
    ("theta_opt + 5 deg", {"optimal_angle_deg": 60.0 / 55.0}),
    ("c_v x 1.2", {"force_velocity_slope": 1.2}),
)
"""Kept values that are off in the hidden subject: factors on the shipped subject's quadriceps."""


def kept_rows(subject: str = "healthy", seed: int = 0, protocols=("isometric", "free-shank")) -> list[dict]:
    """Per case of :data:`KEPT_CASES` and protocol: the identified fields' errors [%], RMSE, residual / noise."""
    from ...model.params import load_subject
    from .fit import identify_muscle
    from .synth import synth_muscle

    base = load_subject(subject)
    rows = []
    for label, factors in KEPT_CASES:
        q = base.quadriceps
        hidden = hidden_subject(base, seed).replace(
            **{f"quadriceps.{k}": getattr(q, k) * v for k, v in factors.items()}
        )
        for protocol in protocols:
            rec = synth_muscle(hidden, protocol, seed=seed)
            row = {"case": label, "protocol": protocol}
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    out = identify_muscle(rec, base)
                fit = out["fit"]
                row.update(
                    errors={f: 100.0 * (v / getattr(hidden.quadriceps, f) - 1.0) for f, v in fit.values.items()},
                    rmse=fit.rmse,
                    unit=fit.unit,
                    ratio=out["json"]["residual_to_noise"],
                    warned=any("sample-to-sample" in w for w in out["warnings"]),
                )
            except ValueError as exc:  # refused: say so
                row.update(refused=str(exc))
            rows.append(row)
    return rows


def markdown(rows: list[dict]) -> str:
    """The rows as the markdown table of the docs (one block per subject and protocol)."""
    out = [
        "| subject | protocol | field | truth | start | identified | error | sd (reported) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        out.append(
            f"| {r['subject']} | {r['protocol']} | `{r['field']}` | {r['truth']:.4g} | {r['start']:.4g} | "
            f"{r['value']:.4g} | {r['error_percent']:+.2f} % | {r['sd_percent']:.2f} % |"
        )
    fits = {(r["subject"], r["protocol"]): r for r in rows}
    notes = [f"{s} {p}: RMSE {r['rmse']:.3g} {r['unit']}, fit {r['seconds']:.1f} s" for (s, p), r in fits.items()]
    return "\n".join(out) + "\n\n" + "; ".join(notes) + "\n"


def _calibration_markdown(rows) -> str:
    out = [
        "| protocol | field | bias | scatter (sd of the error) | reported sd (mean) | largest error |",
        "|---" * 6 + "|",
    ]
    for r in rows:
        out.append(
            f"| {r['protocol']} | `{r['field']}` | {r['bias']:+.2f} % | {r['scatter']:.2f} % | {r['reported']:.2f} % | "
            f"{r['max_abs']:.2f} % |"
        )
    return "\n".join(out) + f"\n\n{rows[0]['n']} noise seeds per protocol.\n"


def _kept_markdown(rows) -> str:
    fields = list(next(r["errors"] for r in rows if "errors" in r))
    out = [
        "| kept value off | protocol | "
        + " | ".join(f"`{f}`" for f in fields)
        + " | RMSE | residual / noise | warned |",
        "|---" * (len(fields) + 5) + "|",
    ]
    for r in rows:
        if "refused" in r:
            out.append(f"| {r['case']} | {r['protocol']} | refused: {r['refused'][:120]} |")
            continue
        errs = " | ".join(f"{r['errors'][f]:+.1f} %" for f in fields)
        out.append(
            f"| {r['case']} | {r['protocol']} | {errs} | {r['rmse']:.3g} {r['unit']} | {r['ratio']:.2f} | "
            f"{'yes' if r['warned'] else 'no'} |"
        )
    return "\n".join(out) + "\n"


def main(argv=None) -> None:
    """Print the recovery table (or the sd calibration, or the kept-value table)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--subjects", default="healthy", help="comma-separated shipped subjects")
    ap.add_argument("--seed", type=int, default=0, help="seed of the perturbation's signs and of the noise")
    ap.add_argument("--calibration", type=int, default=0, metavar="N", help="sd calibration over N noise seeds")
    ap.add_argument("--kept", action="store_true", help="errors when a value kept from the base subject is off")
    args = ap.parse_args(argv)
    subjects = tuple(s for s in args.subjects.split(",") if s)
    if args.calibration:
        print(_calibration_markdown(calibration_rows(subjects[0], args.calibration, args.seed)), end="")
    elif args.kept:
        print(_kept_markdown(kept_rows(subjects[0], args.seed)), end="")
    else:
        print(markdown(recovery_rows(subjects, args.seed)), end="")


if __name__ == "__main__":  # pragma: no cover
    main()
