"""Several controllers on one scenario: one combined figure, overlay figures and tidy metrics tables.

``metrics.csv`` has one row per controller (run-level metrics, one value per cell, and the
safety chain they ran behind); ``steps.csv`` one row per controller and reference step (time,
from, to and the step's metrics); values are rounded to a precision that suits their unit
(:func:`_rounded`). ``figure.png`` shows the angles, the delivered recruitment and the charge per
pulse of every controller (:func:`fesknee.studies.figures.plot_comparison`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from .._figure import subplots
from ..files import check_output_dir, write_output_dir
from ..model.state import THETA
from ..safety.chain import DEFAULT_SAFETY
from .closed_loop import run_closed_loop
from .figures import plot_comparison, windows_of
from .outputs import safety_note, start_note

TABLE_COLUMNS = (
    "rmse_deg",
    "max_abs_error_deg",
    "max_error_after_transient_deg",
    "iae_deg_s",
    "overshoot_deg",
    "steady_state_error_deg",
    "input_saturation_fraction",
    "charge_uC",
    "perturbation_input_deviation",
    "solver_failures",
)
"""Run-level columns of ``metrics.csv`` (one row per controller)."""

STEP_COLUMNS = (
    "time_s",
    "from_deg",
    "to_deg",
    "settling_time_s",
    "rise_time_s",
    "overshoot_deg",
    "iae_deg_s",
    "max_error_after_transient_deg",
    "steady_state_error_deg",
)
"""Columns of ``steps.csv`` (one row per controller and step), after ``controller`` and ``step``."""

_DECIMALS = {"_deg": 3, "_s": 3, "_deg_s": 3, "_uC": 1, "_ms": 3, "_fraction": 4, "deviation": 4}


def _rounded(column: str, value):
    """``value`` at a precision that suits its unit (the column's suffix); None stays empty."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, (int, np.integer)):
        return int(value)
    for suffix, digits in sorted(_DECIMALS.items(), key=lambda kv: -len(kv[0])):
        if column.endswith(suffix):
            return round(float(value), digits)
    return float(f"{float(value):.6g}")


def run_controllers(scenario, plant, names, model=None, safety: str = DEFAULT_SAFETY, options=None) -> dict:
    """{name: StudyOutput} for each controller, behind the safety chain ``safety``, designed with
    ``options[name]`` (plain nested options, :func:`controller_settings`) where given."""
    options = options or {}
    return {
        n: run_closed_loop(scenario, plant, controller=n, model=model, safety=safety, controller_options=options.get(n))
        for n in names
    }


def settings_text(options: dict, prefix: str = "") -> str:
    """Nested options as the ``--set`` settings that give them, ``KEY=VALUE`` joined by spaces ("" for none).

    >>> settings_text({"actuation": {"frequency": 20.0}, "horizon": 30})
    'actuation.frequency=20.0 horizon=30'
    """
    parts = []
    for k, v in options.items():
        if isinstance(v, dict):
            parts.append(settings_text(v, f"{prefix}{k}."))
        else:
            text = ",".join(str(x) for x in v) if isinstance(v, (list, tuple)) else str(v)
            parts.append(f"{prefix}{k}={text}")
    return " ".join(p for p in parts if p)


def controller_settings(names, settings) -> dict:
    """``{name: options}`` from ``--set`` strings: ``NAME:KEY=VALUE`` sets one controller's option,
    ``KEY=VALUE`` every compared controller's (each must have it); checked (ValueError naming the setting)."""
    from ..control.options import ControllerSpec

    per: dict[str, list[str]] = {n: [] for n in names}
    for item in settings:
        target, sep, rest = str(item).partition(":")
        if sep and "=" not in target:
            if target not in per:
                raise ValueError(f"--set {item}: '{target}' is not among --controllers ({', '.join(names)})")
            per[target].append(rest)
        else:
            for n in names:
                per[n].append(str(item))
    return {n: ControllerSpec.parse(n, s).options for n, s in per.items()}


def metrics_table(outputs: dict) -> pd.DataFrame:
    """One row per controller, one value per cell: the run-level metrics of :data:`TABLE_COLUMNS`,
    the number of steps, the median solve time and the envelope clamps and other events in total."""
    rows = []
    for n, o in outputs.items():
        m = o.metrics
        row = {"controller": n, "safety": m.get("safety"), "steps": len(m.get("steps", []))}
        row["options"] = settings_text(m.get("controller_options") or {})
        for c in TABLE_COLUMNS:
            row[c] = _rounded(c, m.get(c))
        row["envelope_clamps"] = int(sum(m.get("envelope_clamps", {}).values()))
        row["events"] = int(sum(m.get("events", {}).values()))
        if "time_to_failure_s" in m:  # a fatigue scenario (docs/fatigue.md): empty = never failed
            fe = m.get("fitness_end") or {}
            trials = m.get("trial_rmse_deg") or []
            row["time_to_failure_s"] = _rounded("_s", m["time_to_failure_s"])
            row["fitness_end_q"] = _rounded("_fraction", fe.get("quadriceps"))
            row["fitness_end_h"] = _rounded("_fraction", fe.get("hamstrings"))
            row["trials"] = len(trials)
            row["trial_rmse_first_deg"] = _rounded("_deg", trials[0] if trials else None)
            row["trial_rmse_last_deg"] = _rounded("_deg", trials[-1] if trials else None)
        if "solve_time_ms" in m:
            row["solve_time_median_ms"] = _rounded("_ms", m["solve_time_ms"]["median"])
        rows.append(row)
    return pd.DataFrame(rows)


def steps_table(outputs: dict) -> pd.DataFrame:
    """One row per controller and step (``step`` counts from 1), the columns of :data:`STEP_COLUMNS`."""
    rows = [
        {"controller": n, "step": k + 1, **{c: _rounded(c, st.get(c)) for c in STEP_COLUMNS}}
        for n, o in outputs.items()
        for k, st in enumerate(o.metrics.get("steps", []))
    ]
    return pd.DataFrame(rows, columns=["controller", "step", *STEP_COLUMNS])


def overlay_figures(outputs: dict, title: str = ""):
    """{signal: Figure}: angle, quadriceps and hamstrings current, delivered recruitment."""
    from .figures import angle_label

    signals = {
        "theta": (angle_label(), lambda r: r.theta_deg),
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
        ax.set_xlabel("time [s]")
        ax.set_ylabel(label)
        ax.legend(fontsize=8)
        ax.set_title(title)
        fig.tight_layout()
        figs[key] = fig
    return figs


def parse_controllers(text: str | list[str] | tuple[str, ...]) -> list[str]:
    """Controller names from ``"pp,mpc,hosm"`` (or a list), each checked; an empty list is refused."""
    from .closed_loop import check_controller

    names = [c.strip() for c in text.split(",")] if isinstance(text, str) else [str(c).strip() for c in text]
    names = [n for n in names if n]
    if not names:
        raise ValueError(f"--controllers '{text}' names no controller: give e.g. pp,mpc,hosm")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"--controllers names {', '.join(dup)} more than once")
    for n in names:
        check_controller(n)
    return names


def compare_controllers(
    scenario, plant, names, out, model=None, safety: str = DEFAULT_SAFETY, settings=()
) -> list[Path]:
    """Check, run, then write ``figure.png``, ``metrics.csv``, ``steps.csv``, ``metrics.md``,
    ``<signal>.png`` and ``trajectory_<controller>.csv`` into ``out`` (all or nothing,
    :func:`fesknee.files.write_output_dir`).

    ``scenario`` and ``plant``/``model`` may be objects or names/paths; the output folder is checked
    before anything is simulated and a run that goes non-finite is refused. ``safety`` is the chain every
    controller runs behind (``"supervised"``, or ``"envelope"``: the chapter's unsupervised comparison);
    ``settings`` the controllers' design options (:func:`controller_settings`), recorded in ``metrics.csv``."""
    from ..model.params import load_subject
    from ..safety.chain import check_safety
    from ..simulation.plants import load_plant
    from .closed_loop import check_plant_and_model
    from .scenarios import load_scenario

    names = parse_controllers(names)
    scenario = scenario if not isinstance(scenario, (str, Path)) else load_scenario(scenario)
    if scenario.kind != "closed-loop":
        raise ValueError(f"scenario '{scenario.name}' is {scenario.kind}: compare needs a closed-loop scenario")
    model = model if not isinstance(model, (str, Path)) else load_subject(model)
    plant = plant if not isinstance(plant, (str, Path)) else load_plant(plant)
    check_plant_and_model(plant, model)
    check_safety(safety)
    options = controller_settings(names, settings)
    check_output_dir(out)
    outputs = run_controllers(scenario, plant, names, model, safety, options)

    def write(tmp: Path) -> None:
        table, steps = metrics_table(outputs), steps_table(outputs)
        table.to_csv(tmp / "metrics.csv", index=False)
        steps.to_csv(tmp / "steps.csv", index=False)
        md = _markdown(table) + "\n" + _markdown(steps)
        (tmp / "metrics.md").write_text(md)
        title = f"{scenario.name}: {', '.join(outputs)} on {plant.name}"
        first = next(iter(outputs.values())).result
        caption = " ".join(
            (
                "Same scenario, plant and model for every controller.",
                start_note(scenario, plant, float(np.degrees(first.states[0, THETA]))),
                safety_note(safety),
            )
        )
        plot_comparison(
            {n: o.result for n, o in outputs.items()},
            title,
            tmp / "figure.png",
            windows=windows_of(first),
            caption=caption,
        )
        for key, fig in overlay_figures(outputs, title).items():
            fig.savefig(tmp / f"{key}.png", dpi=110)
        for n, o in outputs.items():
            o.result.write_csv(tmp / f"trajectory_{n}.csv", ("s",) if "s" in o.result.extra else ())

    return write_output_dir(out, write, command="compare")


def _markdown(df: pd.DataFrame) -> str:
    cols = list(df.columns)

    def fmt(v) -> str:
        if v is None or (isinstance(v, float) and not np.isfinite(v)):
            return ""
        return f"{v:g}" if isinstance(v, float) else str(v)

    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(fmt(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(lines) + "\n"
