"""Physics of the muscle-knee model (issue 2, "Must show"): the passive pendulum, signs, the muscle,
and the reduced model against the full one (the chapter's Fig. 11).

Angles are the chapter's flexion angles: 0 = full extension, 90 deg = rest (SPEC-NOTES 1).
"""

from __future__ import annotations

import tomllib

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from fesknee.model.knee import full_jacobians, full_rhs, mechanical_energy, passive_equilibrium
from fesknee.model.muscle import contractile_rates, force_length
from fesknee.model.params import load_subject, subject_path
from fesknee.model.stimulation import OFF, Stim, recruitment
from fesknee.simulation.open_loop import constant, simulate_open_loop
from fesknee.simulation.plant import muscle_timing, step_schedule
from fesknee.studies.open_loop import run_pendulum, run_reduced_vs_full
from fesknee.studies.scenarios import load_scenario

SUBJECTS = ("healthy", "paraplegic1", "paraplegic2")


def relaxed_input(subject):
    """The full model's input when neither muscle is stimulated."""
    return [-subject.quadriceps.relaxation_rate, 0.0, -subject.hamstrings.relaxation_rate, 0.0, 0.0]


# ---------------------------------------------------------------- independent pendulum (plain numpy)


def pendulum_constants(name):
    """(I, m g l, K_e, F_v) read straight from the shipped TOML file, not through fesknee's loader."""
    d = tomllib.loads(subject_path(name).read_text())
    seg, pas = d["segment"], d["passive"]
    return seg["inertia"], seg["mass"] * seg["gravity"] * seg["com_distance"], pas["stiffness"], pas["viscosity"]


def independent_pendulum(name, theta0_deg, t_eval):
    """I θ'' = m g l cos θ − K_e θ − F_v θ' (Eq. 11 in the flexion convention), DOP853 at rtol 1e-11."""
    inertia, mgl, ke, fv = pendulum_constants(name)

    def rhs(t, y):
        return np.array([y[1], (mgl * np.cos(y[0]) - ke * y[0] - fv * y[1]) / inertia])

    sol = solve_ivp(
        rhs,
        (t_eval[0], t_eval[-1]),
        [np.radians(theta0_deg), 0.0],
        method="DOP853",
        rtol=1e-11,
        atol=1e-12,
        t_eval=t_eval,
    )
    assert sol.success
    return np.degrees(sol.y[0])


def independent_rest_angle(name):
    """Root of m g l cos θ = K_e θ on (0, π): the passive rest angle [deg]."""
    _, mgl, ke, _ = pendulum_constants(name)
    return np.degrees(brentq(lambda th: mgl * np.cos(th) - ke * th, 0.0, np.pi, xtol=1e-14))


@pytest.fixture(scope="module")
def released_from_45(subjects):
    """10 s passive pendulum from 45 deg, 100 Hz, RK4, for each subject."""
    return {n: simulate_open_loop(subjects[n], duration=10.0, theta0_deg=45.0, method="rk4") for n in SUBJECTS}


def local_maxima(y):
    i = np.where((y[1:-1] > y[:-2]) & (y[1:-1] >= y[2:]))[0] + 1
    return i


# ---------------------------------------------------------------- passive pendulum


@pytest.mark.parametrize("name", SUBJECTS)
def test_rest_angle_is_a_little_under_90_deg(subjects, name):
    rest = np.degrees(passive_equilibrium(subjects[name]))
    assert rest == pytest.approx(independent_rest_angle(name), abs=1e-8)
    assert 87.5 < rest < 90.0  # K_e θ shifts the rest angle below 90 deg (healthy: 1.6 deg)


def test_healthy_rest_angle_shift_is_1_6_deg(healthy):
    assert 90.0 - np.degrees(passive_equilibrium(healthy)) == pytest.approx(1.6, abs=0.05)


@pytest.mark.parametrize("name", SUBJECTS)
def test_rest_equilibrium_jacobian_is_stable(subjects, name):
    s = subjects[name]
    x_rest = [0.0, 0.0, 0.0, 0.0, passive_equilibrium(s), 0.0]
    xdot = full_rhs(0.0, x_rest, relaxed_input(s), s)
    np.testing.assert_allclose(xdot, 0.0, atol=1e-9)
    A, _ = full_jacobians(x_rest, relaxed_input(s), s)
    eig = np.linalg.eigvals(A)
    assert np.all(eig.real < 0), eig
    # the pendulum pair: lightly damped, decay rate F_v / (2 I)
    pair = eig[np.abs(eig.imag) > 0]
    assert len(pair) == 2
    assert pair[0].real == pytest.approx(-s.passive.viscosity / (2 * s.segment.inertia), rel=1e-9)


