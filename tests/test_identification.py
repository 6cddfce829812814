"""Identification (issue 4): kinematics, pendulum least squares, anthropometry, geometry, force-length, CLI.

Every random input has a seed. The recovery tests run the whole path a lab would:
synthetic Vicon-style markers (mm, 50 Hz, 1 mm noise) written as C3D and CSV,
read back, knee angle, filtering, least squares on Eq. 11.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from fesknee.cli.app import app
from fesknee.identification.anthropometry import DE_LEVA, de_leva_shank_foot
from fesknee.identification.force_length import fit_force_length, isometric_force
from fesknee.identification.geometry_fit import cross_validate_geometry, fit_geometry
from fesknee.identification.io import InputError
from fesknee.identification.kinematics import derivatives, detect_release, knee_angle, lowpass, thigh_inclination
from fesknee.identification.pendulum.fit import clinical_metrics, fit_linear, simulate_pendulum
from fesknee.identification.pendulum.io import GapWarning, read_recording, write_c3d, write_csv
from fesknee.identification.pendulum.synth import synth_pendulum
from fesknee.model.geometry import hamstrings_length, quadriceps_length
from fesknee.model.params import load_subject
from fesknee.simulation.open_loop import simulate_open_loop

SUBJECTS = ("healthy", "paraplegic1", "paraplegic2")
TABLE3 = {  # chapter's Table 3: F_v, sd %, K_e, sd %
    "healthy": (0.0838, 6.4845, 0.17, 2.266),
    "paraplegic1": (0.0659, 13.3589, 0.1095, 6.0050),
    "paraplegic2": (0.0897, 10.6973, 0.0529, 10.1739),
}
runner = CliRunner()


def _seg_args(subject):
    s = subject.segment
    return ["--inertia", str(s.inertia), "--mass", str(s.mass), "--com", str(s.com_distance)]


@pytest.fixture(scope="module")
def trials(tmp_path_factory):
    """One synthetic trial per subject (50 Hz, 1 mm noise, two 3-frame gaps), as C3D and CSV."""
    d = tmp_path_factory.mktemp("trials")
    out = {}
    for i, name in enumerate(SUBJECTS):
        subject = load_subject(name)
        trial = synth_pendulum(subject, theta0_deg=45.0, noise_mm=1.0, rate=50.0, duration=20.0, seed=10 + i)
        out[name] = (subject, trial, write_c3d(trial, d / f"{name}.c3d"), write_csv(trial, d / f"{name}.csv"))
    return out


# --------------------------------------------------------------------------- kinematics


@given(
    theta=st.floats(-5, 150),
    alpha=st.floats(-25, 25),
    off=st.tuples(*[st.floats(-2000, 2000)] * 3),
    L1=st.floats(300, 500),
    L2=st.floats(350, 500),
)
def test_knee_angle_and_inclination_from_markers(theta, alpha, off, L1, L2):
    # a flexed frame alongside fixes the sagittal plane's orientation (as any pendulum trial does)
    a, th = np.radians(alpha), np.radians(np.array([theta, 90.0]))
    knee = np.tile(np.array(off), (2, 1))
    hip = knee + L1 * np.array([-np.cos(a), 0, np.sin(a)])
    phi = -a - th
    ankle = knee + L2 * np.column_stack([np.cos(phi), 0 * phi, np.sin(phi)])
    assert knee_angle(hip, knee, ankle)[0] == pytest.approx(theta, abs=1e-6)
    assert thigh_inclination(hip, knee)[0] == pytest.approx(alpha, abs=1e-6)


def test_derivatives_are_fourth_order_accurate():
    t = np.arange(0, 10, 0.02)
    w = 2 * np.pi * 1.2
    v, a = derivatives(np.sin(w * t), 50.0)
    assert np.max(np.abs(v[2:-2] - w * np.cos(w * t[2:-2]))) / w < 2e-4
    assert np.max(np.abs(a[2:-2] + w**2 * np.sin(w * t[2:-2]))) / w**2 < 2e-4


def test_lowpass_is_zero_phase_and_rejects_bad_cutoff():
    t = np.arange(0, 10, 0.02)
    x = np.sin(2 * np.pi * 1.2 * t)
    y = lowpass(x + 0.3 * np.sin(2 * np.pi * 15 * t), 50.0, 5.0)
    lag = np.argmax(np.correlate(y[100:-100], x[100:-100], "full")) - (len(t) - 201)
    assert lag == 0 and np.max(np.abs(y[50:-50] - x[50:-50])) < 0.01
    with pytest.raises(ValueError, match="cutoff"):
        lowpass(x, 50.0, 30.0)


@pytest.mark.parametrize("hold", [0.5, 1.0, 2.0])
def test_release_detected_within_two_frames(hold):
    s = load_subject("healthy")
    trial = synth_pendulum(s, duration=8.0, noise_mm=1.0, seed=3, hold=hold)
    th = knee_angle(*(trial.points[k] for k in trial.labels))
    assert detect_release(trial.time, th, 50.0) == pytest.approx(trial.truth["release_time"], abs=0.041)


def test_no_release_in_a_still_recording():
    t = np.arange(0, 10, 0.02)
    with pytest.raises(ValueError, match="no release found"):
        detect_release(t, 88 + 0.2 * np.sin(t), 50.0)


# --------------------------------------------------------------------------- pendulum model


def test_pendulum_simulator_matches_the_full_model(healthy):
    """The identification's Eq. 11 integrator against fesknee's full model with no stimulation."""
    res = simulate_open_loop(healthy, duration=5.0, theta0_deg=45.0, period=0.02)
    th = simulate_pendulum(
        res.time,
        np.radians(45),
        0.0,
        healthy.segment,
        "chapter",
        (healthy.passive.viscosity, healthy.passive.stiffness),
    )
    assert np.max(np.abs(np.degrees(th) - res.theta_deg)) < 1e-3
    assert np.degrees(th).max() == pytest.approx(127.0, abs=1.0)  # SPEC-NOTES 1


def test_noise_free_fit_is_exact_in_the_limit(healthy):
    t = np.arange(0, 20, 0.005)
    th = np.degrees(simulate_pendulum(t, np.radians(45), 0.0, healthy.segment, "chapter", (0.0838, 0.17)))
    th = np.concatenate([np.full(400, 45.0), th])
    t = np.arange(len(th)) * 0.005
    fit = fit_linear(t, th, healthy.segment, cutoff=10.0)
    assert fit.params["F_v"] == pytest.approx(0.0838, rel=0.01)
    assert fit.params["K_e"] == pytest.approx(0.17, rel=0.002)
    assert fit.fit_rmse_deg < 0.05


# --------------------------------------------------------------------------- recovery (Must show)


@pytest.mark.parametrize("name", SUBJECTS)
@pytest.mark.parametrize("fmt", ["c3d", "csv"])
def test_recovery_within_10_percent_through_c3d_and_csv(trials, name, fmt):
    subject, trial, c3d, csv = trials[name]
    rec = read_recording(c3d if fmt == "c3d" else csv)
    assert rec.kind == ("c3d" if fmt == "c3d" else "csv-markers")
    fit = fit_linear(rec.time, rec.theta_deg, subject.segment)
    Fv, sdF, Ke, sdK = TABLE3[name]
    assert fit.params["F_v"] == pytest.approx(Fv, rel=0.10)
    assert fit.params["K_e"] == pytest.approx(Ke, rel=0.10)
    # the reported sd (residual covariance, like Table 3) is of the chapter's order
    assert sdF / 4 < fit.sd_percent["F_v"] < 4 * sdF
    assert sdK / 4 < fit.sd_percent["K_e"] < 4 * sdK
    assert fit.fit_rmse_deg < 1.0
    assert abs(fit.release_time - trial.truth["release_time"]) <= 0.041


@pytest.mark.parametrize("name", SUBJECTS)
def test_c3d_and_csv_give_the_same_answer(trials, name):
    subject, _, c3d, csv = trials[name]
    a = read_recording(c3d)
    b = read_recording(csv)
    assert np.max(np.abs(a.theta_deg - b.theta_deg)) < 1e-3  # CSV keeps 1e-4 mm
    fa, fb = (fit_linear(r.time, r.theta_deg, subject.segment) for r in (a, b))
    assert fa.params["K_e"] == pytest.approx(fb.params["K_e"], rel=1e-3)


@pytest.mark.parametrize("seed", range(4))
def test_recovery_holds_over_seeds_paraplegic2(seed):
    """The hardest case: K_e = 0.0529 N m/rad shifts the rest angle by only 0.43 deg."""
    s = load_subject("paraplegic2")
    trial = synth_pendulum(s, noise_mm=1.0, seed=100 + seed)
    th = knee_angle(*(trial.points[k] for k in trial.labels))
    fit = fit_linear(trial.time, th, s.segment)
    assert fit.params["K_e"] == pytest.approx(0.0529, rel=0.10)
    assert fit.params["F_v"] == pytest.approx(0.0897, rel=0.10)


@given(Fv=st.floats(0.04, 0.5), Ke=st.floats(0.05, 2.0), theta0=st.floats(25.0, 60.0), seed=st.integers(0, 10**6))
@settings(max_examples=15, derandomize=True)
def test_recovery_property_over_parameters_and_release_angles(Fv, Ke, theta0, seed):
    s = load_subject("paraplegic1").replace(**{"passive.viscosity": Fv, "passive.stiffness": Ke})
    trial = synth_pendulum(s, theta0_deg=theta0, noise_mm=1.0, seed=seed)
    fit = fit_linear(trial.time, knee_angle(*(trial.points[k] for k in trial.labels)), s.segment)
    assert fit.params["F_v"] == pytest.approx(Fv, rel=0.10)
    assert fit.params["K_e"] == pytest.approx(Ke, rel=0.10)


def test_synthetic_trials_are_deterministic(healthy):
    a = synth_pendulum(healthy, duration=3, seed=5, gaps=1)
    b = synth_pendulum(healthy, duration=3, seed=5, gaps=1)
    c = synth_pendulum(healthy, duration=3, seed=6, gaps=1)
    assert all(np.array_equal(a.points[k], b.points[k], equal_nan=True) for k in a.labels)
    assert not np.allclose(a.points["ANKLE"], c.points["ANKLE"], equal_nan=True)


def test_synthetic_trial_is_a_seated_subject(healthy):
    tr = synth_pendulum(healthy, noise_mm=0.0, duration=2)
    hip, knee, ankle = (tr.points[k] for k in ("HIP", "KNEE", "ANKLE"))
    assert np.all(hip[:, 0] < knee[:, 0]) and np.allclose(hip[:, 2], knee[:, 2])  # behind, thigh horizontal
    assert np.all(ankle[0, 2] < knee[0, 2] - 400)  # hanging at rest first, in mm
    assert np.allclose(ankle[:, 1], knee[:, 1])  # sagittal plane


# --------------------------------------------------------------------------- clinical metrics


def test_clinical_metrics_of_the_chapter_healthy_subject(healthy):
    tr = synth_pendulum(healthy, noise_mm=0.0, tremor_deg=0.0, duration=30.0)
    m = clinical_metrics(tr.time, tr.truth["theta_deg"], tr.truth["release_time"])
    assert m["first_swing_deg"] == pytest.approx(127.0 - 45.0, abs=1.0)
    assert m["plateau_deg"] == pytest.approx(88.4, abs=0.3)  # 90 deg minus the K_e shift (SPEC-NOTES 1)
    assert m["relaxation_index"] == pytest.approx(82.0 / (1.6 * 43.4), rel=0.03)
    assert 10 <= m["n_oscillations"] <= 30


def test_more_damping_fewer_oscillations(healthy):
    def n_osc(Fv):
        tr = synth_pendulum(healthy.replace(**{"passive.viscosity": Fv}), noise_mm=0.0, duration=20.0)
        return clinical_metrics(tr.time, tr.truth["theta_deg"], tr.truth["release_time"])

    lo, hi = n_osc(0.08), n_osc(0.8)
    assert hi["n_oscillations"] < lo["n_oscillations"]
    assert hi["first_swing_deg"] < lo["first_swing_deg"]
    assert hi["relaxation_index"] < lo["relaxation_index"]


# --------------------------------------------------------------------------- anthropometry


def test_de_leva_fractions_and_table2_lever():
    p = de_leva_shank_foot(80.0, 1.80, "male")
    assert p.mass == pytest.approx(80 * (0.0433 + 0.0137))
    assert p.shank_length == pytest.approx(1.80 * 434.0 / 1741.0)
    # Table 2's healthy l (19.46 cm) is the shank's own centre of mass for 1.75 m
    assert de_leva_shank_foot(85.7, 1.75, include_foot=False).com_distance == pytest.approx(0.1946, abs=0.001)
    assert DE_LEVA["female"]["shank"]["mass"] > DE_LEVA["male"]["shank"]["mass"]
    with pytest.raises(ValueError, match="metres"):
        de_leva_shank_foot(80, 180)


@given(m=st.floats(30, 150), h=st.floats(1.3, 2.1), sex=st.sampled_from(["male", "female"]))
def test_de_leva_scales(m, h, sex):
    a, b = de_leva_shank_foot(m, h, sex), de_leva_shank_foot(2 * m if 2 * m <= 250 else m, h, sex)
    assert a.com_distance == pytest.approx(b.com_distance)  # l does not depend on mass
    c = de_leva_shank_foot(m, min(h * 1.1, 2.5), sex)
    assert c.inertia > a.inertia and c.com_distance > a.com_distance
    assert 0 < a.com_distance < a.shank_length


# --------------------------------------------------------------------------- geometry (Table 1)

TABLE1 = (0.3726, 0.0397, 0.0401, 0.0648)


def _reference_lengths(seed, noise_m=5e-4):
    """Table 1 geometry, with the real path's smooth deviation from Eq. 1-2 (< 1 mm) and 0.5 mm noise."""
    rng = np.random.default_rng(seed)
    th = np.arange(0.0, 121.0, 5.0)
    x = np.radians(th)
    lq = quadriceps_length(x, TABLE1) + 8e-4 * np.sin(x) ** 2 + rng.normal(0, noise_m, x.size)
    lh = hamstrings_length(x, TABLE1) - 6e-4 * np.sin(x) ** 2 + rng.normal(0, noise_m, x.size)
    return th, lq, lh


