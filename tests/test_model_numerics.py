"""Numerics of the model (issue 2, "Must show"): Eq. 6 in both forms, Jacobians against finite
differences, the reduced model's equilibrium and linearisation (Eq. 29-30), recruitment, the
integrators and determinism."""

from __future__ import annotations

import control
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from fesknee.model.geometry import strain_rates
from fesknee.model.knee import effective_recruitments, full_jacobians, full_rhs
from fesknee.model.muscle import contractile_rates, contractile_rates_eq6, contractile_strain_rate
from fesknee.model.params import load_subject
from fesknee.model.reduced import linearize_reduced, reduced_equilibrium, reduced_jacobians, reduced_rhs
from fesknee.model.stimulation import (
    RecruitmentCurve,
    Stim,
    charge_uC,
    current_for,
    fused_input,
    max_recruitment,
    pulse_width_for,
    recruitment,
)
from fesknee.simulation.open_loop import constant, simulate_open_loop
from fesknee.simulation.reduced_sim import simulate_reduced

SUBJECTS = ("healthy", "paraplegic1", "paraplegic2")
SUBJECT = {n: load_subject(n) for n in SUBJECTS}  # module level: Hypothesis tests take no fixtures
HEALTHY = SUBJECT["healthy"]
MUSCLES = {"quadriceps": HEALTHY.quadriceps, "hamstrings": HEALTHY.hamstrings}


def finite(lo, hi):
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def nonzero(lo, hi):
    """|v| in [lo, hi] with either sign."""
    return st.tuples(st.sampled_from([-1.0, 1.0]), finite(lo, hi)).map(lambda t: t[0] * t[1])


# ---------------------------------------------------------------- Eq. 6: primitive form = printed form


@given(
    part=st.sampled_from(list(MUSCLES)),
    K=finite(0, 2000),
    F=finite(0, 1200),
    u_ch=finite(-100, 100),
    alpha=finite(0, 1),
    eps_dot=finite(-3, 3),
)
def test_primitive_form_equals_printed_eq6_with_sv_the_sign_of_the_contractile_strain_rate(
    part, K, F, u_ch, alpha, eps_dot
):
    m = MUSCLES[part]
    ec = float(contractile_strain_rate(K, F, u_ch, alpha, eps_dot, m))
    rates = np.array(contractile_rates(K, F, u_ch, alpha, eps_dot, m), float)
    scale = np.array([m.max_stiffness, m.max_force]) * (abs(u_ch) + abs(eps_dot) + 1.0)
    for s_v in [1.0, -1.0] if ec == 0 else [np.sign(ec)]:  # at ec = 0, s_v drops out
        printed = np.array(contractile_rates_eq6(K, F, u_ch, alpha, eps_dot, m, s_v), float)
        np.testing.assert_allclose(rates, printed, rtol=1e-10, atol=1e-12 * scale.max())
    if abs(ec) > 1e-9 and (K * abs(ec) > 1e-3 or F * abs(ec) > 1e-3):
        # the other sign is a different equation: the choice of s_v matters
        wrong = np.array(contractile_rates_eq6(K, F, u_ch, alpha, eps_dot, m, -np.sign(ec)), float)
        assert not np.allclose(rates, wrong, rtol=1e-10, atol=0)


@given(
    part=st.sampled_from(list(MUSCLES)),
    K=finite(0, 2000),
    F=finite(0, 1200),
    u_ch=finite(-100, 100),
    alpha=finite(0, 1),
    eps_dot=finite(-3, 3),
)
def test_contractile_strain_rate_is_consistent_with_the_series_spring(part, K, F, u_ch, alpha, eps_dot):
    """de_c/dt = a de/dt - q dF_c/dt (Sec. 4.2): the closed form resolves s_v self-consistently."""
    m = MUSCLES[part]
    ec = float(contractile_strain_rate(K, F, u_ch, alpha, eps_dot, m))
    _, dF = contractile_rates(K, F, u_ch, alpha, eps_dot, m)
    a, q = m.rest_ratio, m.compliance_ratio
    assert ec == pytest.approx(a * eps_dot - q * float(dF), rel=1e-9, abs=1e-12)


def test_contractile_rates_at_zero_inputs(healthy):
    q = healthy.quadriceps
    assert [float(v) for v in contractile_rates(0.0, 0.0, 0.0, 0.5, 0.0, q)] == [0.0, 0.0]
    assert float(contractile_strain_rate(300.0, 300.0, 0.0, 0.5, 0.0, q)) == 0.0


