"""Linear MPC (Section 4) on the full plant: Fig. 12-14, the raw QP, recovery after a reset, period, determinism.

The plant is the full 6-state model with its 40 Hz pulse trains; the MPC is
designed on the healthy subject's reduced model.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fesknee.control.base import Observation
from fesknee.control.mpc import MPCState, design
from fesknee.control.registry import make_controller
from fesknee.model.stimulation import pulse_width_for
from fesknee.simulation.metrics import tracking_metrics
from fesknee.simulation.simulate import simulate_closed_loop
from fesknee.studies.scenarios import load_scenario

TIMING_KEYS = ("solve_time_ms", "step_time_ms")
TOL = 1e-7  # bound violation accepted from a QP solver (DAQP's primal tolerance is 1e-6 on scaled rows)


def run_scenario(name, model, plant=None, controller=None, **kw):
    sc = load_scenario(name)
    ctrl = controller or design(model)
    kw.setdefault("safety", "envelope")  # the chapter's MPC study, unsupervised (its slew limit ramps the current)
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


def test_every_qp_solved_and_its_raw_first_move_within_the_input_bounds(steps_run):
    """The QP's own first move (``u``, before any clipping) respects 0 <= alpha <= 1, every solve optimal."""
    assert np.all(steps_run.info["solver_ok"] == 1.0)
    u = steps_run.info["u"]
    assert np.all(np.isfinite(u))
    assert np.all((u >= -TOL) & (u <= 1.0 + TOL)), (u.min(), u.max())
    assert np.all(steps_run.result.stim[:, 1, 0] == 0.0)  # quadriceps only
    # the applied recruitment is the QP's move (nothing hidden by a clip), up to the off threshold
    a = steps_run.info["alpha"]
    on = a > 0
    assert np.allclose(a[on], u[on], atol=TOL)


def test_pulse_width_at_fixed_current(steps_run, healthy):
    q = steps_run.result.stim[:, 0, :]
    on = q[:, 0] > 0
    assert on.any()
    # the subject's full-recruitment current at the device's 500 us (85 mA on the calibrated quadriceps)
    assert np.all(q[on, 0] == 85.0) and np.all(q[on, 2] == 40.0)
    assert pulse_width_for(1.0, 85.0, healthy.quadriceps) <= 500.0 < pulse_width_for(1.0, 84.0, healthy.quadriceps)
    pw_threshold = pulse_width_for(0.0, 85.0, healthy.quadriceps)  # the recruitment threshold at 85 mA
    assert np.all((q[on, 1] >= pw_threshold) & (q[on, 1] <= 500.0))


def test_angle_within_output_constraint_once_extension_started(steps_run):
    t, th = steps_run.result.time, steps_run.result.theta_deg
    after = t >= 2.0
    assert np.all((th[after] >= 0.0) & (th[after] <= 90.0))


def test_tracking_of_mpc_steps_as_before_the_condensed_qp():
    """Fig. 12. The OSQP sparse-QP MPC gave RMSE 5.593 deg and settling 0.69 s, 0.50 s here (same weights),
    on fesknee 0.1's muscle (``healthy-v0``; the calibrated muscle gives 0.77 s, 0.51 s: docs/model.md 11)."""
    from fesknee.model.params import load_subject

    m = tracking_metrics(run_scenario("mpc-steps", load_subject("healthy-v0")))
    assert len(m["settling_time_s"]) == 2
    assert all(s is not None and s <= 2.0 for s in m["settling_time_s"]), m["settling_time_s"]
    assert m["settling_time_s"] == pytest.approx([0.69, 0.50], abs=0.03)
    assert m["rmse_deg"] == pytest.approx(5.59, abs=0.1)
    assert m["steady_state_error_deg"] < 0.5


def test_solve_time_recorded_every_step(steps_run):
    n = len(steps_run.result.time)
    for key in TIMING_KEYS:
        assert steps_run.info[key].shape == (n,)
        assert np.all(np.isfinite(steps_run.info[key])) and np.all(steps_run.info[key] >= 0)
    assert np.all(steps_run.info["solve_time_ms"] <= steps_run.info["step_time_ms"])
    assert np.all(steps_run.info["qp_iterations"] >= 1)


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
    assert np.all(run.info["solver_ok"] == 1.0)


class _Resetting:
    """Resets the wrapped controller at the given instants, as a supervisor or an operator would."""

    def __init__(self, inner, times):
        self.inner, self.times, self.name = inner, list(times), inner.name

    def reset(self, obs):
        return self.inner.reset(obs)

    def step(self, state, obs):
        if any(abs(obs.t - t) < 1e-9 for t in self.times):
            state = self.inner.reset(obs)
        return self.inner.step(state, obs)


