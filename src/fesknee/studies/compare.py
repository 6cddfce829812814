"""Several controllers on one scenario: overlay figures and a metrics table."""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from .._figure import subplots
from .closed_loop import run_closed_loop  # noqa: E402

TABLE_COLUMNS = (
    "rmse_deg",
    "max_abs_error_deg",
    "settling_time_s",
    "overshoot_deg",
    "steady_state_error_deg",
    "input_saturation_fraction",
    "charge_uC",
    "perturbation_input_deviation",
)


def run_controllers(scenario, plant, names, model=None) -> dict:
    """{name: StudyOutput} for each controller."""
    return {n: run_closed_loop(scenario, plant, controller=n, model=model) for n in names}


def metrics_table(outputs: dict) -> pd.DataFrame:
    """One row per controller with the main metrics."""
    rows = []
    for n, o in outputs.items():
        m = o.metrics
        row = {"controller": n}
        for c in TABLE_COLUMNS:
            v = m.get(c)
            row[c] = json.dumps(v) if isinstance(v, list) else v
        if "solve_time_ms" in m:
            row["solve_time_median_ms"] = m["solve_time_ms"]["median"]
        rows.append(row)
    return pd.DataFrame(rows)


def overlay_figures(outputs: dict, title: str = ""):
    """{signal: Figure}: angle, quadriceps and hamstrings current, delivered recruitment."""
    signals = {
        "theta": ("knee flexion [deg]", lambda r: r.theta_deg),
        "current_q": ("I_q [mA]", lambda r: r.stim[:, 0, 0]),
        "current_h": ("I_h [mA]", lambda r: r.stim[:, 1, 0]),
        "alpha": ("alpha_q - alpha_h", lambda r: r.alpha[:, 0] - r.alpha[:, 1]),
    }
    figs = {}
    for key, (label, get) in signals.items():
        fig, ax = subplots(figsize=(8, 3.2))
        for i, (n, o) in enumerate(outputs.items()):
            ax.plot(o.result.time, get(o.result), color=f"C{i}", label=n, lw=1.2)
        if key == "theta":
            first = next(iter(outputs.values())).result
            ax.plot(first.time, np.degrees(first.theta_ref), "k--", lw=1, label="θ_d")
            ax.invert_yaxis()
        ax.set_xlabel("time [s]")
        ax.set_ylabel(label)
        ax.legend(fontsize=8)
        ax.set_title(title)
        fig.tight_layout()
        figs[key] = fig
    return figs


def compare_controllers(scenario, plant, names, out, model=None) -> list[Path]:
    """Run, then write ``metrics.csv``, ``metrics.md`` and ``<signal>.png`` into ``out`` (all or nothing)."""
    outputs = run_controllers(scenario, plant, names, model)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".fesknee-", dir=out.parent))
    try:
        table = metrics_table(outputs)
        table.to_csv(tmp / "metrics.csv", index=False)
        (tmp / "metrics.md").write_text(table.to_markdown(index=False) if _has_tabulate() else _markdown(table))
        for key, fig in overlay_figures(outputs, f"{scenario.name} — {plant.name}").items():
            fig.savefig(tmp / f"{key}.png", dpi=110)
        for n, o in outputs.items():
            o.result.write_csv(tmp / f"trajectory_{n}.csv", ("s",) if "s" in o.result.extra else ())
        out.mkdir(parents=True, exist_ok=True)
        written = []
        for f in sorted(tmp.iterdir()):
            f.replace(out / f.name)
            written.append(out / f.name)
        return written
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _has_tabulate() -> bool:
    try:
        import tabulate  # noqa: F401

        return True
    except ImportError:
        return False


def _markdown(df: pd.DataFrame) -> str:
    cols = list(df.columns)
    fmt = lambda v: f"{v:.4g}" if isinstance(v, float) else str(v)  # noqa: E731
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(fmt(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(lines) + "\n"
