"""Both muscles in the model-based controllers (``mpc``, ``nmpc``, ``pp``): the two-muscle reduced model, its
linearisation and targets, one muscle at a time, flexion above rest (``hosm-steps``' 130 deg)."""

from __future__ import annotations

import math

import numpy as np
import osqp
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from fesknee.control.base import Observation
from fesknee.control.estimator import linear_model_two, two_muscle_targets
from fesknee.control.registry import make_controller
from fesknee.model.params import load_subject
from fesknee.model.reduced import (
    reduced_rhs,
    reduced_two_equilibrium,
    reduced_two_rhs,
)
from fesknee.simulation.simulate import simulate_closed_loop
from fesknee.studies.closed_loop import run_closed_loop
from fesknee.studies.scenarios import load_scenario

TWO = ("mpc", "nmpc", "pp")
SUBJECT = load_subject("healthy")


@pytest.fixture(scope="module")
def controllers():
    return {name: make_controller(name, SUBJECT, **({"codegen": False} if name == "nmpc" else {})) for name in TWO}


# -- the model -----------------------------------------------------------------------------------


def test_without_the_hamstrings_the_two_muscle_model_is_the_reduced_model():
    rng = np.random.default_rng(1)
    for sv in ("resolved", "chapter"):
        for _ in range(20):
            K, F, th, om = rng.normal(size=4) * [300, 100, 0.5, 2] + [0, 80, 1.0, 0]
            a, tau = rng.uniform(), rng.normal()
            two = reduced_two_rhs(0, [K, F, 0, 0, th, om], [a, 0.0, tau], SUBJECT, 35.0, sv)
            one = reduced_rhs(0, [K, F, th, om], [a, tau], SUBJECT, 35.0, sv)
            np.testing.assert_allclose(two[[0, 1, 4, 5]], one, rtol=1e-12, atol=1e-9)
            assert two[2] == 0.0 and two[3] == 0.0  # an unstimulated, relaxed hamstrings stays relaxed


def test_the_hamstrings_flex_and_their_force_follows_their_recruitment():
    x = np.array([0.0, 0.0, 0.0, 50.0, math.radians(60), 0.0])
    dx = reduced_two_rhs(0, x, [0.0, 0.5, 0.0], SUBJECT)
    dx0 = reduced_two_rhs(0, x * [1, 1, 1, 0, 1, 1], [0.0, 0.5, 0.0], SUBJECT)
    assert dx[5] > dx0[5]  # 50 N of hamstrings force flexes the knee (θ grows)
    assert dx0[3] > 0  # a recruited hamstrings builds force


@pytest.mark.parametrize("subject", ["healthy", "paraplegic1", "paraplegic2"])
@pytest.mark.parametrize("deg", [20.0, 60.0, 88.0, 95.0, 130.0])
def test_the_equilibrium_is_a_rest_held_by_one_muscle(subject, deg):
    s = load_subject(subject)
    x, (a_q, a_h) = reduced_two_equilibrium(math.radians(deg), s)
    assert min(a_q, a_h) == 0.0 and max(a_q, a_h) > 0.0
    assert (a_h > 0) == (deg > 90.0)  # past the passive rest (88-90 deg) only the hamstrings can hold
    np.testing.assert_allclose(reduced_two_rhs(0, x, [a_q, a_h, 0.0], s), 0.0, atol=1e-9)


@pytest.mark.parametrize("deg", [30.0, 88.4, 100.0, 130.0])
def test_the_targets_are_steady_states_of_the_linear_model_at_the_target_angle(deg):
    lin = linear_model_two(SUBJECT, math.radians(deg), 0.01)
    tg = two_muscle_targets(lin)
    for d in (-1.5, 0.0, 2.0):
        for target in (deg - 5.0, deg + 5.0):
            q = np.array([d, math.radians(target), 1.0])
            m = tg.mode(q)
            xs, a_s = tg.x[m] @ q, tg.alpha[m] @ q
            dx = lin.A @ (xs - lin.x_op) + lin.B @ (a_s - lin.alpha_op) + lin.E * d - (xs - lin.x_op)
            np.testing.assert_allclose(dx, 0.0, atol=1e-9)
            assert xs[2] == pytest.approx(math.radians(target), abs=1e-12)
            assert a_s[1 - m] == 0.0 and a_s[m] >= -1e-9  # the holding muscle alone, with a recruitment >= 0


# -- one muscle at a time -------------------------------------------------------------------------

_angles = st.floats(min_value=-5.0, max_value=140.0)
_references = st.sampled_from([-5.0, 0.0, 1e-300, 20.0, 45.0, 88.0, 88.4, 90.0, 100.0, 130.0, 140.0])


@settings(max_examples=15)
@given(st.lists(st.tuples(_angles, _references), min_size=5, max_size=15))
def test_no_command_stimulates_both_muscles(controllers, points):
    """Whatever the measured angles and references (jumps both ways across the passive rest, full extension where
    the hamstrings' moment arm vanishes), one channel at most. References from a set: each new one is a design."""
    for ctrl in controllers.values():
        obs = [Observation(0.01 * k, math.radians(a), math.radians(r), 0.0, 0.01) for k, (a, r) in enumerate(points)]
        state = ctrl.reset(obs[0])
        for o in obs:
            (q, h), state, info = ctrl.step(state, o)
            assert not (q.on and h.on), (ctrl.name, o)
            assert (info["alpha"] > 0) == q.on and (info["alpha"] < 0) == h.on, (ctrl.name, o, info["alpha"])


