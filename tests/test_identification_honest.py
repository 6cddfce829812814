"""Honest identification (issues 11, 12.4, 17.2): a fit that identified nothing is refused (exit 2,
nothing written), C3D files are read in a limited child process, outputs are written all or nothing,
``--passive auto`` is the default, trials come from the full 6-state model, the passive torque is
written once.

Every random input has a seed. CLI refusals are checked through the exit code, the exception
(``SystemExit``: the command exited, nothing escaped it) and the files left behind.
"""

from __future__ import annotations

import json
import math
import os
import re
import resource
import signal
import time
import tomllib
import warnings

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from fesknee.cli.app import app
from fesknee.identification import c3d as c3d_mod
from fesknee.identification.checks import IdentificationError
from fesknee.identification.force_length import isometric_force
from fesknee.identification.io import InputError, OutputError, comment, write_outputs
from fesknee.identification.pendulum.fit import simulate_pendulum
from fesknee.identification.pendulum.io import Recording, read_recording, write_angle_csv, write_c3d
from fesknee.identification.pendulum.synth import synth_pendulum
from fesknee.identification.workflow import _choose, identify_recording
from fesknee.model.knee import full_rhs
from fesknee.model.params import ParameterError, load_subject
from fesknee.model.passive import STRUCTURES, joint_torque, passive_equilibrium, passive_torque
from fesknee.model.stimulation import OFF
from fesknee.simulation.open_loop import simulate_open_loop
from fesknee.simulation.plant import advance, initial_state

runner = CliRunner()


def _seg(subject):
    s = subject.segment
    return ["--inertia", str(s.inertia), "--mass", str(s.mass), "--com", str(s.com_distance)]


def _refused(tmp_path, args, match):
    """Run ``fesknee ARGS --out --subject-out --figure`` into a folder that must stay absent."""
    o = tmp_path / "o"
    res = runner.invoke(
        app, [*args, "--out", str(o / "fit.json"), "--subject-out", str(o / "me.toml"), "--figure", str(o / "f.png")]
    )
    assert res.exit_code == 2, res.output
    assert isinstance(res.exception, SystemExit)
    assert match in res.stderr, res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    assert not o.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    return res.stderr


@pytest.fixture(scope="module")
def trial_c3d(tmp_path_factory):
    d = tmp_path_factory.mktemp("c3d")
    return write_c3d(synth_pendulum(load_subject("healthy"), seed=3, duration=12.0), d / "trial.c3d")


# --------------------------------------------------------------------------- refusals: the fit identified nothing


def test_negated_angle_is_refused_and_the_convention_named(tmp_path, healthy):
    tr = synth_pendulum(healthy, seed=3, duration=15.0)
    f = write_angle_csv(tr.time, -tr.truth["theta_deg"], tmp_path / "negated.csv")
    err = _refused(tmp_path, ["identify", "pendulum", str(f), *_seg(healthy)], "rests at -88")
    assert "negated.csv" in err and "opposite sign convention" in err


def test_flat_recording_with_a_release_time_is_refused(tmp_path, healthy):
    t = np.arange(0, 20, 0.02)
    f = write_angle_csv(t, 88.4 + 0.05 * np.random.default_rng(0).normal(size=t.size), tmp_path / "flat.csv")
    err = _refused(tmp_path, ["identify", "pendulum", str(f), *_seg(healthy), "--release-time-s", "2"], "no swing")
    assert "flat.csv" in err and "0.1 deg" in err


def test_a_misfit_beyond_the_refusal_threshold_is_refused(healthy):
    """A recording the passive model cannot follow (a 20 deg drift): refused, with each structure's reason."""
    tr = synth_pendulum(healthy, seed=3, duration=20.0, noise_mm=0.0)
    theta = tr.truth["theta_deg"] + 20 * np.clip((tr.time - 2) / 20, 0, 1)
    rec = Recording(tr.time, theta, 50.0, None, "drift.csv", "csv-angle")
    with pytest.raises(IdentificationError, match=r"drift.csv: passive pendulum not identified: chapter: .*% of the"):
        identify_recording(rec, healthy.segment)


