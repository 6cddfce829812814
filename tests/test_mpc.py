"""Linear MPC (Section 4) on the full plant: the chapter's claims of Fig. 12-14, determinism, reset.

The plant is the full 6-state model with its 40 Hz pulse trains; the MPC is
designed on the healthy subject's reduced model.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fesknee.control.base import Observation
from fesknee.control.mpc import design
from fesknee.control.registry import make_controller
from fesknee.simulation.metrics import tracking_metrics
from fesknee.studies.scenarios import load_scenario
from fesknee.studies.simulate import simulate_closed_loop

TIMING_KEYS = ("solve_time_ms", "step_time_ms")


def run_scenario(name, model, plant=None, controller=None, **kw):
    sc = load_scenario(name)
    ctrl = controller or design(model)
    return simulate_closed_loop(
        plant or model,
        ctrl,
        lambda t: np.radians(sc.reference_deg(t)),
        sc.duration,
        theta0=float(np.radians(sc.theta0_deg)),
        torque=sc.torque,
        **kw,
    )


@pytest.fixture(scope="module")
def steps_run(healthy):
    return run_scenario("mpc-steps", healthy)


def test_alpha_always_in_unit_interval(steps_run):
    a = steps_run.info["alpha"]
    assert np.all((a >= 0.0) & (a <= 1.0))
    assert np.all(steps_run.result.alpha[:, 0] <= 1.0)
    assert np.all(steps_run.result.stim[:, 1, 0] == 0.0)  # quadriceps only
    assert np.all(steps_run.info["solver_ok"] == 1.0)  # every QP solved


def test_pulse_width_at_fixed_current(steps_run):
    q = steps_run.result.stim[:, 0, :]
    on = q[:, 0] > 0
    assert on.any()
    assert np.all(q[on, 0] == 60.0) and np.all(q[on, 2] == 40.0)
    assert np.all((q[on, 1] >= 100.0) & (q[on, 1] <= 500.0))


def test_angle_within_output_constraint_once_extension_started(steps_run):
    t, th = steps_run.result.time, steps_run.result.theta_deg
    after = t >= 2.0
    assert np.all((th[after] >= 0.0) & (th[after] <= 90.0))


def test_both_targets_reached_within_2_s(steps_run):
    m = tracking_metrics(steps_run)
    settle = m["settling_time_s"]
    assert len(settle) == 2
    assert all(s is not None and s <= 2.0 for s in settle), settle
    assert m["steady_state_error_deg"] < 0.5


def test_solve_time_recorded_every_step(steps_run):
    n = len(steps_run.result.time)
    for key in TIMING_KEYS:
        assert steps_run.info[key].shape == (n,)
        assert np.all(np.isfinite(steps_run.info[key])) and np.all(steps_run.info[key] >= 0)
    m = tracking_metrics(steps_run)
    assert set(m["solve_time_ms"]) == {"median", "p99", "max"}
    assert "saturated" in steps_run.info


def test_relinearised_when_the_reference_changes(steps_run):
    t = steps_run.result.time
    relin = t[steps_run.info["relinearized"] == 1.0]
    assert np.allclose(relin, [0.0, 2.0, 6.0])


@pytest.mark.parametrize("case", range(4))
def test_robust_to_plant_mismatch(healthy, case):
    """Fig. 14: plant m, com, I, F_v 20-25 % off the model: converges, steady-state error < 1 deg."""
    factors = load_scenario("robustness").mismatch[case].factors
    run = run_scenario("robustness", healthy, plant=healthy.with_scaled(factors))
    m = tracking_metrics(run)
    assert all(s is not None for s in m["settling_time_s"]), m["settling_time_s"]
    assert m["steady_state_error_deg"] < 1.0
    assert np.all((run.info["alpha"] >= 0) & (run.info["alpha"] <= 1))


def _short(healthy, controller):
    return simulate_closed_loop(healthy, controller, lambda t: np.radians(90.0 if t < 0.3 else 50.0), 1.5)


def _same(a, b):
    assert np.array_equal(a.result.stim, b.result.stim)
    assert np.array_equal(a.result.states, b.result.states)
    for k in a.info:
        if k not in TIMING_KEYS:
            assert np.array_equal(a.info[k], b.info[k]), k


def test_deterministic_and_reset(healthy):
    """Same inputs, same outputs -- with a fresh design and with the same design reused (cache, solver)."""
    c = design(healthy)
    first = _short(healthy, c)
    _same(first, _short(healthy, c))  # reused: reset clears everything
    _same(first, _short(healthy, design(healthy)))  # fresh design


def test_command_is_a_pure_function_of_state_and_observation(healthy):
    c = design(healthy)
    obs = [Observation(t=0.01 * k, theta=np.radians(88.0 - 0.3 * k), theta_ref=np.radians(50.0)) for k in range(30)]
    state = c.reset(obs[0])
    states = []
    for o in obs:
        states.append(state)
        _, state, _ = c.step(state, o)
    k = 17
    cmd_a, st_a, info_a = c.step(states[k], obs[k])
    # a different history through the same solver objects (other reference, other angles) ...
    s2 = c.reset(obs[0])
    for o in obs[:12]:
        _, s2, _ = c.step(s2, Observation(o.t, o.theta + 0.1, np.radians(60.0)))
    # ... and the same (state, obs) again
    cmd_b, st_b, info_b = c.step(states[k], obs[k])
    assert cmd_a == cmd_b and st_a == st_b
    assert all(info_a[key] == info_b[key] for key in info_a if key not in TIMING_KEYS)


def test_reset_gives_the_initial_state(healthy):
    c = design(healthy)
    o = Observation(t=0.0, theta=np.radians(90.0), theta_ref=np.radians(90.0))
    s0 = c.reset(o)
    s = s0
    for k in range(20):
        _, s, _ = c.step(s, Observation(0.01 * k, np.radians(85.0), np.radians(45.0)))
    assert s != s0
    assert c.reset(o) == s0
    assert s0.warm_x is None and s0.warm_y is None


def test_noisy_angle_every_qp_solved(healthy):
    run = simulate_closed_loop(
        healthy, design(healthy), lambda t: np.radians(90.0 if t < 0.3 else 50.0), 1.5, noise_deg=0.5, seed=3
    )
    assert np.all(run.info["solver_ok"] == 1.0)  # OSQP: solved (or solved inaccurate)
    assert np.all((run.info["alpha"] >= 0) & (run.info["alpha"] <= 1))


def test_no_reference_stimulates_nothing(healthy):
    c = design(healthy)
    o = Observation(t=0.0, theta=np.radians(80.0), theta_ref=float("nan"))
    (q, h), _, info = c.step(c.reset(o), o)
    assert not q.on and not h.on and info["alpha"] == 0.0


@pytest.mark.parametrize(
    "bad",
    [
        dict(horizon=5, control_horizon=10),
        dict(control_horizon=0),
        dict(period=0.0),
        dict(r=0.0),
        dict(q_theta=-1.0),
        dict(theta_min_deg=90.0),
    ],
)
def test_bad_options_raise(healthy, bad):
    with pytest.raises(ValueError):
        design(healthy, **bad)


def test_registry_builds_mpc_and_rejects_unknown_options(healthy):
    assert make_controller("mpc", healthy).name == "mpc"
    with pytest.raises(ValueError, match="no option"):
        make_controller("mpc", healthy, horizn=20)


@pytest.fixture(scope="module")
def shared_mpc(healthy):
    return design(healthy)


@settings(max_examples=6)
@given(first=st.floats(40.0, 90.0), second=st.floats(40.0, 90.0), switch=st.floats(0.1, 0.6))
def test_alpha_in_unit_interval_for_random_references(healthy, shared_mpc, first, second, switch):
    """Property: whatever the references in [40, 90] deg, alpha stays in [0, 1]."""
    run = simulate_closed_loop(healthy, shared_mpc, lambda t: np.radians(first if t < switch else second), 1.0)
    a = run.info["alpha"]
    assert np.all((a >= 0.0) & (a <= 1.0))
    assert np.all(run.result.alpha[:, 0] <= 1.0)


@pytest.mark.slow
@settings(max_examples=200)
@given(refs=st.lists(st.floats(40.0, 90.0), min_size=1, max_size=4), noise=st.sampled_from([0.0, 0.1, 0.5]))
def test_alpha_in_unit_interval_for_random_references_long(healthy, shared_mpc, refs, noise):
    run = simulate_closed_loop(
        healthy,
        shared_mpc,
        lambda t: np.radians(refs[min(int(t / 0.7), len(refs) - 1)]),
        0.7 * len(refs),
        noise_deg=noise,
    )
    a = run.info["alpha"]
    assert np.all((a >= 0.0) & (a <= 1.0))