# ---------------------------------------------------------------- Jacobians against finite differences

REL_STEP = 1e-4
FULL_SCALES = ([1e3, 1e3, 1e3, 1e3, 1.0, 1.0], [10.0, 1.0, 10.0, 1.0, 1.0])
"""Typical magnitudes of (x, u) of the full model: the step is REL_STEP times max(|v|, typical)."""
REDUCED_SCALES = ([1e3, 1e3, 1.0, 1.0], [1.0, 1.0])


def fd_steps(x, u, scales):
    return [REL_STEP * max(abs(v), sc) for v, sc in zip([*x, *u], [*scales[0], *scales[1]], strict=True)]


def central_differences(f, x, u, scales):
    """Fourth-order central differences (-f(+2h) + 8 f(+h) - 8 f(-h) + f(-2h)) / 12h, column by column."""
    x, u = np.asarray(x, float), np.asarray(u, float)
    n = len(f(x, u))
    cols = []
    for k, h in enumerate(fd_steps(x, u, scales)):
        ex, eu = np.zeros(len(x)), np.zeros(len(u))
        (ex if k < len(x) else eu)[k if k < len(x) else k - len(x)] = h
        at = [f(x + c * ex, u + c * eu) for c in (2, 1, -1, -2)]
        cols.append((-at[0] + 8 * at[1] - 8 * at[2] + at[3]) / (12 * h))
    J = np.array(cols).T.reshape(n, -1)
    return J[:, : len(x)], J[:, len(x) :]


def relative_error(exact, approx, x, u, scales):
    """Entrywise relative error of [A B] in scaled variables (column j times max(|v_j|, typical_j)).

    Entries are compared with 1e-6 of themselves; an entry smaller than 1e-4 of the largest of its row
    (an exact zero, say) is compared with 1e-10 of that largest entry instead, which is still far below
    any physical effect yet above the finite differences' round-off (~1e-16 |f| / step).
    """
    col = np.array([max(abs(v), sc) for v, sc in zip([*x, *u], [*scales[0], *scales[1]], strict=True)])
    exact, approx = np.hstack(exact) * col, np.hstack(approx) * col
    floor = np.maximum(1e-4 * np.abs(exact).max(axis=1, keepdims=True), 1e-300)
    return float(np.max(np.abs(exact - approx) / np.maximum(np.abs(exact), floor)))


def switching(x, u, s):
    """The quantities whose sign a sign()/fabs()/fmax()/fmin() of the full model switches on: both u_ch,
    the distances to both joint stops, both contractile strain rates (s_v), and the force-velocity
    factor's branch points (the muscle strain rate, C1 there, and full shortening speed v_max)."""
    eq, eh = strain_rates(x[4], x[5], s.geometry)
    aq, ah = effective_recruitments(x[4], x[5], u[1], u[3], s)
    out = [u[0], u[2], x[4] - np.radians(s.passive.extension_stop_deg), np.radians(s.passive.flexion_stop_deg) - x[4]]
    for K, F, uc, a, e, m in (
        (x[0], x[2], u[0], aq, eq, s.quadriceps),
        (x[1], x[3], u[2], ah, eh, s.hamstrings),
    ):
        out.append(float(contractile_strain_rate(K, F, uc, a, e, m)))
        if m.force_velocity_slope > 0:
            z = m.force_velocity_slope * e
            out += [z, z + (1 + m.force_velocity_curvature)]
    return np.array(out, float)


def far_from_switching(x, u, s, steps):
    """True when no perturbation of the finite differences changes the sign of a switching quantity."""
    sw = switching(x, u, s)
    base = np.sign(sw)
    if np.any(base == 0) or np.any(np.abs(sw[:2]) < 1e-3):
        return False
    for j, h in enumerate(steps):
        for sgn in (-1, 1):
            xx, uu = np.array(x, float), np.array(u, float)
            if j < len(xx):
                xx[j] += sgn * h * 3
            else:
                uu[j - len(xx)] += sgn * h * 3
            if np.any(np.sign(switching(xx, uu, s)) != base):
                return False
    return True


