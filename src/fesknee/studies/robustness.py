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

A run *succeeds* when its plant is valid, its state stayed finite, it has at least
one step (:func:`~fesknee.simulation.metrics.reference_steps`), the angle settled
(stayed within :data:`~fesknee.simulation.metrics.SETTLING_BAND_DEG` of the reference)
on every step and the steady-state error is below :data:`SUCCESS_SSE_DEG`; otherwise
its ``failure`` column names the first cause of :data:`FAILURE_CAUSES` that applies,
and ``summary.json`` counts failures by cause.

The scheduler may be ``tcp://`` (a warning when it is not on this machine: Dask
unpickles what it is sent, so whoever answers runs code here) or ``tls://`` with
Dask's TLS security (:func:`dask_security`).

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
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np

from ..files import check_output_dir, open_output_dir, read_input_file, strict_json, write_output_dir
from ..model.params import ALIASES, ParameterError, Subject, _resolve, load_subject, subject_path
from .scenarios import Scenario, load_scenario, scenario_path

if TYPE_CHECKING:
    import pandas as pd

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
    "FAILURE_CAUSES",
    "classify",
    "sweep_row",
    "dask_security",
    "SchedulerSecurityWarning",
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
"""Columns of each run's metrics (NaN when the run has none)."""

_STATS = ("mean", "median", "p5", "p95", "max")

FAILURE_CAUSES: dict[str, str] = {
    "invalid_plant": "the drawn plant is refused by the subject schema (physically inconsistent or too stiff to "
    "integrate): it was not simulated",
    "non_finite": "the simulated state became NaN or infinite (the plant or the controller diverged)",
    "error": "the run raised an error (see the 'error' column)",
    "never_stepped": "the scenario has no step for this run: nothing was tracked",
    "not_settled": "some step never settled within the settling band",
    "steady_state_error": f"settled, but the steady-state error is >= {SUCCESS_SSE_DEG} deg",
}
"""Why a run failed, in the order they are tested (the first that applies is the run's ``failure``)."""


