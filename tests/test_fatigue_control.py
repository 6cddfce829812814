"""The fatigue-aware MPC: design checks, its fitness estimate, its frequency choice, and the hold it defers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fesknee.control import fatigue_mpc
from fesknee.control.registry import make_controller
from fesknee.model.params import load_subject
from fesknee.studies.closed_loop import run_closed_loop
from fesknee.studies.scenarios import load_scenario

PARA = load_subject("paraplegic1")


def test_design_needs_a_fatigue_table_and_valid_options():
    with pytest.raises(ValueError, match="needs a model with a \\[fatigue\\] table"):
        make_controller("fatigue-mpc", load_subject("healthy-v0"))
    with pytest.raises(ValueError, match="frequencies"):
        fatigue_mpc.design(PARA, frequencies=(0.0, 40.0))
    with pytest.raises(ValueError, match="actuation"):
        fatigue_mpc.design(PARA, mpc={"actuation": None})
    with pytest.raises(TypeError):
        fatigue_mpc.design(PARA, mpc={"horizn": 20})
    with pytest.raises(ValueError, match="headroom"):
        fatigue_mpc.design(PARA, headroom=1.5)
    c = fatigue_mpc.design(PARA)
    assert c.current == PARA.quadriceps.max_current and c.config.frequencies[0] == 20.0


def test_frequency_choice_low_while_rested_higher_when_the_force_runs_out():
    c = fatigue_mpc.design(PARA)
    th = math.radians(45.0)
    assert c.choose_frequency(th, 1.0, 0.0, 40.0) == 20.0  # lower frequency fatigues less per unit force
    assert c.steady_cost(c.holding_alpha(th, 1.0, 0.0, 20.0), 20.0, 1.0) < c.steady_cost(
        c.holding_alpha(th, 1.0, 0.0, 40.0), 40.0, 1.0
    )
    low = 0.19  # 45 deg needs more than 85 % of the reachable recruitment at 20 Hz here, not at 50 Hz
    assert c.holding_alpha(th, low, 0.0, 20.0) > c.config.headroom * c.alpha_max()
    assert c.choose_frequency(th, low, 0.0, 20.0) > 20.0
    assert c.choose_frequency(th, 0.05, 0.0, 20.0) == 50.0  # nothing holds: the most force
    # hysteresis: a frequency in use is kept unless another is better by the margin
    a30, a25 = (c.steady_cost(c.holding_alpha(th, 0.6, 0.0, f), f, 0.6) for f in (30.0, 25.0))
    assert a25 < a30
    assert c.choose_frequency(th, 0.6, 0.0, 25.0) == 20.0


@pytest.fixture(scope="module")
def holds():
    sc = load_scenario("hold-45-fatigue")
    return {n: run_closed_loop(sc, PARA, controller=n, duration=60.0) for n in ("fatigue-mpc", "pid")}


def test_fitness_estimate_follows_the_plant_from_the_angle_alone(holds):
    out = holds["fatigue-mpc"]
    est = out.run.info["fitness_estimate"]
    true = out.result.fitness[:, 0]
    t = out.result.time
    late = t > 20.0
    assert np.max(np.abs(est[late] - true[late])) < 0.03
    assert true[-1] < 0.85  # it did fatigue


def test_estimate_corrects_a_wrong_model():
    """The model fatigues half as fast as the plant: the disturbance state pulls the estimate back; without
    the correction (fitness_gain 0) the estimate drifts away on the model's prediction."""
    from fesknee.simulation.simulate import simulate_closed_loop

    slow = PARA.replace(**{"fatigue.fatigue_time": 2 * PARA.fatigue.fatigue_time})
    plant = PARA.with_fatigue(True)
    err = {}
    for gain in (0.5, 0.0):
        c = make_controller("fatigue-mpc", slow, fitness_gain=gain)
        run = simulate_closed_loop(plant, c, lambda t: math.radians(45.0), 40.0)
        err[gain] = abs(run.info["fitness_estimate"][-1] - run.result.fitness[-1, 0])
    assert err[0.5] < 0.02 and err[0.0] > 2 * err[0.5]


def test_defers_fatigue_with_less_charge_than_pid(holds):
    f, p = holds["fatigue-mpc"].metrics, holds["pid"].metrics
    assert f["time_to_failure_s"] is None and p["time_to_failure_s"] is None
    assert f["fitness_end"]["quadriceps"] > p["fitness_end"]["quadriceps"] + 0.05
    assert f["charge_uC"] < 0.6 * p["charge_uC"]
    stim = holds["fatigue-mpc"].result.stim
    assert set(np.unique(stim[stim[:, 0, 0] > 0, 0, 2])) == {20.0}
    assert f["steady_state_error_deg"] < 0.5
