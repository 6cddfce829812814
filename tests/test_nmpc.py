"""The nonlinear MPC: bounds, tracking of ``mpc-steps`` on the full-model plant, determinism and reset."""

from __future__ import annotations

import numpy as np
import pytest

from fesknee.control.base import Controller, Observation
from fesknee.control.nmpc import NMPCWeights, design
from fesknee.control.registry import make_controller
from fesknee.simulation.metrics import tracking_metrics
from fesknee.simulation.simulate import simulate_closed_loop
from fesknee.studies.scenarios import load_scenario


@pytest.fixture(scope="module")
def nmpc(healthy):
    # The CasADi virtual machine: no C compiler run on a fresh machine (the compiled
    # functions give the same numbers, see test_compiled_and_virtual_machine_agree).
    return make_controller("nmpc-q", healthy, codegen=False)


@pytest.fixture(scope="module")
def steps_run(healthy, nmpc):
    sc = load_scenario("mpc-steps")
    return simulate_closed_loop(
        healthy,
        nmpc,
        lambda t: float(np.radians(sc.reference_deg(t))),
        sc.duration,
        theta0=float(np.radians(sc.theta0_deg)),
    )


def _observations(n=60, theta_ref_deg=45.0):
    """A fixed sequence of measurements: the knee lifting from 90 towards the reference."""
    th = np.radians(90.0 - 40.0 * (1 - np.exp(-np.arange(n) / 25.0)))
    return [Observation(t=0.01 * k, theta=float(th[k]), theta_ref=np.radians(theta_ref_deg)) for k in range(n)]


def _commands(c, observations, state=None):
    state = c.reset(observations[0]) if state is None else state
    out = []
    for obs in observations:
        cmd, state, info = c.step(state, obs)
        out.append((cmd, info["alpha"]))
    return out, state


def test_protocol_and_info(nmpc):
    assert isinstance(nmpc, Controller) and nmpc.name == "nmpc-q"
    obs = _observations(1)[0]
    cmd, st, info = nmpc.step(nmpc.reset(obs), obs)
    assert {"solve_time_ms", "alpha", "saturated", "solver_ok"} <= set(info)
    assert info["solver_ok"] == 1.0
    assert all(isinstance(v, float) for v in info.values())
    assert not cmd[1].on  # quadriceps only


def test_tracks_mpc_steps_on_full_plant(steps_run):
    m = tracking_metrics(steps_run)
    assert len(m["settling_time_s"]) == 2
    assert all(s is not None and s <= 2.0 for s in m["settling_time_s"]), m["settling_time_s"]
    assert m["steady_state_error_deg"] < 0.5
    assert np.all(steps_run.info["solver_ok"] == 1.0)


@pytest.mark.parametrize("name", ["healthy-v0", "healthy"])
def test_raw_qp_solution_within_its_bounds_and_solved(name):
    """The QP's own increments (before the update's clip) keep alpha_j + dalpha_j in [0, 1], the soft angle rows
    hold, and the solver reports success at every sample of a run that moves the knee."""
    from fesknee.model.params import load_subject

    nmpc = make_controller("nmpc-q", load_subject(name), codegen=False)
    ws = nmpc.workspace()
    obs = _observations(80)
    state = nmpc.reset(obs[0])
    for o in obs:
        guess = state.A.copy()
        _, state, info = nmpc.step(state, o)
        assert info["solver_ok"] == 1.0
        stats = ws.qp.buf.stats()
        assert stats["success"] and stats["return_status"] == 1, stats
        z = ws.qp.res[0][:, 0].copy()
        lbx, ubx = ws.prepare.res[5][:, 0], ws.prepare.res[6][:, 0]
        assert np.all(np.isfinite(z))
        assert np.all(z >= lbx - 1e-7) and np.all(z <= ubx + 1e-7)
        alphas = guess + z[:-1]  # the planned recruitments, as the QP returned them
        assert np.all((alphas >= -1e-7) & (alphas <= 1 + 1e-7)) and z[-1] >= -1e-7
        Az = ws.prepare.res[2] @ z
        assert np.all(Az >= ws.prepare.res[3][:, 0] - 1e-6) and np.all(Az <= ws.prepare.res[4][:, 0] + 1e-6)


