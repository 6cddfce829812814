"""The angle-only estimator: linearisation, gains, convergence and offset-free disturbance estimation."""

from __future__ import annotations

import numpy as np
import pytest

from fesknee.control.estimator import (
    EstimatorState,
    augmented,
    correct,
    estimator_poles,
    holdable_range,
    initial_estimate,
    kalman_gain,
    linear_model,
    observer_gain,
    operating_angle,
    predict,
)
from fesknee.model.reduced import reduced_equilibrium, reduced_rhs

ANGLES_DEG = (20.0, 45.0, 60.0, 80.0)


@pytest.fixture(scope="module")
def lin45(healthy):
    return linear_model(healthy, np.radians(45.0))


@pytest.mark.parametrize("deg", ANGLES_DEG)
def test_linear_model_matches_finite_differences(healthy, deg):
    lin = linear_model(healthy, np.radians(deg))
    x_eq, alpha = reduced_equilibrium(np.radians(deg), healthy)
    h = 1e-6
    Ac = np.zeros((3, 3))
    for j, i in enumerate((1, 2, 3)):
        dx = np.zeros(4)
        dx[i] = h * max(1.0, abs(x_eq[i]))
        f = reduced_rhs(0, x_eq + dx, [alpha, 0.0], healthy) - reduced_rhs(0, x_eq - dx, [alpha, 0.0], healthy)
        Ac[:, j] = (f / (2 * dx[i]))[1:]
    assert np.allclose(lin.Ac, Ac, rtol=1e-4, atol=1e-6)
    # the operating point is an equilibrium and the discretisation is consistent with it
    assert np.allclose(reduced_rhs(0, x_eq, [alpha, 0.0], healthy), 0.0, atol=1e-9)
    assert np.allclose(lin.A, __import__("scipy").linalg.expm(lin.Ac * lin.period))


def test_holdable_range_ends(healthy):
    lo, hi = holdable_range(healthy)
    assert reduced_equilibrium(hi, healthy)[1] == pytest.approx(0.0, abs=1e-9)
    assert 85.0 < np.degrees(hi) < 90.0  # the passive rest, a little under 90 deg
    assert np.degrees(lo) < 0.0  # the healthy quadriceps holds full extension
    assert operating_angle(np.radians(90.0), (lo, hi)) == hi
    assert operating_angle(np.radians(45.0), (lo, hi)) == pytest.approx(np.radians(45.0))
    assert operating_angle(float("nan"), (lo, hi)) == hi


@pytest.mark.parametrize("gain", ["kalman", "observer"])
def test_estimator_converges_on_the_linear_model(lin45, gain):
    """A wrong initial estimate and an unknown constant torque: estimate -> truth (linear plant)."""
    M = kalman_gain(lin45) if gain == "kalman" else observer_gain(lin45, (-30, -35, -40, -12))
    Aa, Ba, _ = augmented(lin45)
    rng = np.random.default_rng(1)
    d_true = 0.8  # N m, flexing
    truth = np.array([lin45.x_op[0] + 40.0, lin45.x_op[1] + 0.2, -0.5, d_true])
    st = initial_estimate(lin45, lin45.x_op[1] - 0.1)  # force 0, angle off by 17 deg
    x0 = np.append(lin45.x_op, 0.0)
    for k in range(300):
        alpha = lin45.alpha_op + 0.05 * np.sin(0.07 * k) + 0.01 * rng.standard_normal()
        x, d, _ = correct(lin45, M, st, truth[1])
        st = predict(lin45, x, d, alpha)
        truth = x0 + Aa @ (truth - x0) + Ba * (alpha - lin45.alpha_op)
        truth[3] = d_true
    est = np.array([*st.x, st.d])
    assert np.allclose(est, truth, rtol=1e-3, atol=[0.05, 1e-5, 1e-4, 1e-3])


def test_disturbance_state_makes_the_steady_state_offset_free(lin45):
    """Held input and a constant torque: the innovation vanishes and d̂ equals the torque."""
    M = kalman_gain(lin45)
    Aa, Ba, _ = augmented(lin45)
    x0 = np.append(lin45.x_op, 0.0)
    truth = np.append(lin45.x_op, -1.3)
    st = initial_estimate(lin45, lin45.x_op[1])
    for _ in range(1000):
        x, d, innovation = correct(lin45, M, st, truth[1])
        st = predict(lin45, x, d, lin45.alpha_op)
        truth = x0 + Aa @ (truth - x0)
        truth[3] = -1.3
    assert abs(innovation) < 1e-9
    assert st.d == pytest.approx(-1.3, abs=1e-6)


def test_kalman_filter_is_stable_at_every_operating_angle(healthy):
    for deg in ANGLES_DEG:
        lin = linear_model(healthy, np.radians(deg))
        assert np.all(np.abs(estimator_poles(lin, kalman_gain(lin))) < 1.0)


def test_observer_gain_places_the_requested_poles(lin45):
    poles = np.array([-30.0, -35.0, -40.0, -12.0])
    z = estimator_poles(lin45, observer_gain(lin45, poles))
    assert np.allclose(np.sort(z.real), np.sort(np.exp(poles * lin45.period)), atol=1e-9)
    z3 = estimator_poles(lin45, observer_gain(lin45, poles[:3], disturbance=False))
    assert np.any(np.isclose(z3, 1.0))  # the unobserved disturbance is left at z = 1


def test_observer_gain_rejects_a_wrong_number_of_poles(lin45):
    with pytest.raises(ValueError, match="observer_poles needs 4"):
        observer_gain(lin45, (-30, -35, -40))


def test_estimator_functions_are_pure(lin45):
    M = kalman_gain(lin45)
    st = EstimatorState((10.0, 0.9, 0.1), 0.2)
    a = correct(lin45, M, st, 0.85)
    b = correct(lin45, M, st, 0.85)
    assert np.array_equal(a[0], b[0]) and a[1:] == b[1:]
    assert st == EstimatorState((10.0, 0.9, 0.1), 0.2)
    assert predict(lin45, a[0], a[1], 0.2) == predict(lin45, a[0], a[1], 0.2)
    assert correct(lin45, M, st, float("nan"))[2] == 0.0  # a missing sample is no correction


def test_bad_period_raises(healthy):
    with pytest.raises(ValueError, match="period"):
        linear_model(healthy, 0.8, period=0.0)