@pytest.mark.parametrize("name", SUBJECTS)
def test_small_perturbation_from_rest_decays(subjects, name):
    s = subjects[name]
    rest = np.degrees(passive_equilibrium(s))
    res = simulate_open_loop(s, duration=10.0, theta0_deg=rest + 3.0)
    dev = np.abs(res.theta_deg - rest)
    early, late = dev[res.time < 2.0].max(), dev[res.time >= 8.0].max()
    assert early == pytest.approx(3.0, rel=1e-6)
    # linear theory: amplitude ~ exp(-F_v t / (2 I)); healthy: ~0.15 of the start after 8 s
    expected = np.exp(-s.passive.viscosity / (2 * s.segment.inertia) * 8.0)
    assert late < 1.3 * expected * early
    assert late > 0.5 * expected * early  # ... but only lightly damped, not overdamped


def test_healthy_released_from_45_overshoots_to_127_at_043_s(released_from_45):
    res = released_from_45["healthy"]
    first = local_maxima(res.theta_deg)[0]
    assert res.theta_deg[first] == pytest.approx(127.0, abs=1.0)
    assert res.time[first] == pytest.approx(0.43, abs=0.011)


def test_run_pendulum_metrics_report_the_first_swing(healthy):
    out = run_pendulum(load_scenario("pendulum"), healthy)
    assert out.metrics["theta0_deg"] == 45.0
    assert out.metrics["first_swing_peak_deg"] == pytest.approx(127.0, abs=1.0)
    assert out.metrics["first_swing_time_s"] == pytest.approx(0.43, abs=0.011)
    assert out.metrics["max_energy_increase_J"] == 0.0


@pytest.mark.parametrize("name", SUBJECTS)
def test_pendulum_keeps_oscillating_lightly_damped(released_from_45, subjects, name):
    res = released_from_45[name]
    rest = np.degrees(passive_equilibrium(subjects[name]))
    dev = res.theta_deg - rest
    peaks = local_maxima(dev)
    assert len(peaks) >= 10  # period ~0.85 s: at least ten swings in 10 s
    amp = dev[peaks]
    assert np.all(amp > 0) and np.all(np.diff(amp) < 0)  # every swing smaller than the one before
    delta = np.log(amp[:-1] / amp[1:])
    zeta = delta / np.sqrt(4 * np.pi**2 + delta**2)
    assert np.all((zeta > 0.01) & (zeta < 0.1)), zeta  # lightly damped
    assert np.abs(dev[res.time >= 9.0]).max() > 1.0  # still swinging after 9 s


@pytest.mark.parametrize("name", SUBJECTS)
def test_pendulum_matches_independent_integration(released_from_45, name):
    res = released_from_45[name]
    ref = independent_pendulum(name, 45.0, res.time)
    err = np.abs(res.theta_deg - ref).max()
    assert err < 0.1, f"{name}: max |θ_sim - θ_ref| = {err:.3g} deg"


@pytest.mark.parametrize("name", SUBJECTS)
def test_pendulum_from_flexion_matches_independent_integration(subjects, name):
    res = simulate_open_loop(subjects[name], duration=4.0, theta0_deg=140.0, method="rk4")
    ref = independent_pendulum(name, 140.0, res.time)
    assert np.abs(res.theta_deg - ref).max() < 0.1


@pytest.mark.parametrize("name", SUBJECTS)
@pytest.mark.parametrize("theta0", [30.0, 45.0, 130.0])  # swings that stay clear of the stops
def test_mechanical_energy_never_increases_without_stimulation(subjects, name, theta0):
    s = subjects[name]
    res = simulate_open_loop(s, duration=5.0, theta0_deg=theta0, period=0.002)
    assert np.all(res.states[:, :4] == 0.0)  # muscles stay relaxed
    th, om = res.states[:, 4], res.states[:, 5]
    assert np.degrees(th).min() > s.passive.extension_stop_deg and np.degrees(th).max() < s.passive.flexion_stop_deg
    energy = mechanical_energy(th, om, s)
    assert np.diff(energy).max() <= 1e-9
    # and it is lost exactly to the viscosity: E(0) - E(t) = ∫ F_v ω² dt
    dissipated = np.trapezoid(s.passive.viscosity * om**2, res.time)
    assert energy[0] - energy[-1] == pytest.approx(dissipated, rel=1e-4)
    assert energy[0] - energy[-1] > 0.1


def test_mechanical_energy_never_increases_when_a_joint_stop_engages(healthy):
    res = simulate_open_loop(healthy, duration=3.0, theta0_deg=155.0, period=0.001)
    energy = mechanical_energy(res.states[:, 4], res.states[:, 5], healthy)
    assert np.diff(energy).max() <= 1e-9