def test_geometry_on_constant_lengths_is_refused(tmp_path):
    th = np.arange(0, 121, 5.0)
    (tmp_path / "const.csv").write_text("theta_deg,L_q,L_h\n" + "".join(f"{a},0.44,0.38\n" for a in th))
    res = runner.invoke(app, ["identify", "geometry", str(tmp_path / "const.csv"), "--out", str(tmp_path / "g.json")])
    assert res.exit_code == 2 and isinstance(res.exception, SystemExit), res.output
    assert "const.csv: geometry not identified" in res.stderr and "changes by 0 mm" in res.stderr
    assert not (tmp_path / "g.json").exists()


def test_geometry_outside_the_schema_is_refused_with_the_field_named():
    """Lengths that Eq. 1-2 fit only with a pulley radius beyond the schema's 0.2 m."""
    from fesknee.identification.workflow import identify_geometry
    from fesknee.model.geometry import hamstrings_length, quadriceps_length

    th = np.arange(0, 121, 5.0)
    g = (0.60, 0.25, 0.26, 0.06)  # r = 0.25 m: outside the schema (<= 0.2 m)
    x = np.radians(th)
    with pytest.raises(IdentificationError, match=r"geometry.pulley_radius.*allowed: 0 < value <= 0.2 m"):
        identify_geometry(th, quadriceps_length(x, g), hamstrings_length(x, g), source="big.csv")


def test_force_length_on_constant_force_is_refused(tmp_path):
    a = np.arange(20.0, 121.0, 10.0)
    (tmp_path / "f.csv").write_text("theta_deg,force_N\n" + "".join(f"{x},500\n" for x in a))
    res = runner.invoke(app, ["identify", "force-length", str(tmp_path / "f.csv"), "--out", str(tmp_path / "f.json")])
    assert res.exit_code == 2 and isinstance(res.exception, SystemExit), res.output
    assert "f.csv: force-length width b_l not identified" in res.stderr
    assert "the force changes by only 0 % over 100 deg" in res.stderr
    assert not (tmp_path / "f.json").exists()


def test_force_length_outside_the_schema_names_field_and_range(tmp_path):
    g = load_subject("healthy").geometry
    a = np.arange(20.0, 121.0, 10.0)
    F = isometric_force(a, g, "quadriceps", 20000.0, 0.3)  # F_max beyond the schema's 1e4 N
    (tmp_path / "f.csv").write_text("theta_deg,force_N\n" + "".join(f"{x},{y}\n" for x, y in zip(a, F, strict=True)))
    res = runner.invoke(app, ["identify", "force-length", str(tmp_path / "f.csv")])
    assert res.exit_code == 2 and isinstance(res.exception, SystemExit), res.output
    assert "quadriceps.max_force" in res.stderr and "10000.0 N" in res.stderr