@settings(suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow])  # assume() skips switches
@given(
    K_q=finite(0, 1000),
    K_h=finite(0, 1000),
    F_q=finite(0, 1000),
    F_h=finite(0, 800),
    theta_deg=finite(-3, 148),
    omega=finite(-12, 12),
    u_q=nonzero(0.5, 60),
    a_q=finite(0, 1),
    u_h=nonzero(0.5, 60),
    a_h=finite(0, 1),
    tau=finite(-20, 20),
    name=st.sampled_from(SUBJECTS),
)
def test_full_jacobians_match_central_differences(K_q, K_h, F_q, F_h, theta_deg, omega, u_q, a_q, u_h, a_h, tau, name):
    s = SUBJECT[name]
    x = np.array([K_q, K_h, F_q, F_h, np.radians(theta_deg), omega])
    u = np.array([u_q, a_q, u_h, a_h, tau])
    assume(far_from_switching(x, u, s, fd_steps(x, u, FULL_SCALES)))
    p = s.vector()
    A, B = full_jacobians(x, u, p)
    Af, Bf = central_differences(lambda xx, uu: full_rhs(0.0, xx, uu, p), x, u, FULL_SCALES)
    assert relative_error((A, B), (Af, Bf), x, u, FULL_SCALES) < 1e-6


@given(
    K=finite(0, 1000),
    F=finite(0, 1000),
    theta_deg=finite(-3, 148),
    omega=nonzero(0.05, 12),
    alpha=finite(0, 1),
    tau=finite(-20, 20),
    freq=st.sampled_from([20.0, 33.0, 40.0, 60.0]),
    sv=st.sampled_from(["resolved", "chapter"]),
    name=st.sampled_from(SUBJECTS),
)
def test_reduced_jacobians_match_central_differences(K, F, theta_deg, omega, alpha, tau, freq, sv, name):
    s = SUBJECT[name]
    x = np.array([K, F, np.radians(theta_deg), omega])
    u = np.array([alpha, tau])
    p = s.vector()
    A, B = reduced_jacobians(x, u, p, frequency=freq, sv=sv)
    Af, Bf = central_differences(
        lambda xx, uu: reduced_rhs(0.0, xx, uu, p, frequency=freq, sv=sv), x, u, REDUCED_SCALES
    )
    assert relative_error((A, B), (Af, Bf), x, u, REDUCED_SCALES) < 1e-6


@pytest.mark.slow
@settings(max_examples=3000, suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow])
@given(data=st.data())
def test_jacobians_match_central_differences_exhaustively(data):
    """The two property tests above with 3,000 examples each (pytest -m slow)."""
    full = test_full_jacobians_match_central_differences.hypothesis.inner_test
    reduced = test_reduced_jacobians_match_central_differences.hypothesis.inner_test
    full(
        K_q=data.draw(finite(0, 1000)),
        K_h=data.draw(finite(0, 1000)),
        F_q=data.draw(finite(0, 1000)),
        F_h=data.draw(finite(0, 800)),
        theta_deg=data.draw(finite(-3, 148)),
        omega=data.draw(finite(-12, 12)),
        u_q=data.draw(nonzero(0.5, 60)),
        a_q=data.draw(finite(0, 1)),
        u_h=data.draw(nonzero(0.5, 60)),
        a_h=data.draw(finite(0, 1)),
        tau=data.draw(finite(-20, 20)),
        name=data.draw(st.sampled_from(SUBJECTS)),
    )
    reduced(
        K=data.draw(finite(0, 1000)),
        F=data.draw(finite(0, 1000)),
        theta_deg=data.draw(finite(-3, 148)),
        omega=data.draw(nonzero(0.05, 12)),
        alpha=data.draw(finite(0, 1)),
        tau=data.draw(finite(-20, 20)),
        freq=data.draw(st.sampled_from([20.0, 33.0, 40.0, 60.0])),
        sv=data.draw(st.sampled_from(["resolved", "chapter"])),
        name=data.draw(st.sampled_from(SUBJECTS)),
    )


def test_finite_difference_check_can_fail(healthy):
    """The comparison above is sharp: a 1e-5 relative error in one entry is caught."""
    x, u = np.array([300.0, 0, 200.0, 0, 1.0, 0.5]), np.array([20.0, 0.4, -5.0, 0, 0])
    A, B = full_jacobians(x, u, healthy)
    Af, Bf = central_differences(lambda xx, uu: full_rhs(0.0, xx, uu, healthy), x, u, FULL_SCALES)
    assert relative_error((A, B), (Af, Bf), x, u, FULL_SCALES) < 1e-6
    bad = A.copy()
    bad[5, 4] *= 1 + 1e-5
    assert relative_error((bad, B), (Af, Bf), x, u, FULL_SCALES) > 1e-6