# ---------------------------------------------------------------- signs

STIM = Stim(current=40.0, pulse_width=300.0, frequency=40.0)


@pytest.mark.parametrize("name", SUBJECTS)
@pytest.mark.parametrize("muscle", ["quadriceps", "hamstrings"])
def test_stimulation_signs(subjects, name, muscle):
    s = subjects[name]
    sched = constant(quadriceps=STIM) if muscle == "quadriceps" else constant(hamstrings=STIM)
    passive = simulate_open_loop(s, duration=1.0, theta0_deg=90.0)
    active = simulate_open_loop(s, sched, duration=1.0, theta0_deg=90.0)
    diff = active.theta_deg - passive.theta_deg
    own, other = (active.force_q, active.force_h) if muscle == "quadriceps" else (active.force_h, active.force_q)
    assert own[-1] > 10.0 and np.all(other == 0.0)
    if muscle == "quadriceps":  # extends: θ decreases
        assert np.all(diff[1:] < 0) and diff[-1] < -10.0
    else:  # flexes: θ increases
        assert np.all(diff[1:] > 0) and diff[-1] > 10.0


@pytest.mark.parametrize("name", SUBJECTS)
def test_torque_signs_in_the_right_hand_side(subjects, name):
    s = subjects[name]
    rest = passive_equilibrium(s)
    u = relaxed_input(s)
    base = full_rhs(0, [0, 0, 0, 0, rest, 0], u, s)[5]
    quad = full_rhs(0, [0, 0, 100.0, 0, rest, 0], u, s)[5]
    ham = full_rhs(0, [0, 0, 0, 100.0, rest, 0], u, s)[5]
    assert base == pytest.approx(0.0, abs=1e-9)
    assert quad == pytest.approx(-s.geometry.pulley_radius * 100.0 / s.segment.inertia, rel=1e-12)
    assert ham > 0
    # gravity flexes the knee above the rest angle's extension side and extends it beyond
    assert full_rhs(0, [0, 0, 0, 0, np.radians(45), 0], u, s)[5] > 0
    assert full_rhs(0, [0, 0, 0, 0, np.radians(135), 0], u, s)[5] < 0


# ---------------------------------------------------------------- the muscle


def integrate_muscle(muscle, segments, eps_dot=0.0, x0=(0.0, 0.0)):
    """Integrate Eq. 6 alone over ``segments`` [(duration, u_ch, alpha), ...]; returns (K, F) samples."""
    x = np.array(x0, float)
    out = [x]
    for dur, u, a in segments:
        sol = solve_ivp(
            lambda t, y, u=u, a=a: np.array(contractile_rates(y[0], y[1], u, a, eps_dot, muscle), float),
            (0.0, dur),
            x,
            method="DOP853",
            rtol=1e-10,
            atol=1e-9,
            max_step=dur / 4,
        )
        out.extend(sol.y.T[1:])
        x = sol.y[:, -1]
    return np.array(out)


@pytest.mark.parametrize("part", ["quadriceps", "hamstrings"])
@pytest.mark.parametrize("alpha", [0.1, 0.5, 1.0])
@pytest.mark.parametrize("u_ch", [5.0, 20.0, 80.0])
def test_isometric_tetanus_converges_to_alpha_k0_and_alpha_F0(healthy, part, alpha, u_ch):
    m = getattr(healthy, part)
    K, F = integrate_muscle(m, [(30.0 / u_ch, u_ch, alpha)])[-1]
    assert pytest.approx(alpha * m.max_stiffness, rel=1e-6) == K
    assert pytest.approx(alpha * m.max_force, rel=1e-6) == F


def schedule_segments(muscle, period, T, alpha, last=-np.inf):
    """The plant's own chemical input for one muscle: [(duration, u_ch, alpha), ...] over T seconds.

    A train of period ``period`` (None: off) after a last pulse at ``last`` (relative): what
    :func:`~fesknee.simulation.plant.step_schedule` gives the integrator, step by step.
    """
    sch = step_schedule(T, (last, -np.inf), (period, None), (muscle_timing(muscle),) * 2, 2e-3)
    return [
        (h, u, alpha if src != 0 else 0.0) for h, u, src in zip(sch.h, sch.u_ch[:, 0], sch.source[:, 0], strict=True)
    ], sch