def _first_steps(name, **options):
    """``hosm-steps``' first step (90 -> 130 deg) and the way back, on the raw chain."""
    sc = load_scenario("hosm-steps").model_copy(update={"duration": 5.5})
    return run_closed_loop(sc, SUBJECT, controller=name, safety="envelope", controller_options=options)


def test_asked_for_co_contraction_the_mpc_gives_it_and_by_default_it_does_not():
    """The rule that keeps one muscle on is the branch step: without it (co_contraction=True, no cost) the
    plan does stimulate both at some samples; the envelope (which forbids it) then cuts the weaker."""
    both = _first_steps("mpc", cocontraction=0.0, co_contraction=True).metrics["envelope_clamps"]
    assert sum(v for k, v in both.items() if k.endswith(":co_contraction")) > 0
    one = _first_steps("mpc", cocontraction=0.0).metrics
    assert not any(k.endswith(":co_contraction") for k in one["envelope_clamps"])
    assert one["co_activation_samples"] == 0


def test_the_mpc_applies_the_cheaper_one_muscle_plan():
    """At samples where the QP's optimum stimulates both muscles, the applied first move is the better of the two
    one-muscle QPs, each solved here independently by OSQP."""
    import fesknee.control.mpc_two as m2

    ctrl = make_controller("mpc", SUBJECT, cocontraction=0.0)
    seen = []
    real = m2._one_muscle

    def spy(L, W, z, hu, warm):
        out = real(L, W, z, hu, warm)
        seen.append((L, W.f.copy(), W.bl.copy(), W.bu.copy(), out[0].copy()))
        return out

    m2._one_muscle = spy
    try:
        sc = load_scenario("hosm-steps")
        simulate_closed_loop(
            SUBJECT, ctrl, lambda t: math.radians(sc.reference_deg(t)), 5.5, theta0=math.radians(90), safety="envelope"
        )
    finally:
        m2._one_muscle = real
    assert len(seen) >= 3
    hu = ctrl.config.control_horizon
    for L, f, bl, bu, applied in seen[:6]:
        nz = f.shape[0]
        costs = []
        for off in (hu, 0):
            ub = bu.copy()
            ub[off] = 0.0
            A = sp.csc_matrix(np.vstack([np.eye(nz), L.A_con]))
            solver = osqp.OSQP()
            lo, hi = np.where(bl <= -1e30, -np.inf, bl), np.where(ub >= 1e30, np.inf, ub)
            settings = {"verbose": False, "eps_abs": 1e-9, "eps_rel": 1e-9, "polishing": True, "max_iter": 20000}
            solver.setup(P=sp.csc_matrix(np.triu(L.H)), q=f, A=A, l=lo, u=hi, **settings)
            res = solver.solve()
            costs.append((0.5 * res.x @ L.H @ res.x + f @ res.x, res.x))
        best = min(costs, key=lambda c: c[0])[1]
        assert min(applied[0], applied[hu]) <= 1e-9  # one muscle's first move at its bound 0
        np.testing.assert_allclose(applied[[0, hu]], best[[0, hu]], atol=1e-4)


# -- flexion above rest ----------------------------------------------------------------------------


@pytest.mark.parametrize("name", TWO)
def test_the_hamstrings_take_the_knee_to_130_deg_and_back(name):
    """``hosm-steps``' first step (90 -> 130 deg at 1 s) and the way back at 4 s: both settle, one muscle at a time."""
    out = _first_steps(name)
    m = out.metrics
    assert [s["to_deg"] for s in m["steps"]] == [130.0, 90.0]
    assert all(s["settling_time_s"] is not None and s["settling_time_s"] < 1.0 for s in m["steps"]), m["steps"]
    assert m["co_activation_samples"] == 0 and m["solver_failures"] == 0
    stim = out.result.stim
    assert stim[:, 1, 0].max() > 0  # the hamstrings did the flexion


@pytest.mark.slow
@pytest.mark.parametrize("name", ["mpc", "nmpc"])
@pytest.mark.parametrize("subject", ["healthy", "paraplegic1", "paraplegic2"])
@pytest.mark.parametrize("safety", ["envelope", "supervised"])
def test_every_hosm_steps_step_settles(name, subject, safety):
    """The must-show of docs/control-mpc-pp.md 3d: all four steps of ``hosm-steps`` within the 2 deg band."""
    m = run_closed_loop(load_scenario("hosm-steps"), load_subject(subject), controller=name, safety=safety).metrics
    assert all(s is not None for s in m["settling_time_s"]), m["settling_time_s"]
    assert m["co_activation_samples"] == 0 and m["solver_failures"] == 0


# -- options -------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "name, bad",
    [
        ("mpc", {"cocontraction": 100.0}),  # 2 r: the QP would not be convex
        ("mpc", {"co_contraction": "yes"}),
        ("mpc", {"theta_bounds": (0.0, 140.0)}),  # degrees
        ("nmpc", {"co_contraction": 1}),
        ("pp", {"poles": (-1.0, -2.0)}),
    ],
)
def test_bad_options_are_refused(name, bad):
    with pytest.raises(ValueError):
        make_controller(name, SUBJECT, **bad)