@pytest.mark.parametrize("seed", range(3))
def test_geometry_recovered_with_sd_below_4_percent_cross_validated(seed):
    th, lq, lh = _reference_lengths(seed)
    fit = fit_geometry(th, lq, lh)
    assert fit.converged
    assert max(fit.sd_percent) < 4.0
    for got, want in zip(fit.values, TABLE1, strict=True):
        assert got == pytest.approx(want, rel=0.05)
    cv = cross_validate_geometry(th, lq, lh, folds=5, seed=seed)
    assert cv["rmse_mm"] < 1.5 * fit.rmse_mm + 0.2  # no overfitting: held-out angles predicted as well
    assert max(cv["param_spread_percent"]) < 10


def test_geometry_rejects_millimetres():
    th, lq, lh = _reference_lengths(0)
    with pytest.raises(ValueError, match="millimetres"):
        fit_geometry(th, 1000 * lq, 1000 * lh)


# --------------------------------------------------------------------------- force-length (Eq. 12)


@given(b=st.floats(0.15, 0.8), F=st.floats(100, 2000), seed=st.integers(0, 100))
@settings(max_examples=20, derandomize=True)
def test_force_length_width_recovered_within_its_sd(b, F, seed):
    """The quadriceps spans only l/L0 = 0.87-1.06 over 10-130 deg: a wide b_l is weakly identified,
    and the reported sd says so; the estimate is within 4 sd (and within 10 % when b_l <= 0.3)."""
    g = load_subject("healthy").geometry
    th = np.arange(10.0, 131.0, 10.0)
    y = isometric_force(th, g, "quadriceps", F, b)
    y = y * (1 + np.random.default_rng(seed).normal(0, 0.01, th.size))
    fit = fit_force_length(th, y, g, "quadriceps")
    assert abs(fit["b_l"] - b) <= 4 * fit["b_l_sd_percent"] / 100 * fit["b_l"] + 1e-9
    if b <= 0.3:
        assert fit["b_l"] == pytest.approx(b, rel=0.1)
    assert fit["F_max"] == pytest.approx(F, rel=0.05)