class SchedulerSecurityWarning(UserWarning):
    """A plain-tcp Dask scheduler that is not on this machine: whoever answers can run code here."""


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
    safety : the chain between the controller and the muscle: ``"supervised"`` (the supervisor of
        ``fesknee run``, the default) or ``"envelope"`` (the stateless envelope alone: the chapter's
        unsupervised study, ``--raw``)
    """

    controller: str
    scenario: str
    n: int
    spread: float
    params: tuple[str, ...] = DEFAULT_PARAMS
    distribution: Literal["uniform", "normal"] = "uniform"
    seed: int = 0
    subject: str = "healthy"
    safety: str = "supervised"

    def __post_init__(self):
        object.__setattr__(self, "params", tuple(self.params))
        object.__setattr__(self, "scenario", str(self.scenario))
        object.__setattr__(self, "subject", str(self.subject))

    def validate(self) -> tuple[Scenario, Subject]:
        """Check every argument; return the scenario and the model subject. Raises :class:`ValueError`
        (:class:`~fesknee.model.params.ParameterError` for files and names) with an actionable message."""
        from ..control.registry import controller_names
        from ..safety.chain import SAFETY_MODES

        if self.controller not in controller_names():
            raise ValueError(f"unknown controller '{self.controller}': use one of {', '.join(controller_names())}")
        if self.safety not in SAFETY_MODES:
            raise ValueError(f"unknown safety chain '{self.safety}': use one of {', '.join(SAFETY_MODES)}")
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
        dup = sorted({p for p, f in zip(self.params, full, strict=True) if full.count(f) > 1})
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


def distribution_name(value: str) -> Literal["uniform", "normal"]:
    """``value`` (a command line's text) as :attr:`SweepSpec.distribution`; a ValueError naming the option."""
    if value == "uniform":
        return "uniform"
    if value == "normal":
        return "normal"
    raise ValueError(f"--distribution must be 'uniform' or 'normal', got '{value}'")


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


def classify(metrics: dict | None, cause: str | None = None) -> str:
    """The run's failure cause (a key of :data:`FAILURE_CAUSES`), or ``""`` for a success.

    ``cause`` is given when the run produced no metrics (``invalid_plant``, ``non_finite``, ``error``)."""
    if metrics is None:
        return cause or "error"
    st = metrics["settling_time_s"]
    if not st:
        return "never_stepped"
    if any(s is None for s in st):
        return "not_settled"
    if not metrics["steady_state_error_deg"] < SUCCESS_SSE_DEG:
        return "steady_state_error"
    return ""


def sweep_row(
    spec: SweepSpec, i: int, metrics: dict | None, error: str = "", cause: str | None = None, t0: float | None = None
) -> dict:
    """Run ``i``'s row of ``runs.parquet`` from its metrics (None when it has none, with ``cause``)."""
    factors = draw_factors(spec, i)
    row: dict = {"run": int(i), "seed": run_seed(spec, i)}
    row.update({factor_column(p): f for p, f in factors.items()})
    if metrics is not None:
        st = metrics["settling_time_s"]
        settled = [s for s in st if s is not None]
        row.update(
            rmse_deg=float(metrics["rmse_deg"]),
            max_abs_error_deg=float(metrics["max_abs_error_deg"]),
            settling_time_s=float(max(st)) if st and len(settled) == len(st) else math.nan,
            settled_steps=len(settled),
            steps=len(st),
            overshoot_deg=_nan(metrics["overshoot_deg"]),
            steady_state_error_deg=_nan(metrics["steady_state_error_deg"]),
            input_saturation_fraction=float(metrics["input_saturation_fraction"]),
            charge_uC=float(metrics["charge_uC"]),
        )
        if "time_to_failure_s" in metrics:  # a fatigue scenario (docs/fatigue.md): NaN = never failed
            row["time_to_failure_s"] = _nan(metrics["time_to_failure_s"])
            row["fitness_end_q"] = _nan((metrics["fitness_end"] or {}).get("quadriceps"))
    else:
        row.update({c: math.nan for c in METRIC_COLUMNS})
        row.update(settled_steps=0, steps=0)
    failure = classify(metrics, cause)
    row["success"] = failure == ""
    row["failure"] = failure
    row["error"] = error
    row["wall_time_s"] = time.perf_counter() - t0 if t0 is not None else math.nan
    row["finished_at"] = time.time()
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    return row


def _nan(v) -> float:
    return math.nan if v is None else float(v)


def run_one(spec: SweepSpec, i: int, scenario: Scenario | None = None, model: Subject | None = None) -> dict:
    """Run ``i`` of the sweep and return its row (see ``docs/robustness.md`` for the columns).

    ``scenario`` and ``model`` default to the files ``spec`` names; a sweep loads them once and hands
    the same objects to every run. A plant the schema refuses, a run that goes non-finite or raises
    gives a row with NaN metrics, ``success`` False, its cause in ``failure`` and the reason in ``error``.
    """
    from ..simulation.metrics import NonFiniteRun
    from .closed_loop import run_closed_loop

    t0 = time.perf_counter()
    scenario = scenario if scenario is not None else load_scenario(spec.scenario)
    model = model if model is not None else load_subject(spec.subject)
    error, cause, m = "", None, None
    try:
        plant = model.with_scaled(draw_factors(spec, i))
    except ValueError as exc:  # ParameterError: physically inconsistent or not integrable
        error, cause = _reason(exc), "invalid_plant"
    else:
        try:
            m = run_closed_loop(
                scenario, plant, controller=spec.controller, model=model, seed=run_seed(spec, i), safety=spec.safety
            ).metrics
        except NonFiniteRun as exc:
            error, cause = _reason(exc), "non_finite"
        except Exception as exc:  # a failed run is a result of the sweep, not the end of it
            error, cause = _reason(exc), "error"
    return sweep_row(spec, i, m, error, cause, t0)


DEFAULT_BATCH = 250
"""Runs simulated together in one batch of the loop (one task of a worker process or a Dask worker)."""


def run_batch(spec: SweepSpec, indices, scenario: Scenario | None = None, model: Subject | None = None) -> list[dict]:
    """Runs ``indices`` of the sweep in lockstep, one batch of the one loop; row i is :func:`run_one`'s.

    The plants the schema refuses get their row at once; the others run together
    (:func:`fesknee.studies.simulate.simulate_batch`, each with its own seed). If the batch raises
    (a controller failing on one plant), each of its runs is run alone, so that one run cannot take
    the others with it.
    """
    from ..control.registry import make_controller
    from ..simulation.metrics import NonFiniteRun, fatigue_metrics, tracking_metrics
    from .closed_loop import controller_name, scenario_inputs
    from .simulate import simulate_batch

    t0 = time.perf_counter()
    scenario = scenario if scenario is not None else load_scenario(spec.scenario)
    model = model if model is not None else load_subject(spec.subject)
    indices = [int(i) for i in indices]
    rows: dict[int, dict] = {}
    plants, idx = [], []
    for i in indices:
        try:
            plants.append(scenario.plant(model.with_scaled(draw_factors(spec, i))))
            idx.append(i)
        except ValueError as exc:  # ParameterError: physically inconsistent or not integrable
            rows[i] = sweep_row(spec, i, None, _reason(exc), "invalid_plant", t0)
    if plants:
        inputs = scenario_inputs(scenario, model=model, plants=plants)
        try:
            ctrl = make_controller(controller_name(scenario, spec.controller), model)
            b = simulate_batch(
                plants,
                ctrl,
                inputs["reference"],
                inputs["duration"],
                theta0=inputs["theta0"],
                torque=inputs["torque"],
                reference_rate=inputs["reference_rate"],
                seeds=[run_seed(spec, i) for i in idx],
                safety=spec.safety,
            )
        except Exception:  # one run failing must not sink its batch: each alone, as run_one does
            return [rows[i] if i in rows else run_one(spec, i, scenario, model) for i in indices]
        share = (time.perf_counter() - t0) / len(indices)
        for j, i in enumerate(idx):
            error, cause, m = "", None, None
            try:
                m = tracking_metrics(b.run(j))
                if scenario.fatigue is not None:  # as run_closed_loop: the fatigue scenarios' metrics
                    m.update(fatigue_metrics(b.run(j)))
            except NonFiniteRun as exc:
                error, cause = _reason(exc), "non_finite"
            rows[i] = sweep_row(spec, i, m, error, cause)
            rows[i]["wall_time_s"] = share
    return [rows[i] for i in indices]


def _run_batch_dict(spec_dict: dict, indices: list[int], scenario: Scenario, model: Subject) -> list[dict]:
    """Picklable entry point of :func:`run_batch` for worker processes and Dask workers."""
    return run_batch(SweepSpec(**spec_dict), indices, scenario, model)


def batches(todo: list[int], size: int, workers: int) -> list[list[int]]:
    """``todo`` cut into batches of at most ``size`` runs, at least one per worker when there are enough.

    >>> batches(list(range(10)), 4, 2)
    [[0, 1, 2, 3], [4, 5, 6, 7], [8, 9]]
    >>> batches(list(range(10)), 250, 2)
    [[0, 1, 2, 3, 4], [5, 6, 7, 8, 9]]
    """
    size = max(1, min(int(size), math.ceil(len(todo) / max(1, workers))))
    return [todo[k : k + size] for k in range(0, len(todo), size)]


def _reason(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"[:300]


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
            "safety": "the chain between the controller and the muscle: 'supervised' (the supervisor of fesknee "
            "run: sensor checks, fallback, slew limit, knee-angle guard, envelope) or 'envelope' (the stateless "
            "envelope alone, --raw: the chapter's unsupervised studies)",
        },
        "safety": spec.safety,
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


# --------------------------------------------------------------------------- the sweep


def run_sweep(
    spec: SweepSpec,
    out: str | Path,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: Callable[[int, int], None] | None = None,
    security: dict | None = None,
    batch: int = DEFAULT_BATCH,
) -> SweepResult:
    """Run the sweep ``spec`` and write ``runs.parquet``, ``summary.json`` and figures into ``out``.

    Parameters
    ----------
    spec : the sweep's arguments (validated here)
    out : output folder (new, empty, or a fesknee output: a partial sweep there is resumed, a finished
        one with the same arguments reused); its ``.partial`` journal makes an interrupted sweep resumable
    workers : local worker processes (default: the number of CPUs); 1 runs in this process
    scheduler : ``tcp://HOST:PORT`` or ``tls://HOST:PORT`` of a Dask distributed scheduler (instead of
        ``workers``)
    progress : called as ``progress(done, total)`` after each finished run (and once at the start)
    security : for ``tls://``: ``{"ca_file", "cert", "key"}`` paths (see :func:`dask_security`)
    batch : runs simulated together in one batch (:func:`run_batch`); the rows do not depend on it

    Returns
    -------
    SweepResult : ``.table`` (pandas, sorted by run), ``.summary`` (the JSON), ``.files``, and how many
    runs were ``computed`` now and ``reused`` from the journal.
    """
    check_backend(workers, scheduler, security)
    if isinstance(batch, bool) or not isinstance(batch, (int, np.integer)) or batch < 1:
        raise ValueError(f"--batch must be a positive number of runs, got {batch!r}")
    scenario, model = spec.validate()
    fp = spec.fingerprint()
    out = check_output_dir(out)
    done = _existing(out, fp) if out.exists() else {}
    done = {i: r for i, r in done.items() if r.get("failure", "error" if r.get("error") else "") != "error"}
    reused = len(done)  # runs that raised are retried (a broken installation since fixed); others are results
    todo = [i for i in range(spec.n) if i not in done]
    t0 = time.perf_counter()
    if progress:
        progress(len(done), spec.n)
    backend: dict
    if todo:
        open_output_dir(out, command="robustness")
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
                backend = _run_dask(spec, scenario, model, todo, scheduler, record, security, batch)
            else:
                backend = _run_local(spec, scenario, model, todo, workers or os.cpu_count() or 1, record, batch)
    else:
        backend = {"kind": "none", "note": "every run was already finished"}
    elapsed = time.perf_counter() - t0
    df = _table(spec, done.values())
    summary = summarize(spec, df, fp, elapsed_s=elapsed, backend=backend)
    summary["computed_now"] = len(todo)
    summary["reused"] = reused
    files = _write_outputs(spec, df, summary, out)
    return SweepResult(df, summary, files, computed=len(todo), reused=reused)


def _is_loopback(host: str) -> bool:
    import ipaddress

    host = host.strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        pass
    try:
        addrs = {a[4][0] for a in socket.getaddrinfo(host, None)}
    except OSError:
        return False
    return bool(addrs) and all(ipaddress.ip_address(str(a).split("%")[0]).is_loopback for a in addrs)


def check_backend(workers: int | None, scheduler: str | None, security: dict | None = None) -> None:
    """Raise :class:`ValueError` unless at most one backend is given and it is well formed; warn
    (:class:`SchedulerSecurityWarning`) on a plain-tcp scheduler that is not on this machine."""
    import warnings

    if workers is not None and scheduler is not None:
        raise ValueError("give either --workers or --scheduler, not both")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ValueError(f"--workers must be >= 1, got {workers}")
    security = {k: v for k, v in (security or {}).items() if v is not None}
    if scheduler is None:
        if security:
            raise ValueError("--tls-ca-file, --tls-cert and --tls-key go with --scheduler tls://HOST:PORT")
        return
    proto, _, rest = scheduler.partition("://")
    host, _, port = rest.rpartition(":")
    if proto not in ("tcp", "tls") or not (host and port.isdigit()):
        raise ValueError(f"--scheduler must look like tcp://HOST:PORT or tls://HOST:PORT, got '{scheduler}'")
    if proto == "tcp":
        if security:
            raise ValueError("--tls-ca-file, --tls-cert and --tls-key need --scheduler tls://HOST:PORT, not tcp://")
        if not _is_loopback(host):
            warnings.warn(
                f"--scheduler {scheduler} is plain tcp to another machine: Dask unpickles what it receives, "
                "so whoever answers at that address can run code here; use tls:// with --tls-ca-file, "
                "--tls-cert and --tls-key",
                SchedulerSecurityWarning,
                stacklevel=2,
            )
    else:
        dask_security(security)


def dask_security(security: dict | None):
    """A ``distributed.security.Security`` requiring TLS: ``ca_file`` (the CA that signed the scheduler's
    certificate) and this client's ``cert`` and ``key`` (PEM files; the key may be inside the cert file).

    Each file is checked to exist before connecting."""
    security = {k: v for k, v in (security or {}).items() if v is not None}
    unknown = set(security) - {"ca_file", "cert", "key"}
    if unknown:
        raise ValueError(f"unknown TLS option(s) {sorted(unknown)}: use ca_file, cert, key")
    if "ca_file" not in security or "cert" not in security:
        raise ValueError(
            "--scheduler tls://... needs --tls-ca-file (the CA of the scheduler's certificate) and --tls-cert "
            "(this client's certificate, PEM; with --tls-key unless the key is in the same file)"
        )
    for key in ("ca_file", "cert", "key"):
        if key in security:  # a missing or unreadable file is named now, not as a TLS error later
            read_input_file(security[key], what="PEM certificate or key", max_bytes=1 << 20)
    from distributed.security import Security

    return Security(
        require_encryption=True,
        tls_ca_file=str(security["ca_file"]),
        tls_client_cert=str(security["cert"]),
        tls_client_key=str(security["key"]) if "key" in security else None,
    )


def _stop_on_systematic_failure(record, first: int = 5):
    """Wrap ``record``: if the first ``first`` runs computed all raise the same error, stop the sweep (it is a
    broken installation or code, not a property of the plants: invalid or diverging plants do not count)."""
    seen: list[str] = []

    def wrapped(row: dict) -> None:
        record(row)
        if len(seen) < first:
            seen.append(row["error"] if row.get("failure") == "error" else "")
            if len(seen) == first and seen[0] and len(set(seen)) == 1:
                raise SweepFailed(f"the first {first} runs all failed with: {seen[0]}")

    return wrapped


def _run_local(
    spec: SweepSpec, scenario: Scenario, model: Subject, todo: list[int], workers: int, record, batch: int
) -> dict:
    chunks = batches(todo, batch, workers)
    if workers == 1:
        for chunk in chunks:
            for row in run_batch(spec, chunk, scenario, model):
                record(row)
        return {"kind": "local", "workers": 1, "batch": batch, "batches": len(chunks)}
    d = asdict(spec)
    pool = ProcessPoolExecutor(max_workers=workers)
    pending: set[Future[list[dict]]] = set()
    queue = list(chunks)
    try:
        while queue or pending:
            while queue and len(pending) < 2 * workers:
                pending.add(pool.submit(_run_batch_dict, d, queue.pop(0), scenario, model))
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in finished:
                for row in f.result():
                    record(row)
    except BaseException:  # Ctrl-C, a failed run: stop now, the journal keeps what finished
        for proc in list((getattr(pool, "_processes", None) or {}).values()):
            proc.terminate()
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    pool.shutdown(wait=True)
    return {"kind": "local", "workers": workers, "batch": batch, "batches": len(chunks)}


def _run_dask(
    spec: SweepSpec,
    scenario: Scenario,
    model: Subject,
    todo: list[int],
    address: str,
    record,
    security=None,
    batch: int = DEFAULT_BATCH,
) -> dict:
    try:
        from dask.distributed import Client, as_completed
    except ImportError:  # pragma: no cover
        raise ValueError("--scheduler needs dask[distributed]: pip install 'dask[distributed]'") from None
    kwargs = {"security": dask_security(security)} if address.startswith("tls://") else {}
    try:
        client = Client(address, timeout="10s", **kwargs)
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
        chunks = batches(todo, batch, max(1, nworkers))
        futures = [
            client.submit(_run_batch_dict, d, c, scenario, model, pure=False, key=f"fesknee-robustness-{tag}-{c[0]}")
            for c in chunks
        ]
        try:
            for f in as_completed(futures):
                for row in f.result():
                    record(row)
        except BaseException:
            client.cancel(futures)
            raise
    finally:
        client.close()
    return {"kind": "dask", "scheduler": address, "workers": nworkers, "batch": batch, "batches": len(chunks)}


def _write_outputs(spec: SweepSpec, df, summary: dict, out: Path) -> list[Path]:
    """Replace ``out`` (journal included) by the final files, all or nothing."""

    def write(tmp: Path) -> None:
        df.to_parquet(tmp / "runs.parquet", engine="pyarrow", index=False)
        (tmp / "summary.json").write_text(strict_json(summary) + "\n")
        plot_sweep(spec, df, tmp)

    return write_output_dir(out, write, command="robustness")
