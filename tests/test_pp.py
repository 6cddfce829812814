"""Pole placement (``pp``, ``pp-classic``): the requested poles, the static pre-gain, the loops on the full plant."""

from __future__ import annotations

import numpy as np
import pytest

from fesknee.control.base import Observation
from fesknee.control.estimator import estimator_poles
from fesknee.control.pp import PPState, design, design_classic
from fesknee.simulation.metrics import tracking_metrics
from fesknee.simulation.simulate import simulate_closed_loop
from fesknee.studies.scenarios import load_scenario

POLE_SETS = [
    ((-4.5 + 4.6j, -4.5 - 4.6j, -20.0), (-30.0, -35.0, -40.0, -12.0)),  # the defaults
    ((-3.0, -6.0, -17.0), (-25.0, -26.0 + 5j, -26.0 - 5j, -10.0)),
]


def _sorted(z):
    z = np.asarray(z, dtype=complex)
    return z[np.lexsort((z.imag, z.real))]


@pytest.mark.parametrize("poles, observer_poles", POLE_SETS)
@pytest.mark.parametrize("deg", [30.0, 45.0, 60.0, 90.0])
def test_closed_loop_eigenvalues_are_the_requested_poles(healthy, poles, observer_poles, deg):
    c = design(healthy, poles=poles, observer_poles=observer_poles)
    g = c.gains(c.operating_point(np.radians(deg)), 0.01)
    Ts = g.lin.period
    z = np.linalg.eigvals(g.lin.A - np.outer(g.lin.B, g.K))
    assert np.allclose(_sorted(z), _sorted(np.exp(np.array(poles) * Ts)), atol=1e-8)
    zo = estimator_poles(g.lin, g.M)
    assert np.allclose(_sorted(zo), _sorted(np.exp(np.array(observer_poles) * Ts)), atol=1e-8)
    # separation: the loop of the linear model with the observer has both sets
    Aa = np.zeros((7, 7))
    from fesknee.control.estimator import augmented

    A4, B4, C4 = augmented(g.lin)
    Kx = np.append(g.K, 0.0)
    # plant x (3), estimate error e (4): x+ = A x - B K (x - e_x) ; e+ = (A4 - A4 M C4) e
    Aa[:3, :3] = g.lin.A - np.outer(g.lin.B, g.K)
    Aa[:3, 3:] = np.outer(g.lin.B, Kx)
    Aa[3:, 3:] = A4 - A4 @ np.outer(g.M, C4)
    expected = np.concatenate([np.exp(np.array(poles) * Ts), np.exp(np.array(observer_poles) * Ts)])
    assert np.allclose(_sorted(np.linalg.eigvals(Aa)), _sorted(expected), atol=1e-8)


def _run(healthy, name, controller=None, plant=None):
    sc = load_scenario(name)
    return simulate_closed_loop(
        plant or healthy,
        controller or design(healthy),
        lambda t: np.radians(sc.reference_deg(t)),
        sc.duration,
        theta0=float(np.radians(sc.theta0_deg)),
        torque=sc.torque,
    )


@pytest.fixture(scope="module")
def extension_run(healthy):
    return _run(healthy, "extension-45")


def test_converges_on_extension_45(extension_run):
    m = tracking_metrics(extension_run)
    assert m["settling_time_s"][0] is not None and m["settling_time_s"][0] < 3.0
    assert m["steady_state_error_deg"] < 0.5
    a = extension_run.info["alpha"]
    assert np.all((a >= 0) & (a <= 1))


def test_fixed_linearisation_also_converges(healthy):
    run = _run(healthy, "extension-45", controller=design(healthy, operating=np.radians(45.0)))
    m = tracking_metrics(run)
    assert m["settling_time_s"][0] is not None and m["steady_state_error_deg"] < 0.5


def test_without_disturbance_state_a_mismatched_plant_keeps_an_offset(healthy):
    """Why the default estimates a disturbance: with 20 % more mass the plain observer leaves an offset."""
    plant = healthy.with_scaled({"m": 1.2, "com": 1.2})
    with_d = tracking_metrics(_run(healthy, "extension-45", plant=plant))
    without = tracking_metrics(
        _run(
            healthy,
            "extension-45",
            plant=plant,
            controller=design(healthy, observer_poles=(-30.0, -35.0, -40.0), disturbance=False),
        )
    )
    assert with_d["steady_state_error_deg"] < 0.5
    assert without["steady_state_error_deg"] > 2 * with_d["steady_state_error_deg"]


def test_deterministic_and_reset(healthy):
    c = design(healthy)
    ref = lambda t: np.radians(90.0 if t < 0.3 else 50.0)  # noqa: E731
    a = simulate_closed_loop(healthy, c, ref, 1.0)
    b = simulate_closed_loop(healthy, c, ref, 1.0)
    assert np.array_equal(a.result.stim, b.result.stim)
    assert np.array_equal(a.info["alpha"], b.info["alpha"])
    o = Observation(t=0.0, theta=np.radians(90.0), theta_ref=np.radians(90.0))
    assert c.reset(o) == design(healthy).reset(o)