@pytest.mark.parametrize("part", ["quadriceps", "hamstrings"])
@pytest.mark.parametrize("alpha,l_bar,freq", [(0.3, 1.0, 40.0), (1.0, 0.85, 25.0), (0.7, 1.15, 60.0)])
@pytest.mark.parametrize("name", ["healthy", "healthy-v0"])
def test_force_bounded_by_alpha_F0_fl_under_a_pulse_train_then_decays(part, alpha, l_bar, freq, name):
    m = getattr(load_subject(name), part)
    fl = float(force_length(l_bar, m.force_length_width))
    on_segments, sch = schedule_segments(m, 1.0 / freq, 0.6, alpha * fl)
    on = integrate_muscle(m, on_segments)
    K, F = on[:, 0], on[:, 1]
    assert F.max() <= alpha * fl * m.max_force * (1 + 1e-9)
    assert K.max() <= alpha * fl * m.max_stiffness * (1 + 1e-9)
    assert F.min() >= 0.0 and K.min() >= 0.0
    assert F[-1] > 0.5 * alpha * fl * m.max_force  # it did contract
    off_segments, _ = schedule_segments(m, None, 3.0, alpha * fl, last=sch.last_pulse[0] - 0.6)
    off = integrate_muscle(m, off_segments, x0=on[-1])
    assert off[:, 1].max() <= alpha * fl * m.max_force * (1 + 1e-9)
    # at the end of each whole step (a step ends in relaxation: split steps contract, then relax)
    x, ends, t = on[-1], [], 0.0
    for seg in off_segments:
        if t > 0.4:  # the first 0.4 s after the train: the force has fallen under 1 % by then
            break
        x, t = integrate_muscle(m, [seg], x0=x)[-1], t + seg[0]
        if seg[1] < 0:
            ends.append(x[1])
    ends = np.array(ends)
    assert ends[-1] < 0.01 * F[-1] or m.relaxation_rate < 10  # (v0 relaxes at 5/s: slower)
    peak = int(np.argmax(ends))  # the last pulse's activation may still add force for a while ...
    assert np.all(np.diff(ends[peak:]) <= 1e-12 * m.max_force)  # ... then the force relaxes monotonically
    assert off[-1, 1] < 1e-5 * F[-1]  # ... to zero


@pytest.mark.parametrize(
    "quad,ham,theta0",
    [
        (Stim(60, 300, 40), OFF, 90.0),
        (OFF, Stim(60, 300, 40), 90.0),
        (Stim(100, 300, 60), OFF, 45.0),
        (Stim(35, 300, 40), Stim(35, 300, 40), 90.0),
        (Stim(90, 300, 30), OFF, 130.0),
    ],
)
def test_full_model_forces_bounded_by_alpha_F0_and_decay_after_stimulation(healthy, quad, ham, theta0):
    res = simulate_open_loop(healthy, constant(quad, ham, stop=1.5), duration=4.5, theta0_deg=theta0, period=0.002)
    for F, K, stim, m in (
        (res.force_q, res.states[:, 0], quad, healthy.quadriceps),
        (res.force_h, res.states[:, 1], ham, healthy.hamstrings),
    ):
        alpha = recruitment(stim.current, stim.pulse_width, m) if stim.on else 0.0
        assert F.min() >= 0.0 and K.min() >= 0.0
        # a lengthening muscle may exceed alpha F0 (force-velocity), never alpha F0 times the eccentric asymptote
        assert F.max() <= alpha * m.max_force * m.eccentric_force_ratio * (1 + 1e-9)
        if stim.on:
            assert F[res.time < 1.5].max() > 0.3 * alpha * m.max_force
            after = res.time >= 1.5
            peak = int(np.argmax(F[after]))
            assert res.time[after][peak] < 1.5 + 0.2  # the last pulse's activation is spent within 0.2 s ...
            assert np.all(np.diff(F[after][peak:]) <= 1e-9)  # ... and then the force only falls
            assert F[-1] < 1e-4 * F.max()
        else:
            assert F.max() == 0.0


# ---------------------------------------------------------------- reduced versus full (Fig. 11)


@pytest.fixture(scope="module")
def fig11(healthy):
    """The shipped reduced-vs-full scenario (40 Hz, 5 s), and the same at 60 and 100 Hz (2 s)."""
    sc = load_scenario("reduced-vs-full")
    runs = {40.0: run_reduced_vs_full(sc, healthy)}
    for f in (60.0, 100.0):
        fused = sc.model_copy(update={"quadriceps": sc.quadriceps.model_copy(update={"frequency": f})})
        runs[f] = run_reduced_vs_full(fused, healthy, duration=2.0)
    return runs