def test_truncated_c3d_is_refused_with_the_frames_it_holds(tmp_path, trial_c3d, healthy):
    data = trial_c3d.read_bytes()
    (tmp_path / "half.c3d").write_bytes(data[: len(data) // 2])
    err = _refused(tmp_path, ["identify", "pendulum", str(tmp_path / "half.c3d"), *_seg(healthy)], "truncated")
    assert "half.c3d" in err and "holds 336 of the 701 frames" in err


def test_segment_values_are_checked_against_the_schema_by_option(tmp_path, trial_c3d):
    err = _refused(
        tmp_path,
        ["identify", "pendulum", str(trial_c3d), "--inertia", "0", "--mass", "4.9", "--com", "1.5"],
        "--inertia: Input should be greater than 0 (allowed: 0 < value <= 5 kg m^2)",
    )
    assert "--com: Input should be less than or equal to 1 (allowed: 0 < value <= 1 m)" in err


# --------------------------------------------------------------------------- outputs: all or nothing


def test_no_output_is_left_when_a_later_output_cannot_be_written(tmp_path, trial_c3d, healthy):
    """The JSON and TOML are fine, the figure's folder cannot be written: nothing may be left."""
    out, toml = tmp_path / "fit.json", tmp_path / "me.toml"
    res = runner.invoke(
        app,
        ["identify", "pendulum", str(trial_c3d), *_seg(healthy), "--out", str(out), "--subject-out", str(toml)]
        + ["--figure", "/proc/fesknee-cannot-write-here.png"],
    )
    assert res.exit_code == 2 and isinstance(res.exception, SystemExit), res.output
    assert "fesknee-cannot-write-here.png" in res.stderr
    assert list(tmp_path.iterdir()) == []


def test_outputs_are_checked_before_the_work(tmp_path, healthy):
    (tmp_path / "afile").write_text("x")
    t0 = time.perf_counter()
    res = runner.invoke(
        app,
        ["identify", "pendulum", str(tmp_path / "none.c3d"), *_seg(healthy), "--figure", str(tmp_path / "afile/f.png")],
    )
    assert res.exit_code == 2 and isinstance(res.exception, SystemExit)
    assert "afile is not a folder" in res.stderr  # before the missing input is even looked at
    assert time.perf_counter() - t0 < 5
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]


def test_write_outputs_rolls_back_renamed_files(tmp_path, monkeypatch):
    old = tmp_path / "a.json"
    old.write_text("previous")
    real = os.replace
    calls = []

    def flaky(src, dst):
        calls.append(dst)
        if str(dst).endswith("b.toml"):
            raise PermissionError(13, "Permission denied")
        return real(src, dst)

    monkeypatch.setattr(os, "replace", flaky)
    with pytest.raises(OutputError, match=r"b.toml: cannot be written.*nothing was written"):
        write_outputs({old: b"new", tmp_path / "sub" / "b.toml": b"t"})
    monkeypatch.setattr(os, "replace", real)
    assert old.read_text() == "previous"  # the first output was renamed, then restored
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json"]  # no temporaries, no created folder
    assert any(str(c).endswith("a.json") for c in calls)


def test_outputs_keep_the_users_umask(tmp_path):
    old = os.umask(0o027)
    try:
        (p,) = write_outputs({tmp_path / "x.json": b"{}"})
    finally:
        os.umask(old)
    assert (p.stat().st_mode & 0o777) == 0o640


def test_a_file_name_with_newlines_makes_valid_toml(tmp_path, trial_c3d, healthy):
    weird = tmp_path / "new\nline\x07.c3d"
    weird.write_bytes(trial_c3d.read_bytes())
    toml = tmp_path / "me.toml"
    res = runner.invoke(app, ["identify", "pendulum", str(weird), *_seg(healthy), "--subject-out", str(toml)])
    assert res.exit_code == 0, res.output
    text = toml.read_text()
    data = tomllib.loads(text)  # parses: the name is escaped in the comments, quoted in the values
    assert text.splitlines()[0] == r"# fesknee subject identified from new\nline\x07.c3d (fesknee identify pendulum)"
    assert "new\nline\x07.c3d" in data["sources"]["passive.viscosity"]
    assert load_subject(toml).passive.viscosity == pytest.approx(healthy.passive.viscosity, rel=0.05)
    assert comment("a\r\nb\udcff") == "# a\\r\\nb\ufffd"


def test_inputs_must_be_regular_files_of_a_sensible_size(tmp_path, trial_c3d, healthy):
    fifo = tmp_path / "pipe.c3d"
    os.mkfifo(fifo)
    folder = tmp_path / "dir.csv"
    folder.mkdir()
    big = tmp_path / "big.csv"
    with open(big, "wb") as fh:
        fh.truncate(300 * 2**20)  # sparse: no disk used
    t0 = time.perf_counter()

    def blocked(*_):
        raise TimeoutError("reading blocked on the pipe")

    previous = signal.signal(signal.SIGALRM, blocked)
    signal.alarm(10)  # opening the pipe would block forever: fail instead of hanging
    try:
        for f, match in (
            (fifo, "not a regular file"),
            (folder, "not a regular file"),
            (big, "larger than the 256 MiB"),
        ):
            with pytest.raises(InputError, match=match):
                read_recording(f)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    assert time.perf_counter() - t0 < 5  # nothing opened the pipe or read the 300 MiB
    for args in (
        ["identify", "pendulum", str(trial_c3d), *_seg(healthy), "--subject", "/dev/zero"],
        ["identify", "force-length", str(big), "--subject", "/dev/zero"],
        ["synth", "pendulum", "--subject", "/dev/zero", "--out", str(tmp_path / "s.c3d")],
    ):
        res = runner.invoke(app, args)
        assert res.exit_code == 2 and isinstance(res.exception, SystemExit), res.output
        assert "/dev/zero: not a regular file" in res.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["big.csv", "dir.csv", "pipe.c3d"]


# --------------------------------------------------------------------------- --passive auto by default (12.4)


def test_default_is_auto_and_the_chapter_form_wins_on_chapter_data(tmp_path, healthy):
    f = write_c3d(synth_pendulum(healthy, seed=11, duration=15.0), tmp_path / "h.c3d")
    res = runner.invoke(app, ["identify", "pendulum", str(f), *_seg(healthy)])
    assert res.exit_code == 0, res.output
    data = json.loads(res.stdout)
    assert data["selection"]["criterion"] == "BIC" and data["structure"] == "chapter"
    assert set(data["structures"]) == set(STRUCTURES)
    assert data["F_v"] == pytest.approx(healthy.passive.viscosity, rel=0.03)
    assert data["K_e"] == pytest.approx(healthy.passive.stiffness, rel=0.03)
    assert "warning" not in res.stderr


@pytest.mark.parametrize("seed", range(3))
def test_auto_keeps_the_chapter_form_over_seeds(seed):
    s = load_subject("paraplegic2")
    tr = synth_pendulum(s, seed=200 + seed)
    pts = [tr.points[k] for k in tr.labels]
    from fesknee.identification.kinematics import knee_angle

    rec = Recording(tr.time, knee_angle(*pts), 50.0, None, "p2.csv", "csv-markers")
    out = identify_recording(rec, s.segment)
    assert out["fit"].structure == "chapter", out["json"]["selection"]


def test_choice_prefers_fewer_parameters_when_the_criterion_cannot_tell():
    class F:
        def __init__(self, bic, k, rmse=0.3):
            self.bic, self.aic, self.params, self.fit_rmse_deg = bic, bic, dict.fromkeys(range(k), 1.0), rmse

    fits = {"chapter": F(-100.0, 2), "rest-angle": F(-101.5, 3), "baseline-torque": F(50.0, 2)}
    ok = {n: [] for n in fits}
    assert _choose(fits, ok, "bic", "auto", "x")[0] == "chapter"  # 1.5 < 2: not worth the extra parameter
    fits["rest-angle"].bic = -103.0
    assert _choose(fits, ok, "bic", "auto", "x")[0] == "rest-angle"
    ok["rest-angle"] = ["sd of K_e is not finite"]
    name, reason = _choose(fits, ok, "bic", "auto", "x")
    assert name == "chapter" and "not identified: rest-angle" in reason
    with pytest.raises(IdentificationError, match="x: passive pendulum not identified: chapter: a; rest-angle"):
        _choose(fits, {"chapter": ["a"], "rest-angle": ["b"], "baseline-torque": ["c"]}, "bic", "auto", "x")


def test_a_rough_fit_is_kept_with_a_warning(healthy):
    tr = synth_pendulum(healthy, seed=3, duration=20.0, noise_mm=0.0)
    theta = tr.truth["theta_deg"] + 5 * np.clip((tr.time - 2) / 20, 0, 1)  # 5 deg of marker drift
    rec = Recording(tr.time, theta, 50.0, None, "drift.csv", "csv-angle")
    with pytest.warns(UserWarning, match=r"describes the recording only roughly: .* % of the motion's sd"):
        out = identify_recording(rec, healthy.segment)
    assert 0.10 < out["json"]["nrmse"] < 0.50


def test_readme_example_mismatched_segment_warns(tmp_path):
    """The README's old example: a paraplegic1 trial identified with de Leva's 70 kg, 1.75 m segment."""
    trial = tmp_path / "trial.c3d"
    assert runner.invoke(app, ["synth", "pendulum", "--subject", "paraplegic1", "--out", str(trial)]).exit_code == 0
    res = runner.invoke(app, ["identify", "pendulum", str(trial), "--body-mass", "70", "--height", "1.75"])
    assert res.exit_code == 0, res.output
    assert "the segment probably does not match this leg" in res.stderr and "de Leva" in res.stderr
    assert json.loads(res.stdout)["warnings"]


def test_readme_example_with_matching_anthropometrics_is_meaningful(tmp_path):
    """The README's example as proposed: synth and identify share the de Leva segment (70 kg, 1.75 m)."""
    trial, out, toml = tmp_path / "trial.c3d", tmp_path / "fit.json", tmp_path / "me.toml"
    res = runner.invoke(
        app,
        ["synth", "pendulum", "--subject", "paraplegic1", "--body-mass", "70", "--height", "1.75"]
        + ["--theta0-deg", "45", "--noise-mm", "1", "--rate", "50", "--out", str(trial)],
    )
    assert res.exit_code == 0, res.output
    assert "--body-mass 70 --height 1.75" in res.stdout
    res = runner.invoke(
        app,
        ["identify", "pendulum", str(trial), "--body-mass", "70", "--height", "1.75"]
        + ["--out", str(out), "--subject-out", str(toml)],
    )
    assert res.exit_code == 0, res.output
    assert "warning" not in res.stderr
    data = json.loads(out.read_text())
    p1 = load_subject("paraplegic1").passive
    assert data["F_v"] == pytest.approx(p1.viscosity, rel=0.03)
    assert data["K_e"] == pytest.approx(p1.stiffness, rel=0.03)
    assert data["fit_rmse_deg"] < 1.0
    assert "de Leva" in load_subject(toml).sources["segment.inertia"]


# --------------------------------------------------------------------------- trials from the full model (11)


def test_synthetic_swing_is_the_full_models(healthy):
    tr = synth_pendulum(healthy, theta0_deg=160.0, noise_mm=0.0, duration=3.0, seed=0)
    i = int(round(tr.truth["release_time"] * 50))
    full = simulate_open_loop(healthy, duration=3.0, theta0_deg=160.0, period=0.02)
    assert np.array_equal(tr.truth["theta_deg"][i:], full.theta_deg)
    # released past the flexion stop (150 deg): the full model's stop acts, Eq. 11 knows none
    eq11 = np.degrees(simulate_pendulum(full.time, np.radians(160), 0.0, healthy.segment, "chapter", (0.0838, 0.17)))
    assert np.max(np.abs(eq11 - full.theta_deg)) > 5.0


def _plant_trial(subject, theta0_deg, hold_s, duration, rate, noise_deg, seed):
    """Hold at theta0, then the plant (plant.advance, no stimulation) swings; angle with noise."""
    dt = 1.0 / rate
    state, theta = initial_state(math.radians(theta0_deg)), []
    for k in range(int(round(duration / dt)) + 1):
        theta.append(math.degrees(state.x[4]))
        state = advance(state, (OFF, OFF), (k + 1) * dt, subject)
    hold = np.full(int(round(hold_s / dt)), theta0_deg)
    angle = np.concatenate([hold, theta]) + np.random.default_rng(seed).normal(0, noise_deg, len(hold) + len(theta))
    return np.arange(len(angle)) * dt, angle


@pytest.mark.parametrize("name", ["healthy", "paraplegic2"])
def test_recovery_from_a_trial_the_plant_generated(tmp_path, subjects, name):
    s = subjects[name]
    t, angle = _plant_trial(s, 40.0, 2.0, 20.0, 50.0, 0.2, seed=5)
    f = write_angle_csv(t, angle, tmp_path / "plant.csv")
    res = runner.invoke(app, ["identify", "pendulum", str(f), *_seg(s)])
    assert res.exit_code == 0, res.output
    data = json.loads(res.stdout)
    assert data["structure"] == "chapter"
    assert data["F_v"] == pytest.approx(s.passive.viscosity, rel=0.03)
    assert data["K_e"] == pytest.approx(s.passive.stiffness, rel=0.05)
    assert data["fit_rmse_deg"] < 0.3


# --------------------------------------------------------------------------- the passive torque, once (17.2)

_passive_values = st.fixed_dictionaries(
    {
        "passive.viscosity": st.floats(0.0, 2.0),
        "passive.stiffness": st.floats(0.0, 20.0),
        "passive.rest_angle_deg": st.floats(-30.0, 180.0),
        "passive.baseline_torque": st.floats(-5.0, 5.0),
        "segment.thigh_inclination_deg": st.floats(-30.0, 30.0),
    }
)


@given(values=_passive_values, theta=st.floats(-0.05, 2.6), omega=st.floats(-10, 10))
@settings(max_examples=40)
def test_the_model_uses_the_passive_torque_as_written(healthy, values, theta, omega):
    """Inside the stops, the full model's acceleration is the literal passive equation over I."""
    try:
        s = healthy.replace(**values)
    except ParameterError:  # a passive knee the schema refuses (no rest angle between the stops)
        assume(False)
    a = math.radians(values["segment.thigh_inclination_deg"])
    tau = (
        s.segment.mass * s.segment.gravity * s.segment.com_distance * math.cos(theta + a)
        - values["passive.stiffness"] * (theta - math.radians(values["passive.rest_angle_deg"]))
        + values["passive.baseline_torque"]
        - values["passive.viscosity"] * omega
    )
    relaxed = [-s.quadriceps.relaxation_rate, 0, -s.hamstrings.relaxation_rate, 0, 0]
    got = full_rhs(0, [0, 0, 0, 0, theta, omega], relaxed, s)[5] * s.segment.inertia
    assert got == pytest.approx(tau, rel=1e-9, abs=1e-9)
    assert float(passive_torque(theta, omega, s.segment, s.passive)) == pytest.approx(tau, rel=1e-9, abs=1e-9)


@given(
    name=st.sampled_from(sorted(STRUCTURES)),
    p=st.tuples(st.floats(0.01, 1.0), st.floats(0.05, 5.0), st.floats(0.5, 2.0)),
    theta=st.floats(0.0, 2.5),
    omega=st.floats(-8, 8),
)
def test_structures_regressors_and_parameters_agree(name, p, theta, omega):
    s = STRUCTURES[name]
    params = {"F_v": p[0], "K_e": p[1], "theta_r": p[2], "tau_0": p[2] - 1.0}
    v = tuple(params[n] for n in s.params)
    literal = -params["F_v"] * omega
    literal += -params["K_e"] * theta if "K_e" in s.params else 0.0
    literal += params["K_e"] * params["theta_r"] if "theta_r" in s.params else 0.0
    literal += params["tau_0"] if "tau_0" in s.params else 0.0
    regression = (s.regressors(np.array([theta]), np.array([omega])) @ s.beta(v)).item()
    assert regression == pytest.approx(literal, abs=1e-12)
    assert float(joint_torque(theta, omega, s.terms(v))) == pytest.approx(literal, abs=1e-12)
    back, sd = s.from_beta(s.beta(v), np.zeros((len(v), len(v))))
    assert tuple(back[n] for n in s.params) == pytest.approx(v, rel=1e-12)


@pytest.mark.parametrize(
    "name,p,incl",
    [
        ("chapter", (0.0838, 0.17), 0.0),
        ("rest-angle", (0.1, 1.5, np.radians(65)), 12.0),
        ("baseline-torque", (0.1, -1.0), 5.0),
    ],
)
def test_pendulum_model_follows_the_full_model_for_every_structure(healthy, name, p, incl):
    plant = healthy.replace(**STRUCTURES[name].subject_values(p), **{"segment.thigh_inclination_deg": incl})
    res = simulate_open_loop(plant, duration=8.0, theta0_deg=45.0, period=0.02)
    th = simulate_pendulum(res.time, np.radians(45), 0.0, plant.segment, name, p, np.radians(incl))
    assert np.max(np.abs(np.degrees(th) - res.theta_deg)) < 1e-3
    rest = passive_equilibrium(plant)  # the full model, started there, stays there
    still = simulate_open_loop(plant, duration=2.0, theta0_deg=np.degrees(rest), period=0.02)
    assert np.ptp(still.theta_deg) < 1e-6


# --------------------------------------------------------------------------- C3D: header first, ezc3d in a child


def test_c3d_reader_failures_become_input_errors(trial_c3d, monkeypatch):
    """The child's crash, hang and memory exhaustion, each an InputError naming the file, quickly."""
    cases = [
        ("import os, signal; os.kill(os.getpid(), signal.SIGSEGV)", {}, "crashed (SIGSEGV)"),
        ("import time; time.sleep(60)", {"timeout": 2.0}, "took longer than 2 s"),
        ("c = bytearray(64 * 2**30)", {"memory": 256 * 2**20}, "needs more than 256 MiB"),
    ]
    original = c3d_mod._CHILD
    assert original.count("c = ezc3d.c3d(path)") == 1
    for code, kw, match in cases:
        monkeypatch.setattr(c3d_mod, "_CHILD", original.replace("c = ezc3d.c3d(path)", code))
        t0 = time.perf_counter()
        with pytest.raises(
            InputError, match=rf"{re.escape(str(trial_c3d))}: not a readable C3D file.*{re.escape(match)}"
        ):
            c3d_mod.read_c3d(trial_c3d, **kw)
        assert time.perf_counter() - t0 < 20


@pytest.mark.parametrize(
    "offset,value,match",
    [
        (654, 137, "needs more than"),
        (1096, 237, "not a readable C3D file"),
        (1, 0x51, "not a C3D file"),
        (16, 3, "data start: header block 3, POINT:DATA_START 4"),
        (8, 0x80, "701 frames read, 640 declared"),
    ],
    ids=["declares-gigabytes", "segfaults-ezc3d-1.7", "no-key", "data-start-moved", "frames-cut"],
)
def test_c3d_known_hostile_mutations_exit_2(tmp_path, trial_c3d, healthy, offset, value, match):
    """Mutations that, read in-process by ezc3d 1.7, allocated 6 GB or crashed the process (SIGSEGV), or
    that ezc3d reads without a word: the data start moved into the parameters (their bytes read as
    coordinates), fewer frames in the header than in POINT:FRAMES (ezc3d reads POINT:FRAMES)."""
    b = bytearray(trial_c3d.read_bytes())
    b[offset] = value
    f = tmp_path / "bad.c3d"
    f.write_bytes(bytes(b))
    err = _refused(tmp_path, ["identify", "pendulum", str(f), *_seg(healthy)], match)
    assert "bad.c3d" in err


def _fuzz(trial_c3d, tmp_path, n, seed):
    original = read_recording(trial_c3d)
    header = c3d_mod.read_header(trial_c3d)
    data = trial_c3d.read_bytes()
    rng = np.random.default_rng(seed)
    outcomes = {"refused": 0, "identical": 0, "crashed": 0, "memory": 0, "timeout": 0, "truncated": 0}
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    for i in range(n):
        b = bytearray(data)
        for _ in range(int(rng.integers(1, 4))):  # 1-3 bytes of the header and parameter section
            b[int(rng.integers(0, header.data_offset))] = int(rng.integers(0, 256))
        f = tmp_path / f"m{i}.c3d"
        f.write_bytes(bytes(b))
        t0 = time.perf_counter()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                rec = read_recording(f)
        except InputError as exc:
            assert str(exc).startswith(str(f)), exc  # the file is named
            outcomes["refused"] += 1
            for key, text in (
                ("crashed", "crashed"),
                ("memory", "needs more than"),
                ("timeout", "took longer than"),
                ("truncated", "truncated"),
            ):
                outcomes[key] += text in str(exc)
        else:  # a mutation read without complaint must not have changed what is read
            assert np.array_equal(rec.time, original.time) and np.array_equal(rec.theta_deg, original.theta_deg), i
            outcomes["identical"] += 1
        outcomes["slowest_s"] = max(outcomes.get("slowest_s", 0.0), round(time.perf_counter() - t0, 2))
        assert time.perf_counter() - t0 < 40, f"mutation {i} took too long"
        f.unlink()
    children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    assert max(children, before) < 3 * 2**20  # kB: no child grew past 3 GiB
    return outcomes


def test_c3d_fuzz_header_mutations(tmp_path, trial_c3d):
    outcomes = _fuzz(trial_c3d, tmp_path, 30, seed=0)
    assert outcomes["refused"] >= 5 and outcomes["identical"] >= 5, outcomes


@pytest.mark.slow
def test_c3d_fuzz_header_mutations_many(tmp_path, trial_c3d):
    t0 = time.perf_counter()
    outcomes = _fuzz(trial_c3d, tmp_path, 300, seed=1)
    print(f"C3D fuzz, 300 mutations: {outcomes}, {time.perf_counter() - t0:.0f} s")  # docs/identification.md
    assert outcomes["refused"] >= 50 and outcomes["crashed"] >= 1 and outcomes["memory"] >= 1, outcomes
