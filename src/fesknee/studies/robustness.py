"""Monte-Carlo robustness: the plant's parameters drawn around the controller's model.

A sweep designs the controller on the nominal subject (the controller's model),
then runs the scenario ``n`` times on plants whose parameters are the model's
multiplied by random factors. Run ``i``'s factors are drawn from its own
generator, ``numpy.random.default_rng(SeedSequence(seed).spawn(n)[i])`` (built
directly as ``SeedSequence(seed, spawn_key=(i,))``, which is the same thing), so
they depend on neither the backend, the order the runs finish in, nor ``n``.

Factors are ``1 + spread * u`` with ``u`` uniform on [-1, 1] (``spread`` is the
half-width) or ``1 + spread * z`` with ``z`` standard normal (``spread`` is the
standard deviation), ``z`` redrawn until ``|spread * z| <= min(2 * spread, 0.9)``:
a normal truncated at two standard deviations, and symmetrically narrower when
that would reach below a factor of 0.1 (a plant with a negative mass is no plant).

A run *succeeds* when the angle settled (stayed within
:data:`~fesknee.simulation.metrics.SETTLING_BAND_DEG` of the reference) on every
step and the steady-state error is below :data:`SUCCESS_SSE_DEG`.

Results are journaled as they arrive in ``DIR/.partial/journal.jsonl`` (one JSON
line per finished run, flushed and fsynced); a rerun with the same arguments
skips the journaled runs, a rerun with other arguments is refused. When every
run is done, ``runs.parquet``, ``summary.json`` and the figures are written and
the journal removed.

Examples
--------
>>> spec = SweepSpec(controller="pid", scenario="mpc-steps", n=1000, spread=0.25, seed=7)
>>> f3 = draw_factors(spec, 3)
>>> sorted(f3)
['F_v', 'I', 'com', 'm']
>>> f3 == draw_factors(SweepSpec(controller="pid", scenario="mpc-steps", n=5, spread=0.25, seed=7), 3)
True
>>> all(0.75 <= v <= 1.25 for v in f3.values())
True
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import socket
import time
from collections.abc import Callable, Iterable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from ..model.params import ALIASES, ParameterError, Subject, _resolve, load_subject, subject_path
from .scenarios import Scenario, load_scenario, scenario_path

__all__ = [
    "SweepSpec",
    "SweepResult",
    "DEFAULT_PARAMS",
    "SUCCESS_SSE_DEG",
    "TIMING_COLUMNS",
    "draw_factors",
    "run_one",
    "run_sweep",
    "summarize",
    "plot_sweep",
    "SweepMismatch",
    "SweepFailed",
    "check_backend",
    "code_digest",
]

DEFAULT_PARAMS: tuple[str, ...] = ("m", "com", "I", "F_v")
"""Parameters varied by default: mass, centre of mass, inertia, viscosity (Fig. 14)."""

SUCCESS_SSE_DEG = 1.0
"""A run succeeds if its steady-state error is below this [deg] (and it settled on every step)."""

MAX_SPREAD = 0.9
"""Largest accepted spread (half-width or sd of the factors)."""

TIMING_COLUMNS: tuple[str, ...] = ("wall_time_s", "finished_at", "worker")
"""Columns that record when and where a run was computed; every other column is a function of the
sweep's arguments and the run index only, the same whichever backend computed it."""

METRIC_COLUMNS: tuple[str, ...] = (
    "rmse_deg",
    "max_abs_error_deg",
    "settling_time_s",
    "settled_steps",
    "steps",
    "overshoot_deg",
    "steady_state_error_deg",
    "input_saturation_fraction",
    "charge_uC",
)

_STATS = ("mean", "median", "p5", "p95", "max")


class SweepMismatch(ValueError):
    """``DIR`` already holds a (partial) sweep made with other arguments."""


class SweepFailed(RuntimeError):
    """The runs fail systematically (the same error from the start): the sweep is stopped."""


