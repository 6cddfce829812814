"""Closed-loop simulator, protocol, envelope counting, metrics and the PID claims (HOSM: test_hosm.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fesknee.control.base import Controller, Observation
from fesknee.control.registry import controller_names, make_controller
from fesknee.model.params import load_subject
from fesknee.model.stimulation import OFF, Stim
from fesknee.simulation.metrics import tracking_metrics
from fesknee.simulation.simulate import simulate_closed_loop
from fesknee.studies.closed_loop import run_closed_loop
from fesknee.studies.scenarios import load_scenario

HEALTHY = load_subject("healthy")


def _run(name, scenario, plant=HEALTHY, model=None, **kw):
    return run_closed_loop(load_scenario(scenario), plant, controller=name, model=model, **kw)


def test_every_controller_follows_the_protocol():
    for name in controller_names():
        ctrl = make_controller(name, HEALTHY)
        assert isinstance(ctrl, Controller)
        obs = Observation(0.0, np.pi / 2, np.pi / 4)
        cmd, state, info = ctrl.step(ctrl.reset(obs), obs)
        assert len(cmd) == 2 and all(isinstance(c, Stim) for c in cmd)
        assert isinstance(info, dict)


def test_unknown_controller_and_option_raise():
    with pytest.raises(ValueError, match="unknown controller"):
        make_controller("bang-bang", HEALTHY)
    with pytest.raises(ValueError, match="no option"):
        make_controller("pid", HEALTHY, gain=3.0)


class _Constant:
    """A controller returning a fixed command, to test the loop and the envelope."""

    name = "constant"

    def __init__(self, cmd):
        self.cmd = cmd

    def reset(self, obs):
        return 0

    def step(self, state, obs):
        return self.cmd, state + 1, {"saturated": 0.0}


def test_envelope_clamps_are_applied_and_counted():
    run = simulate_closed_loop(
        HEALTHY, _Constant((Stim(500.0, 300.0, 40.0), Stim(50.0, 300.0, 40.0))), lambda t: 1.0, duration=0.2
    )
    assert run.result.stim[:, 0, 0].max() <= 100.0
    assert np.all(run.result.stim[:, 1, 0] == 0)  # co-contraction refused
    clamps = run.envelope_clamps
    assert clamps["quadriceps:current_limit"] == 21 and clamps["hamstrings:co_contraction"] == 21


def test_zero_order_hold_and_sampling():
    run = simulate_closed_loop(HEALTHY, _Constant((OFF, OFF)), lambda t: 1.0, duration=0.5, period=0.01)
    assert np.allclose(np.diff(run.result.time), 0.01)
    assert len(run.result.time) == 51


def test_measurement_noise_is_seeded():
    ctrl = make_controller("pid", HEALTHY)
    a = simulate_closed_loop(HEALTHY, ctrl, lambda t: 1.0, 1.0, noise_deg=0.5, seed=3)
    b = simulate_closed_loop(HEALTHY, ctrl, lambda t: 1.0, 1.0, noise_deg=0.5, seed=3)
    c = simulate_closed_loop(HEALTHY, ctrl, lambda t: 1.0, 1.0, noise_deg=0.5, seed=4)
    assert np.array_equal(a.result.states, b.result.states)
    assert not np.array_equal(a.result.states, c.result.states)


@pytest.mark.parametrize("name", ["pid", "hosm"])
def test_determinism_and_reset(name):
    ctrl = make_controller(name, HEALTHY)
    ref = lambda t: np.radians(45.0 if t > 0.2 else 90.0)  # noqa: E731
    a = simulate_closed_loop(HEALTHY, ctrl, ref, 1.5)
    b = simulate_closed_loop(HEALTHY, ctrl, ref, 1.5)
    assert np.array_equal(a.result.states, b.result.states)
    assert np.array_equal(a.result.stim, b.result.stim)
    # stepping by hand from reset reproduces the same first commands
    obs = Observation(0.0, np.pi / 2, np.radians(45))
    s0 = ctrl.reset(obs)
    assert ctrl.step(s0, obs)[0] == ctrl.step(ctrl.reset(obs), obs)[0]


def test_pid_settles_extension_45():
    out = _run("pid", "extension-45")
    assert out.metrics["settling_time_s"][0] is not None and out.metrics["settling_time_s"][0] < 3.0
    assert out.metrics["steady_state_error_deg"] < 1.0


def test_pid_rejects_the_perturbation():
    out = _run("pid", "perturbation")
    r = out.result
    tail = r.time > 7.0
    assert np.max(np.abs(r.theta_deg[tail] - 45.0)) < 2.0
    assert out.metrics["perturbation_input_deviation"] > 0.0


@settings(max_examples=6, deadline=None)
@given(st.floats(40.0, 120.0), st.sampled_from(["pid", "hosm"]))
def test_delivered_stimulation_stays_inside_the_envelope_for_random_references(ref_deg, name):
    run = simulate_closed_loop(HEALTHY, make_controller(name, HEALTHY), lambda t: np.radians(ref_deg), 0.8)
    stim = run.result.stim
    assert np.all(np.isfinite(stim))
    assert np.all(stim[:, :, 0] <= 100.0) and np.all(stim[:, :, 0] >= 0)
    on = stim[:, :, 0] > 0
    assert np.all((stim[:, :, 1][on] >= 20) & (stim[:, :, 1][on] <= 500))
    assert not np.any(on[:, 0] & on[:, 1])
    assert np.all((run.result.alpha >= 0) & (run.result.alpha <= 1))


def test_metrics_settling_and_overshoot_on_a_synthetic_run():
    class Fake:
        pass

    from fesknee.simulation.result import SimulationResult

    t = np.arange(0, 4.01, 0.01)
    ref = np.where(t >= 1.0, np.radians(45.0), np.radians(90.0))
    theta = np.where(t < 1.0, np.radians(90.0), np.radians(45.0) + np.radians(-5.0) * np.exp(-(t - 1.0)))
    states = np.zeros((len(t), 6))
    states[:, 4] = theta
    res = SimulationResult(t, states, np.zeros((len(t), 2, 3)), np.zeros((len(t), 2)), ref, np.zeros(len(t)))
    run = Fake()
    run.result, run.info, run.envelope_clamps = res, {}, {}
    m = tracking_metrics(run)
    # 5 deg below 45 decaying with tau 1 s enters the 2 deg band at ln(2.5) s
    assert m["settling_time_s"][0] == pytest.approx(np.log(2.5), abs=0.011)
    assert m["overshoot_deg"] == pytest.approx(5.0, abs=1e-6)
    json.dumps(m)