def test_force_length_from_torques_hamstrings():
    from fesknee.model.geometry import hamstrings_moment_arm

    g = load_subject("healthy").geometry
    th = np.arange(20.0, 131.0, 10.0)
    torque = isometric_force(th, g, "hamstrings", 700.0, 0.4) * hamstrings_moment_arm(np.radians(th), g)
    fit = fit_force_length(th, torque, g, "hamstrings", kind="torque")
    assert fit["b_l"] == pytest.approx(0.4, rel=1e-3) and fit["converged"]


# --------------------------------------------------------------------------- input errors and gaps


def test_gaps_are_interpolated_with_a_warning(healthy):
    trial = synth_pendulum(healthy, seed=21, gaps=3, gap_frames=4)
    assert any(np.isnan(p).any() for p in trial.points.values())
    with pytest.warns(GapWarning, match="interpolated"):
        rec = read_recording(write_c3d(trial, _tmp("gaps.c3d")))
    assert np.all(np.isfinite(rec.theta_deg)) and rec.notes
    fit = fit_linear(rec.time, rec.theta_deg, healthy.segment)
    assert fit.params["K_e"] == pytest.approx(0.17, rel=0.1)


def _tmp(name):
    import tempfile
    from pathlib import Path

    return Path(tempfile.mkdtemp()) / name


