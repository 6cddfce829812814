"""How well ``identify muscle`` recovers a hidden muscle: the table of ``docs/identification.md``.

``python -m fesknee.identification.muscle_recovery [--subjects healthy,...] [--seed N]`` regenerates
it. For each subject and protocol: the subject's quadriceps is perturbed by +-20 % in every field the
fit identifies (:data:`~.muscle.DEFAULT_FREE`; the signs drawn from ``seed``), that hidden subject
plays the 30 s protocol (:mod:`.muscle_synth`: isometric torque with 2 % noise at 500 Hz, or a free
shank's angle with 0.5 deg noise at 100 Hz), and the fit starts from the unperturbed subject. It
prints, per field: the truth, the start, the identified value, its error and its reported sd.

Examples
--------
>>> h = hidden_subject(__import__("fesknee.model.params", fromlist=["x"]).load_subject("healthy"), seed=0)
>>> round(h.quadriceps.max_force / 1000.0, 2) in (0.8, 1.2)
True
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

from .muscle import DEFAULT_FREE

__all__ = ["PERTURBATION", "hidden_subject", "recovery_rows", "markdown", "main"]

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
    from ..model.params import load_subject
    from .muscle import identify_muscle
    from .muscle_synth import synth_muscle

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
    notes = [
        f"{s} {p}: RMSE {r['rmse']:.3g} {r['unit']}, fit {r['seconds']:.1f} s" for (s, p), r in fits.items()
    ]
    return "\n".join(out) + "\n\n" + "; ".join(notes) + "\n"


def main(argv=None) -> None:
    """Print the recovery table."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--subjects", default="healthy", help="comma-separated shipped subjects")
    ap.add_argument("--seed", type=int, default=0, help="seed of the perturbation's signs and of the noise")
    args = ap.parse_args(argv)
    print(markdown(recovery_rows(tuple(s for s in args.subjects.split(",") if s), args.seed)), end="")


if __name__ == "__main__":  # pragma: no cover
    main()