# ---------------------------------------------------------------- reduced model: equilibrium and Eq. 30


@pytest.mark.parametrize("name", SUBJECTS)
@pytest.mark.parametrize("theta_deg", [20.0, 45.0, 60.0, 80.0])
@pytest.mark.parametrize("freq", [25.0, 40.0, 60.0])
def test_reduced_equilibrium_is_an_equilibrium(subjects, name, theta_deg, freq):
    s = subjects[name]
    x_eq, alpha = reduced_equilibrium(np.radians(theta_deg), s, frequency=freq)
    assert x_eq[2] == pytest.approx(np.radians(theta_deg)) and x_eq[3] == 0.0
    assert 0.0 < alpha < 1.0  # the quadriceps can hold these angles
    for sv in ("resolved", "chapter"):
        np.testing.assert_allclose(
            reduced_rhs(0.0, x_eq, [alpha, 0.0], s, frequency=freq, sv=sv), 0.0, atol=1e-9 * max(1.0, x_eq[0])
        )
    # perturb alpha: no longer an equilibrium
    assert np.abs(reduced_rhs(0.0, x_eq, [alpha * 1.1, 0.0], s, frequency=freq)).max() > 1.0


@pytest.mark.parametrize("name", SUBJECTS)
def test_reduced_equilibrium_is_an_equilibrium_of_the_full_model_under_fused_input(subjects, name):
    """At f >= 1/window u_ch stays positive: the full model's fused state is the reduced equilibrium."""
    s = subjects[name]
    freq = 2.0 / s.quadriceps.contraction_window
    u_ch, gain = fused_input(s.quadriceps, freq)
    assert (u_ch, gain) == (s.quadriceps.contraction_rate, 1.0)
    x_eq, alpha = reduced_equilibrium(np.radians(45.0), s, frequency=freq)
    K, F, theta, omega = x_eq
    xdot = full_rhs(0.0, [K, 0.0, F, 0.0, theta, omega], [u_ch, alpha, -s.hamstrings.relaxation_rate, 0.0, 0.0], s)
    np.testing.assert_allclose(xdot, 0.0, atol=1e-9 * K)


def test_reduced_equilibrium_holds_45_deg_with_well_under_full_recruitment(healthy):
    _, alpha = reduced_equilibrium(np.radians(45.0), healthy)
    assert 0.05 < alpha < 0.5


@pytest.mark.parametrize("name", SUBJECTS)
@pytest.mark.parametrize("sv", ["resolved", "chapter"])
def test_linearize_reduced_is_a_4_state_statespace_matching_the_jacobians(subjects, name, sv):
    s = subjects[name]
    x_eq, alpha = reduced_equilibrium(np.radians(45.0), s)
    sys = linearize_reduced(x_eq, [alpha, 0.0], s, sv=sv)
    assert isinstance(sys, control.StateSpace)
    assert (sys.nstates, sys.ninputs, sys.noutputs) == (4, 2, 1)
    A, B = reduced_jacobians(x_eq, [alpha, 0.0], s, sv=sv)
    assert A.shape == (4, 4) and B.shape == (4, 2)
    np.testing.assert_array_equal(sys.A, A)
    np.testing.assert_array_equal(sys.B, B)
    np.testing.assert_array_equal(sys.C, [[0.0, 0.0, 1.0, 0.0]])
    np.testing.assert_array_equal(sys.D, np.zeros((1, 2)))
    assert np.all(np.linalg.eigvals(sys.A).real < 0)  # stable operating point
    # structure of Eq. 30 in our convention: dθ/dt = ω; dω/dF = -r / I; alpha drives K and F only
    np.testing.assert_array_equal(A[2], [0, 0, 0, 1])
    assert A[3, 1] == pytest.approx(-s.geometry.pulley_radius / s.segment.inertia)
    assert B[0, 0] > 0 and B[1, 0] > 0 and B[2, 0] == 0 and B[3, 0] == 0
    assert B[3, 1] == pytest.approx(1.0 / s.segment.inertia)


