"""The steady-state error judges the part of a step after it settled, and says when it cannot judge.

A step's steady-state error is the mean |error| from its settling time, or over its last 0.5 s,
whichever starts later; a step that settled less than 0.25 s before its end is *not judged* (with its
reason) instead of scored on its transient; a step that never settled is scored on its last 0.5 s (its
offset). A robustness sweep counts such steps and its
success rule ignores them, failing a run only when none of its steps could be judged.
"""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from fesknee.simulation.metrics import (
    STEADY_STATE_MIN_S,
    STEADY_STATE_WINDOW_S,
    steady_state_error,
    tracking_metrics,
)
from fesknee.simulation.result import SimulationResult
from fesknee.studies.robustness.spec import FAILURE_CAUSES, classify

DT = 0.01


def _run(ref_deg: np.ndarray, theta_deg: np.ndarray):
    t = np.arange(len(ref_deg)) * DT
    states = np.zeros((len(t), 6))
    states[:, 4] = np.radians(theta_deg)
    res = SimulationResult(
        t, states, np.zeros((len(t), 2, 3)), np.zeros((len(t), 2)), np.radians(ref_deg), np.zeros(len(t))
    )
    return SimpleNamespace(result=res, info={}, envelope_clamps={})


def _exponential_steps(durations_s, tau_s=0.2, offset_deg=0.0):
    """A reference stepping between 90 and 50 deg at each of ``durations_s``, followed by an exponential
    approach of time constant ``tau_s`` that ends ``offset_deg`` away from it."""
    ref, theta, last = [], [], 90.0
    for k, d in enumerate(durations_s):
        n = round(d / DT)
        target = 50.0 if k % 2 == 0 else 90.0
        ts = np.arange(n) * DT
        ref.append(np.full(n, target))
        theta.append(target + offset_deg + (last - target - offset_deg) * np.exp(-ts / tau_s))
        last = theta[-1][-1]
    return np.concatenate([np.full(50, 90.0), *ref]), np.concatenate([np.full(50, 90.0), *theta])


def test_a_short_step_is_judged_after_it_settled_not_on_its_transient():
    # 40 deg decaying with tau 0.2 s enters the 2 deg band at 0.2 ln 20 = 0.6 s; a 1 s step leaves 0.4 s
    ref, theta = _exponential_steps([1.0])
    m = tracking_metrics(_run(ref, theta))
    (step,) = m["steps"]
    assert step["settling_time_s"] == pytest.approx(0.2 * math.log(20), abs=DT)
    judged = np.abs(theta[50:] - ref[50:])[np.arange(100) * DT >= step["settling_time_s"] - 1e-9]
    assert step["steady_state_error_deg"] == pytest.approx(np.mean(judged), rel=1e-12)
    assert step["steady_state_error_deg"] < 2.0 and step["steady_state_not_judged"] is None
    # the old rule, the mean over the last 0.5 s, counted the transient from 0.5 s
    assert np.mean(np.abs(theta[-50:] - ref[-50:])) > 1.3 * step["steady_state_error_deg"]
    assert m["steady_state_not_judged"] == []


def test_a_long_step_is_judged_over_its_last_half_second():
    ref, theta = _exponential_steps([3.0], offset_deg=0.7)
    (step,) = tracking_metrics(_run(ref, theta))["steps"]
    assert step["steady_state_error_deg"] == pytest.approx(np.mean(np.abs(theta[-50:] - ref[-50:])), rel=1e-12)
    assert step["steady_state_error_deg"] == pytest.approx(0.7, abs=1e-3)


def test_a_step_that_settles_too_late_is_not_judged_and_says_why():
    ref, theta = _exponential_steps([2.0, 0.8])  # the second settles at 0.6 s of 0.8 s: 0.2 s left
    m = tracking_metrics(_run(ref, theta))
    first, second = m["steps"]
    assert first["steady_state_error_deg"] is not None
    assert second["steady_state_error_deg"] is None
    assert "before the step ended" in second["steady_state_not_judged"]
    assert m["steady_state_not_judged"] == [{"time_s": second["time_s"], "reason": second["steady_state_not_judged"]}]
    assert m["steady_state_error_deg"] == first["steady_state_error_deg"]  # the judged steps only
    json.dumps(m)


def test_a_step_that_never_settles_is_judged_on_its_offset_and_fails_as_not_settled():
    ref, theta = _exponential_steps([1.0], offset_deg=5.0)
    m = tracking_metrics(_run(ref, theta))
    assert m["settling_time_s"] == [None] and m["steady_state_not_judged"] == []
    assert m["steady_state_error_deg"] == pytest.approx(np.mean(np.abs(theta[-50:] - ref[-50:])), rel=1e-12)
    assert m["steady_state_error_deg"] > 5.0  # the offset, and what is left of the transient
    assert classify(m) == "not_settled"


@given(st.floats(0.0, 3.0), st.floats(0.3, 5.0), st.floats(0.0, 3.0), st.sampled_from([0.1, 0.5, 2.0, 10.0, 1e-6]))
def test_the_window_starts_at_settling_or_half_a_second_before_the_end(settle_frac, end, err_after, err_before):
    ts = np.arange(round(end / DT)) * DT
    end_s = len(ts) * DT
    settle = round(min(settle_frac, end_s) / DT) * DT
    err = np.where(ts < settle - 1e-9, err_before, err_after)
    sse, why = steady_state_error(ts, err, settle, end_s)
    if end_s - settle < STEADY_STATE_MIN_S - 1e-9:
        assert sse is None and why
        return
    assert why is None and sse is not None and math.isfinite(sse)
    start = max(settle, end_s - STEADY_STATE_WINDOW_S)
    assert sse == pytest.approx(np.mean(err[ts >= start - 1e-9]), rel=1e-12)
    assert sse == pytest.approx(err_after, rel=1e-9)  # never a sample of the transient


def test_the_sweep_rule_ignores_a_step_not_judged_and_fails_a_run_with_none_judged():
    judged = {"settling_time_s": [0.5, 0.7], "steady_state_error_deg": 0.3}
    assert classify(judged) == ""
    assert classify({**judged, "steady_state_error_deg": 1.2}) == "steady_state_error"
    assert classify({"settling_time_s": [0.9], "steady_state_error_deg": None}) == "not_judged"
    assert "not_judged" in FAILURE_CAUSES
