"""What a sweep gives: the table of runs, the summary (by cause of failure, statistics of each metric)
and the figures.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import pandas as pd
from .spec import _STATS, FAILURE_CAUSES, METRIC_COLUMNS, SUCCESS_SSE_DEG, TIMING_COLUMNS, SweepSpec, factor_column

__all__ = ["SweepResult", "summarize", "plot_sweep"]


@dataclass
class SweepResult:
    """A finished sweep: the table (one row per run, sorted by run), its summary and the files written."""

    table: pd.DataFrame
    summary: dict
    files: list[Path] = field(default_factory=list)
    computed: int = 0
    reused: int = 0


def _table(spec: SweepSpec, rows: Iterable[dict]):
    import pandas as pd

    cols = (
        ["run", "seed"]
        + [factor_column(p) for p in spec.params]
        + list(METRIC_COLUMNS)
        + ["success", "failure", "error"]
        + list(TIMING_COLUMNS)
    )
    df = pd.DataFrame(sorted(rows, key=lambda r: r["run"]))
    df = df[cols]
    for c in ("run", "seed", "settled_steps", "steps"):
        df[c] = df[c].astype("int64")
    for c in [factor_column(p) for p in spec.params] + [
        c for c in METRIC_COLUMNS if c not in ("settled_steps", "steps")
    ]:
        df[c] = df[c].astype("float64")
    df["success"] = df["success"].astype("bool")
    df["error"] = df["error"].astype(str)
    df["failure"] = df["failure"].astype(str)
    df["worker"] = df["worker"].astype(str)
    return df.reset_index(drop=True)


def _stats(x) -> dict:
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if len(x) == 0:
        return {k: None for k in _STATS} | {"count": 0}
    return {
        "mean": float(np.mean(x)),
        "median": float(np.median(x)),
        "p5": float(np.percentile(x, 5)),
        "p95": float(np.percentile(x, 95)),
        "max": float(np.max(x)),
        "count": int(len(x)),
    }


def summarize(
    spec: SweepSpec,
    df,
    fingerprint: dict | None = None,
    elapsed_s: float | None = None,
    backend: dict | None = None,
    worst: int = 5,
) -> dict:
    """The sweep's ``summary.json``: success rate, RMSE and settling distributions, worst cases."""
    factors = [factor_column(p) for p in spec.params]

    def case(r) -> dict:
        return {
            "run": int(r["run"]),
            "seed": int(r["seed"]),
            "factors": {p: float(r[factor_column(p)]) for p in spec.params},
            "rmse_deg": _none(r["rmse_deg"]),
            "settling_time_s": _none(r["settling_time_s"]),
            "steady_state_error_deg": _none(r["steady_state_error_deg"]),
            "success": bool(r["success"]),
            "failure": r["failure"] or None,
            "error": r["error"] or None,
        }

    by_rmse = df.assign(_k=df["rmse_deg"].fillna(np.inf)).sort_values(["_k", "run"], ascending=[False, True])
    unsettled = df[~np.isfinite(df["settling_time_s"])]
    settled = df[np.isfinite(df["settling_time_s"])].sort_values(["settling_time_s", "run"], ascending=[False, True])
    by_settling = unsettled.sort_values("run").to_dict("records") + settled.to_dict("records")
    n = len(df)
    invalid = int((df["failure"] == "invalid_plant").sum())
    successes = int(df["success"].sum())
    return {
        "sweep": fingerprint or spec.fingerprint(),
        "definitions": {
            "factor": "plant parameter / controller's model parameter",
            "success": "the plant is valid, the run stayed finite, has at least one step, settled within the "
            f"settling band on every step and its steady-state error is < {SUCCESS_SSE_DEG} deg",
            "success_rate": "successes / runs (every drawn plant counts)",
            "success_rate_valid_plants": "successes / (runs - invalid_plant): the plants the schema accepts",
            "failures": "runs that did not succeed, counted by their first cause (the 'failure' column)",
            "failure_causes": dict(FAILURE_CAUSES),
            "settling_time_s": "largest settling time over the steps; NaN (null) if a step never settled",
            "controller_options": "the options the controller was designed with beyond its defaults (--set)",
            "safety": "the chain between the controller and the muscle: 'supervised' (the supervisor of fesknee "
            "run: sensor checks, fallback, slew limit, knee-angle guard, envelope) or 'envelope' (the stateless "
            "envelope alone, --raw: the chapter's unsupervised studies)",
        },
        "safety": spec.safety,
        "controller_options": spec.controller_spec().to_json()["options"],
        "runs": n,
        "successes": successes,
        "success_rate": float(successes / n) if n else None,
        "invalid_plants": invalid,
        "success_rate_valid_plants": float(successes / (n - invalid)) if n - invalid else None,
        "failures": {
            "count": n - successes,
            "by_cause": {c: int((df["failure"] == c).sum()) for c in FAILURE_CAUSES},
        },
        "never_settled": int((df["failure"] == "not_settled").sum()),
        "errors": int((df["failure"] == "error").sum()),
        "rmse_deg": _stats(df["rmse_deg"]),
        "settling_time_s": _stats(df["settling_time_s"]),
        "steady_state_error_deg": _stats(df["steady_state_error_deg"]),
        "worst_rmse": [case(r) for r in by_rmse.drop(columns="_k").head(worst).to_dict("records")],
        "worst_settling": [case(r) for r in by_settling[:worst]],
        "factor_range": {c[len("factor_") :]: [float(df[c].min()), float(df[c].max())] for c in factors},
        "compute_time_s": float(np.nansum(df["wall_time_s"].to_numpy(dtype=float))),
        "total_time_s": elapsed_s,
        "backend": backend,
        "versions": _versions(),
    }


