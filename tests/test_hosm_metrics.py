"""The muscle-side metrics of issue 14.3 on synthetic runs with known answers, and on real runs."""

from __future__ import annotations

from types import SimpleNamespace as NS

import numpy as np
import pytest

from fesknee.model.params import load_subject
from fesknee.simulation.metrics import (
    antagonist_switches_per_s,
    chattering,
    input_sensitivity,
    mechanical_co_contraction,
    muscle_metrics,
)
from fesknee.studies.closed_loop import run_closed_loop
from fesknee.studies.scenarios import load_scenario

TS = 0.01


def _run(alpha_q, alpha_h=None, fq=None, fh=None, tau=None):
    """A run with the given delivered recruitments (and forces, external torque) at 100 Hz."""
    n = len(alpha_q)
    alpha_h = np.zeros(n) if alpha_h is None else np.asarray(alpha_h, float)
    alpha = np.stack([np.asarray(alpha_q, float), alpha_h], axis=1)
    states = np.zeros((n, 6))
    states[:, 2] = 0.0 if fq is None else fq
    states[:, 3] = 0.0 if fh is None else fh
    stim = np.zeros((n, 2, 3))
    for c in range(2):
        on = alpha[:, c] > 0
        stim[on, c, 0] = 20.0 + 80.0 * alpha[on, c]
        stim[on, c, 1:] = (300.0, 40.0)
    res = NS(
        time=np.arange(n) * TS,
        states=states,
        alpha=alpha,
        stim=stim,
        tau_ext=np.zeros(n) if tau is None else np.asarray(tau, float),
    )
    return NS(result=res)


# ------------------------------------------------------------------------------------ co-contraction


def test_co_contraction_counts_only_samples_with_both_forces_above_their_thresholds():
    n = 200
    fq = np.where(np.arange(n) >= 50, 100.0, 0.0)  # F0_q = 1000: threshold 50 N
    fh = np.where(np.arange(n) >= 120, 45.0, 30.0)  # F0_h = 800: threshold 40 N; 30 N never counts
    m = mechanical_co_contraction(_run(np.zeros(n), fq=fq, fh=fh), (1000.0, 800.0))
    assert m["co_contraction_time_s"] == pytest.approx(0.8)
    assert m["co_contraction_impulse_Ns"] == pytest.approx(45.0 * 0.8)
    # both stimulated is not the point: forces are (a muscle relaxing after its stimulation stopped)
    assert mechanical_co_contraction(_run(np.zeros(n), fq=fq, fh=fh), (1000.0, 800.0), window=(0.0, 1.0)) == {
        "co_contraction_time_s": 0.0,
        "co_contraction_impulse_Ns": 0.0,
    }


def test_co_contraction_refuses_nonsense():
    run = _run(np.zeros(10), fq=np.full(10, np.nan))
    with pytest.raises(ValueError, match="non-finite"):
        mechanical_co_contraction(run, (1000.0, 800.0))
    with pytest.raises(ValueError, match="F0"):
        mechanical_co_contraction(_run(np.zeros(10)), (0.0, 800.0))
    with pytest.raises(ValueError, match="window"):
        mechanical_co_contraction(_run(np.zeros(10)), (1000.0, 800.0), window=(1.0, 0.5))


# ------------------------------------------------------------------------------------ switches


def test_switches_count_changes_of_the_stimulated_muscle_ignoring_silences():
    q = [0.2, 0.2, 0.0, 0.0, 0.0, 0.0, 0.3, 0.0, 0.0, 0.0]
    h = [0.0, 0.0, 0.0, 0.1, 0.1, 0.0, 0.0, 0.0, 0.0, 0.1]
    # Q Q . H H . Q . . H: three switches in 0.1 s
    assert antagonist_switches_per_s(_run(q, h)) == pytest.approx(30.0)
    assert antagonist_switches_per_s(_run(q, h), window=(0.0, 0.03)) == 0.0
    assert antagonist_switches_per_s(_run([0.1] * 10)) == 0.0
    assert antagonist_switches_per_s(_run([0.1] * 10), window=(0.0, 0.005)) is None


# ------------------------------------------------------------------------------------ chattering


def test_chattering_finds_the_frequency_and_amplitude_of_a_relay():
    t = np.arange(0, 4.0, TS)
    a = 0.2 + 0.05 * np.sin(2 * np.pi * 7.0 * t)
    c = chattering(_run(a))
    assert c["alpha_dominant_frequency_hz"] == pytest.approx(7.0, abs=0.25)
    assert c["alpha_oscillation_amplitude"] == pytest.approx(0.05, rel=0.1)
    assert c["alpha_total_variation_per_s"] == pytest.approx(4 * 0.05 * 7.0, rel=0.03)