@dataclass(frozen=True)
class SweepSpec:
    """The arguments that define a sweep's table.

    Parameters
    ----------
    controller : controller name (see :func:`fesknee.control.registry.controller_names`)
    scenario : closed-loop scenario name or TOML file
    n : number of runs, > 0
    spread : half-width (uniform) or standard deviation (normal) of the factors, in (0, 0.9]
    params : parameters varied, aliases (``m``, ``com``, ``I``, ``F_v``, ``K_e``, ``F0_q``, ``F0_h``)
        or ``'table.field'``
    distribution : ``'uniform'`` or ``'normal'``
    seed : the sweep's seed (``SeedSequence(seed)``)
    subject : the controller's model, name or TOML file; the plants are drawn around it
    """

    controller: str
    scenario: str
    n: int
    spread: float
    params: tuple[str, ...] = DEFAULT_PARAMS
    distribution: Literal["uniform", "normal"] = "uniform"
    seed: int = 0
    subject: str = "healthy"

    def __post_init__(self):
        object.__setattr__(self, "params", tuple(self.params))
        object.__setattr__(self, "scenario", str(self.scenario))
        object.__setattr__(self, "subject", str(self.subject))

    def validate(self) -> tuple[Scenario, Subject]:
        """Check every argument; return the scenario and the model subject. Raises :class:`ValueError`
        (:class:`~fesknee.model.params.ParameterError` for files and names) with an actionable message."""
        from ..control.registry import controller_names

        if self.controller not in controller_names():
            raise ValueError(f"unknown controller '{self.controller}': use one of {', '.join(controller_names())}")
        if isinstance(self.n, bool) or not isinstance(self.n, (int, np.integer)) or self.n <= 0:
            raise ValueError(f"--n must be a positive number of runs, got {self.n}")
        if not (isinstance(self.spread, (int, float)) and 0 < self.spread <= MAX_SPREAD):
            raise ValueError(f"--spread must be within (0, {MAX_SPREAD}], got {self.spread}")
        if self.distribution not in ("uniform", "normal"):
            raise ValueError(f"--distribution must be 'uniform' or 'normal', got '{self.distribution}'")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ValueError(f"--seed must be a non-negative integer, got {self.seed}")
        if not self.params:
            raise ValueError("--params is empty: name at least one parameter, e.g. m,com,I,F_v")
        full = []
        for p in self.params:
            try:
                part, fld = _resolve(p)
            except ParameterError:
                raise ParameterError(
                    f"unknown parameter '{p}' in --params; use aliases {sorted(ALIASES)} "
                    "or 'table.field' (see `fesknee subjects healthy`)"
                ) from None
            full.append(f"{part}.{fld}")
        dup = sorted({p for p, f in zip(self.params, full) if full.count(f) > 1})
        if dup:
            raise ValueError(f"--params names the same parameter more than once: {', '.join(dup)}")
        scenario = load_scenario(self.scenario)
        if scenario.kind != "closed-loop":
            raise ValueError(
                f"scenario '{scenario.name}' is {scenario.kind}: robustness needs a closed-loop "
                "scenario (e.g. mpc-steps, hosm-steps)"
            )
        model = load_subject(self.subject)
        lo, hi = _factor_bounds(self.spread, self.distribution)
        for p in self.params:  # each parameter alone at its extremes must give a valid plant
            for f in (lo, hi):
                try:
                    model.with_scaled({p: f})
                except ValueError as exc:  # ParameterError or pydantic's ValidationError
                    reason = (
                        "; ".join(e["msg"] for e in exc.errors())
                        if hasattr(exc, "errors")
                        else str(exc).splitlines()[0]
                    )
                    raise ValueError(
                        f"--spread {self.spread} takes '{p}' out of its allowed range (factor {f:.3g}): {reason}"
                    ) from None
        return scenario, model

    def fingerprint(self) -> dict:
        """The arguments plus digests of the scenario and subject files (so an edited file is noticed)."""
        d = asdict(self)
        d["params"] = list(self.params)
        d["scenario_sha256"] = _sha256(scenario_path(self.scenario))
        d["subject_sha256"] = _sha256(subject_path(self.subject))
        d["code_sha256"] = code_digest()
        return d


