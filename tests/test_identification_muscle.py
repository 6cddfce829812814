"""Active-muscle identification (issue 12.3): ``fesknee identify muscle`` / ``synth muscle``.

The hidden subject of each recovery test is the shipped one with every identified field moved by
+-20 % (signs from a seed), so the fit, which starts at the shipped subject, cannot start at the truth.
Recordings are played by the plant itself (``simulate_clamped``, the one loop), not by the fit's
model. Every random input has a seed. CLI refusals are checked through the exit code, the message
and the files left behind.
"""

from __future__ import annotations

import json
import math
import tomllib
import warnings

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from fesknee.cli.app import app
from fesknee.identification.checks import IdentificationError
from fesknee.identification.muscle.fit import (
    DEFAULT_FREE,
    MuscleModel,
    _covariance,
    fit_muscle,
    identify_muscle,
    noise_sd,
)
from fesknee.identification.muscle.io import InputError, MuscleRecording, muscle_csv, read_muscle_recording
from fesknee.identification.muscle.recovery import PERTURBATION, hidden_subject
from fesknee.identification.muscle.synth import protocol_commands, synth_muscle
from fesknee.model.params import load_subject
from fesknee.model.stimulation import OFF, RecruitmentCurve, Stim, recruitment
from fesknee.simulation.plant import simulate_clamped

runner = CliRunner()


@pytest.fixture(scope="module")
def healthy():
    return load_subject("healthy")


