"""``hosm`` (super-twisting on σ = ṡ + λ_σ s with a Levant observer), ``hosm-pcl`` and ``hosm-chapter``.

The design is checked against its own theory (the STA's sufficient conditions, the motion bounds,
the observer), then in closed loop on the full model: the chapter's claims on the nominal plant,
robustness to ±25 % in m, com, I, F_v, and the muscle side (one muscle at a time, no alternation,
no mechanical co-contraction, little chattering). Heavy sweeps are marked ``slow``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fesknee.control.base import Observation, ObservationBatch
from fesknee.control.hosm import LAM_MAX, HOSMConfig, design, design_gains, motion_bounds, release_time, sta_gains
from fesknee.control.registry import make_controller
from fesknee.model.params import ParameterError, load_subject
from fesknee.model.stimulation import current_for, fused_input
from fesknee.simulation.metrics import (
    antagonist_switches_per_s,
    chattering,
    mechanical_co_contraction,
)
from fesknee.studies.closed_loop import run_closed_loop
from fesknee.studies.scenarios import load_scenario

HEALTHY = load_subject("healthy")
SUBJECTS = ("healthy", "paraplegic1", "paraplegic2")
HEAVY = {"m": 1.25, "com": 1.25, "I": 1.25, "F_v": 0.75}  # (I x 0.75 would be no rigid shank: I < 0.5 m l^2)
LIGHT = {"m": 0.75, "com": 0.75, "I": 1.25, "F_v": 1.25}


def _run(name, scenario, plant=HEALTHY, model=None, safety="supervised"):
    return run_closed_loop(load_scenario(scenario), plant, controller=name, model=model or plant, safety=safety)


def _true_s(result, lam):
    """Eq. 15's s from the plant's own state (not the controller's estimate)."""
    return -result.states[:, 5] + lam * (result.theta_ref - result.states[:, 4])


def _forces(subject):
    return subject.quadriceps.max_force, subject.hamstrings.max_force


# ------------------------------------------------------------------------------------ the design


def _sta_converges(k1, k2, gamma, C, sigma0=1.0, T=4.0, dt=2e-5):
    """Integrate σ̇ = γ w + φ, w = -k1 |σ|^½ sign σ + ξ, ξ̇ = -k2 sign σ with the worst perturbation
    φ̇ = C sign σ (it pushes σ away from zero); return max |σ| over the last 10 % of [0, T]."""
    sigma, xi, phi = sigma0, 0.0, 0.0
    n = int(T / dt)
    tail = []
    for k in range(n):
        sg = math.copysign(1.0, sigma) if sigma != 0 else 0.0
        w = -k1 * math.sqrt(abs(sigma)) * sg + xi
        sigma += dt * (gamma * w + phi)
        xi -= dt * k2 * sg
        phi += dt * C * sg
        if k > 0.9 * n:
            tail.append(abs(sigma))
    return max(tail)


@pytest.mark.parametrize("gamma", [0.8, 1.0, 4 / 3])
def test_sta_gains_meet_levants_conditions_and_converge_for_every_gain(gamma):
    C, gmin, gmax = 50.0, 0.8, 4 / 3
    k1, k2 = sta_gains(C, gmin, gmax)
    assert k2 > C / gmin
    assert k1**2 >= 4 * C * gmax * (gmin * k2 + C) / (gmin**3 * (gmin * k2 - C)) - 1e-9
    assert _sta_converges(k1, k2, gamma, C) < 1e-3


def test_sta_without_the_integral_condition_does_not_converge():
    """The check above can fail: with k2 below C / Γm the worst perturbation wins."""
    C, gmin = 50.0, 0.8
    k1, _ = sta_gains(C, gmin, 4 / 3)
    assert _sta_converges(k1, 0.5 * C / gmin, gmin, C) > 0.1


def test_motion_bounds_match_the_critically_damped_response():
    # e(t) = E (1 + λt) e^{-λt}: sup|ė| = E λ / e, sup|ë| = E λ², sup|e⃛| = 2 E λ³ (at t = 0)
    E, lam = 0.7, 5.0
    w, a, j = motion_bounds(lam, lam * (1 + 1e-9), E)
    assert w == pytest.approx(E * lam / math.e, rel=1e-3)
    assert a == pytest.approx(E * lam**2, rel=1e-6)
    assert j == pytest.approx(2 * E * lam**3, rel=1e-6)


def test_gains_grow_with_the_declared_uncertainty():
    g = [design_gains(HEALTHY, HOSMConfig(uncertainty=u)) for u in (0.0, 0.1, 0.25, 0.4)]
    for a, b in zip(g[:-1], g[1:], strict=True):
        assert b.L > a.L and b.C > a.C and b.k1 > a.k1 and b.k2 > a.k2
        assert b.gamma_min < a.gamma_min and b.gamma_max > a.gamma_max
    assert g[0].gamma_min == g[0].gamma_max == 1.0
    assert all(np.isfinite([x.k1, x.k2, x.L, x.C]).all() for x in g)


def test_sliding_rates_follow_the_models_force_lag():
    """λ comes from the model's muscle, not a constant: a muscle half as fast gives half λ; a much faster
    one is held at the sampling's limit LAM_MAX."""

    def scaled(k):
        return HEALTHY.replace(
            **{
                f"{m}.{f}": getattr(getattr(HEALTHY, m), f) * k
                for m in ("quadriceps", "hamstrings")
                for f in ("contraction_rate", "relaxation_rate")
            }
        )

    base, slow, fast = design(HEALTHY).gains, design(scaled(0.5)).gains, design(scaled(3.0)).gains
    assert base.force_lag_rate == pytest.approx(fused_input(HEALTHY.quadriceps, 40.0)[0])
    assert base.lam == pytest.approx(base.force_lag_rate / 3) and base.lam_sigma == base.lam
    assert slow.lam == pytest.approx(base.lam / 2)
    assert fast.lam == LAM_MAX
    assert design(HEALTHY, lam=4.0).gains.lam == 4.0 and design(HEALTHY, lam=4.0).gains.lam_sigma == 4.0


def test_the_dwell_follows_the_models_release():
    """The release time is the model's: 3 / relaxation_rate for fesknee 0.1's box, the activation's decay now."""
    v0 = load_subject("healthy-v0").quadriceps
    assert release_time(v0, 40.0) == pytest.approx(3.0 / v0.relaxation_rate, rel=0.05)
    q = HEALTHY.quadriceps
    assert release_time(q, 40.0) > 5.0 / q.relaxation_rate  # the activation outlasts the pulse: not 1/u_r
    assert design(HEALTHY).gains.release_time == (release_time(q, 40.0), release_time(HEALTHY.hamstrings, 40.0))


@pytest.mark.parametrize(
    "option",
    [
        {"uncertainty": 0.95},
        {"uncertainty": float("nan")},
        {"lam": -1.0},
        {"lam": 0.0},
        {"sample_gain": 1.5},
        {"switch_alpha": -0.1},
        {"design_step_deg": 0.0},
        {"actuation": "current"},
    ],
)
def test_bad_options_are_refused_with_the_option_named(option):
    with pytest.raises(ValueError, match=next(iter(option))):
        design(HEALTHY, **option)


def test_unknown_options_are_refused():
    with pytest.raises(ValueError, match="no option"):
        make_controller("hosm", HEALTHY, gain=1.0)
    for name in ("hosm-pcl", "hosm-chapter", "pid"):
        with pytest.raises(ValueError, match="no option"):
            make_controller(name, HEALTHY, uncertainty=0.25)


# ------------------------------------------------------------------------------------ the protocol


def test_a_missing_sample_or_reference_stimulates_nothing_and_the_controller_recovers():
    c = design(HEALTHY)
    obs = Observation(0.0, math.pi / 2, math.radians(45))
    state = c.reset(obs)
    for k in range(30):
        _, state, _ = c.step(state, Observation(0.01 * k, math.pi / 2, math.radians(45)))
    for bad in (Observation(0.3, math.nan, math.radians(45)), Observation(0.3, math.pi / 2, math.nan)):
        cmd, after, info = c.step(state, bad)
        assert not cmd[0].on and not cmd[1].on
        assert all(math.isfinite(v) for v in info.values())
        assert all(np.isfinite(getattr(after, f)).all() for f in ("z0", "z1", "z2", "f_q", "f_h", "xi"))
    cmd, _, info = c.step(after, Observation(0.31, math.pi / 2, math.radians(45)))
    assert cmd[0].on and info["u"] > 0


def test_a_reset_without_a_sample_waits_for_the_first_one():
    c = design(HEALTHY)
    state = c.reset(Observation(0.0, math.nan, math.radians(45)))
    for k in range(3):
        cmd, state, info = c.step(state, Observation(0.01 * k, math.nan, math.radians(45)))
        assert not cmd[0].on and not cmd[1].on and info["u"] == 0.0
    fresh = c.reset(Observation(0.03, math.pi / 2, math.radians(45)))
    for k in range(3, 30):  # from the first sample on, as if it had been reset there
        obs = Observation(0.01 * k, math.pi / 2 - 0.002 * (k - 3), math.radians(45))
        cmd, state, info = c.step(state, obs)
        ref_cmd, fresh, ref_info = c.step(fresh, obs)
        assert cmd == ref_cmd and info["u"] == pytest.approx(ref_info["u"], abs=1e-12)


def test_batched_step_with_different_references_and_a_missing_sample_equals_scalar_steps():
    c = design(HEALTHY)
    refs = np.radians([45.0, 130.0, 60.0, 90.0])
    theta = np.radians([90.0, 90.0, 70.0, 95.0])
    scalar = [c.reset(Observation(0.0, theta[i], refs[i])) for i in range(4)]
    batch = c.reset_batch(ObservationBatch(0.0, theta, refs, np.zeros(4)))
    for k in range(80):
        th = theta + 0.002 * k * np.array([-1.0, 1.0, -0.5, 0.3])
        if k == 40:
            th[2] = np.nan
        cmds, batch, info = c.step_batch(batch, ObservationBatch(0.01 * k, th, refs, np.zeros(4)))
        for i in range(4):
            cmd, scalar[i], sinfo = c.step(scalar[i], Observation(0.01 * k, th[i], refs[i]))
            expected = [[x.current, x.pulse_width, x.frequency] for x in cmd]
            np.testing.assert_allclose(cmds[i], expected, rtol=0, atol=1e-9)
            assert info["u"][i] == pytest.approx(sinfo["u"], abs=1e-12)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.lists(st.floats(-0.5, 3.0), min_size=20, max_size=60),
    st.floats(0.0, 2.6),
    st.sampled_from(SUBJECTS),
)
def test_the_controller_itself_never_commands_both_muscles_nor_leaves_the_recruitment_range(angles, ref, subject):
    """Whatever the sensor says (jumps, out-of-range angles), one channel at most, alpha in [0, 1]."""
    s = load_subject(subject)
    c = design(s)
    state = c.reset(Observation(0.0, angles[0], ref))
    for k, th in enumerate(angles):
        cmd, state, info = c.step(state, Observation(0.01 * k, th, ref))
        assert not (cmd[0].on and cmd[1].on)
        assert -1.0 <= info["alpha"] <= 1.0 and all(math.isfinite(v) for v in info.values())
        for stim, muscle in zip(cmd, (s.quadriceps, s.hamstrings), strict=True):
            if stim.on:  # the current never asks for more than full recruitment
                assert stim.current <= current_for(1.0, stim.pulse_width, muscle) + 1e-9