def code_digest() -> str:
    """SHA-256 of fesknee's source and data files as found on disk.

    Part of a sweep's fingerprint, so that a sweep is not resumed, nor a Dask worker used, with code
    that differs from the code that computed the other runs.
    """
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.suffix in (".py", ".toml") and p.is_file() and "__pycache__" not in p.parts:
            h.update(p.relative_to(root).as_posix().encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()


def _sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _factor_bounds(spread: float, distribution: str) -> tuple[float, float]:
    half = spread if distribution == "uniform" else min(2.0 * spread, MAX_SPREAD)
    return 1.0 - half, 1.0 + half


def run_seed_sequence(spec: SweepSpec, i: int) -> np.random.SeedSequence:
    """Run ``i``'s seed sequence: ``SeedSequence(spec.seed).spawn(N)[i]`` for any N > i."""
    return np.random.SeedSequence(spec.seed, spawn_key=(int(i),))


def run_seed(spec: SweepSpec, i: int) -> int:
    """Run ``i``'s own seed, a 32-bit integer (the first word of its seed sequence's state; it is
    also the seed of the run's measurement noise)."""
    return int(run_seed_sequence(spec, i).generate_state(1, np.uint32)[0])


def draw_factors(spec: SweepSpec, i: int) -> dict[str, float]:
    """The factors of run ``i``: parameter name -> plant value / model value."""
    rng = np.random.default_rng(run_seed_sequence(spec, i))
    out = {}
    for p in spec.params:
        if spec.distribution == "uniform":
            f = 1.0 + spec.spread * rng.uniform(-1.0, 1.0)
        else:
            half = min(2.0 * spec.spread, MAX_SPREAD)
            while True:
                f = 1.0 + spec.spread * rng.standard_normal()
                if abs(f - 1.0) <= half:
                    break
        out[p] = float(f)
    return out


def factor_column(p: str) -> str:
    """Column of ``runs.parquet`` holding the factor of parameter ``p``."""
    return f"factor_{p}"


def run_one(spec: SweepSpec, i: int, scenario: Scenario | None = None, model: Subject | None = None) -> dict:
    """Run ``i`` of the sweep and return its row (see ``docs/robustness.md`` for the columns).

    ``scenario`` and ``model`` default to the files ``spec`` names; a sweep loads them once and hands
    the same objects to every run. A plant that cannot be built or simulated gives a row with NaN
    metrics, ``success`` False and the reason in ``error``.
    """
    from .closed_loop import run_closed_loop

    t0 = time.perf_counter()
    scenario = scenario if scenario is not None else load_scenario(spec.scenario)
    model = model if model is not None else load_subject(spec.subject)
    factors = draw_factors(spec, i)
    seed = run_seed(spec, i)
    row: dict = {"run": int(i), "seed": seed}
    row.update({factor_column(p): f for p, f in factors.items()})
    error = ""
    try:
        plant = model.with_scaled(factors)
        m = run_closed_loop(scenario, plant, controller=spec.controller, model=model, seed=seed).metrics
    except Exception as exc:  # a failed plant is a result of the sweep, not the end of it
        error = f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"[:300]
        m = None
    if m is not None:
        st = m["settling_time_s"]
        settled = [s for s in st if s is not None]
        row.update(
            rmse_deg=float(m["rmse_deg"]),
            max_abs_error_deg=float(m["max_abs_error_deg"]),
            settling_time_s=float(max(st)) if st and len(settled) == len(st) else math.nan,
            settled_steps=len(settled),
            steps=len(st),
            overshoot_deg=float(m["overshoot_deg"]),
            steady_state_error_deg=float(m["steady_state_error_deg"]),
            input_saturation_fraction=float(m["input_saturation_fraction"]),
            charge_uC=float(m["charge_uC"]),
        )
        row["success"] = bool(len(settled) == len(st) and m["steady_state_error_deg"] < SUCCESS_SSE_DEG)
    else:
        row.update({c: math.nan for c in METRIC_COLUMNS})
        row.update(settled_steps=0, steps=0, success=False)
    row["error"] = error
    row["wall_time_s"] = time.perf_counter() - t0
    row["finished_at"] = time.time()
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    return row


def _run_one_dict(spec_dict: dict, i: int, scenario: Scenario, model: Subject) -> dict:
    """Picklable entry point for worker processes. The sweep's scenario and model travel with each task,
    so every run uses what the sweep validated and fingerprinted, whatever happens to the files."""
    return run_one(SweepSpec(**spec_dict), i, scenario, model)


# --------------------------------------------------------------------------- journal and outputs


def _partial(out: Path) -> Path:
    return out / ".partial"


def _load_journal(path: Path, n: int) -> dict[int, dict]:
    rows: dict[int, dict] = {}
    if not path.exists():
        return rows
    for line in path.read_text().splitlines():
        try:
            r = json.loads(line)
        except json.JSONDecodeError:  # a line cut short by a kill
            continue
        if isinstance(r, dict) and isinstance(r.get("run"), int) and 0 <= r["run"] < n:
            rows[r["run"]] = _from_json(r)
    return rows


def _to_json(row: dict) -> str:
    return json.dumps(
        {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in row.items()}, allow_nan=False
    )


def _from_json(row: dict) -> dict:
    return {k: (math.nan if v is None and k in METRIC_COLUMNS else v) for k, v in row.items()}


def _describe_mismatch(old: dict, new: dict) -> str:
    diffs = [
        f"{k}: {old.get(k)!r} there, {new.get(k)!r} now" for k in new if old.get(k) != new.get(k) and k != "code_sha256"
    ]
    if old.get("code_sha256") != new.get("code_sha256"):
        diffs.append("fesknee's code has changed since that sweep was computed")
    return "; ".join(diffs)


def _existing(out: Path, fp: dict) -> dict[int, dict]:
    """Finished rows already in ``out`` for this sweep; raise :class:`SweepMismatch` on other arguments."""
    part = _partial(out)
    if (part / "sweep.json").exists():
        old = json.loads((part / "sweep.json").read_text())
        if old != fp:
            raise SweepMismatch(
                f"{out} holds a partial sweep with other arguments ({_describe_mismatch(old, fp)}); "
                "rerun with the same arguments to resume, or use another --out"
            )
        return _load_journal(part / "journal.jsonl", fp["n"])
    summary, runs = out / "summary.json", out / "runs.parquet"
    if summary.exists():
        try:
            old = json.loads(summary.read_text()).get("sweep")
        except json.JSONDecodeError:
            old = None
        if old != fp:
            raise SweepMismatch(
                f"{out} holds a finished sweep with other arguments "
                f"({_describe_mismatch(old or {}, fp)}); use another --out"
            )
        if runs.exists():
            import pandas as pd

            df = pd.read_parquet(runs)
            return {
                int(r["run"]): {k: (v.item() if hasattr(v, "item") else v) for k, v in r.items()}
                for r in df.to_dict("records")
            }
    return {}


@dataclass
class SweepResult:
    """A finished sweep: the table (one row per run, sorted by run), its summary and the files written."""

    table: object  # pandas.DataFrame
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
        + ["success", "error"]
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
            "error": r["error"] or None,
        }

    by_rmse = df.assign(_k=df["rmse_deg"].fillna(np.inf)).sort_values(["_k", "run"], ascending=[False, True])
    unsettled = df[~np.isfinite(df["settling_time_s"])]
    settled = df[np.isfinite(df["settling_time_s"])].sort_values(["settling_time_s", "run"], ascending=[False, True])
    by_settling = unsettled.sort_values("run").to_dict("records") + settled.to_dict("records")
    n = len(df)
    return {
        "sweep": fingerprint or spec.fingerprint(),
        "definitions": {
            "factor": "plant parameter / controller's model parameter",
            "success": f"settled within the settling band on every reference step and steady-state error "
            f"< {SUCCESS_SSE_DEG} deg",
            "settling_time_s": "largest settling time over the steps; NaN (null) if a step never settled",
        },
        "runs": n,
        "successes": int(df["success"].sum()),
        "success_rate": float(df["success"].mean()) if n else None,
        "never_settled": int(len(unsettled)),
        "errors": int((df["error"] != "").sum()),
        "rmse_deg": _stats(df["rmse_deg"]),
        "settling_time_s": _stats(df["settling_time_s"]),
        "steady_state_error_deg": _stats(df["steady_state_error_deg"]),
        "worst_rmse": [case(r) for r in by_rmse.drop(columns="_k").head(worst).to_dict("records")],
        "worst_settling": [case(r) for r in by_settling[:worst]],
        "factor_range": {c[len("factor_") :]: [float(df[c].min()), float(df[c].max())] for c in factors},
        "compute_time_s": float(df["wall_time_s"].sum()),
        "total_time_s": elapsed_s,
        "backend": backend,
        "versions": _versions(),
    }