def test_a_signed_relay_between_the_muscles_is_seen_as_one_signal():
    t = np.arange(0, 2.0, TS)
    v = 0.03 * np.sign(np.sin(2 * np.pi * 6.0 * t))
    c = chattering(_run(np.clip(v, 0, None), np.clip(-v, 0, None)))
    assert c["alpha_dominant_frequency_hz"] == pytest.approx(6.0, abs=0.5)
    assert c["alpha_total_variation_per_s"] == pytest.approx(0.06 * 12, rel=0.1)


def test_no_chattering_is_not_applicable_rather_than_a_number():
    c = chattering(_run(np.full(300, 0.18)))
    assert c["alpha_total_variation_per_s"] == 0.0
    assert c["alpha_dominant_frequency_hz"] is None and c["alpha_oscillation_amplitude"] is None
    slow = 0.2 + 0.05 * np.sin(2 * np.pi * 0.5 * np.arange(0, 4.0, TS))  # a movement, not chattering
    c = chattering(_run(slow))
    assert c["alpha_total_variation_per_s"] > 0
    assert c["alpha_dominant_frequency_hz"] is None and c["alpha_oscillation_amplitude"] is None
    tiny = 0.2 + 2e-4 * np.sin(2 * np.pi * 7.0 * np.arange(0, 4.0, TS))  # below a stimulator's resolution
    assert chattering(_run(tiny))["alpha_dominant_frequency_hz"] is None
    assert chattering(_run(np.full(300, 0.1)), window=(0.0, 0.2))["alpha_dominant_frequency_hz"] is None


def test_chattering_refuses_non_finite_recruitment():
    a = np.full(100, 0.1)
    a[50] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        chattering(_run(a))


# ------------------------------------------------------------------------------------ input sensitivity


def test_input_sensitivity_is_zero_for_the_same_run_and_sees_only_the_low_passed_response():
    n = 800
    t = np.arange(n) * TS
    tau = np.where((t >= 5.0) & (t < 5.2), 3.0, 0.0)
    base = 0.18 + 0.03 * np.sign(np.sin(2 * np.pi * 7.0 * t))  # the controller's own relay, in both runs
    quiet = _run(base)
    assert input_sensitivity(_run(base, tau=tau), quiet) == 0.0
    # a 0.1 response for 0.5 s after the push: seen (the filter keeps most of it)
    resp = base + np.where((t >= 5.0) & (t < 5.5), 0.1, 0.0)
    assert 0.07 < input_sensitivity(_run(resp, tau=tau), quiet) < 0.12  # the Butterworth overshoots a little
    # a shift of the relay's phase only (same amplitude, 7 Hz): filtered out
    shifted = 0.18 + 0.03 * np.sign(np.sin(2 * np.pi * 7.0 * t + np.where(t >= 5.0, 1.0, 0.0)))
    assert input_sensitivity(_run(shifted, tau=tau), quiet) < 0.01


def test_input_sensitivity_without_a_push_or_on_other_grids():
    quiet = _run(np.full(100, 0.1))
    assert input_sensitivity(_run(np.full(100, 0.1)), quiet) is None
    with pytest.raises(ValueError, match="time grid"):
        input_sensitivity(_run(np.full(100, 0.1), tau=np.ones(100)), _run(np.full(90, 0.1)))
    with pytest.raises(ValueError, match="cutoff"):
        input_sensitivity(_run(np.full(100, 0.1), tau=np.ones(100)), quiet, cutoff_hz=60.0)


# ------------------------------------------------------------------------------------ on real runs


@pytest.mark.parametrize("name", ["hosm", "hosm-pcl", "pid"])
def test_muscle_metrics_of_a_closed_loop_study_are_finite_or_not_applicable(name):
    s = load_subject("healthy")
    m = run_closed_loop(load_scenario("perturbation"), s, controller=name).metrics["muscle"]
    for k, v in m.items():
        assert v is None or np.isfinite(v), (k, v)
    assert m["input_sensitivity"] is not None and m["input_sensitivity"] > 0
    assert m["co_contraction_time_s"] >= 0 and m["antagonist_switches_per_s"] >= 0
    assert set(m) == set(muscle_metrics(NS(result=_run(np.zeros(10)).result), s))
