"""Golden runs: every shipped scenario, every controller and a small robustness sweep give the numbers
stored in ``tests/golden/`` to 1e-9.

A refactoring must leave these numbers alone; a deliberate change of the numerics (a recalibration, a
new default) regenerates them and says so in its commit message::

    python tests/test_golden.py            # the default-profile cases
    python tests/test_golden.py --slow     # the slow-profile cases (full durations) too

Each case stores its metrics (every number, nested) and its trajectory: time, states, stimulation,
recruitment and reference thinned to about 60 rows, plus each column's sum and sum of magnitudes over
every sample (so that a change between the stored rows is caught too).
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

GOLDEN = Path(__file__).resolve().parent / "golden"
RTOL = 1e-9
"""Relative tolerance, of ``max(1, |stored|)``: the runs are deterministic, so this only absorbs the
last digit of a change of summation order."""

SHORT_S = 1.0
"""Duration [s] of the default-profile runs: long enough to leave the start, cheap enough for CI."""

CONTROLLERS = (
    "hosm",
    "hosm-pcl",
    "hosm-chapter",
    "mpc",
    "mpc-q",
    "nmpc",
    "nmpc-q",
    "pp",
    "pp-q",
    "pp-classic",
    "pid",
    "ilc",
    "fatigue-mpc",
)
SCENARIOS = (
    "extension-45",
    "hold-45-fatigue",
    "hosm-steps",
    "mpc-steps",
    "pendulum",
    "perturbation",
    "reduced-vs-full",
    "repeated-extension",
    "robustness",
    "session",
)


def _result_numbers(result) -> dict:
    """The trajectory of one ``SimulationResult`` as lists of numbers."""
    cols = {
        "time": result.time,
        "states": result.states,
        "stim": result.stim.reshape(len(result.time), -1),
        "alpha": result.alpha,
        "theta_ref": result.theta_ref,
        "tau_ext": result.tau_ext,
    }
    if result.fitness is not None:
        cols["fitness"] = result.fitness.reshape(len(result.time), -1)
    n = len(result.time)
    every = max(1, n // 60)
    out: dict = {"n": n}
    for k, v in cols.items():
        v = np.asarray(v, dtype=float)
        out[k] = v[::every].tolist()
        out[k + ":sum"] = np.nansum(v, axis=0).tolist()
        out[k + ":abs"] = np.nansum(np.abs(v), axis=0).tolist()
        out[k + ":nan"] = int(np.isnan(v).sum())
    return out


_NOT_NUMBERS = frozenset({"wall_time_s", "finished_at", "worker", "solve_time_ms", "max_solve_time_ms"})
"""Row and metric fields that are the machine's, not the run's (clocks, host and process names)."""


def _numbers(obj):
    """``obj`` with what is not a result number dropped (wall times, version strings stay out)."""
    if isinstance(obj, dict):
        return {str(k): _numbers(v) for k, v in obj.items() if str(k) not in _NOT_NUMBERS}
    if isinstance(obj, (list, tuple)):
        return [_numbers(v) for v in obj]
    if isinstance(obj, (bool, str)) or obj is None:
        return obj
    if isinstance(obj, (int, float, np.integer, np.floating)):
        return float(obj)
    if isinstance(obj, np.ndarray):
        return _numbers(obj.tolist())
    return repr(obj)


def _scenario_case(name: str, duration: float | None, **kw) -> Callable[[], dict]:
    def run() -> dict:
        from fesknee.model.params import load_subject
        from fesknee.studies.outputs import RunOptions, run_scenario
        from fesknee.studies.scenarios import load_scenario

        opts = dict(kw)
        sc = load_scenario(name)
        subject = load_subject(opts.pop("subject", "healthy"))
        options = RunOptions.checked(duration=duration, seed=opts.pop("seed", 0), noise_deg=opts.pop("noise_deg", 0.0))
        out = run_scenario(sc, subject, options, **opts)
        data = {"metrics": _numbers(out.metrics), "result": _result_numbers(out.result)}
        data["others"] = {k: _result_numbers(r) for k, r in sorted(out.others.items())}
        return data

    return run


def _sweep_case(controller: str, scenario: str, n: int, duration: float | None) -> Callable[[], dict]:
    def run() -> dict:
        from fesknee.studies.robustness.runs import run_batch, run_one
        from fesknee.studies.robustness.spec import SweepSpec

        spec = SweepSpec(controller=controller, scenario=scenario, n=n, spread=0.2, seed=7)
        sc, model = spec.validate()
        if duration is not None:
            sc = sc.model_copy(update={"duration": duration})
        rows = run_batch(spec, range(n), sc, model)
        alone = run_one(spec, n - 1, sc, model)
        return {"rows": _numbers(rows), "alone": _numbers(alone)}

    return run


def _cases() -> dict[str, tuple[bool, Callable[[], dict]]]:
    """name -> (slow, the function computing its numbers)."""
    cases: dict[str, tuple[bool, Callable[[], dict]]] = {}
    for sc in SCENARIOS:
        cases[f"scenario-{sc}-short"] = (False, _scenario_case(sc, SHORT_S))
    for c in CONTROLLERS:
        cases[f"controller-{c}-extension-short"] = (False, _scenario_case("extension-45", SHORT_S, controller=c))
    cases["pid-envelope-short"] = (False, _scenario_case("mpc-steps", SHORT_S, controller="pid", safety="envelope"))
    cases["pid-faults-noise-short"] = (
        False,
        _scenario_case(
            "extension-45",
            SHORT_S,
            controller="pid",
            faults=("sensor-nan@0.3:0.1", "sensor-spike@0.6"),
            noise_deg=0.3,
            seed=3,
        ),
    )
    cases["pid-paraplegic-mismatch-short"] = (
        False,
        _scenario_case("robustness", SHORT_S, controller="pid", subject="paraplegic1"),
    )
    cases["sweep-pid-short"] = (False, _sweep_case("pid", "mpc-steps", 3, SHORT_S))
    # the slow profile: full durations (those of at most 10 s) and a longer sweep
    for sc in ("extension-45", "hosm-steps", "mpc-steps", "pendulum", "perturbation", "reduced-vs-full", "robustness"):
        cases[f"scenario-{sc}-full"] = (True, _scenario_case(sc, None))
    for c in CONTROLLERS:
        if c not in ("ilc", "fatigue-mpc"):
            cases[f"controller-{c}-mpc-steps-full"] = (True, _scenario_case("mpc-steps", None, controller=c))
    cases["scenario-repeated-extension-30s"] = (True, _scenario_case("repeated-extension", 30.0))
    cases["scenario-hold-45-fatigue-30s"] = (True, _scenario_case("hold-45-fatigue", 30.0))
    cases["sweep-mpc-q-full"] = (True, _sweep_case("mpc-q", "mpc-steps", 4, None))
    cases["sweep-pp-q-envelope-extension"] = (True, _sweep_case("pp-q", "extension-45", 4, None))
    return cases


CASES = _cases()


def _close(got, want, where: str, bad: list[str]) -> None:
    if isinstance(want, dict):
        if not isinstance(got, dict) or sorted(got) != sorted(want):
            bad.append(f"{where}: keys {sorted(got) if isinstance(got, dict) else type(got)} != {sorted(want)}")
            return
        for k in want:
            _close(got[k], want[k], f"{where}.{k}", bad)
    elif isinstance(want, list):
        if not isinstance(got, list) or len(got) != len(want):
            bad.append(f"{where}: length {len(got) if isinstance(got, list) else type(got)} != {len(want)}")
            return
        for i, (g, w) in enumerate(zip(got, want, strict=True)):
            _close(g, w, f"{where}[{i}]", bad)
    elif isinstance(want, float) and not isinstance(got, bool) and isinstance(got, float):
        if math.isnan(want) or math.isnan(got):
            if not (math.isnan(want) and math.isnan(got)):
                bad.append(f"{where}: {got!r} != {want!r}")
        elif math.isinf(want) or math.isinf(got):
            if got != want:
                bad.append(f"{where}: {got!r} != {want!r}")
        elif abs(got - want) > RTOL * max(1.0, abs(want)):
            bad.append(f"{where}: {got!r} != {want!r} (diff {got - want:.3g})")
    elif got != want:
        bad.append(f"{where}: {got!r} != {want!r}")


def _path(name: str) -> Path:
    return GOLDEN / f"{name}.json"


def _params():
    for name, (slow, _) in CASES.items():
        yield pytest.param(name, id=name, marks=[pytest.mark.slow] if slow else [])


@pytest.mark.parametrize("name", list(_params()))
def test_golden(name):
    path = _path(name)
    assert path.exists(), f"{path} missing: regenerate with `python tests/test_golden.py --slow`"
    want = json.loads(path.read_text())
    got = json.loads(json.dumps(CASES[name][1]()))  # the same float round trip as the stored file
    bad: list[str] = []
    _close(got, want, name, bad)
    assert not bad, f"{len(bad)} numbers differ from {path.name} (first 10):\n" + "\n".join(bad[:10])


def test_the_comparison_can_fail():
    """A difference of 1e-8 in one number, a NaN for a number and a missing key are all caught."""
    want = {"a": [1.0, 2.0, float("nan")], "b": {"c": 3.0}}
    for got in (
        {"a": [1.0, 2.0 + 1e-8, float("nan")], "b": {"c": 3.0}},
        {"a": [1.0, 2.0, 0.0], "b": {"c": 3.0}},
        {"a": [1.0, float("nan"), float("nan")], "b": {"c": 3.0}},
        {"a": [1.0, 2.0, float("nan")], "b": {}},
    ):
        bad: list[str] = []
        _close(got, want, "x", bad)
        assert bad, got
    ok: list[str] = []
    _close({"a": [1.0, 2.0 + 1e-12, float("nan")], "b": {"c": 3.0}}, want, "x", ok)
    assert not ok


def regenerate(slow: bool) -> None:
    """Write every case's numbers (the slow ones too with ``slow``) into ``tests/golden/``."""
    GOLDEN.mkdir(exist_ok=True)
    for name, (is_slow, run) in CASES.items():
        if is_slow and not slow:
            continue
        _path(name).write_text(json.dumps(run(), indent=0, sort_keys=True) + "\n")
        print("wrote", _path(name).relative_to(Path.cwd()) if _path(name).is_relative_to(Path.cwd()) else _path(name))


if __name__ == "__main__":
    regenerate(slow="--slow" in sys.argv[1:])