# ------------------------------------------------------------------------------------ closed loop, nominal


@pytest.fixture(scope="module", params=SUBJECTS)
def nominal_steps(request):
    s = load_subject(request.param)
    return s, _run("hosm", "mpc-steps", s), _run("hosm", "hosm-steps", s)


def test_sliding_is_reached_within_1_5_s_of_each_step_on_the_plants_own_s(nominal_steps):
    s, mpc_steps, hosm_steps = nominal_steps
    lam = design(s).gains.lam
    for out in (mpc_steps, hosm_steps):
        times = out.metrics["sliding_time_s"]
        assert all(t is not None and t <= 1.5 for t in times), times
        r = out.result
        true_s = _true_s(r, lam)
        for step in np.nonzero(np.diff(r.theta_ref))[0] + 1:
            t0 = r.time[step]
            peak = np.max(np.abs(true_s[step : step + 20]))
            later = (r.time >= t0 + 1.5) & (r.time < min(t0 + 2.0, r.time[-1]))
            assert np.max(np.abs(true_s[later]), initial=0.0) < 0.1 * peak


def test_every_step_settles_within_1_5_s_without_overshoot_or_offset(nominal_steps):
    _, mpc_steps, hosm_steps = nominal_steps
    for out in (mpc_steps, hosm_steps):
        st_ = out.metrics["settling_time_s"]
        assert all(t is not None and t <= 1.5 for t in st_), st_
        assert out.metrics["overshoot_deg"] < 1.0
    assert mpc_steps.metrics["steady_state_error_deg"] < 0.1


