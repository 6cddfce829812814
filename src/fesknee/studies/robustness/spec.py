"""A sweep's arguments (:class:`SweepSpec`, checked), each run's seed and factors, and a run's row.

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
import math
import os
import socket
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np

from ...model.params import ALIASES, ParameterError, Subject, _resolve, load_subject, subject_path
from ...safety.chain import DEFAULT_SAFETY
from ..scenarios import Scenario, load_scenario, scenario_path

if TYPE_CHECKING:
    pass

__all__ = [
    "DEFAULT_PARAMS",
    "SUCCESS_SSE_DEG",
    "MAX_SPREAD",
    "TIMING_COLUMNS",
    "METRIC_COLUMNS",
    "FAILURE_CAUSES",
    "SchedulerSecurityWarning",
    "SweepMismatch",
    "SweepFailed",
    "SweepSpec",
    "code_digest",
    "distribution_name",
    "run_seed_sequence",
    "run_seed",
    "draw_factors",
    "factor_column",
    "classify",
    "sweep_row",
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
    plant : an OpenSim subject file (``docs/opensim.md``), or None: the plants are then that leg with its
        own parameters drawn (``params`` from :data:`~fesknee.simulation.opensim.subject.SCALE_KEYS`), one
        per run, and ``subject`` is the controller's model of it
    safety : the chain between the controller and the muscle: ``"supervised"`` (the supervisor of
        ``fesknee run``, the default) or ``"envelope"`` (the stateless envelope alone: the chapter's
        unsupervised study, ``--raw``)
    controller_options : the controller's design options as ``KEY=VALUE`` strings (``--set``), checked
        by :meth:`validate` (:class:`~fesknee.control.options.ControllerSpec`)
    """

    controller: str
    scenario: str
    n: int
    spread: float
    params: tuple[str, ...] = DEFAULT_PARAMS
    distribution: Literal["uniform", "normal"] = "uniform"
    seed: int = 0
    subject: str = "healthy"
    safety: str = DEFAULT_SAFETY
    plant: str | None = None
    controller_options: tuple[str, ...] = ()

    def __post_init__(self):
        object.__setattr__(self, "params", tuple(self.params))
        object.__setattr__(self, "controller_options", tuple(str(s) for s in self.controller_options))
        object.__setattr__(self, "scenario", str(self.scenario))
        object.__setattr__(self, "subject", str(self.subject))

    def validate(self) -> tuple[Scenario, Subject]:
        """Check every argument; return the scenario and the model subject. Raises :class:`ValueError`
        (:class:`~fesknee.model.params.ParameterError` for files and names) with an actionable message."""
        from ...safety.chain import check_safety
        from ..closed_loop import check_controller

        check_controller(self.controller)
        self.controller_spec()  # the --set options, each checked
        check_safety(self.safety)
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
        if self.plant is not None:
            return self._validate_opensim()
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

    def _validate_opensim(self) -> tuple[Scenario, Subject]:
        """:meth:`validate` for an OpenSim plant: its own parameters, each at its extremes within its range."""
        from ...simulation.opensim.subject import SCALE_KEYS, load_opensim_subject

        unknown = [p for p in self.params if p not in SCALE_KEYS]
        if unknown:
            raise ValueError(
                f"--params {', '.join(unknown)}: an OpenSim plant's draws are its model's own parameters: "
                f"{', '.join(SCALE_KEYS)}"
            )
        dup = sorted({p for p in self.params if self.params.count(p) > 1})
        if dup:
            raise ValueError(f"--params names the same parameter more than once: {', '.join(dup)}")
        scenario = load_scenario(self.scenario)
        if scenario.kind != "closed-loop":
            raise ValueError(f"scenario '{scenario.name}' is {scenario.kind}: robustness needs a closed-loop scenario")
        if scenario.fatigue:
            raise ValueError(f"scenario '{scenario.name}' simulates fatigue: an OpenSim plant has none")
        leg = load_opensim_subject(self.plant or "")
        if not leg.model_path.is_file():
            raise ParameterError(f"{leg.where()}: field 'opensim.model': no such file {leg.model_path}")
        model = load_subject(self.subject)
        lo, hi = _factor_bounds(self.spread, self.distribution)
        for p in self.params:
            for f in (lo, hi):
                try:
                    leg.with_scaled({p: f})
                except ValueError as exc:
                    reason = str(exc).splitlines()[0]
                    raise ValueError(
                        f"--spread {self.spread} takes '{p}' out of its range (factor {f:.3g}): {reason}"
                    ) from None
        return scenario, model

    def controller_spec(self):
        """The controller with its options (:class:`~fesknee.control.options.ControllerSpec`; ValueError)."""
        from ...control.options import ControllerSpec

        return ControllerSpec.parse(self.controller, self.controller_options)

    def fingerprint(self) -> dict:
        """The arguments plus digests of the scenario and subject files (so an edited file is noticed)."""
        d = asdict(self)
        d["params"] = list(self.params)
        d["controller_options"] = list(self.controller_options)
        d["scenario_sha256"] = _sha256(scenario_path(self.scenario))
        d["subject_sha256"] = _sha256(subject_path(self.subject))
        if self.plant is not None:
            from ...simulation.opensim.subject import load_opensim_subject

            d["plant_sha256"] = _sha256(Path(self.plant))
            d["plant_model_sha256"] = _sha256(load_opensim_subject(self.plant).model_path)
        d["code_sha256"] = code_digest()
        return d


def code_digest() -> str:
    """SHA-256 of fesknee's source and data files as found on disk.

    Part of a sweep's fingerprint, so that a sweep is not resumed, nor a Dask worker used, with code
    that differs from the code that computed the other runs.
    """
    root = Path(__file__).resolve().parents[2]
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