def _run_rejected(tmp_path, args, match):
    out, toml, png = tmp_path / "r.json", tmp_path / "s.toml", tmp_path / "f.png"
    res = runner.invoke(app, args + ["--out", str(out), "--subject-out", str(toml), "--figure", str(png)])
    assert res.exit_code == 2, res.output
    assert isinstance(res.exception, SystemExit)  # a clean exit, not an exception escaping the command
    err = res.stderr.strip()
    assert len(err.splitlines()) == 1
    assert match in err, err
    assert not out.exists() and not toml.exists() and not png.exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []
    return err


@pytest.fixture
def bad_files(tmp_path, healthy):
    trial = synth_pendulum(healthy, seed=4, duration=12.0)
    return tmp_path, trial


def test_missing_marker_label(bad_files, healthy):
    d, trial = bad_files
    f = write_c3d(trial, d / "t.c3d")
    err = _run_rejected(
        d,
        ["identify", "pendulum", str(f), "--markers", "RHIP,KNEE,ANKLE", *_seg_args(healthy)],
        "marker 'RHIP' not found",
    )
    assert "HIP, KNEE, ANKLE" in err


def test_wrong_units(bad_files, healthy):
    d, trial = bad_files
    f = write_c3d(trial, d / "t.c3d")
    _run_rejected(d, ["identify", "pendulum", str(f), "--units", "m", *_seg_args(healthy)], "use --units mm")
    trial.points = {k: v / 1000 for k, v in trial.points.items()}  # a CSV in metres read as mm (the default)
    g = write_csv(trial, d / "m.csv")
    _run_rejected(d, ["identify", "pendulum", str(g), *_seg_args(healthy)], "use --units m")


