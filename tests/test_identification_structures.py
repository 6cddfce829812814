"""Identification of real-looking recordings (issue 8): passive structures, AIC/BIC, trajectory fit, inclined thigh."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
from typer.testing import CliRunner

from fesknee.cli.app import app
from fesknee.identification.kinematics import knee_angle, thigh_inclination
from fesknee.identification.pendulum.fit import STRUCTURES, fit_linear, refine
from fesknee.identification.pendulum.io import Recording, write_c3d
from fesknee.identification.pendulum.synth import synth_pendulum
from fesknee.identification.workflow import identify_recording
from fesknee.model.knee import knee_torques, param_vector, passive_equilibrium, unpack
from fesknee.model.params import load_subject
from fesknee.simulation.open_loop import simulate_open_loop

runner = CliRunner()

# (structure, parameters in SI, thigh inclination [deg]); rest angles 60-90 deg, thigh 0-20 deg
CASES = [
    ("chapter", None, 0.0),
    ("chapter", None, 12.0),
    ("rest-angle", (0.10, 1.5, np.radians(65.0)), 0.0),
    ("rest-angle", (0.12, 2.5, np.radians(85.0)), 20.0),
    ("baseline-torque", (0.10, -1.5), 5.0),
    ("baseline-torque", (0.15, 2.0), 18.0),
]


def _recording(trial):
    pts = [trial.points[k] / 1000.0 for k in trial.labels]
    return Recording(trial.time, knee_angle(*pts), trial.rate, thigh_inclination(pts[0], pts[1]), "synthetic", "c3d")


@pytest.mark.parametrize("k", range(len(CASES)), ids=[f"{c[0]}-{c[2]:g}deg" for c in CASES])
def test_auto_chooses_the_generating_structure_and_recovers_it(k):
    structure, params, incl = CASES[k]
    s = load_subject("paraplegic1")
    trial = synth_pendulum(s, structure=structure, passive=params, inclination_deg=incl, noise_mm=1.0, seed=40 + k)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out = identify_recording(_recording(trial), s.segment, passive="auto")
    fit = out["fit"]
    assert fit.structure == structure, out["json"]["selection"]
    assert fit.converged and fit.method == "trajectory"
    for name, want in trial.truth["params"].items():
        assert fit.params[name] == pytest.approx(want, rel=0.10), name
    assert out["json"]["thigh_inclination_deg"] == pytest.approx(incl, abs=0.3)
    assert set(out["json"]["structures"]) == set(STRUCTURES)
    assert all(v["fit_rmse_deg"] is not None for v in out["json"]["structures"].values())
    assert fit.fit_rmse_deg < 0.5


def test_the_chapter_form_misfits_a_rest_angle_recording():
    """Issue 8's observation: a shank resting near 70 deg cannot be fitted by -K_e theta."""
    s = load_subject("healthy")
    trial = synth_pendulum(s, structure="rest-angle", passive=(0.1, 2.0, np.radians(60)), inclination_deg=15.0, seed=3)
    rec = _recording(trial)
    fits = {
        n: refine(fit_linear(rec.time, rec.theta_deg, s.segment, n, inclination_deg=15.0), s.segment)
        for n in ("chapter", "rest-angle")
    }
    assert fits["chapter"].fit_rmse_deg > 2.0
    assert fits["rest-angle"].fit_rmse_deg < 0.5
    # ignoring the inclination (gravity on the knee angle) biases the rest angle by about the inclination
    wrong = refine(fit_linear(rec.time, rec.theta_deg, s.segment, "rest-angle"), s.segment)
    assert abs(np.degrees(wrong.params["theta_r"] - fits["rest-angle"].params["theta_r"])) > 5


def test_refinement_reports_non_convergence():
    s = load_subject("healthy")
    trial = synth_pendulum(s, seed=1, duration=10.0)
    rec = _recording(trial)
    start = fit_linear(rec.time, rec.theta_deg, s.segment).params
    lin = fit_linear(rec.time, rec.theta_deg, s.segment)
    lin.params = {"F_v": 3 * start["F_v"], "K_e": 5 * start["K_e"]}
    bad = refine(lin, s.segment, max_nfev=1)
    assert bad.converged is False and bad.message
    good = refine(fit_linear(rec.time, rec.theta_deg, s.segment), s.segment)
    assert good.converged is True
    assert good.sd_percent["K_e"] < 10 and np.isfinite(good.sd_percent["F_v"])


def test_cli_auto_json_toml_and_simulate_reproduces_the_recording(tmp_path):
    s = load_subject("healthy")
    trial = synth_pendulum(s, structure="rest-angle", passive=(0.1, 1.8, np.radians(70)), inclination_deg=10.0, seed=8)
    f = write_c3d(trial, tmp_path / "ra.c3d")
    out, toml, png = tmp_path / "ra.json", tmp_path / "ra.toml", tmp_path / "ra.png"
    seg = s.segment
    res = runner.invoke(
        app,
        [
            "identify",
            "pendulum",
            str(f),
            "--inertia",
            str(seg.inertia),
            "--mass",
            str(seg.mass),
            "--com",
            str(seg.com_distance),
            "--passive",
            "auto",
            "--out",
            str(out),
            "--subject-out",
            str(toml),
            "--figure",
            str(png),
        ],
    )
    assert res.exit_code == 0, res.output
    data = json.loads(out.read_text())
    assert data["structure"] == "rest-angle" and data["converged"] is True
    assert "lowest BIC" in data["selection"]["reason"]
    assert {"chapter", "rest-angle", "baseline-torque"} <= set(data["structures"])
    assert png.exists()
    ident = load_subject(toml)
    assert ident.passive.rest_angle_deg == pytest.approx(70.0, abs=1.0)
    assert ident.segment.thigh_inclination_deg == pytest.approx(10.0, abs=0.3)
    # fesknee's own model, with the TOML, reproduces the recording from the release
    n = int(8.0 * 50)
    sim = simulate_open_loop(ident, duration=8.0, theta0_deg=45.0, period=0.02)
    i0 = int(round(trial.truth["release_time"] * 50))
    truth = trial.truth["theta_deg"][i0 : i0 + n + 1]
    assert np.sqrt(np.mean((sim.theta_deg - truth) ** 2)) < 1.0


def test_model_defaults_keep_the_chapter_equation():
    s = load_subject("healthy")
    assert (
        s.passive.rest_angle_deg == 0.0 and s.passive.baseline_torque == 0.0 and s.segment.thigh_inclination_deg == 0.0
    )
    P = unpack(param_vector(s))
    th = np.radians(50.0)
    chapter = s.segment.mass * s.segment.gravity * s.segment.com_distance * np.cos(th) - s.passive.stiffness * th
    assert float(knee_torques(th, 0.0, 0.0, 0.0, 0.0, P)) == pytest.approx(chapter)
    t = s.replace(**{"passive.rest_angle_deg": 70.0, "passive.stiffness": 2.0, "segment.thigh_inclination_deg": 10.0})
    eq = np.degrees(passive_equilibrium(t))
    assert 70.0 < eq < 80.0  # between theta_r and gravity's 90 - 10 deg
    b = s.replace(**{"passive.stiffness": 0.0, "passive.baseline_torque": 1.0})
    assert np.degrees(passive_equilibrium(b)) > 90.0  # a positive (flexing) baseline torque: rest beyond 90 deg