def _quiet(fn, *args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return fn(*args, **kwargs)


# --------------------------------------------------------------------------- the fit's model is the plant


def test_fit_model_reproduces_the_plant_at_a_dynamometer(healthy):
    """The fit's CasADi model (symbolic splits of each step) against the plant's clamped simulation."""
    hidden = hidden_subject(healthy, seed=3)
    rec = synth_muscle(hidden, "isometric", duration=8.0, noise_percent=0.0, seed=0)
    model = MuscleModel(rec, hidden, 0, DEFAULT_FREE)
    values = [getattr(hidden.quadriceps, f) for f in DEFAULT_FREE]
    y = model.simulate(values, [0.0])
    assert np.max(np.abs(rec.torque_Nm)) > 20.0
    assert np.max(np.abs(y - rec.torque_Nm)) < 1e-9  # the same steps, splits and recruitment as the plant
    # and the model sees its parameters: the base subject's muscle gives another torque
    y_base = model.simulate([getattr(healthy.quadriceps, f) for f in DEFAULT_FREE], [0.0])
    assert np.max(np.abs(y_base - rec.torque_Nm)) > 1.0


def test_fit_model_reproduces_the_plant_for_a_free_shank(healthy):
    hidden = hidden_subject(healthy, seed=4)
    rec = synth_muscle(hidden, "free-shank", duration=9.0, noise_deg=0.0, seed=0)
    model = MuscleModel(rec, hidden, 0, DEFAULT_FREE)
    th0 = math.radians(rec.truth["theta0_deg"])
    y = np.degrees(model.simulate([getattr(hidden.quadriceps, f) for f in DEFAULT_FREE], [th0, 0.0]))
    assert np.ptp(rec.theta_deg) > 40.0
    assert np.max(np.abs(y - rec.theta_deg)) < 1e-8


def test_hamstrings_torque_is_negative_and_reproduced(healthy):
    rec = synth_muscle(healthy, "isometric", duration=4.0, noise_percent=0.0, muscle="hamstrings")
    assert rec.stimulated_channels() == ("hamstrings",)
    assert rec.torque_Nm.min() < -5.0 and rec.torque_Nm.max() <= 1e-12  # flexion: negative extension torque
    model = MuscleModel(rec, healthy, 1, ("max_force",))
    assert np.max(np.abs(model.simulate([healthy.hamstrings.max_force], [0.0]) - rec.torque_Nm)) < 1e-9


@pytest.mark.parametrize("protocol", ["isometric", "free-shank"])
def test_jacobian_is_the_derivative(healthy, protocol):
    """The forward sensitivities against central differences of the model itself."""
    rec = synth_muscle(healthy, protocol, duration=4.0, seed=0)
    free = ("threshold_charge", "max_force", "contraction_rate", "relaxation_rate", "activation_decay")
    model = MuscleModel(rec, healthy, 0, free)
    v = np.array([getattr(healthy.quadriceps, f) for f in free])
    nu = np.array([0.3]) if protocol == "isometric" else np.array([1.5, 0.1])
    _, J = model.predict(v, nu)
    x = np.concatenate([v, nu])
    for j in range(len(x)):
        h = 1e-6 * max(abs(x[j]), 1e-2)
        up, dn = x.copy(), x.copy()
        up[j] += h
        dn[j] -= h
        k = len(v)
        fd = (model.simulate(up[:k], up[k:]) - model.simulate(dn[:k], dn[k:])) / (2 * h)
        scale = max(np.max(np.abs(fd)), 1e-9)
        assert np.max(np.abs(J[:, j] - fd)) < 1e-4 * scale, j
        assert np.max(np.abs(J[:, j])) > 0  # every column is seen by this recording


# --------------------------------------------------------------------------- recovery (the must-show)


def _check_recovery(fit, hidden, limit=10.0):
    assert fit.converged
    m = hidden.quadriceps
    for f, v in fit.values.items():
        truth = getattr(m, f)
        err = 100.0 * (v / truth - 1.0)
        assert abs(err) < limit, (f, v, truth)
        sd = fit.sd_percent[f]
        assert 0 < sd < limit, (f, sd)
        assert abs(err) < 5.0 * sd + 0.2, (f, err, sd)  # the reported sd is of the right size
        # the start was not the truth: the perturbation is there to be found
        assert abs(fit.start[f] / truth - 1.0) > 0.05 or f == "max_force", (f, fit.start[f], truth)


def test_recovers_a_hidden_muscle_from_30_s_isometric_torque_with_2_percent_noise(healthy):
    hidden = hidden_subject(healthy, seed=11)
    rec = synth_muscle(hidden, "isometric", duration=30.0, noise_percent=2.0, seed=11)
    noise = rec.torque_Nm - rec.truth["torque_Nm"]
    assert np.std(noise) == pytest.approx(0.02 * np.max(np.abs(rec.truth["torque_Nm"])), rel=0.05)
    out = _quiet(identify_muscle, rec, healthy)
    fit = out["fit"]
    assert out["warnings"] == [] and out["json"]["residual_to_noise"] < 1.1
    assert set(fit.values) == set(DEFAULT_FREE)  # the pulse width varies: the chronaxie is fitted
    _check_recovery(fit, hidden)
    assert fit.rmse == pytest.approx(np.std(noise), rel=0.05)  # the residual is the noise
    for f in ("recruitment_smoothness", "activation_saturation", "contraction_window"):
        assert f in out["json"]["fixed"]


def test_recovers_a_hidden_muscle_from_a_free_shank_trial(healthy):
    hidden = hidden_subject(healthy, seed=12)
    rec = synth_muscle(hidden, "free-shank", duration=30.0, noise_deg=0.5, seed=12)
    out = _quiet(identify_muscle, rec, healthy)
    fit = out["fit"]
    _check_recovery(fit, hidden)
    assert out["warnings"] == [] and out["json"]["residual_to_noise"] < 1.1
    assert fit.rmse == pytest.approx(0.5, rel=0.08)
    assert abs(fit.nuisance["theta0_deg"] - rec.truth["theta0_deg"]) < 0.2


@pytest.mark.slow
@pytest.mark.parametrize("name", ["healthy", "paraplegic1", "paraplegic2"])
@pytest.mark.parametrize("protocol", ["isometric", "free-shank"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_recovery_across_subjects_and_seeds(name, protocol, seed):
    base = load_subject(name)
    hidden = hidden_subject(base, seed=seed)
    rec = synth_muscle(hidden, protocol, seed=100 + seed)
    _check_recovery(_quiet(identify_muscle, rec, base)["fit"], hidden)


@pytest.mark.slow
def test_recovers_the_hamstrings(healthy):
    hidden = hidden_subject(healthy, seed=5, muscle="hamstrings")
    rec = synth_muscle(hidden, "isometric", seed=5, muscle="hamstrings")
    fit = _quiet(identify_muscle, rec, healthy)["fit"]
    assert fit.muscle == "hamstrings"
    m = hidden.hamstrings
    for f, v in fit.values.items():
        assert abs(v / getattr(m, f) - 1.0) < 0.10, f


@pytest.mark.filterwarnings("ignore:quadriceps.max_force is weakly identified")
def test_a_wrong_kept_value_is_warned_about(healthy):
    """The force-length optimum is kept from the base subject; 5 deg off, the free shank's residual is twice
    its noise (the fit still looks good by NRMSE): warned, with the likely causes."""
    hidden = healthy.replace(**{"quadriceps.optimal_angle_deg": 60.0})
    rec = synth_muscle(hidden, "free-shank", duration=12.0, noise_deg=0.5, seed=4)
    with pytest.warns(
        UserWarning, match=r"is 2\.\d+ times the recording's sample-to-sample noise .* kept from the base"
    ):
        out = identify_muscle(rec, healthy)
    assert out["fit"].nrmse < 0.1  # the usual residual check would not have said anything
    assert any("sample-to-sample noise" in w for w in out["json"]["warnings"])


def test_noise_estimate(healthy):
    rec = synth_muscle(healthy, "isometric", duration=10.0, noise_percent=2.0, seed=9)
    assert noise_sd(rec.torque_Nm) == pytest.approx(rec.truth["noise_sd_Nm"], rel=0.05)
    assert noise_sd(rec.truth["torque_Nm"]) < 0.01 * rec.truth["noise_sd_Nm"]


def test_one_pulse_width_keeps_the_chronaxie(healthy):
    """With one pulse width Weiss's chronaxie and the charges cannot be told apart: 1/T_ch is kept, said why."""
    rec = synth_muscle(healthy, "isometric", duration=10.0, seed=2)
    stim = rec.stim.copy()
    stim[:, 0, 1] = np.where(stim[:, 0, 1] > 0, 300.0, 0.0)
    one = MuscleRecording(rec.time, stim, rec.theta_deg, rec.torque_Nm, "one-width.csv")
    fit = fit_muscle(one, healthy, max_nfev=1)
    assert "inverse_chronaxie" not in fit.values
    assert "pulse widths vary by a factor 1" in fit.fixed["inverse_chronaxie"]
    fit2 = fit_muscle(rec, healthy, max_nfev=1)
    assert "inverse_chronaxie" in fit2.values


# --------------------------------------------------------------------------- refusals


def test_no_stimulation_is_refused(healthy):
    rec = synth_muscle(healthy, "isometric", duration=3.0)
    off = MuscleRecording(rec.time, np.zeros_like(rec.stim), rec.theta_deg, rec.torque_Nm, "off.csv")
    with pytest.raises(IdentificationError, match="off.csv: .*no stimulation: every channel is off"):
        identify_muscle(off, healthy)


def test_both_channels_stimulated_is_refused(healthy):
    rec = synth_muscle(healthy, "isometric", duration=3.0)
    stim = rec.stim.copy()
    stim[:, 1] = stim[:, 0]
    with pytest.raises(IdentificationError, match="both channels are stimulated"):
        identify_muscle(MuscleRecording(rec.time, stim, rec.theta_deg, rec.torque_Nm, "both.csv"), healthy)


def test_flat_torque_below_threshold_is_refused(healthy):
    rec = synth_muscle(healthy, "isometric", duration=3.0)
    stim = rec.stim.copy()
    stim[:, 0, 0] = np.where(stim[:, 0, 0] > 0, 5.0, 0.0)  # 5 mA: below the motor threshold
    noise = np.random.default_rng(0).normal(0.0, 0.05, len(rec.time))
    flat = MuscleRecording(rec.time, stim, rec.theta_deg, noise, "flat.csv")
    with pytest.raises(IdentificationError, match=r"flat torque: it changes by only .* alpha = 0"):
        identify_muscle(flat, healthy)


def test_the_asked_muscle_must_be_stimulated(healthy):
    rec = synth_muscle(healthy, "isometric", duration=3.0)
    with pytest.raises(IdentificationError, match="the hamstrings channel is never on"):
        identify_muscle(rec, healthy, muscle="hamstrings")


def _saturating_recording(subject):
    """The isometric protocol's first 3 s alone: twitches and trains at maximal stimulation, no ramp."""
    time = np.arange(0, 4.0 + 1e-9, 0.002)
    stim = protocol_commands("isometric", subject, np.arange(0, 30.0 + 1e-9, 0.002))[: len(time)]
    stim[time > 3.0] = 0.0

    def schedule(t):
        q = stim[min(int(round(t / 0.002)), len(time) - 1), 0]
        return (Stim(*q) if q[0] > 0 else OFF), OFF

    r = simulate_clamped(subject, schedule, 4.0, math.radians(60), sample=0.002)
    torque = r.torque[:, 0] + np.random.default_rng(1).normal(0, 0.5, len(time))
    return MuscleRecording(time, stim, np.full(len(time), 60.0), torque, "saturated.csv")


def test_saturating_trains_do_not_identify_the_recruitment_curve(healthy):
    """Only maximal stimulation: F0 and the time constants are seen, threshold and saturation are not."""
    rec = _saturating_recording(healthy)
    with pytest.raises(IdentificationError) as e:
        identify_muscle(rec, healthy)
    msg = str(e.value)
    assert "sd of threshold_charge is not finite" in msg and "sd of saturation_charge is not finite" in msg
    assert "sd of max_force" not in msg and "sd of contraction_rate" not in msg  # the twitches do identify these


def test_values_outside_the_schema_are_refused(healthy):
    """Torque five times what the base's muscle can give: F0 beyond the series spring's limit (q F0 < 1)."""
    rec = synth_muscle(healthy, "isometric", duration=6.0, noise_percent=1.0, seed=3)
    big = MuscleRecording(rec.time, rec.stim, rec.theta_deg, 5.0 * rec.torque_Nm, "strong.csv")
    with pytest.raises(IdentificationError, match=r"strong.csv: .*outside the subject schema: .*max_force"):
        _quiet(identify_muscle, big, healthy, free=("max_force",))


def test_covariance_names_only_the_undetermined_parameters():
    rng = np.random.default_rng(0)
    J = rng.normal(size=(50, 4))
    J[:, 3] = 0.0  # a parameter the data do not see
    cov = _covariance(J, 49.0 - 3.0, 50)
    sd = np.sqrt(np.diag(cov))
    assert np.isinf(sd[3]) and np.all(np.isfinite(sd[:3]))
    ref = np.linalg.inv(J[:, :3].T @ J[:, :3])
    assert np.allclose(cov[:3, :3], ref, rtol=1e-10)
    J[:, 2] = J[:, 1]  # two that only act together
    sd2 = np.sqrt(np.diag(_covariance(J, 1.0, 50)))
    assert np.isinf(sd2[1]) and np.isinf(sd2[2]) and np.isfinite(sd2[0])


# --------------------------------------------------------------------------- the recording format


def test_csv_round_trip(tmp_path, healthy):
    rec = synth_muscle(healthy, "isometric", duration=2.0, seed=4)
    p = tmp_path / "r.csv"
    p.write_text(muscle_csv(rec))
    back = read_muscle_recording(p)
    assert back.protocol == "isometric" and back.rate == 500.0
    assert np.allclose(back.time, rec.time, rtol=0, atol=1e-9)
    assert np.allclose(back.stim, rec.stim, rtol=1e-8, atol=0)
    assert np.allclose(back.torque_Nm, rec.torque_Nm, rtol=1e-8, atol=1e-12)
    free = synth_muscle(healthy, "free-shank", duration=2.0, seed=4)
    p.write_text(muscle_csv(free))
    assert read_muscle_recording(p).protocol == "free-shank"


def _csv(
    tmp_path,
    rows,
    header="time,quadriceps_current_mA,quadriceps_pulse_width_us,quadriceps_frequency_Hz,theta_deg,torque_Nm",
):
    p = tmp_path / "bad.csv"
    p.write_text(header + "\n" + "\n".join(rows) + "\n")
    return p


@pytest.mark.parametrize(
    "rows, header, match",
    [
        (
            ["0,50,300,40,60,0", "0.01,250,300,40,60,1"],
            None,
            r"column 'quadriceps_current_mA' is 250 mA in row 3 \(allowed: 0 <= value <= 200 mA\)",
        ),
        (["0,50,300,40,60,0", "0.01,50,300,40,200,1"], None, r"'theta_deg' is 200 deg .* <= 180 deg"),
        (["0,50,300,40,60,0", "0.01,50,300,40,62,1"], None, r"isometric .* changes by 2 deg"),
        (["0,50,300,40,60,0", "0.01,50,300,40,60,x"], None, "column 'torque_Nm' has non-numeric values"),
        (["0,50,300,40,60,0", "0.01,50,300,40,60,"], None, r"'torque_Nm' has a missing or infinite value \(row 3\)"),
        (["0,50,300,40,60,0", "0.01,50,300,40,60,1", "0.05,0,0,0,60,0"], None, "not evenly spaced"),
        (
            ["0,50,300,60,0", "0.01,50,300,60,0"],
            "time,quadriceps_current_mA,quadriceps_pulse_width_us,theta_deg,torque_Nm",
            "channel quadriceps lacks column\\(s\\) quadriceps_frequency_Hz",
        ),
        (["0,60,0", "0.01,60,1"], "time,theta_deg,torque_Nm", "no stimulation columns"),
        (
            ["0,50,300,40,0", "0.01,50,300,40,1"],
            "time,quadriceps_current_mA,quadriceps_pulse_width_us,quadriceps_frequency_Hz,torque_Nm",
            "missing column\\(s\\) theta_deg",
        ),
    ],
)
def test_bad_recordings_are_refused_with_the_column_named(tmp_path, rows, header, match):
    p = _csv(tmp_path, rows) if header is None else _csv(tmp_path, rows, header)
    with pytest.raises(InputError, match=match):
        read_muscle_recording(p)


def test_a_device_is_not_read():
    with pytest.raises(InputError, match="not a regular file"):
        read_muscle_recording("/dev/zero")


# --------------------------------------------------------------------------- the pieces the fit relies on


def test_clamped_schedule_equals_the_held_command(healthy):
    """simulate_clamped with a schedule that never changes is the held command, bit for bit."""
    cmd = (Stim(70.0, 300.0, 33.0), OFF)
    a = simulate_clamped(healthy, cmd, 0.4, math.radians(50), sample=0.002)
    b = simulate_clamped(healthy, lambda t: cmd, 0.4, math.radians(50), sample=0.002)
    assert np.array_equal(a.torque, b.torque)
    assert b.alpha.shape == (201, 2) and np.all(b.alpha[:, 0] == a.alpha[0])
    # a changing schedule keeps the pulse train going (new current, same period) as the plant's advance does
    th = math.radians(50)
    c = simulate_clamped(healthy, lambda t: (Stim(70.0 if t < 0.2 else 90.0, 300.0, 33.0), OFF), 0.4, th, sample=0.002)
    assert np.array_equal(c.torque[:101], a.torque[:101])
    assert c.torque[-1, 0] > a.torque[-1, 0] * 1.05


@settings(max_examples=60, deadline=None)
@given(
    i=st.floats(0.0, 200.0),
    pw=st.floats(1.0, 1000.0),
    thr=st.floats(0.0, 20.0),
    width=st.floats(0.5, 40.0),
    k=st.floats(0.0, 10.0),
    lam=st.floats(0.0, 1.0),
)
def test_symbolic_recruitment_is_the_recruitment(i, pw, thr, width, k, lam):
    """The CasADi form of recruitment() (what the fit differentiates) is the plant's number."""
    sym = ca.SX.sym("c", 4)
    f = ca.Function("r", [sym], [recruitment(i, pw, RecruitmentCurve(sym[0], sym[1], sym[2], sym[3]))])
    curve = RecruitmentCurve(*(np.array(v) for v in (thr, thr + width, k, lam)))
    assert float(f([thr, thr + width, k, lam])) == pytest.approx(float(recruitment(i, pw, curve)), abs=1e-12)


def test_synthetic_recordings_are_seeded(healthy):
    a = synth_muscle(healthy, "isometric", duration=2.0, seed=7)
    b = synth_muscle(healthy, "isometric", duration=2.0, seed=7)
    c = synth_muscle(healthy, "isometric", duration=2.0, seed=8)
    assert np.array_equal(a.torque_Nm, b.torque_Nm) and not np.array_equal(a.torque_Nm, c.torque_Nm)
    assert np.array_equal(a.truth["torque_Nm"], c.truth["torque_Nm"])


def test_hidden_subject_moves_every_identified_field(healthy):
    h = hidden_subject(healthy, seed=0)
    for f in DEFAULT_FREE:
        ratio = getattr(h.quadriceps, f) / getattr(healthy.quadriceps, f)
        assert ratio == pytest.approx(1 - PERTURBATION) or ratio == pytest.approx(1 + PERTURBATION), f


# --------------------------------------------------------------------------- the commands


@pytest.fixture(scope="module")
def iso_csv(tmp_path_factory):
    d = tmp_path_factory.mktemp("muscle")
    hidden = hidden_subject(load_subject("healthy"), seed=21)
    toml = d / "hidden.toml"
    from fesknee.model.params import subject_to_toml

    toml.write_text(subject_to_toml(hidden))
    out = d / "iso.csv"
    r = runner.invoke(
        app, ["synth", "muscle", "--subject", str(toml), "--out", str(out), "--seed", "3", "--duration-s", "12"]
    )
    assert r.exit_code == 0, r.output
    assert "wrote" in r.output and "6001 samples at 500 Hz" in r.output
    return out, hidden


def test_identify_muscle_writes_json_toml_and_figure(tmp_path, iso_csv):
    csv, hidden = iso_csv
    js, toml, png = tmp_path / "m.json", tmp_path / "m.toml", tmp_path / "m.png"
    r = runner.invoke(app, ["identify", "muscle", str(csv), "--out", str(js), "--subject-out", str(toml)])
    assert r.exit_code == 0, r.output
    payload = json.loads(js.read_text())
    assert payload["protocol"] == "isometric" and payload["muscle"] == "quadriceps"
    assert png.stat().st_size > 10_000  # the figure goes next to --out
    ident = load_subject(toml)
    text = toml.read_text()
    assert text.startswith("# fesknee subject identified from iso.csv (fesknee identify muscle)")
    for f, v in payload["params"].items():
        assert getattr(ident.quadriceps, f) == pytest.approx(v, rel=1e-12)
        assert abs(v / getattr(hidden.quadriceps, f) - 1) < 0.10, f
        src = ident.sources[f"quadriceps.{f}"]
        assert "identified from iso.csv" in src and f"sd {payload['sd_percent'][f]:.2f} %" in src
    # what was not identified keeps the base subject's value and source
    base = load_subject("healthy")
    assert ident.quadriceps.activation_saturation == base.quadriceps.activation_saturation
    assert ident.sources["quadriceps.activation_saturation"] == base.sources["quadriceps.activation_saturation"]
    assert tomllib.loads(text)["name"] == "iso"  # named after the recording, as identify pendulum does


def _refused_cli(tmp_path, args, match):
    out = tmp_path / "o.json"
    r = runner.invoke(app, [*args, "--out", str(out), "--subject-out", str(tmp_path / "o.toml")])
    assert r.exit_code == 2, r.output
    assert isinstance(r.exception, SystemExit)
    assert "Traceback" not in r.output
    assert match in r.output, r.output
    assert not out.exists() and not (tmp_path / "o.toml").exists() and not (tmp_path / "o.png").exists()
    assert not list(tmp_path.glob(".o*"))  # no staged file left


def test_cli_refuses_a_flat_recording(tmp_path, healthy):
    rec = synth_muscle(healthy, "isometric", duration=3.0)
    stim = rec.stim.copy()
    stim[:, 0, 0] = np.where(stim[:, 0, 0] > 0, 4.0, 0.0)
    p = tmp_path / "flat.csv"
    p.write_text(muscle_csv(MuscleRecording(rec.time, stim, rec.theta_deg, 0.0 * rec.torque_Nm)))
    _refused_cli(tmp_path, ["identify", "muscle", str(p)], "flat.csv: quadriceps not identified: flat torque")


def test_cli_refuses_protocols_that_do_not_identify_the_muscle(tmp_path, healthy):
    """Exit 2, the undetermined fields named, nothing written: no stimulation, or maximal stimulation only."""
    sat = _saturating_recording(healthy)
    p = tmp_path / "saturated.csv"
    p.write_text(muscle_csv(sat))
    _refused_cli(
        tmp_path,
        ["identify", "muscle", str(p)],
        "saturated.csv: quadriceps (isometric) not identified: sd of threshold_charge is not finite",
    )
    off = tmp_path / "off.csv"
    off.write_text(muscle_csv(MuscleRecording(sat.time, np.zeros_like(sat.stim), sat.theta_deg, sat.torque_Nm)))
    _refused_cli(tmp_path, ["identify", "muscle", str(off)], "no stimulation: every channel is off")


def test_cli_refuses_bad_input_and_options(tmp_path, iso_csv):
    csv, _ = iso_csv
    bad = _csv(tmp_path, ["0,50,300,40,60,0", "0.01,250,300,40,60,1"])
    _refused_cli(tmp_path, ["identify", "muscle", str(bad)], "'quadriceps_current_mA' is 250 mA")
    _refused_cli(
        tmp_path,
        ["identify", "muscle", str(csv), "--fit", "max_force,contraction_window"],
        "--fit: unknown field(s) contraction_window",
    )
    _refused_cli(tmp_path, ["identify", "muscle", str(csv), "--muscle", "biceps"], "--muscle must be")
    _refused_cli(tmp_path, ["identify", "muscle", str(tmp_path / "none.csv")], "none.csv: no such file")
    _refused_cli(tmp_path, ["identify", "muscle", str(csv), "--subject", "nobody"], "unknown subject 'nobody'")
    (tmp_path / "afile").write_text("")
    r = runner.invoke(app, ["identify", "muscle", str(csv), "--out", str(tmp_path / "afile" / "x.json")])
    assert r.exit_code == 2 and "afile is not a folder" in r.output


def test_synth_refuses_out_of_range_options(tmp_path):
    for args, match in (
        (["--protocol", "treadmill"], "--protocol must be isometric or free-shank"),
        (["--noise-percent", "80"], "--noise-percent must be within [0, 50] %"),
        (["--rate", "10"], "--rate must be within [50, 5000] Hz"),
        (["--theta-deg", "170"], "--theta-deg must be within [0, 140] deg"),
        (["--muscle", "calf"], "--muscle must be quadriceps or hamstrings"),
    ):
        out = tmp_path / "s.csv"
        r = runner.invoke(app, ["synth", "muscle", "--out", str(out), *args])
        assert r.exit_code == 2 and match in r.output, (args, r.output)
        assert not out.exists()
    r = runner.invoke(app, ["synth", "muscle", "--out", str(tmp_path / "s.txt")])
    assert r.exit_code == 2 and "--out must be a .csv file" in r.output