def _none(v):
    return None if v is None or (isinstance(v, float) and not math.isfinite(v)) else float(v)


def _versions() -> dict:
    import contextlib
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for pkg in ("fesknee", "numpy", "scipy", "casadi", "pandas", "pyarrow", "distributed"):
        with contextlib.suppress(PackageNotFoundError):
            out[pkg] = version(pkg)
    return out


def plot_sweep(spec: SweepSpec, df, out: Path) -> list[Path]:
    """Write ``rmse_hist.png``, ``settling_hist.png`` and ``params_vs_rmse.png`` into ``out``."""
    from ..._figure import subplots

    out = Path(out)
    title = f"{spec.controller} on {Path(spec.scenario).stem}: {len(df)} runs, ±{spec.spread:g} {spec.distribution}"
    files = []
    ok = df["success"].to_numpy()

    fig, ax = subplots(figsize=(6, 4))
    r = df["rmse_deg"].to_numpy(dtype=float)
    r = r[np.isfinite(r)]
    ax.hist(r, bins=min(50, max(5, len(r) // 10)), color="tab:blue")
    ax.set_xlabel("RMSE [deg]")
    ax.set_ylabel("runs")
    causes = df.loc[~df["success"], "failure"].value_counts()
    failed = ", ".join(f"{c} {int(k)}" for c, k in causes.items()) or "none"
    ax.set_title(f"{title}\nsuccess {int(ok.sum())}/{len(df)}; failures: {failed}", fontsize=9)
    fig.tight_layout()
    files.append(out / "rmse_hist.png")
    fig.savefig(files[-1], dpi=120)

    fig, ax = subplots(figsize=(6, 4))
    s = df["settling_time_s"].to_numpy(dtype=float)
    never = int(np.sum(~np.isfinite(s)))
    s = s[np.isfinite(s)]
    if len(s):
        ax.hist(s, bins=min(50, max(5, len(s) // 10)), color="tab:green")
    ax.set_xlabel("settling time, worst step [s]")
    ax.set_ylabel("runs")
    ax.set_title(f"{title}\nnever settled on some step: {never} run(s)", fontsize=9)
    fig.tight_layout()
    files.append(out / "settling_hist.png")
    fig.savefig(files[-1], dpi=120)

    k = len(spec.params)
    cols = min(k, 4)
    rows = math.ceil(k / cols)
    fig, axes = subplots(rows, cols, figsize=(3.2 * cols, 3.0 * rows), squeeze=False, sharey=True)
    rm = df["rmse_deg"].to_numpy(dtype=float)
    for j, p in enumerate(spec.params):
        ax = axes[j // cols][j % cols]
        f = df[factor_column(p)].to_numpy(dtype=float)
        ax.scatter(f[ok], rm[ok], s=6, color="tab:blue", label="success")
        ax.scatter(f[~ok], rm[~ok], s=8, color="tab:red", marker="x", label="failure")
        ax.set_xlabel(f"factor {p}")
        if j % cols == 0:
            ax.set_ylabel("RMSE [deg]")
    for j in range(k, rows * cols):
        axes[j // cols][j % cols].set_visible(False)
    axes[0][0].legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    files.append(out / "params_vs_rmse.png")
    fig.savefig(files[-1], dpi=120)
    return files
