"""Iterative learning control: the update law, trials, clipping, and convergence on repeated-extension."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fesknee.control import ilc
from fesknee.control.base import Observation
from fesknee.control.registry import make_controller
from fesknee.model.params import load_subject
from fesknee.simulation import metrics
from fesknee.studies.closed_loop import run_closed_loop
from fesknee.studies.scenarios import load_scenario

PARA = load_subject("paraplegic1")


def test_the_update_is_gamma_times_the_led_error_through_a_unit_gain_q_filter():
    c = ilc.design(PARA, gain=0.5, lead_s=0.1, q_cutoff_hz=2.0)
    n = 600
    zero = np.zeros(n)
    np.testing.assert_array_equal(c.learn(zero, np.zeros(n), 0.01), zero)  # no error, nothing learned
    u = c.learn(zero, np.full(n, 0.2), 0.01)  # a constant error: Q has unit gain at DC
    np.testing.assert_allclose(u[: n - 10], 0.1, atol=1e-9)
    assert np.all(u[n - 10 :] == 0.0)  # the last lead samples have no led error: kept
    e = np.zeros(n)
    e[300] = 1.0  # an error at sample 300 moves the feedforward 10 samples earlier (the 0.1 s lead)
    assert int(np.argmax(c.learn(zero, e, 0.01))) == 290
    half = np.full(n, np.nan)
    half[:200] = 0.2  # a trial that stopped after 2 s: the samples it did not reach keep u_k
    u = c.learn(np.full(n, 0.3), half, 0.01)
    assert np.all(u[200:] == 0.3) and u[100] > 0.3


@settings(max_examples=50, deadline=None)
@given(gain=st.floats(0.0, 1e3), err=st.floats(-3.0, 3.0), u0=st.floats(-1.0, 1.0))
def test_the_learned_feedforward_stays_within_what_a_request_can_ask(gain, err, u0):
    c = ilc.design(PARA, gain=gain)
    u = c.learn(np.full(600, u0), np.full(600, err), 0.01)
    assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= 1.0)


def test_trials_start_with_the_extension_moves_and_match_the_metric():
    sc = load_scenario("repeated-extension")
    c = ilc.design(PARA)
    obs = [
        Observation(k * 0.01, math.radians(90.0), math.radians(float(sc.reference_deg(k * 0.01)))) for k in range(1300)
    ]
    state = c.reset(obs[0])
    starts = []
    for o in obs:
        _, new, info = c.step(state, o)
        if new.trial != state.trial:
            starts.append(round(o.t, 2))
        state = new
        assert set(info) <= {"u", "alpha", "saturated", "solver_ok", "solve_time_ms", "feedforward"}
    t = np.round(np.arange(1300) * 0.01, 10)
    expected = [round(t[i], 2) for i in metrics.trial_starts(t, np.full(1300, 90.0), sc.reference_deg(t))]
    assert starts == expected == [0.01, 6.01, 12.01]
    assert ilc.MIN_TRIAL_S == metrics.MIN_TRIAL_S


def test_options_are_validated():
    with pytest.raises(ValueError, match="no option"):
        make_controller("ilc", PARA, learning_rate=1.0)
    with pytest.raises(ValueError, match="gain must be >= 0"):
        ilc.design(PARA, gain=-1.0)
    with pytest.raises(ValueError, match="q_order"):
        ilc.design(PARA, q_order=0)


@pytest.fixture(scope="module")
def learning():
    """RMSE per trial on repeated-extension (paraplegic1), ILC and PID, fatigue off and on: the first 12 trials."""
    sc = load_scenario("repeated-extension")
    out = {}
    for fatigue in (False, True):
        s = sc.model_copy(update={"fatigue": fatigue})
        for name in ("ilc", "pid"):
            out[name, fatigue] = run_closed_loop(s, PARA, controller=name, duration=72.0).metrics["trial_rmse_deg"]
    return out


def test_ilc_halves_the_error_within_ten_trials_without_fatigue(learning):
    e = learning["ilc", False]
    assert len(e) == 12
    assert min(e[1:10]) < 0.5 * e[0]  # issue 13: under half of trial 1's within 10 trials
    assert e[9] < 0.1 * e[0]
    pid = learning["pid", False]
    assert min(pid[1:10]) > 0.9 * pid[0]  # feedback alone does not learn


def test_ilc_under_fatigue_still_beats_feedback_and_the_pid_degrades(learning):
    e, pid = learning["ilc", True], learning["pid", True]
    assert min(e[1:10]) < 0.5 * e[0]
    assert max(e[5:]) < 0.3 * min(pid[5:])
    assert pid[-1] > pid[0]  # the falling force shows in the feedback's error