def test_too_short(tmp_path, healthy):
    trial = synth_pendulum(healthy, seed=4, duration=1.0)
    f = write_csv(trial, tmp_path / "short.csv")
    _run_rejected(tmp_path, ["identify", "pendulum", str(f), *_seg_args(healthy)], "too short")


def test_no_release(tmp_path, healthy):
    trial = synth_pendulum(healthy, seed=4, theta0_deg=88.4, duration=10.0, tremor_deg=0.0)
    f = write_c3d(trial, tmp_path / "still.c3d")
    _run_rejected(tmp_path, ["identify", "pendulum", str(f), *_seg_args(healthy)], "no release found")


def test_nan_only_column(bad_files, healthy):
    d, trial = bad_files
    trial.points["ANKLE"][:, 2] = np.nan
    f = write_csv(trial, d / "nan.csv")
    _run_rejected(d, ["identify", "pendulum", str(f), *_seg_args(healthy)], "column 'ANKLE_z' has no values")


def test_long_gap_rejected(bad_files, healthy):
    d, trial = bad_files
    trial.points["KNEE"][200:240] = np.nan
    f = write_c3d(trial, d / "gap.c3d")
    _run_rejected(d, ["identify", "pendulum", str(f), *_seg_args(healthy)], "40 consecutive frames")


