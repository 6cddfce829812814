"""Refusals that the type annotations made explicit (a missing table named, not an AttributeError)."""

from __future__ import annotations

import math

import pytest

from fesknee.control import fatigue_mpc
from fesknee.control.base import Observation
from fesknee.model.params import load_subject


def test_fatigue_mpc_built_by_hand_on_a_model_without_fatigue_names_the_table():
    """FatigueMPC on a model without a [fatigue] table: a ValueError naming it (was 'NoneType' has no attribute)."""
    model = load_subject("healthy-v0")
    assert model.fatigue is None
    c = fatigue_mpc.FatigueMPC(model, fatigue_mpc.FatigueMPCConfig(), 60.0)
    obs = Observation(0.0, math.radians(90.0), math.radians(60.0), 0.0, 0.01)
    with pytest.raises(ValueError, match=r"\[fatigue\] table"):
        c.step(c.reset(obs), obs)


def test_fatigue_mpc_on_a_model_with_fatigue_steps():
    """The same call on a model with the table runs (the refusal above is about the table only)."""
    model = load_subject("healthy")
    c = fatigue_mpc.FatigueMPC(model, fatigue_mpc.FatigueMPCConfig(), float(model.quadriceps.max_current))
    obs = Observation(0.0, math.radians(90.0), math.radians(60.0), 0.0, 0.01)
    _, state, info = c.step(c.reset(obs), obs)
    assert math.isfinite(info["fitness_estimate"])