def ripple_amplitude(result, freq):
    """Amplitude of the full model's force at ``freq`` (last second at 1 kHz), relative to its mean."""
    f = result.force_q[-1000:]
    t = result.time[-1000:]
    f = f - np.polyval(np.polyfit(t, f, 1), t)
    spec = 2 * np.abs(np.fft.rfft(f)) / len(f)
    freqs = np.fft.rfftfreq(len(f), t[1] - t[0])
    return spec[np.argmin(np.abs(freqs - freq))] / result.force_q[-1000:].mean()


def test_fig11_scenario_is_the_documented_one(fig11):
    sc = load_scenario("reduced-vs-full")
    assert (sc.quadriceps.current, sc.quadriceps.pulse_width, sc.quadriceps.frequency) == (35.0, 300.0, 40.0)
    assert sc.hamstrings is None and sc.theta0_deg == 90.0
    assert fig11[40.0].metrics["alpha"] == pytest.approx(recruitment_by_definition(35.0, 300.0, "healthy"), rel=1e-12)


def recruitment_by_definition(current, pw, name):
    """alpha from the subject file's numbers by the definitions of docs/model.md 6, written out here:
    Weiss's law raises the threshold and saturation charges to Q (1 + PW/T_ch); smoothstep between them."""
    q = tomllib.loads(subject_path(name).read_text())["quadriceps"]
    grow = 1 + pw * q["inverse_chronaxie"] / 1000
    lo, hi = q["threshold_charge"] * grow, q["saturation_charge"] * grow
    x = min(1.0, max(0.0, (current * pw / 1000 - lo) / (hi - lo)))
    lam = q["recruitment_smoothness"]
    return (1 - lam) * x + lam * (3 * x**2 - 2 * x**3)


def test_fig11_reduced_follows_full_angle_and_force(fig11):
    out = fig11[40.0]
    full, red = out.result, out.others["reduced"]
    assert np.array_equal(full.time, red.time)
    dth = np.abs(full.theta_deg - red.theta_deg).max()
    assert dth < 3.0 and out.metrics["max_angle_difference_deg"] == pytest.approx(dth)
    settled = full.time >= 0.5
    f_full, f_red = full.force_q[settled], red.force_q[settled]
    assert np.max(np.abs(f_full - f_red)) / f_red.mean() < 0.10
    assert out.metrics["max_force_difference_percent"] < 10.0
    # the knee did extend: a real movement, not two flat lines
    assert full.theta_deg.min() < 75.0


def test_fig11_resolved_sv_beats_the_chapters_sv(fig11):
    m = fig11[40.0].metrics
    assert m["max_angle_difference_deg"] < m["max_angle_difference_deg_chapter_sv"]
    assert m["max_force_difference_percent"] < m["max_force_difference_percent_chapter_sv"]


def test_fig11_full_model_shows_ripple_at_the_stimulation_frequency(fig11):
    out = fig11[40.0]
    assert out.metrics["ripple_peak_hz"] == pytest.approx(40.0, abs=1.0)
    assert out.metrics["ripple_percent_of_force"] > 1.0
    fine = out.others["full_1kHz"]
    assert ripple_amplitude(fine, 40.0) > 0.002  # > 0.2 % of the mean force, at 40 Hz itself
    assert ripple_amplitude(fine, 40.0) > 10 * ripple_amplitude(fine, 33.0)


def test_ripple_fades_as_the_frequency_rises_and_the_reduced_model_closes_in(fig11):
    """The activation decays between pulses at every frequency, less the shorter the period (docs/model.md 6)."""
    amp = {f: ripple_amplitude(fig11[f].others["full_1kHz"], f) for f in (40.0, 60.0, 100.0)}
    assert amp[40.0] > 1.5 * amp[60.0] > 1.5 * 1.5 * amp[100.0]
    assert fig11[100.0].metrics["ripple_percent_of_force"] < 0.5
    # fused input: the reduced model matches the force better and better
    err = {f: fig11[f].metrics["max_force_difference_percent"] for f in (40.0, 60.0, 100.0)}
    assert err[100.0] < err[60.0] < err[40.0] and err[100.0] < 1.0
    assert fig11[100.0].metrics["max_angle_difference_deg"] < 0.5


@pytest.mark.slow
@pytest.mark.parametrize("name", ["paraplegic1", "paraplegic2"])
def test_fig11_reduced_follows_full_for_the_other_subjects(subjects, name):
    m = run_reduced_vs_full(load_scenario("reduced-vs-full"), subjects[name]).metrics
    assert m["max_angle_difference_deg"] < 3.0 and m["max_force_difference_percent"] < 10.0
    assert m["ripple_peak_hz"] == pytest.approx(40.0, abs=1.0) and m["ripple_percent_of_force"] > 0.5