def test_vicon_subject_prefix_and_case_are_accepted(tmp_path, healthy):
    trial = synth_pendulum(healthy, seed=9, duration=10.0, labels=("Sub01:RGT", "Sub01:RKNE", "Sub01:RANK"))
    rec = read_recording(write_c3d(trial, tmp_path / "v.c3d"), markers=("rgt", "RKNE", "Sub01:RANK"))
    assert np.max(np.abs(rec.theta_deg - trial.truth["theta_deg"])) < 2.0


def test_missing_inertial_parameters(bad_files):
    d, trial = bad_files
    f = write_c3d(trial, d / "t.c3d")
    _run_rejected(d, ["identify", "pendulum", str(f)], "--body-mass")
    _run_rejected(d, ["identify", "pendulum", str(f), "--body-mass", "80", "--inertia", "0.2"], "not both")


def test_angle_csv_and_read_errors(tmp_path, healthy):
    tr = synth_pendulum(healthy, seed=1, duration=10.0)
    p = tmp_path / "angle.csv"
    p.write_text(
        "time,theta_deg\n" + "\n".join(f"{t:.3f},{a:.4f}" for t, a in zip(tr.time, tr.truth["theta_deg"], strict=True))
    )
    rec = read_recording(p)
    assert rec.kind == "csv-angle" and rec.inclination_deg is None
    toml = tmp_path / "a.toml"
    res = runner.invoke(
        app,
        [
            "identify",
            "pendulum",
            str(p),
            *_seg_args(healthy),
            "--subject-out",
            str(toml),
            "--thigh-inclination-deg",
            "0",
        ],
    )
    assert res.exit_code == 0, res.output
    ident = load_subject(toml)
    assert ident.passive.stiffness == pytest.approx(0.17, rel=0.1)
    assert ident.sources["segment.thigh_inclination_deg"] == "given with --thigh-inclination-deg"
    (tmp_path / "x.txt2").write_text("nothing")
    with pytest.raises(InputError, match="unknown file type"):
        read_recording(tmp_path / "x.txt2")
    with pytest.raises(FileNotFoundError):
        read_recording(tmp_path / "none.c3d")


# --------------------------------------------------------------------------- CLI end to end


def test_cli_synth_then_identify_writes_json_toml_figure(tmp_path, subjects):
    s = subjects["paraplegic1"]
    trial_path = tmp_path / "p1.c3d"
    res = runner.invoke(
        app,
        [
            "synth",
            "pendulum",
            "--subject",
            "paraplegic1",
            "--theta0-deg",
            "45",
            "--noise-mm",
            "1",
            "--rate",
            "50",
            "--out",
            str(trial_path),
            "--seed",
            "7",
            "--gaps",
            "2",
        ],
    )
    assert res.exit_code == 0, res.output
    out, toml = tmp_path / "id.json", tmp_path / "id.toml"
    res = runner.invoke(
        app,
        ["identify", "pendulum", str(trial_path), *_seg_args(s), "--passive", "chapter"]
        + ["--out", str(out), "--subject-out", str(toml)],
    )
    assert res.exit_code == 0, res.output
    assert "interpolated" in res.stderr
    data = json.loads(out.read_text())
    assert tuple(data) == (
        "F_v",
        "K_e",
        "F_v_sd_percent",
        "K_e_sd_percent",
        "fit_rmse_deg",
        "first_swing_deg",
        "plateau_deg",
        "relaxation_index",
        "n_oscillations",
    )
    assert data["F_v"] == pytest.approx(0.0659, rel=0.1) and data["K_e"] == pytest.approx(0.1095, rel=0.1)
    assert (tmp_path / "id.png").read_bytes()[:4] == b"\x89PNG"
    ident = load_subject(toml)
    assert ident.passive.viscosity == pytest.approx(data["F_v"])
    assert "pendulum test p1.c3d" in ident.sources["passive.stiffness"]
    # the identified subject re-simulated by fesknee's own model reproduces the trial
    sim = simulate_open_loop(ident, duration=8.0, theta0_deg=45.0, period=0.02)
    truth = synth_pendulum(s, noise_mm=0.0, duration=8.0, seed=7).truth["theta_deg"][100:]
    assert np.sqrt(np.mean((sim.theta_deg - truth[: len(sim.time)]) ** 2)) < 1.0


