"""The chemical input after each pulse (docs/model.md 6): the activation, its split into Eq. 6's two
signs inside each step, the fused input of the reduced model, and the force-velocity factor.

Expected values are written out here from the definitions (quadrature of the activation formula, the
linear maps of a step), not read back from the code.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.integrate import quad

from fesknee.model.muscle import force_velocity
from fesknee.model.params import load_subject
from fesknee.model.stimulation import activation, activation_integral, fused_input
from fesknee.simulation.plant import NEW, ZERO, muscle_timing, step_schedule

HEALTHY, SCI, V0 = (load_subject(n) for n in ("healthy", "paraplegic1", "healthy-v0"))
MUSCLES = {"healthy": HEALTHY.quadriceps, "sci": SCI.quadriceps, "v0": V0.quadriceps}


def x_by_definition(s, m):
    """x(s) = 1 on the plateau, then e^(-r/tau_d)(1 + K)/(K + e^(-r/tau_d)); 0 after a box."""
    if s < m.contraction_window:
        return 1.0
    if m.activation_decay == 0:
        return 0.0
    e = math.exp(-(s - m.contraction_window) / m.activation_decay)
    return e * (1 + m.activation_saturation) / (m.activation_saturation + e)


@pytest.mark.parametrize("name", list(MUSCLES))
@pytest.mark.parametrize("s", [0.0, 0.0004, 0.003, 0.02, 0.05, 0.1, 0.3])
def test_activation_integral_is_the_integral_of_the_activation(name, s):
    m = MUSCLES[name]
    points = [m.contraction_window] if 0 < m.contraction_window < s else None
    expected = quad(lambda t: x_by_definition(t, m), 0, s, points=points, epsabs=1e-13)[0]
    assert float(activation_integral(s, m)) == pytest.approx(expected, abs=1e-10)
    assert float(activation(s, m)) == pytest.approx(x_by_definition(s, m), abs=1e-14)


@given(s=st.floats(0, 0.5))
def test_activation_is_in_unit_interval_and_falls(s):
    m = HEALTHY.quadriceps
    a, b = float(activation(s, m)), float(activation(s + 1e-3, m))
    assert 0.0 <= b <= a <= 1.0


@pytest.mark.parametrize("name", ["healthy", "sci"])
def test_each_split_step_maps_the_force_as_the_mixed_equation(name):
    """One step carrying mean activation X: contract then relax (both at u+ + u-) = dF = u+(aF0 - F) - u- F."""
    m = MUSCLES[name]
    sched = step_schedule(0.04, (-np.inf, -np.inf), (0.025, None), (muscle_timing(m),) * 2, 2e-3)
    t, j, checked = 0.0, 0, 0
    h, u, src = sched.h, sched.u_ch[:, 0], sched.source[:, 0]
    while j < len(h):
        if j + 1 < len(h) and u[j] > 0 and u[j + 1] == -u[j] and src[j] != ZERO and src[j + 1] == ZERO:
            step = h[j] + h[j + 1]
            last = 0.0 if t < 0.025 - 1e-12 else 0.025
            a, b = t - last, t + step - last
            X = quad(lambda s: x_by_definition(s, m), a, b, epsabs=1e-14)[0] / step
            up, un = m.contraction_rate * X, m.relaxation_rate * (1 - X)
            assert u[j] == pytest.approx(up + un, rel=1e-12)
            for F0 in (0.0, 0.3, 0.9):  # F in units of alpha F0: linear maps, exact
                split = (F0 * math.exp(-u[j] * h[j]) + (1 - math.exp(-u[j] * h[j]))) * math.exp(-u[j] * h[j + 1])
                lam = (up + un) * step
                mixed = F0 * math.exp(-lam) + up / (up + un) * (1 - math.exp(-lam))
                assert split == pytest.approx(mixed, abs=1e-12)
            t, j, checked = t + step, j + 2, checked + 1
        else:
            t, j = t + h[j], j + 1
    assert checked >= 15


def test_schedule_structure_with_a_decaying_activation():
    m = HEALTHY.quadriceps
    s = step_schedule(0.05, (-np.inf, -np.inf), (0.025, None), (muscle_timing(m),) * 2, 2e-3)
    assert s.h.sum() == pytest.approx(0.05, abs=1e-15) and np.all(s.h > 0)
    assert np.all(np.abs(s.u_ch[:, 0]) <= max(m.contraction_rate, m.relaxation_rate) + 1e-12)
    assert np.all(s.u_ch[:, 1] == -HEALTHY.hamstrings.relaxation_rate)  # the other channel: off
    assert np.all((s.u_ch[:, 0] > 0) == (s.source[:, 0] == NEW))  # alpha only while contracting
    # a pulse's own step (plateau) is pure contraction at u_c; each later step is split in two
    assert s.u_ch[0, 0] == m.contraction_rate
    assert np.sum(s.u_ch[:, 0] > 0) == pytest.approx(np.sum(s.u_ch[:, 0] < 0), abs=3)
    # a split step (a contraction and its relaxation, one rate) is never longer than the largest step
    u, h = s.u_ch[:, 0], s.h
    pairs = [j for j in range(len(h) - 1) if u[j] > 0 and u[j + 1] == -u[j]]
    assert len(pairs) >= 20 and all(h[j] + h[j + 1] <= 2e-3 + 1e-12 for j in pairs)


def test_v0_schedule_is_the_box():
    m = V0.quadriceps
    s = step_schedule(0.05, (-np.inf, -np.inf), (0.025, None), (muscle_timing(m),) * 2, 2e-3)
    assert set(s.u_ch[:, 0]) == {m.contraction_rate, -m.relaxation_rate}
    t = np.concatenate([[0.0], np.cumsum(s.h)[:-1]])
    inside = (t % 0.025) < m.contraction_window - 1e-12
    np.testing.assert_array_equal(s.u_ch[:, 0] > 0, inside)


@pytest.mark.parametrize("f", [10.0, 25.0, 40.0, 60.0, 100.0])
def test_fused_input_averages_the_drive_over_one_period(f):
    for m in MUSCLES.values():
        X = quad(lambda s, m=m: x_by_definition(s, m), 0, 1 / f, points=[m.contraction_window], limit=200)[0] * f
        u, g = fused_input(m, f)
        u_exp = m.contraction_rate * X + m.relaxation_rate * (1 - X)
        assert u == pytest.approx(u_exp, rel=1e-9)
        assert g == pytest.approx(m.contraction_rate * X / u_exp, rel=1e-9)
    d = min(1.0, V0.quadriceps.contraction_window * f)  # v0: fesknee 0.1's duty, exactly
    assert fused_input(V0.quadriceps, f) == (d * 20.0 + (1 - d) * 5.0, d * 20.0 / (d * 20.0 + (1 - d) * 5.0))


def test_fused_gain_predicts_the_full_models_plateau():
    """The reduced model's gain against the full model's mean isometric force (the card's clamp)."""
    from fesknee.model.stimulation import Stim
    from fesknee.simulation.plant import simulate_clamped

    for s in (HEALTHY, SCI):
        r = simulate_clamped(s, (Stim(1e4, 500.0, 40.0), Stim()), 1.5, np.radians(s.quadriceps.optimal_angle_deg))
        plateau = r.force[r.time > 1.0, 0].mean() / s.quadriceps.max_force
        # the average ignores the ripple and the series spring: within 5 % at full recruitment (v0: 3 %)
        assert plateau == pytest.approx(fused_input(s.quadriceps, 40.0)[1], rel=0.05)


@given(e=st.floats(-5, 5))
def test_force_velocity_is_hills_curve(e):
    m = HEALTHY.quadriceps
    k, n = m.force_velocity_curvature, m.eccentric_force_ratio
    vmax = (1 + k) / m.force_velocity_slope
    v = -e
    if v >= vmax:
        expected = 0.0
    elif v > 0:
        expected = (1 - v / vmax) / (1 + k * v / vmax)
    else:
        z = m.force_velocity_slope * e
        expected = n - (n - 1) / (1 + z / (n - 1))
    assert float(force_velocity(e, m)) == pytest.approx(expected, abs=1e-12)
    assert 0.0 <= float(force_velocity(e, m)) < n


def test_force_velocity_is_c1_and_off_in_v0():
    m = HEALTHY.quadriceps
    d = 1e-7
    left = (1 - float(force_velocity(-d, m))) / d
    right = (float(force_velocity(d, m)) - 1) / d
    assert left == pytest.approx(m.force_velocity_slope, rel=1e-5)
    assert right == pytest.approx(m.force_velocity_slope, rel=1e-5)
    assert all(float(force_velocity(e, V0.quadriceps)) == 1.0 for e in (-3.0, -0.1, 0.0, 0.2, 4.0))


def test_lengthening_a_stimulated_muscle_raises_its_force():
    """Eccentric enhancement: the quadriceps lengthened at 100 deg/s (knee flexing) beats isometric."""
    from fesknee.model.stimulation import Stim
    from fesknee.simulation.plant import simulate_clamped

    stim = (Stim(1e4, 500.0, 50.0), Stim())
    th = np.radians(55.0)
    iso = simulate_clamped(HEALTHY, stim, 0.8, th).force[-100:, 0].mean()
    ecc = simulate_clamped(HEALTHY, stim, 0.8, th - np.radians(100.0) * 0.25, omega=np.radians(100.0), move_start=0.55)
    at = np.argmin(np.abs(ecc.time - 0.8))
    assert iso * 1.05 < ecc.force[at, 0] < iso * HEALTHY.quadriceps.eccentric_force_ratio