def test_with_the_joint_stops_in_its_model_the_guess_diverges_and_is_restarted(monkeypatch):
    """Why the prediction model has no joint stops: on the calibrated muscle the lifting sequence's
    shifted guess reaches 20-30 deg past the extension stop at sample 12, where the stop's RK4 diverges
    (θ of 10^4 rad), and the guess is restarted (solver_ok 0). Without the stops: solved at every sample."""
    from fesknee.control import nmpc as nmpc_mod
    from fesknee.model.params import load_subject

    def run():
        c = make_controller("nmpc-q", load_subject("healthy"), codegen=False)
        state = c.reset(_observations(80)[0])
        bad = []
        for k, o in enumerate(_observations(80)):
            _, state, info = c.step(state, o)
            if info["solver_ok"] != 1.0:
                bad.append(k)
        return bad

    assert run() == []
    monkeypatch.setattr(nmpc_mod, "prediction_model", lambda model: model)  # the stops kept
    assert run() == [12]


def test_the_stops_are_what_the_prediction_rk4_cannot_integrate(healthy):
    """From a node 30 deg past the extension stop the prediction's RK4 (2 steps of 5 ms) diverges with
    the stops, and agrees with an implicit reference integrator without them."""
    import math

    from scipy.integrate import solve_ivp

    from fesknee.control.nmpc import discrete_model, prediction_model
    from fesknee.model.knee import param_vector
    from fesknee.model.reduced import reduced_rhs

    F = discrete_model(2, "resolved")
    x0 = np.array([200.0, 200.0, math.radians(-30.0), -5.0])
    for subject, diverges in ((healthy, True), (prediction_model(healthy), False)):
        x1 = np.asarray(F(x0, 1.0, 0.0, param_vector(subject), 40.0, 0.01)).ravel()
        ref = solve_ivp(
            lambda t, y, s=subject: reduced_rhs(t, y, [1.0, 0.0], s),
            (0, 0.01),
            x0,
            method="Radau",
            rtol=1e-10,
            atol=1e-10,
        ).y[:, -1]
        assert abs(np.degrees(ref[2])) < 40.0  # the true motion stays near the stop (or passes it without one)
        err = abs(np.degrees(x1[2] - ref[2]))
        assert (err > 1e3) if diverges else (err < 1e-3), err
    assert prediction_model(healthy).passive.stop_damping == 0.0
    assert healthy.passive.stop_stiffness > 0  # the plant keeps its stops


def test_never_the_hamstrings(steps_run):
    assert np.all(steps_run.result.alpha[:, 1] == 0.0)
    assert np.all(steps_run.info["solver_ok"] == 1.0)


def test_soft_angle_bound_holds_against_an_unreachable_reference(healthy, nmpc):
    """Held at 60 deg, then asked for -15 deg (past full extension): the soft bound stops the knee at 0 deg."""

    def ref(t):
        return np.radians(60.0 if t < 0.5 else -15.0)

    # the controller's own bound, unsupervised: the supervisor's knee-angle guard (0 deg here) cuts the quadriceps
    # and the NMPC pushes again, a limit cycle that reaches -7 deg (docs/safety.md)
    th = simulate_closed_loop(healthy, nmpc, ref, 3.0, safety="envelope").result.theta_deg
    assert th[50:].min() > -1.0
    assert abs(th[-50:].mean()) < 1.0  # it still goes as far as allowed
    unbounded = design(healthy, theta_bounds=(np.radians(-30.0), np.radians(90.0)), codegen=False)
    th2 = simulate_closed_loop(healthy, unbounded, ref, 3.0, safety="envelope").result.theta_deg
    assert th2[-50:].mean() < -5.0  # the bound is what stopped it


def test_deterministic_and_reset_clears_warm_start(nmpc):
    obs = _observations()
    first, end_state = _commands(nmpc, obs)
    second, _ = _commands(nmpc, obs)
    assert first == second
    # A reset after a run gives the same commands as a fresh start (nothing kept in the design).
    third, _ = _commands(nmpc, obs, nmpc.reset(obs[0]))
    assert third == first
    # The warm start lives in the state: the end state of a run differs from a reset.
    assert not np.allclose(end_state.S, nmpc.reset(obs[0]).S)