def _none(v):
    return None if v is None or (isinstance(v, float) and not math.isfinite(v)) else float(v)


def _versions() -> dict:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for pkg in ("fesknee", "numpy", "scipy", "casadi", "pandas", "pyarrow", "distributed"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            pass
    return out


def plot_sweep(spec: SweepSpec, df, out: Path) -> list[Path]:
    """Write ``rmse_hist.png``, ``settling_hist.png`` and ``params_vs_rmse.png`` into ``out``."""
    from .._figure import subplots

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
    ax.set_title(title, fontsize=9)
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


# --------------------------------------------------------------------------- the sweep


def run_sweep(
    spec: SweepSpec,
    out: str | Path,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> SweepResult:
    """Run the sweep ``spec`` and write ``runs.parquet``, ``summary.json`` and figures into ``out``.

    Parameters
    ----------
    spec : the sweep's arguments (validated here)
    out : output directory; its ``.partial`` journal makes an interrupted sweep resumable
    workers : local worker processes (default: the number of CPUs); 1 runs in this process
    scheduler : ``tcp://HOST:PORT`` of a Dask distributed scheduler (instead of ``workers``)
    progress : called as ``progress(done, total)`` after each finished run (and once at the start)

    Returns
    -------
    SweepResult : ``.table`` (pandas, sorted by run), ``.summary`` (the JSON), ``.files``, and how many
    runs were ``computed`` now and ``reused`` from the journal.
    """
    check_backend(workers, scheduler)
    scenario, model = spec.validate()
    fp = spec.fingerprint()
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} exists and is not a directory")
    done = _existing(out, fp) if out.exists() else {}
    done = {i: r for i, r in done.items() if not r.get("error")}  # failed runs are cheap: try them again
    reused = len(done)
    todo = [i for i in range(spec.n) if i not in done]
    t0 = time.perf_counter()
    if progress:
        progress(len(done), spec.n)
    backend: dict
    if todo:
        part = _partial(out)
        part.mkdir(parents=True, exist_ok=True)
        (part / "sweep.json").write_text(json.dumps(fp, indent=2))
        with open(part / "journal.jsonl", "a") as journal:

            def record(row: dict) -> None:
                journal.write(_to_json(row) + "\n")
                journal.flush()
                os.fsync(journal.fileno())
                done[row["run"]] = row
                if progress:
                    progress(len(done), spec.n)

            record = _stop_on_systematic_failure(record)
            if scheduler is not None:
                backend = _run_dask(spec, scenario, model, todo, scheduler, record)
            else:
                backend = _run_local(spec, scenario, model, todo, workers or os.cpu_count() or 1, record)
    else:
        backend = {"kind": "none", "note": "every run was already finished"}
    elapsed = time.perf_counter() - t0
    df = _table(spec, done.values())
    summary = summarize(spec, df, fp, elapsed_s=elapsed, backend=backend)
    summary["computed_now"] = len(todo)
    summary["reused"] = reused
    files = _write_outputs(spec, df, summary, out)
    return SweepResult(df, summary, files, computed=len(todo), reused=reused)


def check_backend(workers: int | None, scheduler: str | None) -> None:
    """Raise :class:`ValueError` unless at most one backend is given and it is well formed."""
    if workers is not None and scheduler is not None:
        raise ValueError("give either --workers or --scheduler, not both")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ValueError(f"--workers must be >= 1, got {workers}")
    if scheduler is not None:
        host, _, port = scheduler[len("tcp://") :].rpartition(":")
        if not (scheduler.startswith("tcp://") and host and port.isdigit()):
            raise ValueError(f"--scheduler must look like tcp://HOST:PORT, got '{scheduler}'")


def _stop_on_systematic_failure(record, first: int = 5):
    """Wrap ``record``: if the first ``first`` runs computed all fail with the same error, stop the sweep
    (it is a broken installation or code, not a property of the plants)."""
    seen: list[str] = []

    def wrapped(row: dict) -> None:
        record(row)
        if len(seen) < first:
            seen.append(row["error"])
            if len(seen) == first and seen[0] and len(set(seen)) == 1:
                raise SweepFailed(f"the first {first} runs all failed with: {seen[0]}")

    return wrapped


def _run_local(spec: SweepSpec, scenario: Scenario, model: Subject, todo: list[int], workers: int, record) -> dict:
    if workers == 1:
        for i in todo:
            record(run_one(spec, i, scenario, model))
        return {"kind": "local", "workers": 1}
    d = asdict(spec)
    pool = ProcessPoolExecutor(max_workers=workers)
    pending, queue = set(), list(todo)
    try:
        while queue or pending:
            while queue and len(pending) < 2 * workers:
                pending.add(pool.submit(_run_one_dict, d, queue.pop(0), scenario, model))
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in finished:
                record(f.result())
    except BaseException:  # Ctrl-C, a failed run: stop now, the journal keeps what finished
        for proc in list((getattr(pool, "_processes", None) or {}).values()):
            proc.terminate()
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    pool.shutdown(wait=True)
    return {"kind": "local", "workers": workers}


def _run_dask(spec: SweepSpec, scenario: Scenario, model: Subject, todo: list[int], address: str, record) -> dict:
    try:
        from dask.distributed import Client, as_completed
    except ImportError:  # pragma: no cover
        raise ValueError("--scheduler needs dask[distributed]: pip install 'dask[distributed]'") from None
    try:
        client = Client(address, timeout="10s")
    except (OSError, TimeoutError) as exc:
        raise ValueError(f"cannot reach the Dask scheduler at {address}: {exc}") from None
    d = asdict(spec)
    try:
        nworkers = len(client.scheduler_info().get("workers", {}))
        ours = code_digest()
        theirs = client.run(code_digest)
        other = sorted(w for w, digest in theirs.items() if digest != ours)
        if other:
            raise ValueError(
                f"Dask worker(s) {', '.join(other)} run another version of fesknee than this "
                "machine: install the same code on every worker"
            )
        tag = f"{os.getpid()}-{time.time_ns()}"
        futures = [
            client.submit(_run_one_dict, d, i, scenario, model, pure=False, key=f"fesknee-robustness-{tag}-{i}")
            for i in todo
        ]
        try:
            for f in as_completed(futures):
                record(f.result())
        except BaseException:
            client.cancel(futures)
            raise
    finally:
        client.close()
    return {"kind": "dask", "scheduler": address, "workers": nworkers}


def _write_outputs(spec: SweepSpec, df, summary: dict, out: Path) -> list[Path]:
    """Write the final files via a temporary directory, then drop the journal."""
    import shutil
    import tempfile

    out.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".fesknee-", dir=out))
    try:
        df.to_parquet(tmp / "runs.parquet", engine="pyarrow", index=False)
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False))
        plot_sweep(spec, df, tmp)
        files = []
        for f in sorted(tmp.iterdir()):
            f.replace(out / f.name)
            files.append(out / f.name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    shutil.rmtree(_partial(out), ignore_errors=True)
    return files