def test_the_90_deg_holds_have_no_antagonist_alternation_and_no_co_contraction(nominal_steps):
    s, mpc_steps, hosm_steps = nominal_steps
    for out, holds in ((mpc_steps, [(0.0, 2.0)]), (hosm_steps, [(0.0, 1.0), (4.0, 6.0), (9.0, 10.0)])):
        for window in holds:
            assert antagonist_switches_per_s(out.run, window) <= 1.0 / (window[1] - window[0]) + 1e-9
        whole = mechanical_co_contraction(out.run, _forces(s))
        assert whole["co_contraction_time_s"] == 0.0
    for window in ((4.5, 6.0), (0.0, 1.0)):  # after the fall from 130 deg, and from rest: not one switch
        assert antagonist_switches_per_s(hosm_steps.run, window) == 0.0


def test_hamstrings_flex_and_quadriceps_extend_never_both(nominal_steps):
    _, mpc_steps, hosm_steps = nominal_steps
    for out in (mpc_steps, hosm_steps):
        assert out.metrics["co_activation_samples"] == 0
        assert not np.any((out.result.stim[:, 0, 0] > 0) & (out.result.stim[:, 1, 0] > 0))
    r = hosm_steps.result
    flex, ext = (r.time > 2.0) & (r.time < 4.0), (r.time > 7.0) & (r.time < 9.0)
    assert r.alpha[flex, 1].mean() > 0.05 and r.alpha[flex, 0].max() == 0.0
    assert r.alpha[ext, 0].mean() > 0.05 and r.alpha[ext, 1].max() == 0.0