# ---------------------------------------------------------------- recruitment

Q = HEALTHY.quadriceps
Q_V0 = load_subject("healthy-v0").quadriceps


def by_definition(current, pw, m):
    """alpha written out from docs/model.md 6, independently of the code's form: Weiss's law raises the
    threshold and saturation charges to Q (1 + PW/T_ch); (1 - lambda) x + lambda smoothstep(x) between."""
    grow = 1 + pw * m.inverse_chronaxie / 1000
    lo, hi = m.threshold_charge * grow, m.saturation_charge * grow
    x = min(1.0, max(0.0, (current * pw / 1000 - lo) / (hi - lo)))
    lam = m.recruitment_smoothness
    return (1 - lam) * x + lam * (3 * x**2 - 2 * x**3)


@pytest.mark.parametrize("m", [Q, HEALTHY.hamstrings, Q_V0], ids=["quadriceps", "hamstrings", "v0"])
@given(current=finite(0, 200), pw=finite(0, 1000))
def test_recruitment_is_the_documented_curve(m, current, pw):
    assert recruitment(current, pw, m) == pytest.approx(by_definition(current, pw, m), abs=1e-12)


@given(i1=finite(0, 200), pw1=finite(0, 1000), i2=finite(0, 200), pw2=finite(0, 1000))
def test_recruitment_is_monotone_in_current_and_in_pulse_width(i1, pw1, i2, pw2):
    a1, a2 = recruitment(i1, pw1, Q), recruitment(i2, pw2, Q)
    assert 0.0 <= a1 <= 1.0 and 0.0 <= a2 <= 1.0
    if i1 <= i2:
        assert recruitment(i1, pw1, Q) <= recruitment(i2, pw1, Q)
    if pw1 <= pw2:
        assert recruitment(i1, pw1, Q) <= recruitment(i1, pw2, Q)
    if charge_uC(i1, pw1) <= charge_uC(i2, pw2):  # by charge only without a strength-duration term
        assert recruitment(i1, pw1, Q_V0) <= recruitment(i2, pw2, Q_V0)


def test_strength_duration_a_long_pulse_recruits_less_for_the_same_charge():
    """Weiss: the same 15 uC as 100 mA x 150 us recruits more than as 30 mA x 500 us; not so by charge alone."""
    assert recruitment(100.0, 150.0, Q) > recruitment(30.0, 500.0, Q) + 0.1
    assert recruitment(100.0, 150.0, Q_V0) == recruitment(30.0, 500.0, Q_V0)


@pytest.mark.parametrize("part", ["quadriceps", "hamstrings"])
def test_recruitment_threshold_and_saturation(healthy, part):
    m = getattr(healthy, part)
    pw = 300.0
    grow = 1 + pw * m.inverse_chronaxie / 1000  # Weiss's law, from the file's numbers
    i_thr, i_sat = m.threshold_charge * grow * 1e3 / pw, m.saturation_charge * grow * 1e3 / pw
    assert recruitment(0.0, pw, m) == 0.0
    assert recruitment(0.99 * i_thr, pw, m) == 0.0
    assert recruitment(i_thr, pw, m) == pytest.approx(0.0, abs=1e-12)
    assert recruitment(1.01 * i_thr, pw, m) > 0.0
    assert recruitment(0.99 * i_sat, pw, m) < 1.0
    assert recruitment(i_sat, pw, m) == pytest.approx(1.0)
    assert recruitment(2 * i_sat, pw, m) == 1.0
    # the sigmoid (smoothness 1) leaves the threshold and meets the saturation with zero slope
    d = 1e-3 * (i_sat - i_thr)
    assert recruitment(i_thr + d, pw, m) < 1e-5 and recruitment(i_sat - d, pw, m) > 1 - 1e-5
    assert recruitment(0.5 * (i_thr + i_sat), pw, m) == pytest.approx(0.5, abs=1e-12)
    assert recruitment(50.0, 300.0, Q_V0) == pytest.approx(0.375)  # the v0 docstring example


def reachable(alpha, current, m):
    """True when ``current`` exceeds the rheobase of the fibres recruited at ``alpha`` (by the definition)."""
    lam = m.recruitment_smoothness
    xs = np.linspace(0, 1, 200001)
    x = xs[np.argmin(np.abs((1 - lam) * xs + lam * (3 * xs**2 - 2 * xs**3) - alpha))]
    strength = m.threshold_charge + x * (m.saturation_charge - m.threshold_charge)
    return current > 1.001 * strength * m.inverse_chronaxie