def test_state_is_not_mutated(nmpc):
    obs = _observations(3)
    st = nmpc.reset(obs[0])
    S = st.S.copy()
    nmpc.step(st, obs[0])
    np.testing.assert_array_equal(st.S, S)
    with pytest.raises(ValueError):
        st.S[0, 0] = 1.0  # read-only arrays


def test_compiled_and_virtual_machine_agree(healthy):
    # a short horizon keeps the C compilation quick on a machine without the cache
    compiled = design(healthy, horizon=10, control_horizon=4, codegen=True)
    vm = design(healthy, horizon=10, control_horizon=4, codegen=False)
    obs = _observations(30)
    a = [al for _, al in _commands(compiled, obs)[0]]
    b = [al for _, al in _commands(vm, obs)[0]]
    np.testing.assert_allclose(a, b, atol=1e-8)


@pytest.mark.parametrize(
    "bad",
    [
        dict(horizon=0),
        dict(control_horizon=40),
        dict(period=0.0),
        dict(theta_bounds=(np.pi / 2, 0.0)),
        dict(theta_bounds=(0.0, 90.0)),  # degrees where radians are expected
        dict(qp_solver="nope"),
        dict(substeps=0),
        dict(weights=NMPCWeights(q_theta=-1.0)),
    ],
)
def test_bad_options_raise(healthy, bad):
    with pytest.raises(ValueError):
        design(healthy, **bad)


def test_unknown_option_raises(healthy):
    for bad in ("horizn", "period", "theta_bounds_deg"):
        with pytest.raises(ValueError, match="no option"):
            make_controller("nmpc-q", healthy, **{bad: 1})


def test_the_observation_period_is_the_prediction_step(healthy, nmpc):
    obs = _observations(5)
    s = nmpc.reset(obs[0])
    a = nmpc.step(s, obs[0])[2]["u"]
    o2 = Observation(obs[0].t, obs[0].theta, obs[0].theta_ref, 0.0, 0.02)
    b = nmpc.step(s, o2)[2]["u"]
    assert abs(a - b) > 1e-3
    run = simulate_closed_loop(healthy, nmpc, lambda t: np.radians(90.0 if t < 0.5 else 50.0), 3.0, period=0.02)
    m = tracking_metrics(run)
    assert m["settling_time_s"][0] is not None and m["steady_state_error_deg"] < 0.5


def test_no_reference_sends_nothing_and_keeps_estimating(healthy, nmpc):
    """No reference while the relaxed shank swings (a real passive run): nothing sent, the EKF follows."""
    run = simulate_closed_loop(healthy, nmpc, lambda t: float("nan"), 2.0, theta0=np.radians(60.0))
    assert np.all(run.result.stim == 0.0)
    assert np.all(run.info["alpha"] == 0.0) and np.all(run.info["solver_ok"] == 1.0)
    obs = [Observation(0.01 * k, float(np.radians(th)), float("nan")) for k, th in enumerate(run.result.theta_deg)]
    s = nmpc.reset(obs[0])
    for o in obs:
        _, s, _ = nmpc.step(s, o)
    assert abs(np.degrees(s.x[2]) - run.result.theta_deg[-1]) < 1.0  # the EKF followed the angle
    assert np.all(s.A == 0.0)


def test_default_control_horizon_is_the_chapters(healthy):
    assert design(healthy, codegen=False).config.control_horizon == 10
    assert design(healthy, horizon=6, codegen=False).config.control_horizon == 6


def test_weights_change_the_response(healthy):
    obs = _observations(20)
    soft = design(healthy, weights=NMPCWeights(r_delta=600.0), codegen=False)
    a_soft = [al for _, al in _commands(soft, obs)[0]]
    a_def = [al for _, al in _commands(design(healthy, codegen=False), obs)[0]]
    assert 0 < a_soft[0] < a_def[0]  # heavier increments: a gentler first move
