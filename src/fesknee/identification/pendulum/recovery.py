"""How well the pendulum test recovers F_v and K_e: the table of ``docs/identification.md``.

``python -m fesknee.identification.pendulum.recovery [--seeds N]`` regenerates it. For each shipped subject and
seed: a synthetic trial (:func:`~.synth.synth_pendulum`: the full 6-state model, Vicon-style markers
at 50 Hz with 1 mm noise, released from 45 deg), the knee angle from the markers, then the chapter's
linear least squares on Eq. 11 and the default ``auto`` fit (every structure, trajectory refinement,
BIC). It prints, per subject and method, the error of F_v and K_e (mean +- sd, largest), the mean
reported sd, the structure chosen and the re-simulated RMSE.

Examples
--------
>>> rows = recovery_rows(seeds=1, subjects=("healthy",))
>>> [r["method"] for r in rows]
['linear (chapter)', 'auto (trajectory)']
>>> abs(rows[1]["F_v_error_mean"]) < 3
True
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np

__all__ = ["recovery_rows", "markdown", "main"]


def recovery_rows(seeds: int = 20, subjects=("healthy", "paraplegic1", "paraplegic2")) -> list[dict]:
    """One row per subject and method with the error statistics [%] over ``seeds`` trials."""
    from ...model.params import load_subject
    from ..kinematics import knee_angle
    from ..workflow import identify_recording
    from .io import Recording
    from .synth import synth_pendulum

    rows = []
    for name in subjects:
        s = load_subject(name)
        truth = {"F_v": s.passive.viscosity, "K_e": s.passive.stiffness}
        runs: dict[str, list] = {"linear (chapter)": [], "auto (trajectory)": []}
        for seed in range(seeds):
            tr = synth_pendulum(s, theta0_deg=45.0, noise_mm=1.0, rate=50.0, seed=1000 + seed)
            rec = Recording(tr.time, knee_angle(*(tr.points[k] for k in tr.labels)), 50.0, None, name, "csv-markers")
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                for method, passive in (("linear (chapter)", "chapter"), ("auto (trajectory)", "auto")):
                    runs[method].append(identify_recording(rec, s.segment, passive=passive)["fit"])
        for method, fits in runs.items():
            row = {"subject": name, "method": method, "n": len(fits)}
            for p in ("F_v", "K_e"):
                err = np.array([100 * (f.params.get(p, 0.0) / truth[p] - 1) for f in fits])
                row.update(
                    {
                        f"{p}_error_mean": float(err.mean()),
                        f"{p}_error_sd": float(err.std(ddof=1)) if len(err) > 1 else 0.0,
                        f"{p}_error_max": float(np.abs(err).max()),
                        f"{p}_reported_sd": float(np.mean([f.sd_percent.get(p, np.nan) for f in fits])),
                    }
                )
            row["structures"] = ", ".join(sorted({f.structure for f in fits}))
            row["fit_rmse_deg"] = float(np.mean([f.fit_rmse_deg for f in fits]))
            rows.append(row)
    return rows


def markdown(rows: list[dict]) -> str:
    """The rows as the Markdown table of ``docs/identification.md``."""
    lines = [
        "| subject | method | F_v error mean ± sd (max) | K_e error mean ± sd (max) | reported sd F_v / K_e "
        "| structure chosen | fit_rmse_deg |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['subject']} | {r['method']} "
            f"| {r['F_v_error_mean']:+.2f} ± {r['F_v_error_sd']:.2f} % ({r['F_v_error_max']:.2f} %) "
            f"| {r['K_e_error_mean']:+.2f} ± {r['K_e_error_sd']:.2f} % ({r['K_e_error_max']:.2f} %) "
            f"| {r['F_v_reported_sd']:.2f} % / {r['K_e_reported_sd']:.2f} % | {r['structures']} "
            f"| {r['fit_rmse_deg']:.2f} |"
        )
    return "\n".join(lines)


def main(argv=None) -> None:
    """Print the recovery table (``--seeds N`` trials per subject, seeds 1000 to 1000 + N - 1)."""
    ap = argparse.ArgumentParser(
        prog="python -m fesknee.identification.pendulum.recovery", description=__doc__.split("\n")[0]
    )
    ap.add_argument("--seeds", type=int, default=20, help="trials per subject (default 20)")
    args = ap.parse_args(argv)
    if not 1 <= args.seeds <= 1000:
        ap.error(f"--seeds must be between 1 and 1000, got {args.seeds}")
    print(markdown(recovery_rows(args.seeds)))


if __name__ == "__main__":  # pragma: no cover
    main()