def test_chattering_at_the_45_deg_hold_is_far_below_the_prescribed_convergence_variant():
    new = chattering(_run("hosm", "mpc-steps").run, (3.5, 6.0))
    old = chattering(_run("hosm-pcl", "mpc-steps").run, (3.5, 6.0))
    assert new["alpha_total_variation_per_s"] < 0.1 * old["alpha_total_variation_per_s"]
    assert old["alpha_dominant_frequency_hz"] is not None and old["alpha_oscillation_amplitude"] > 0.01
    assert (
        new["alpha_oscillation_amplitude"] is None
        or new["alpha_oscillation_amplitude"] < 0.1 * (old["alpha_oscillation_amplitude"])
    )


def test_the_observer_estimates_the_rate_and_the_mismatch_torque():
    """On a heavy plant (m x 1.2) the disturbance estimate at the 45 deg hold is the gravity torque
    the model lacks, 0.2 m g l cos 45 deg (within the muscle model's own error)."""
    plant = HEALTHY.with_scaled({"m": 1.2})
    out = _run("hosm", "mpc-steps", plant, model=HEALTHY)
    r, info = out.result, out.run.info
    hold = (r.time > 5.0) & (r.time < 6.0)
    seg = HEALTHY.segment
    expected = 0.2 * seg.mass * seg.gravity * seg.com_distance * math.cos(math.radians(45))
    assert np.mean(info["disturbance_Nm"][hold]) == pytest.approx(expected, abs=0.15 * expected)
    moving = (r.time > 2.05) & (r.time < 3.0)
    true_s = _true_s(r, design(HEALTHY).gains.lam)
    assert np.max(np.abs(info["s"][moving] - true_s[moving])) < 0.1 * np.max(np.abs(true_s[moving]))


# ------------------------------------------------------------------------------------ robustness


@pytest.mark.parametrize(
    "factors", [HEAVY, LIGHT, {**LIGHT, "I": 0.75, "F_v": 0.75}, {"m": 1.25, "com": 0.75, "I": 0.75, "F_v": 1.25}]
)
def test_corners_of_the_25_percent_box_succeed(factors):
    """The sweep's success rule (every step settled within 2 deg, steady-state error < 1 deg)."""
    out = _run("hosm", "mpc-steps", HEALTHY.with_scaled(factors), model=HEALTHY)
    m = out.metrics
    assert all(t is not None for t in m["settling_time_s"]) and m["steady_state_error_deg"] < 1.0
    assert mechanical_co_contraction(out.run, _forces(HEALTHY))["co_contraction_time_s"] == 0.0


def test_the_prescribed_convergence_variant_keeps_its_offset_on_a_heavy_plant():
    """Why ``hosm`` replaced it: without an integral action hosm-pcl leaves a degrees-large offset."""
    out = _run("hosm-pcl", "mpc-steps", HEALTHY.with_scaled(HEAVY), model=HEALTHY)
    assert out.metrics["steady_state_error_deg"] > 1.0