@pytest.mark.parametrize("seed", [0, 1])
def test_recovers_from_a_reset_in_mid_motion(healthy, seed):
    """Reset at random instants of ``mpc-steps`` (also while the knee moves): every QP solved, tracking resumes.

    The OSQP sparse-QP MPC failed its QPs after such a reset (the supervisor then latched stimulation off).
    """
    rng = np.random.default_rng(seed)
    times = sorted(np.round(rng.uniform(2.0, 8.5, 4), 2).tolist() + [2.05, 6.08])  # two right after a step
    sc = load_scenario("mpc-steps")
    run = simulate_closed_loop(
        healthy, _Resetting(design(healthy), times), lambda t: np.radians(sc.reference_deg(t)), sc.duration
    )
    assert np.all(run.info["solver_ok"] == 1.0), run.result.time[run.info["solver_ok"] != 1.0]
    t, err = run.result.time, np.abs(run.result.theta_deg - np.degrees(run.result.theta_ref))
    # after the last reset, tracking is back within the 2 deg band within 1.5 s and stays there
    last = max(times)
    back = (t >= last + 1.5) & (t < sc.duration)
    assert np.all(err[back] < 2.0), err[back].max()
    # before every step and the end, whatever reset happened, the knee is back at its reference
    for t_end in (5.99, 10.0):
        assert err[np.argmin(np.abs(t - t_end))] < 2.0
    assert np.all(run.info["alpha"] <= 1.0)


def test_the_observation_period_sets_the_discretisation(healthy):
    c = design(healthy)
    s = MPCState((0.0, math.radians(80.0), 0.0, 0.0), 0.0, None, c.operating_angle(math.radians(45.0)))
    fast = c.step(s, Observation(0.0, math.radians(80.0), math.radians(45.0), 0.0, 0.01))
    slow = c.step(s, Observation(0.0, math.radians(80.0), math.radians(45.0), 0.0, 0.02))
    assert c.linearization(math.radians(45.0), 0.02).lin.period == 0.02
    assert abs(fast[2]["u"] - slow[2]["u"]) > 1e-3  # a longer period is another model, another plan
    run = simulate_closed_loop(healthy, c, lambda t: math.radians(90.0 if t < 0.5 else 50.0), 3.0, period=0.02)
    m = tracking_metrics(run)
    assert m["settling_time_s"][0] is not None and m["steady_state_error_deg"] < 0.5


def test_osqp_option_gives_the_same_commands(healthy):
    """The same condensed QP solved by an independent (first-order) solver: the same recruitment."""
    ref = lambda t: np.radians(90.0 if t < 0.3 else 50.0)  # noqa: E731
    a = simulate_closed_loop(healthy, design(healthy), ref, 1.5)
    b = simulate_closed_loop(healthy, design(healthy, qp_solver="osqp"), ref, 1.5)
    assert np.all(b.info["solver_ok"] == 1.0)
    assert np.max(np.abs(a.info["alpha"] - b.info["alpha"])) < 1e-4
    assert np.max(np.abs(a.result.theta_deg - b.result.theta_deg)) < 0.01


def _short(healthy, controller):
    return simulate_closed_loop(healthy, controller, lambda t: np.radians(90.0 if t < 0.3 else 50.0), 1.5)


def _same(a, b):
    assert np.array_equal(a.result.stim, b.result.stim)
    assert np.array_equal(a.result.states, b.result.states)
    for k in a.info:
        if k not in TIMING_KEYS:
            assert np.array_equal(a.info[k], b.info[k]), k


@pytest.mark.parametrize("solver", ["daqp", "osqp"])
def test_deterministic_and_reset(healthy, solver):
    """Same inputs, same outputs -- with a fresh design and with the same design reused (cache, solver)."""
    c = design(healthy, qp_solver=solver)
    first = _short(healthy, c)
    _same(first, _short(healthy, c))  # reused: reset clears everything
    _same(first, _short(healthy, design(healthy, qp_solver=solver)))  # fresh design
    c.cache.clear()
    _same(first, _short(healthy, c))  # the cache is pure: dropping it changes nothing


@pytest.mark.parametrize("solver", ["daqp", "osqp"])
def test_command_is_a_pure_function_of_state_and_observation(healthy, solver):
    c = design(healthy, qp_solver=solver)
    obs = [Observation(t=0.01 * k, theta=np.radians(88.0 - 0.3 * k), theta_ref=np.radians(50.0)) for k in range(30)]
    state = c.reset(obs[0])
    states = []
    for o in obs:
        states.append(state)
        _, state, _ = c.step(state, o)
    k = 17
    cmd_a, st_a, info_a = c.step(states[k], obs[k])
    # a different history through the same solver workspaces (other reference, other angles) ...
    s2 = c.reset(obs[0])
    for o in obs[:12]:
        _, s2, _ = c.step(s2, Observation(o.t, o.theta + 0.1, np.radians(60.0)))
        _, _, _ = c.step(s2, Observation(o.t, o.theta - 0.2, np.radians(50.0)))
    # ... and the same (state, obs) again
    cmd_b, st_b, info_b = c.step(states[k], obs[k])
    assert cmd_a == cmd_b
    assert st_a.estimate == st_b.estimate and st_a.alpha_prev == st_b.alpha_prev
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
    assert s0.warm is None and s0.theta_ref is None