def test_cli_release_time_override(tmp_path, healthy):
    f = write_csv(synth_pendulum(healthy, seed=2, duration=15.0), tmp_path / "h.csv")
    res = runner.invoke(
        app,
        [
            "identify",
            "pendulum",
            str(f),
            *_seg_args(healthy),
            "--release-time-s",
            "2.0",
            "--no-refine",
            "--passive",
            "chapter",
        ],
    )
    assert res.exit_code == 0, res.output
    res_bad = runner.invoke(app, ["identify", "pendulum", str(f), *_seg_args(healthy), "--release-time-s", "99"])
    assert res_bad.exit_code == 2 and "outside the recording" in res_bad.stderr
    assert isinstance(res_bad.exception, SystemExit)


def test_cli_de_leva_option(tmp_path, healthy):
    f = write_csv(synth_pendulum(healthy, seed=2, duration=15.0), tmp_path / "h.csv")
    toml = tmp_path / "h.toml"
    res = runner.invoke(
        app, ["identify", "pendulum", str(f), "--body-mass", "85.7", "--height", "1.75", "--subject-out", str(toml)]
    )
    assert res.exit_code == 0, res.output
    assert "de Leva" in load_subject(toml).sources["segment.inertia"]


def test_cli_synth_rejects_bad_values(tmp_path):
    for args, match in (
        (["--out", str(tmp_path / "x.trc")], ".c3d or .csv"),
        (["--out", str(tmp_path / "x.c3d"), "--rate", "0"], "--rate"),
        (["--out", str(tmp_path / "x.c3d"), "--subject", "nobody"], "unknown subject"),
    ):
        res = runner.invoke(app, ["synth", "pendulum", *args])
        assert res.exit_code == 2 and match in res.stderr, res.output
        assert isinstance(res.exception, SystemExit)
    assert list(tmp_path.iterdir()) == []


def test_cli_geometry_and_force_length_tables(tmp_path):
    th, lq, lh = _reference_lengths(1)
    (tmp_path / "len.csv").write_text(
        "theta_deg,L_q,L_h\n" + "\n".join(f"{a},{b},{c}" for a, b, c in zip(th, lq, lh, strict=True))
    )
    res = runner.invoke(app, ["identify", "geometry", str(tmp_path / "len.csv"), "--out", str(tmp_path / "g.json")])
    assert res.exit_code == 0, res.output
    g = json.loads((tmp_path / "g.json").read_text())
    assert g["pulley_radius"] == pytest.approx(0.0397, rel=0.05) and g["pulley_radius_sd_percent"] < 4
    assert g["cross_validation"]["rmse_mm"] < 1.0
    geo = load_subject("healthy").geometry
    a = np.arange(20.0, 121.0, 10.0)
    F = isometric_force(a, geo, "hamstrings", 600.0, 0.3)
    (tmp_path / "f.csv").write_text("theta_deg,force_N\n" + "\n".join(f"{x},{y}" for x, y in zip(a, F, strict=True)))
    res = runner.invoke(app, ["identify", "force-length", str(tmp_path / "f.csv"), "--muscle", "hamstrings"])
    assert res.exit_code == 0 and json.loads(res.stdout)["b_l"] == pytest.approx(0.3, rel=1e-3)
    (tmp_path / "bad.csv").write_text("angle,force\n1,2\n")
    res = runner.invoke(app, ["identify", "geometry", str(tmp_path / "bad.csv")])
    assert res.exit_code == 2 and "missing column" in res.stderr