@pytest.mark.slow
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.sampled_from(SUBJECTS),
    st.tuples(*[st.floats(0.75, 1.25)] * 4),
    st.sampled_from(["mpc-steps", "extension-45"]),
)
def test_any_plant_within_25_percent_succeeds(subject, f, scenario):
    model = load_subject(subject)
    try:
        plant = model.with_scaled(dict(zip(("m", "com", "I", "F_v"), f, strict=True)))
    except ParameterError:  # no rigid shank: not a plant
        return
    out = _run("hosm", scenario, plant, model=model)
    m = out.metrics
    assert all(t is not None for t in m["settling_time_s"]) and m["steady_state_error_deg"] < 1.0


@pytest.mark.slow
@pytest.mark.parametrize("subject", SUBJECTS)
def test_every_corner_of_the_25_percent_box_succeeds_on_every_subject(subject):
    model = load_subject(subject)
    valid = 0
    for corner in np.ndindex(2, 2, 2, 2):
        f = {p: (0.75, 1.25)[c] for p, c in zip(("m", "com", "I", "F_v"), corner, strict=True)}
        try:
            plant = model.with_scaled(f)
        except ParameterError:  # no rigid shank (I < 0.5 m l^2): the sweep counts it as invalid_plant
            continue
        valid += 1
        m = _run("hosm", "mpc-steps", plant, model=model).metrics
        assert all(t is not None for t in m["settling_time_s"]) and m["steady_state_error_deg"] < 1.0, f
    assert valid >= 14


# ------------------------------------------------------------------------------------ the older variants


def test_hosm_pcl_is_the_former_default_and_meets_the_chapters_nominal_claims():
    # the raw chain: fesknee 0.1's default ran the chapter's unsupervised study; under the supervisor its
    # slew limit knocks this law's s out of the 10 % band after two steps (it still settles), the robust
    # hosm's not (test above)
    out = _run("hosm-pcl", "hosm-steps", safety="envelope")
    assert all(t is not None and t <= 1.5 for t in out.metrics["settling_time_s"])
    assert all(t is not None and t <= 1.5 for t in out.metrics["sliding_time_s"])
    assert out.metrics["co_activation_samples"] == 0


def test_hosm_chapter_does_not_converge_on_our_model():
    """Documented disagreement: the chapter's gains and current mapping give a limit cycle."""
    out = _run("hosm-chapter", "hosm-steps")
    assert out.metrics["rmse_deg"] > 20
    assert any(t is None for t in out.metrics["settling_time_s"])


def test_hosm_chapter_reports_the_recruitment_its_current_gives():
    """Its alpha is what its current recruits on the plant (|u| = 0.5 is 100 mA: full recruitment), not |u|."""
    out = _run("hosm-chapter", "extension-45")
    info, r = out.run.info, out.result
    delivered = r.alpha[:, 0] - r.alpha[:, 1]
    touched = {round(t, 6) for t, _ in out.run.events}  # samples where the envelope changed the command
    unclamped = np.array([round(t, 6) not in touched for t in r.time])
    assert unclamped.sum() > 100
    np.testing.assert_allclose(info["alpha"][unclamped], delivered[unclamped], atol=1e-9)
    assert np.max(np.abs(np.abs(info["alpha"]) - np.clip(np.abs(info["u"]), 0, 1))) > 0.1


# ------------------------------------------------------------------------------------ feedforward cost


@pytest.mark.parametrize("name", ["pid", "hosm-pcl"])
def test_the_feedforward_is_computed_once_per_reference_and_design(name, monkeypatch):
    """The holding request of a reference is computed once per design, whatever the run; the values
    are the feedforward's own, and a design without the cache gives the same commands."""
    import fesknee.control._batch as batch
    from fesknee.control.feedforward import holding_request

    calls = []
    monkeypatch.setattr(batch, "holding_request", lambda th, m, f: calls.append(th) or holding_request(th, m, f))
    c = make_controller(name, HEALTHY)
    refs = [math.radians(45)] * 10 + [math.radians(60)] * 10

    def run():
        state, out = c.reset(Observation(0.0, math.pi / 2, refs[0])), []
        for k, ref in enumerate(refs, start=1):
            cmd, state, _ = c.step(state, Observation(0.01 * k, math.pi / 2 - 0.01 * k, ref))
            out.append(cmd)
        assert state.holding[0] == pytest.approx(holding_request(refs[-1], HEALTHY, 40.0), abs=1e-15)
        return out

    first, second = run(), run()
    assert sorted(calls) == sorted(set(refs))  # 45 and 60, once each for both runs
    assert first == second and any(q.on for q, _ in first)
    c.cache._entries.clear()  # a pure cache: dropping it changes nothing but the count
    assert run() == first and len(calls) == 4