def test_noisy_angle_every_qp_solved(healthy):
    run = simulate_closed_loop(
        healthy, design(healthy), lambda t: np.radians(90.0 if t < 0.3 else 50.0), 1.5, noise_deg=0.5, seed=3
    )
    assert np.all(run.info["solver_ok"] == 1.0)
    u = run.info["u"]
    assert np.all((u >= -TOL) & (u <= 1.0 + TOL))


def test_no_reference_stimulates_nothing_and_keeps_estimating(healthy):
    c = design(healthy)
    o = Observation(t=0.0, theta=np.radians(80.0), theta_ref=float("nan"))
    s = c.reset(o)
    (q, h), s1, info = c.step(s, o)
    assert not q.on and not h.on and info["alpha"] == 0.0 and info["solver_ok"] == 1.0
    assert s1.estimate != s.estimate  # the filter still ran


@pytest.mark.parametrize(
    "bad",
    [
        dict(horizon=5, control_horizon=10),
        dict(control_horizon=0),
        dict(r=0.0),
        dict(q_theta=-1.0),
        dict(q_omega=float("nan")),
        dict(theta_bounds=(math.pi / 2, 0.0)),
        dict(theta_bounds=(0.0, 90.0)),  # degrees where radians are expected
        dict(qp_solver="nope"),
        dict(solver_settings={"no_such_setting": 1}),
        dict(constraint_start=31),
        dict(sv="other"),
    ],
)
def test_bad_options_raise(healthy, bad):
    with pytest.raises(ValueError):
        design(healthy, **bad)


def test_no_period_option_and_unknown_options_refused(healthy):
    assert make_controller("mpc-q", healthy).name == "mpc-q"
    for bad in ("horizn", "period", "frequency", "theta_min_deg"):
        with pytest.raises(ValueError, match="no option"):
            make_controller("mpc-q", healthy, **{bad: 1})


def _check_plan(c, state, obs):
    """The raw QP solution against the QP's own bounds and rows (nothing clipped), and its status."""
    plan = c.plan(state, obs)
    assert plan.ok and plan.status == 1, plan.status
    z = np.array([*plan.alphas, plan.slack])
    assert np.all(np.isfinite(z))
    assert np.all(z >= np.array(plan.lower) - TOL) and np.all(z <= np.array(plan.upper) + TOL)
    assert np.all((np.array(plan.alphas) >= -TOL) & (np.array(plan.alphas) <= 1.0 + TOL))
    assert plan.slack >= -TOL
    Az = plan.rows @ z
    active = np.abs(plan.row_upper) < 1e29
    assert np.all(Az[active] <= plan.row_upper[active] + 1e-6)
    active = np.abs(plan.row_lower) < 1e29
    assert np.all(Az[active] >= plan.row_lower[active] - 1e-6)
    return plan


@pytest.fixture(scope="module")
def shared_mpc(healthy):
    return design(healthy)


@settings(max_examples=40)
@given(
    force=st.floats(0.0, 600.0),
    theta_deg=st.floats(-5.0, 120.0),
    omega=st.floats(-8.0, 8.0),
    d=st.floats(-5.0, 5.0),
    alpha_prev=st.floats(0.0, 1.0),
    meas_deg=st.floats(-5.0, 120.0),
    ref_deg=st.floats(20.0, 95.0),
)
def test_raw_qp_solution_is_feasible_and_optimal_for_any_state(
    shared_mpc, force, theta_deg, omega, d, alpha_prev, meas_deg, ref_deg
):
    """Property: whatever the estimate (a reset, a fast swing, a large disturbance), the QP is solved and its
    solution satisfies 0 <= alpha <= 1, s >= 0 and the softened angle rows."""
    state = MPCState((force, math.radians(theta_deg), omega, d), alpha_prev, None, 0.0)
    _check_plan(shared_mpc, state, Observation(0.0, math.radians(meas_deg), math.radians(ref_deg)))


def test_plan_is_what_step_applies(healthy):
    c = design(healthy)
    obs = Observation(0.0, math.radians(85.0), math.radians(45.0))
    s = c.reset(obs)
    plan = _check_plan(c, s, obs)
    _, _, info = c.step(s, obs)
    assert info["u"] == plan.alphas[0] and info["slack_rad"] == max(plan.slack, 0.0)


@pytest.mark.slow
@settings(max_examples=300)
@given(refs=st.lists(st.floats(40.0, 90.0), min_size=1, max_size=4), noise=st.sampled_from([0.0, 0.1, 0.5]))
def test_raw_first_move_within_bounds_for_random_references_long(healthy, shared_mpc, refs, noise):
    run = simulate_closed_loop(
        healthy,
        shared_mpc,
        lambda t: np.radians(refs[min(int(t / 0.7), len(refs) - 1)]),
        0.7 * len(refs),
        noise_deg=noise,
    )
    assert np.all(run.info["solver_ok"] == 1.0)
    u = run.info["u"]
    assert np.all((u >= -TOL) & (u <= 1.0 + TOL))