@given(alpha=finite(0, 1), current=finite(1, 200), pw=finite(10, 1000))
def test_inverse_recruitment_round_trips(alpha, current, pw):
    pw_needed = pulse_width_for(alpha, current, Q)
    if reachable(alpha, current, Q):
        assert recruitment(current, pw_needed, Q) == pytest.approx(alpha, abs=1e-9)
    else:  # below the rheobase of those fibres no pulse width recruits them
        assert pw_needed == np.inf or recruitment(current, pw_needed, Q) == pytest.approx(alpha, abs=1e-9)
    assert recruitment(current_for(alpha, pw, Q), pw, Q) == pytest.approx(alpha, abs=1e-9)
    assert recruitment(current, pulse_width_for(alpha, current, Q_V0), Q_V0) == pytest.approx(alpha, abs=1e-12)


def test_unreachable_recruitment_needs_an_infinite_pulse():
    rheobase_full = Q.saturation_charge * Q.inverse_chronaxie  # [mA]
    assert pulse_width_for(1.0, 0.99 * rheobase_full, Q) == np.inf
    assert np.isfinite(pulse_width_for(1.0, 1.01 * rheobase_full, Q))
    assert max_recruitment(0.99 * rheobase_full, Q) < 1.0 and max_recruitment(1.01 * rheobase_full, Q) == 1.0
    assert max_recruitment(60.0, Q, 500.0) == pytest.approx(recruitment(60.0, 500.0, Q))


@given(current=finite(1, 200), charge=finite(Q.threshold_charge * 1.001, Q.saturation_charge * 0.999))
def test_recruitment_round_trips_on_its_active_range(current, charge):
    # a pulse width putting the strength Q / (1 + PW/T_ch) on the active range (solved by hand from Weiss)
    den = current - charge * Q.inverse_chronaxie
    assume(den > 1e-3 * current)
    pw = charge * 1e3 / den
    alpha = recruitment(current, pw, Q)
    assert 0.0 < alpha < 1.0
    assert pulse_width_for(alpha, current, Q) == pytest.approx(pw, rel=1e-7)
    assert current_for(alpha, pw, Q) == pytest.approx(current, rel=1e-7)


def test_inverse_recruitment_is_vectorised():
    a = np.linspace(0, 1, 11)
    np.testing.assert_allclose(recruitment(100.0, pulse_width_for(a, 100.0, Q), Q), a, atol=1e-9)
    np.testing.assert_allclose(recruitment(current_for(a, 300.0, Q), 300.0, Q), a, atol=1e-9)


def test_array_and_batch_forms_give_the_scalar_values(subjects):
    rng = np.random.default_rng(3)
    cur, pw = rng.uniform(0, 150, (6, 2)), rng.uniform(0, 600, (6, 2))
    cur[0, 0], pw[1, 1] = 0.0, 0.0
    muscles = [[subjects[n].quadriceps, subjects[n].hamstrings] for n in ("healthy", "paraplegic1", "paraplegic2")] * 2
    muscles[5] = [Q_V0, Q_V0]
    curve = RecruitmentCurve.of(muscles)
    assert curve.threshold_charge.shape == (6, 2)
    batch = recruitment(cur, pw, curve)
    scalar = [[recruitment(float(cur[i, c]), float(pw[i, c]), muscles[i][c]) for c in range(2)] for i in range(6)]
    np.testing.assert_allclose(batch, scalar, rtol=0, atol=1e-15)
    np.testing.assert_allclose(
        recruitment(cur[:, 0], pw[:, 0], Q),
        [recruitment(float(c), float(p), Q) for c, p in zip(cur[:, 0], pw[:, 0], strict=True)],
        atol=1e-15,
    )
    assert np.isnan(recruitment(np.nan, 300.0, Q)) and np.isnan(recruitment(np.array([np.nan]), 300.0, Q)[0])


@pytest.mark.parametrize("alpha", [-0.01, 1.01, np.nan, np.inf, [0.5, 1.5]])
def test_bad_alpha_raises(alpha):
    with pytest.raises(ValueError, match="alpha"):
        pulse_width_for(alpha, 50.0, Q)
    with pytest.raises(ValueError, match="alpha"):
        current_for(alpha, 300.0, Q)


