"""The Monte-Carlo section: robustness at scale, one sweep per controller."""

from __future__ import annotations

from pathlib import Path

from ..figspec import FigureSpec, Panel, Trace
from .base import SAFETY, Section, Table, _available, _fmt, _pct

__all__ = ["SWEEP_CONTROLLERS", "study_sweeps"]

# --------------------------------------------------------------------------- robustness at scale

SWEEP_CONTROLLERS = ("mpc-q", "hosm", "pp-q", "pp-classic", "pid")
"""The controllers of the report's Monte-Carlo sweeps."""


def study_sweeps(subject_arg: str, n: int, folder: Path) -> Section | None:
    """A Monte-Carlo sweep (±25 % on m, com, I, F_v) of each controller on ``mpc-steps``, written under
    ``folder``: success rate (over every drawn plant and over the valid ones), failures by cause, RMSE."""
    from ..robustness.spec import FAILURE_CAUSES, SweepSpec
    from ..robustness.sweep import run_sweep

    names = _available(*SWEEP_CONTROLLERS)
    figs, measured, rows, used = [], {}, [], set()
    for name in names:
        spec = SweepSpec(
            controller=name, scenario="mpc-steps", n=n, spread=0.25, seed=0, subject=subject_arg, safety=SAFETY
        )
        res = run_sweep(spec, folder / name, workers=1)
        table, summary = res.table, res.summary
        used.add(summary.get("safety", SAFETY))
        by_cause = summary["failures"]["by_cause"]
        measured[name] = {
            k: summary[k]
            for k in ("runs", "successes", "invalid_plants", "success_rate", "success_rate_valid_plants", "rmse_deg")
            if k in summary
        } | {"failures_by_cause": by_cause}
        rmse = summary["rmse_deg"]
        rows.append(
            [
                name,
                summary["runs"],
                summary["successes"],
                summary["invalid_plants"],
                _pct(summary["success_rate"]),
                _pct(summary["success_rate_valid_plants"]),
                *[by_cause.get(c, 0) for c in FAILURE_CAUSES],
                _fmt(rmse.get("median")),
                _fmt(rmse.get("p95")),
            ]
        )
        figs.append(
            FigureSpec(
                f"sweep-{name}",
                f"Monte-Carlo ±25 % ({n} runs) — {name}: RMSE distribution",
                [Panel("count", [Trace("RMSE [deg]", [], table["rmse_deg"].to_numpy())])],
                xlabel="RMSE [deg]",
                kind="hist",
            )
        )
    if not names:
        return None
    results = Table(
        f"Success and failure causes, {n} plants per controller (m, com, I, F_v uniform within ±25 %, seed 0)",
        ["controller", "runs", "successes", "invalid plants", "success rate", "success rate (valid plants)"]
        + [f"failed: {c}" for c in FAILURE_CAUSES]
        + ["RMSE median [deg]", "RMSE p95 [deg]"],
        rows,
    )
    causes = Table(
        "Failure causes (the first that applies is the run's)",
        ["cause", "meaning"],
        list(map(list, FAILURE_CAUSES.items())),
    )
    safety = used.pop() if len(used) == 1 else SAFETY
    return Section(
        "sweeps",
        f"Robustness at scale ({n}-run sweeps)",
        "Robustness to parameter spread.",
        figs,
        measured,
        note="A run succeeds when its plant is valid, it stays finite, it has a step, every step settles within the "
        "settling band and the steady-state error is small (docs/robustness.md#definitions). The success rate over "
        "valid plants leaves out the drawn parameter sets the subject schema refuses (no rigid shank). Each sweep's "
        f"runs.parquet and summary.json are in sweeps/CONTROLLER/. Reproduce one: fesknee robustness --controller "
        f"NAME --scenario mpc-steps --n {n} --spread 0.25 --seed 0 --subject {subject_arg}"
        + (" --raw" if safety == "envelope" else "")
        + " --out DIR.",
        safety=safety,
        tables=[results, causes],
    )
