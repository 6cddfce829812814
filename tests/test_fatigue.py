"""Muscle fatigue: the fitness model, its calibration, the plant's fitness state, metrics and scenarios."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp
from typer.testing import CliRunner

from fesknee.cli.app import app
from fesknee.model.fatigue import (
    fatigue_activation,
    fitness_curve,
    fitness_rate,
    fitness_step,
    force_frequency_gain,
    frequency_factor,
    relaxation_factor,
)
from fesknee.model.params import ParameterError, load_subject
from fesknee.model.stimulation import OFF, Stim
from fesknee.simulation.metrics import fatigue_metrics, time_to_failure, trial_rmse, trial_starts
from fesknee.simulation.plant import BatchState, PlantBatch, advance, advance_batch, initial_state, simulate_clamped
from fesknee.simulation.result import TRAJECTORY_COLUMNS
from fesknee.studies.scenarios import load_scenario

HEALTHY = load_subject("healthy")
PARA = load_subject("paraplegic1")
FAT = HEALTHY.fatigue


# ---------------------------------------------------------------- the fitness equation


@pytest.mark.parametrize("a, f", [(1.0, 33.0), (0.3, 20.0), (0.0, 0.0), (0.9, 50.0)])
def test_exact_step_is_the_solution_of_the_fitness_equation(a, f):
    lam = frequency_factor(f, FAT) if a > 0 else 0.0

    def rhs(t, mu):
        return (FAT.min_fitness - mu) * a * lam / FAT.fatigue_time + (1 - mu) * (1 - a) / FAT.recovery_time

    mu0 = 0.7
    sol = solve_ivp(rhs, (0.0, 20.0), [mu0], rtol=1e-12, atol=1e-14, dense_output=True)
    end, mean = fitness_step(mu0, a, f, 20.0, FAT)
    assert end == pytest.approx(sol.y[0, -1], rel=1e-9)
    grid = np.linspace(0.0, 20.0, 20001)
    assert mean == pytest.approx(np.trapezoid(sol.sol(grid)[0], grid) / 20.0, rel=1e-7)


def test_two_half_steps_are_one_step_so_long_runs_do_not_drift():
    # exactness: the composition of steps equals one step (no discretisation error to accumulate)
    one, _ = fitness_step(0.9, 0.8, 40.0, 2.0, FAT)
    half, _ = fitness_step(0.9, 0.8, 40.0, 1.0, FAT)
    two, _ = fitness_step(half, 0.8, 40.0, 1.0, FAT)
    assert two == pytest.approx(one, rel=1e-14)
    # an hour of 1 s on / 1 s off in 10 ms steps ends on the periodic steady state of the exact solution
    mu = 1.0
    for _cycle in range(1800):
        for _k in range(100):
            mu, _ = fitness_step(mu, 0.5, 33.0, 0.01, FAT)
        for _k in range(100):
            mu, _ = fitness_step(mu, 0.0, 0.0, 0.01, FAT)
    k_fat = 0.5 * frequency_factor(33.0, FAT) / FAT.fatigue_time
    r1 = k_fat + 0.5 / FAT.recovery_time
    m1 = (FAT.min_fitness * k_fat + 0.5 / FAT.recovery_time) / r1
    e1, e0 = math.exp(-r1), math.exp(-1.0 / FAT.recovery_time)  # one second each
    periodic = (m1 * (1 - e1) * e0 + (1 - e0)) / (1 - e1 * e0)  # mu at the end of an off second
    assert mu == pytest.approx(periodic, abs=1e-12)
    assert FAT.min_fitness < mu < 0.9


@settings(max_examples=200, deadline=None)
@given(
    mu=st.floats(0.0, 1.0),
    a=st.floats(0.0, 1.0),
    f=st.floats(1.0, 100.0),
    dt=st.floats(1e-4, 1e4),
)
def test_fitness_stays_between_its_floor_and_rested(mu, a, f, dt):
    lo = min(mu, FAT.min_fitness)
    end, mean = fitness_step(mu, a, f, dt, FAT)
    assert math.isfinite(end) and math.isfinite(mean)
    assert lo - 1e-12 <= end <= 1.0 + 1e-12
    assert min(mu, end) - 1e-12 <= mean <= max(mu, end) + 1e-12


def test_higher_frequency_fatigues_faster_and_rest_recovers_with_T_rec():
    a = 0.5
    assert fitness_rate(0.8, a, 40.0, FAT) < fitness_rate(0.8, a, 20.0, FAT) < 0
    assert frequency_factor(FAT.reference_frequency, FAT) == 1.0
    end, _ = fitness_step(0.4, 0.0, 0.0, FAT.recovery_time, FAT)
    assert end == pytest.approx(1 - 0.6 * math.exp(-1), rel=1e-12)
    assert fatigue_activation(1.0, 40.0, HEALTHY.quadriceps) == pytest.approx(
        force_frequency_gain(HEALTHY.quadriceps, 40.0)
    )
    assert fatigue_activation(0.0, 40.0, HEALTHY.quadriceps) == 0.0 == fatigue_activation(0.5, 0.0, HEALTHY.quadriceps)


def _half_time(t, mu):
    return float(t[np.argmax(mu < 0.5)]) if np.any(mu < 0.5) else math.inf


def test_calibration_figures_of_the_subject_files():
    """The shipped values meet the published figures (on the fitness model, the plant's own update)."""
    q = HEALTHY.quadriceps
    t, mu = fitness_curve(lambda t: True, 125.0, 1.0, 33.0, q, FAT)
    assert 25.0 <= _half_time(t, mu) <= 35.0  # Ding 2003: 50 % at 29 s
    assert 0.15 <= mu[12000] <= 0.25  # Ding 2003: 20 % at 120 s
    t, mu = fitness_curve(lambda t: (t % 2.0) < 1.0 - 1e-9, 100.0, 1.0, 33.0, q, FAT)
    assert 60.0 <= _half_time(t, mu) <= 80.0  # Ding 2003: 1 s on / 1 s off, 50 % at 68 s
    bickel = {}
    for name, s in (("healthy", HEALTHY), ("paraplegic1", PARA)):
        _, mu = fitness_curve(lambda t: (t % 1.0) < 0.42 - 1e-9, 180.0, 1.0, 1 / 0.07, s.quadriceps, s.fatigue)
        bickel[name] = 1 - mu[17900]
    assert 0.38 <= bickel["healthy"] <= 0.50  # Bickel 2004: 44 % able-bodied
    assert 0.60 <= bickel["paraplegic1"] <= 0.74  # Bickel 2004: 67 % chronic SCI
    t, mu_p = fitness_curve(lambda t: True, 60.0, 1.0, 33.0, PARA.quadriceps, PARA.fatigue)
    assert _half_time(t, mu_p) < 0.7 * _half_time(*fitness_curve(lambda t: True, 60.0, 1.0, 33.0, q, FAT))


def test_ding_type_relaxation_slowing_is_off_by_default_and_grows_with_fatigue():
    assert relaxation_factor(0.2, FAT) == 1.0
    slow = FAT.model_copy(update={"relaxation_slowing": 2.0})
    assert relaxation_factor(1.0, slow) == 1.0
    assert relaxation_factor(slow.min_fitness, slow) == pytest.approx(1 / 3, abs=1 / 256)
    assert relaxation_factor(0.3, slow) < relaxation_factor(0.6, slow) < 1.0


def test_slower_relaxation_in_the_plant_when_fatigued():
    s = HEALTHY.replace(**{"fatigue.relaxation_slowing": 3.0, "fatigue.enabled": True})
    rested = s.replace(**{"quadriceps.fitness": 1.0})

    def half_relaxation(subject):
        r = simulate_clamped(subject, (Stim(100, 500, 40), OFF), 1.6, math.radians(60), stim_end=1.0)
        f = r.force[:, 0]
        k0 = int(np.searchsorted(r.time, 1.0))
        return r.time[k0 + np.argmax(f[k0:] < 0.5 * f[k0])] - 1.0

    fatigued = s.replace(**{"quadriceps.fitness": 0.3})  # starts fatigued (the fitness state starts there)
    off = fatigued.replace(**{"fatigue.relaxation_slowing": 0.0})
    assert half_relaxation(fatigued) > 1.3 * half_relaxation(off)
    assert half_relaxation(rested) == pytest.approx(
        half_relaxation(rested.replace(**{"fatigue.relaxation_slowing": 0.0})), rel=0.1
    )


# ---------------------------------------------------------------- subjects


def test_fatigue_table_is_validated_and_optional():
    assert HEALTHY.fatigue is not None and not HEALTHY.fatigues
    assert load_subject("healthy-v0").fatigue is None
    with pytest.raises(ParameterError, match="no \\[fatigue\\] table"):
        load_subject("healthy-v0").with_fatigue(True)
    with pytest.raises(ParameterError, match="fatigue.min_fitness"):
        HEALTHY.replace(**{"fatigue.min_fitness": 1.5})
    assert HEALTHY.replace(**{"fatigue.fatigue_time": 40.0}).fatigue.fatigue_time == 40.0
    assert HEALTHY.get("fatigue.recovery_time") == FAT.recovery_time
    for key in ("fatigue.min_fitness", "fatigue.fatigue_time", "fatigue.recovery_time", "fatigue.frequency_weight"):
        assert len(HEALTHY.sources[key]) > 20 and len(PARA.sources[key]) > 20
    assert PARA.fatigue.fatigue_time < FAT.fatigue_time  # paraplegic subjects fatigue faster


# ---------------------------------------------------------------- the plant


def test_fatigue_off_leaves_the_plant_bit_for_bit_unchanged():
    no_table = HEALTHY.model_copy(update={"fatigue": None})
    cmd = (Stim(60, 300, 40), OFF)
    a = advance(initial_state(math.radians(90)), cmd, 2.0, HEALTHY)
    b = advance(initial_state(math.radians(90)), cmd, 2.0, no_table)
    np.testing.assert_array_equal(a.x, b.x)
    assert a.fitness is None


def test_force_falls_with_the_fitness_under_a_long_train():
    """Isometric (the knee clamped): after 30 s of a maximal train the force is the rested force times mu."""
    cmd = (Stim(100, 500, 33), OFF)
    on = simulate_clamped(HEALTHY.with_fatigue(True), cmd, 30.0, math.radians(60), sample=0.01)
    off = simulate_clamped(HEALTHY, cmd, 30.0, math.radians(60), sample=0.01)
    assert off.fitness is None and 0.4 < on.fitness[-1, 0] < 0.7 and on.fitness[-1, 1] == 1.0
    last = on.time > 29.0
    ratio = on.force[last, 0].mean() / off.force[last, 0].mean()
    assert ratio == pytest.approx(on.fitness[last, 0].mean(), rel=0.03)


def test_batch_gives_each_plant_the_fitness_it_has_alone():
    plants = [PARA.with_fatigue(True), HEALTHY.with_fatigue(True), HEALTHY, PARA.with_fatigue(True)]
    batch = PlantBatch.of(plants)
    stim = np.array(
        [
            [[80, 300, 40], [0, 0, 0]],
            [[60, 300, 20], [40, 300, 30]],
            [[60, 300, 40], [0, 0, 0]],
            [[0, 0, 0], [0, 0, 0]],
        ],
        dtype=float,
    )
    st_b = BatchState.initial(np.radians([90, 80, 70, 60]))
    singles = [st_b.item(i) for i in range(4)]
    for k in range(1, 51):
        t = 0.01 * k
        st_b = advance_batch(st_b, stim, t, batch)
        singles = [
            advance(s, (Stim(*stim[i, 0]), Stim(*stim[i, 1])), t, plants[i], p=batch.p[i])
            for i, s in enumerate(singles)
        ]
    for i in (0, 1, 3):
        assert tuple(st_b.fitness[i]) == singles[i].fitness
        np.testing.assert_array_equal(st_b.x[i], singles[i].x)
    np.testing.assert_array_equal(st_b.fitness[2], [1.0, 1.0])  # no fatigue: its own constant fitness
    assert singles[2].fitness is None
    assert st_b.fitness[0, 0] < 1.0 and st_b.fitness[1, 1] < 1.0 and st_b.fitness[3, 0] > st_b.fitness[0, 0]


# ---------------------------------------------------------------- metrics


def test_time_to_failure():
    t = np.round(np.arange(0, 20, 0.01), 10)
    ref = np.full_like(t, 45.0)
    assert time_to_failure(t, np.full_like(t, 46.0), ref) is None
    th = np.where(t >= 12.3, 51.0, 45.0)
    assert time_to_failure(t, th, ref) == 12.3
    brief = np.where((t >= 5.0) & (t < 5.9), 51.0, 45.0)
    assert time_to_failure(t, brief, ref) is None  # 0.9 s outside: not yet a failure
    long_ = np.where((t >= 5.0) & (t < 6.2), 51.0, 45.0)
    assert time_to_failure(t, long_, ref) == 5.0
    approach = 90.0 - 44.0 * np.minimum(t / 3.0, 1.0)  # 3 s to reach the band: counted from the entry
    assert time_to_failure(t, approach, ref) is None
    never = np.full_like(t, 70.0)
    assert time_to_failure(t, never, ref) == 0.0
    with pytest.raises(ValueError, match="finite"):
        time_to_failure(t, np.where(t > 3, np.nan, 45.0), ref)


def test_trials_start_where_the_reference_moves_towards_extension():
    sc = load_scenario("repeated-extension")
    t = np.round(np.arange(0, sc.duration + 1e-9, 0.01), 10)
    ref = sc.reference_deg(t)
    starts = trial_starts(t, np.full_like(t, 90.0), ref)
    assert len(starts) == 20 and [round(t[i], 2) for i in starts[:3]] == [0.01, 6.01, 12.01]  # moving from 90 deg
    e = trial_rmse(t, ref + np.where(t < 6.0, 4.0, 1.0), ref)  # starts 4 deg flexed: trial 1 from t = 0
    assert len(e) == 20 and e[0] == pytest.approx(4.0, abs=0.01) and e[5] == pytest.approx(1.0)


def test_fatigue_metrics_refuse_a_non_finite_fitness():
    from fesknee.simulation.closed_loop import ClosedLoopRun
    from fesknee.simulation.metrics import NonFiniteRun
    from fesknee.simulation.result import SimulationResult

    n = 5
    states = np.zeros((n, 6))
    states[:, 4] = 1.0
    fit = np.ones((n, 2))
    fit[3, 0] = np.nan
    res = SimulationResult(
        np.arange(n) * 0.01, states, np.zeros((n, 2, 3)), np.zeros((n, 2)), np.ones(n), np.zeros(n), {}, fit
    )
    with pytest.raises(NonFiniteRun, match="fitness"):
        fatigue_metrics(ClosedLoopRun(res, {}))


# ---------------------------------------------------------------- scenarios and files


def test_shipped_fatigue_scenarios():
    expect = {"hold-45-fatigue": 180.0, "repeated-extension": 120.0, "session": 1800.0}
    for name, duration in expect.items():
        sc = load_scenario(name)
        assert sc.fatigue is True and sc.duration == duration and sc.controller
    for name in ("pendulum", "extension-45", "mpc-steps", "hosm-steps", "perturbation", "robustness"):
        assert load_scenario(name).fatigue is None  # the chapter's studies: as the subject says (off)


def test_simulate_writes_the_fitness_and_the_fatigue_metrics(tmp_path):
    import json

    out = tmp_path / "hold"
    r = CliRunner().invoke(
        app,
        ["simulate", "--scenario", "hold-45-fatigue", "--subject", "paraplegic1", "--controller", "pid"]
        + ["--duration-s", "4", "--out", str(out)],
    )
    assert r.exit_code == 0, r.output
    df = pd.read_csv(out / "trajectory.csv")
    assert list(df.columns[: len(TRAJECTORY_COLUMNS) + 2]) == [*TRAJECTORY_COLUMNS, "fitness_q", "fitness_h"]
    assert df["fitness_q"].iloc[0] == 1.0 and 0.9 < df["fitness_q"].iloc[-1] < 1.0
    assert np.all(np.diff(df["fitness_q"]) <= 1e-6)  # holding: the quadriceps only fatigues
    m = json.loads((out / "metrics.json").read_text())
    assert m["time_to_failure_s"] is None and m["fitness_end"]["quadriceps"] == pytest.approx(
        df["fitness_q"].iloc[-1], abs=1e-5
    )
    assert "time_to_failure_s" in m["definitions"] and "fitness_end" in m["definitions"]


def test_chapter_scenario_output_has_no_fitness_columns(tmp_path):
    out = tmp_path / "ext"
    r = CliRunner().invoke(
        app, ["simulate", "--scenario", "extension-45", "--controller", "pid", "--duration-s", "1", "--out", str(out)]
    )
    assert r.exit_code == 0, r.output
    assert list(pd.read_csv(out / "trajectory.csv").columns) == list(TRAJECTORY_COLUMNS)


def test_fatigue_scenario_on_a_subject_without_fatigue_table_exits_2_and_writes_nothing(tmp_path):
    out = tmp_path / "o"
    r = CliRunner().invoke(
        app,
        [
            "simulate",
            "--scenario",
            "hold-45-fatigue",
            "--subject",
            "healthy-v0",
            "--controller",
            "pid",
            "--out",
            str(out),
        ],
    )
    assert r.exit_code == 2
    assert "no [fatigue] table" in r.output and "Traceback" not in r.output
    assert not out.exists()


def _short(name: str, duration: float):
    """A shipped long scenario cut to its first ``duration`` s (the same file otherwise)."""
    sc = load_scenario(name)
    return sc.model_copy(update={"duration": duration})


def test_compare_reports_the_fatigue_metrics_of_a_long_scenario(tmp_path):
    from fesknee.studies.compare import compare_controllers

    para = load_subject("paraplegic1")
    compare_controllers(_short("hold-45-fatigue", 20.0), para, ["pid"], tmp_path / "f")
    row = pd.read_csv(tmp_path / "f" / "metrics.csv").iloc[0]
    assert math.isnan(row["time_to_failure_s"])  # held for 20 s: never failed
    # 20 s of holding 45 deg fatigues the quadriceps (T_fat 15.6 s at 33 Hz), not the silent hamstrings
    assert para.fatigue.min_fitness < row["fitness_end_q"] < 0.97
    assert row["fitness_end_h"] == pytest.approx(1.0, abs=1e-3)
    assert row["trials"] >= 1 and row["trial_rmse_first_deg"] > 0
    compare_controllers("extension-45", "healthy", ["pid"], tmp_path / "c")  # the chapter's: no fatigue columns
    assert "time_to_failure_s" not in pd.read_csv(tmp_path / "c" / "metrics.csv").columns


def test_robustness_sweeps_a_long_scenario_with_its_fatigue_metrics_batched_as_alone():
    from fesknee.studies.robustness.runs import run_batch, run_one
    from fesknee.studies.robustness.spec import SweepSpec

    spec = SweepSpec(controller="pid", scenario="hold-45-fatigue", n=2, subject="paraplegic1", spread=0.2, seed=3)
    scenario, model = spec.validate()  # the shipped 180 s scenario is accepted
    assert scenario.duration == 180.0
    short = scenario.model_copy(update={"duration": 12.0})
    batch = run_batch(spec, [0, 1], short, model)
    alone = run_one(spec, 1, short, model)
    for row in batch:
        assert model.fatigue.min_fitness < row["fitness_end_q"] < 0.99
    assert batch[0]["fitness_end_q"] != batch[1]["fitness_end_q"]  # each plant its own fitness
    assert batch[1]["fitness_end_q"] == pytest.approx(alone["fitness_end_q"], abs=1e-9)
    assert batch[1]["time_to_failure_s"] == pytest.approx(alone["time_to_failure_s"], nan_ok=True)
    assert [math.isnan(r["time_to_failure_s"]) for r in batch] == [True, False]  # run 1 overshoots the band > 1 s
    assert batch[1]["rmse_deg"] == pytest.approx(alone["rmse_deg"], abs=1e-9)


@pytest.mark.slow
def test_fatigue_section_data_shows_what_the_issue_asks():
    """The report's data (about 1 min of CPU): the fatigue-aware MPC holds at least as long as every other
    controller on hold-45-fatigue with less charge than PID, and ILC halves trial 1's RMSE within 10 trials."""
    from fesknee.studies.fatigue import HOLD_CONTROLLERS, fatigue_section_data

    d = fatigue_section_data("paraplegic1")
    rows = {r["controller"]: r for r in d["hold"]["rows"]}
    assert list(rows) == list(HOLD_CONTROLLERS)
    assert rows["fatigue-mpc"]["held_s"] >= max(r["held_s"] for r in rows.values())
    assert rows["fatigue-mpc"]["charge_uC"] < rows["pid"]["charge_uC"]
    for sig in d["hold"]["signals"].values():
        n = len(sig["time_s"])
        assert n > 1000 and all(len(v) == n and np.isfinite(v).all() for v in sig.values())
    assert d["ilc"]["first_under_half"]["ilc, no fatigue"] <= 10
    curve = d["ilc"]["rmse_deg"]["ilc, no fatigue"]
    assert curve[9] < 0.5 * curve[0]
    assert all(r["verdict"] == "in" for r in d["calibration"]["rows"])
    assert {"healthy", "paraplegic1"} <= set(d["calibration"]["curves"]["continuous_33Hz"])
