"""Actuation on the calibrated muscle (issue 12.3 point 5): the pulse-width controllers' current comes
from the subject, so that the whole alpha range they plan with reaches the muscle through the envelope."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from fesknee.control.actuation import (
    FULL_ALPHA,
    MAX_PULSE_WIDTH_US,
    Actuation,
    alpha_to_stim,
    for_subject,
    full_recruitment_current,
    signed_to_array,
    signed_to_command,
)
from fesknee.control.registry import make_controller
from fesknee.model.params import list_subjects, load_subject
from fesknee.model.stimulation import max_recruitment, recruitment
from fesknee.safety.envelope import DeviceLimits, Envelope

PULSE_WIDTH_CONTROLLERS = ("mpc", "pp", "pp-classic", "nmpc")


def test_the_longest_pulse_width_is_the_devices():
    assert DeviceLimits().max_pulse_width == MAX_PULSE_WIDTH_US


@pytest.mark.parametrize("name", list_subjects())
def test_full_recruitment_current_is_the_smallest_whole_mA_that_recruits_fully(name):
    s = load_subject(name)
    i = full_recruitment_current(s)
    assert i == int(i) and i <= min(s.quadriceps.max_current, s.hamstrings.max_current)
    for m in (s.quadriceps, s.hamstrings):
        assert recruitment(i, MAX_PULSE_WIDTH_US, m) == 1.0
        assert recruitment(i - 1.0, MAX_PULSE_WIDTH_US, m) < 1.0 or i - 1.0 < 1.0


def test_calibrated_and_v0_currents():
    """60 mA was fesknee 0.1's full recruitment at 500 us (charge 30 uC); the calibrated muscle needs 85 mA."""
    assert full_recruitment_current(load_subject("healthy-v0")) == 60.0
    assert full_recruitment_current(load_subject("healthy")) == 85.0
    assert max_recruitment(60.0, load_subject("healthy").quadriceps, MAX_PULSE_WIDTH_US) == pytest.approx(
        0.747, abs=1e-3
    )


@pytest.mark.parametrize("name", PULSE_WIDTH_CONTROLLERS)
def test_controllers_deliver_full_recruitment_through_the_envelope(healthy, name):
    opts = {"codegen": False} if name == "nmpc" else {}
    c = make_controller(name, healthy, **opts)
    act = c.config.actuation
    assert act.mode == "pulse_width" and act.current == 85.0
    env = Envelope.from_subject(healthy)
    for alpha in (0.01, 0.5, 0.75, 0.9, 1.0):
        q, h = signed_to_command(alpha, healthy, act)
        assert not h.on and q.current == 85.0 and q.pulse_width <= MAX_PULSE_WIDTH_US
        (qe, _), events = env.apply((q, h))
        assert events == ()  # inside the envelope: nothing clipped
        assert recruitment(qe.current, qe.pulse_width, healthy.quadriceps) == pytest.approx(alpha, abs=1e-9)
    # what 60 mA gave: alpha 1 asks for more than 500 us, the envelope clips it, 0.75 reaches the muscle
    q60, _ = signed_to_command(0.74, healthy, Actuation(mode="pulse_width", current=60.0))
    assert q60.pulse_width <= MAX_PULSE_WIDTH_US
    rows = signed_to_array(np.array([0.3, 1.0]), healthy, act)
    assert np.all(rows[:, 0, 0] == 85.0) and rows[1, 0, 1] <= MAX_PULSE_WIDTH_US


def test_an_explicit_current_is_kept_and_warned_about(healthy):
    with pytest.warns(UserWarning, match=r"at 60 mA the longest pulse width \(500 us\) recruits at most alpha = 0.747"):
        c = make_controller("mpc", healthy, actuation=Actuation(mode="pulse_width", current=60.0))
    assert c.config.actuation.current == 60.0
    q, _ = signed_to_command(1.0, healthy, c.config.actuation)
    assert math.isinf(q.pulse_width) or q.pulse_width > MAX_PULSE_WIDTH_US  # what 60 mA would need


def test_the_clinical_limit_caps_the_current(healthy):
    weak_limit = healthy.replace(**{"quadriceps.max_current": 70.0})
    with pytest.warns(UserWarning, match="recruits at most alpha"):
        act = for_subject(Actuation(mode="pulse_width", current=None), weak_limit)
    assert act.current == 70.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no warning when the current recruits fully
        assert for_subject(Actuation(mode="pulse_width", current=None), healthy).current == 85.0
        assert for_subject(Actuation(mode="current"), healthy) == Actuation(mode="current")


def test_an_unset_current_is_refused_before_it_reaches_a_muscle(healthy):
    act = Actuation(mode="pulse_width", current=None)
    with pytest.raises(ValueError, match="the actuation's current is not set"):
        alpha_to_stim(0.5, healthy.quadriceps, act)
    with pytest.raises(ValueError, match="the actuation's current is not set"):
        signed_to_array(np.array([0.5]), healthy, act)
    with pytest.raises(ValueError, match="current must be a finite number > 0"):
        Actuation(mode="pulse_width", current=-5.0)


@pytest.mark.parametrize("mode", ["pulse_width", "current"])
def test_requests_a_rounding_below_full_recruitment_are_full_recruitment(healthy, mode):
    """The recruitment is flat at saturation: without the snap one ulp of alpha below 1 moved the pulse
    width by 6e-5 us (a batched and a single MPC run parted by 1e-5 us, tests/test_safety_supervisor_batch.py)."""
    act = for_subject(Actuation(mode=mode, current=None), healthy)
    field = "pulse_width" if mode == "pulse_width" else "current"
    k = 1 if mode == "pulse_width" else 0
    full = alpha_to_stim(1.0, healthy.quadriceps, act)
    for a in (1.0 - 1e-16, 1.0 - 1e-12, FULL_ALPHA, 1.5):
        assert alpha_to_stim(a, healthy.quadriceps, act) == full, a
    batch = signed_to_array(np.array([1.0 - 1e-16, 1.0 - 1e-9, 1.0, 0.9]), healthy, act)
    assert np.all(batch[:3, 0, k] == getattr(full, field))
    below = alpha_to_stim(0.9, healthy.quadriceps, act)
    assert batch[3, 0, k] == getattr(below, field) < getattr(full, field)  # below the snap the inverse is the inverse
    assert recruitment(below.current, below.pulse_width, healthy.quadriceps) == pytest.approx(0.9, abs=1e-9)
    edge = alpha_to_stim(np.nextafter(FULL_ALPHA, 0.0), healthy.quadriceps, act)
    assert (
        0.0 < getattr(full, field) - getattr(edge, field) < (1.0 if mode == "pulse_width" else 0.1)
    )  # the jump is below 1 us (0.1 mA)