@pytest.mark.parametrize(
    "bad",
    [
        dict(poles=(-1.0, -2.0)),
        dict(poles=(1.0, -2.0, -3.0)),
        dict(observer_poles=(-30.0, -35.0, -40.0)),
        dict(poles=(-1.0 + 1j, -1.0 + 1j, -3.0)),
        dict(poles=(-1.0, float("nan"), -3.0)),
        dict(operating=45.0),  # degrees where radians are expected
        dict(sv="other"),
    ],
)
def test_bad_options_raise(healthy, bad):
    with pytest.raises(ValueError):
        design(healthy, **bad)


def test_no_period_option(healthy):
    with pytest.raises(ValueError, match="no option"):
        design(healthy, period=0.01)
    with pytest.raises(ValueError, match="no option"):
        design_classic(healthy, operating_deg=45.0)
    with pytest.raises(ValueError, match="fixed design"):
        design_classic(healthy, operating=None)


# -- pp-classic: the chapter's classical reference ----------------------------------------------------------
@pytest.fixture(scope="module")
def classic(healthy):
    return design_classic(healthy)


def test_classic_is_one_design_at_45_deg_with_the_requested_poles(healthy, classic):
    assert classic.name == "pp-classic" and not classic.config.disturbance
    for deg in (30.0, 60.0, 90.0, float("nan")):
        assert classic.operating_point(np.radians(deg)) == pytest.approx(np.radians(45.0))
    g = classic.gains(np.radians(45.0), 0.01)
    Ts = g.lin.period
    z = np.linalg.eigvals(g.lin.A - np.outer(g.lin.B, g.K))
    assert np.allclose(_sorted(z), _sorted(np.exp(np.array(classic.config.poles) * Ts)), atol=1e-8)
    zo = estimator_poles(g.lin, g.M)  # the three placed poles and the unobserved disturbance at z = 1
    expected = np.append(np.exp(np.array(classic.config.observer_poles) * Ts), 1.0)
    assert np.allclose(_sorted(zo), _sorted(expected), atol=1e-8)
    assert g.M[3] == 0.0


def test_classic_never_relinearises(healthy, classic):
    sc = load_scenario("mpc-steps")
    classic.cache.clear()
    simulate_closed_loop(healthy, classic, lambda t: np.radians(sc.reference_deg(t)), 7.0)
    # one (45 deg, 10 ms) design for the 90, 45 and 60 deg references ...
    assert list(classic.cache._entries) == [(np.radians(45.0), 0.01)]
    # ... also through the scalar step
    classic.cache.clear()
    state = classic.reset(Observation(0.0, np.radians(90.0), np.radians(90.0)))
    for k, ref in enumerate((90.0, 45.0, 60.0, float("nan"), 30.0)):
        _, state, _ = classic.step(state, Observation(0.01 * k, np.radians(80.0), np.radians(ref)))
    assert list(classic.cache._entries) == [(np.radians(45.0), 0.01)]


def test_static_pre_gain_gives_unit_dc_gain_on_its_linear_model(classic):
    """Franklin-Powell N-bar: on the linear model at 45 deg, the loop with its observer settles at the reference."""
    g = classic.gains(np.radians(45.0), 0.01)
    lin = g.lin
    for ref_deg in (40.0, 50.0):
        x = lin.x_op.copy()
        st = (0.0, float(lin.x_op[1]), 0.0, 0.0)
        for _ in range(1500):
            obs = Observation(0.0, float(x[1]), np.radians(ref_deg))
            cmd, new, info = classic.step(PPState(st, np.radians(45.0)), obs)
            alpha = info["alpha"]
            st = new.estimate
            x = lin.x_op + lin.A @ (x - lin.x_op) + lin.B * (alpha - lin.alpha_op)
        assert np.degrees(x[1]) == pytest.approx(ref_deg, abs=1e-6)
        # the law in Franklin-Powell form: alpha = alpha_op + N-bar (theta_d - theta_op) - K (x - x_op)
        nbar = lin.alpha_op + g.Nbar * (np.radians(ref_deg) - lin.theta_op) - g.K @ (x - lin.x_op)
        assert alpha == pytest.approx(nbar, abs=1e-6)


def test_classic_on_the_full_plant_settles_with_the_offset_of_its_fixed_model(healthy, classic):
    """extension-45 on the nominal plant: converges without saturating; without a disturbance state the
    reduced model's error leaves a small offset that ``pp`` (disturbance state) does not have."""
    run = _run(healthy, "extension-45", controller=classic)
    m = tracking_metrics(run)
    assert m["settling_time_s"][0] is not None
    assert 0.05 < m["steady_state_error_deg"] < 2.0
    assert m["steady_state_error_deg"] > 10 * tracking_metrics(_run(healthy, "extension-45"))["steady_state_error_deg"]
    assert np.all(run.info["solver_ok"] == 1.0)