@pytest.mark.parametrize("bad", [0.0, -10.0, np.nan])
def test_inverse_recruitment_needs_positive_fixed_input(bad):
    with pytest.raises(ValueError, match="current"):
        pulse_width_for(0.5, bad, Q)
    with pytest.raises(ValueError, match="pulse width"):
        current_for(0.5, bad, Q)


# ---------------------------------------------------------------- integrators and determinism


def test_rk4_agrees_with_the_reference_integrator_under_pulse_trains(healthy):
    sched = constant(Stim(35.0, 300.0, 40.0), Stim(30.0, 300.0, 33.0), stop=0.6)
    a = simulate_open_loop(healthy, sched, duration=1.0, method="rk4")
    b = simulate_open_loop(healthy, sched, duration=1.0, method="reference")
    assert np.abs(a.theta_deg - b.theta_deg).max() < 1e-3
    np.testing.assert_allclose(a.states[:, :4], b.states[:, :4], atol=1e-3, rtol=1e-6)


@pytest.mark.parametrize("freq", [40.0, 33.0, 27.0])
def test_pulse_times_do_not_drift_over_10_s(healthy, freq):
    """Pulses at k/f exactly (the first at once), whatever the 10 ms control period does to them."""
    from fesknee.simulation.plant import advance, initial_state

    st = initial_state(np.radians(90.0))
    last = []
    for k in range(1, 1001):
        st = advance(st, (Stim(35.0, 300.0, freq), Stim(30.0, 300.0, 0.7 * freq)), k * 0.01, healthy)
        last.append((st.quad.last_pulse, st.ham.last_pulse))
    for i, f in enumerate((freq, 0.7 * freq)):
        pulses = np.unique([lp[i] for lp in last])
        expected = np.arange(int(np.ceil(10.0 * f - 1e-9))) / f
        # every 10 ms interval records its last pulse: the recorded ones must sit on the k/f grid
        k = np.round(pulses * f)
        np.testing.assert_allclose(pulses, k / f, atol=1e-9)
        assert pulses[-1] == pytest.approx(expected[-1], abs=1e-9)


def test_unknown_integration_method_raises(healthy):
    with pytest.raises(ValueError, match="method"):
        simulate_open_loop(healthy, duration=0.1, method="euler")


@pytest.mark.parametrize("bad", [0.0, -1.0, np.nan])
def test_non_positive_duration_raises(healthy, bad):
    with pytest.raises(ValueError, match="duration"):
        simulate_open_loop(healthy, duration=bad)


def test_open_loop_simulation_is_deterministic(healthy):
    sched = constant(Stim(45.0, 250.0, 40.0), Stim(30.0, 300.0, 25.0), start=0.2, stop=1.2)
    runs = [simulate_open_loop(healthy, sched, duration=2.0, theta0_deg=70.0) for _ in range(2)]
    for name in ("time", "states", "stim", "alpha", "tau_ext"):
        np.testing.assert_array_equal(getattr(runs[0], name), getattr(runs[1], name))
    np.testing.assert_array_equal(runs[0].theta_ref, runs[1].theta_ref)  # NaN == NaN here
    assert runs[0].to_pandas().equals(runs[1].to_pandas())


def test_reduced_simulation_is_deterministic(healthy):
    runs = [simulate_reduced(healthy, lambda t: 0.2 if t >= 0.1 else 0.0, duration=1.0) for _ in range(2)]
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])


def test_simulation_result_signals_and_dataframe(healthy):
    res = simulate_open_loop(healthy, constant(Stim(50.0, 300.0, 40.0)), duration=0.5)
    assert len(res.time) == 51 and res.states.shape == (51, 6)
    np.testing.assert_allclose(np.diff(res.time), 0.01)
    df = res.to_pandas()
    np.testing.assert_array_equal(df["theta_deg"], np.degrees(res.states[:, 4]))
    np.testing.assert_array_equal(df["F_q_N"], res.states[:, 2])
    assert (df["I_q_mA"] == 50.0).all() and (df["PW_q_us"] == 300.0).all() and (df["f_q_Hz"] == 40.0).all()
    assert df["alpha_q"].iloc[0] == pytest.approx(recruitment(50.0, 300.0, healthy.quadriceps))
