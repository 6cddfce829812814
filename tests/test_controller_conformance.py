"""One conformance test over every registered controller: the protocol in content, not only in shape."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fesknee.control.base import INFO_KEYS, REQUIRED_INFO, Observation, ObservationBatch, as_batch
from fesknee.control.registry import controller_names, make_controller
from fesknee.model.params import load_subject
from fesknee.model.stimulation import Stim

SUBJECT = load_subject("healthy")
NAMES = controller_names()


def _observations(period=0.01, n=60):
    """A plausible closed-loop-like sequence: a knee moving from 90 deg towards 45 deg, a step at 0.2 s."""
    out = []
    for k in range(n):
        t = k * period
        theta = math.radians(90 - 30 * (1 - math.exp(-t / 0.3)))
        ref = math.radians(45 if t >= 0.2 else 90)
        out.append(Observation(t=t, theta=theta, theta_ref=ref, period=period))
    return out


def _run(ctrl, obs):
    state = ctrl.reset(obs[0])
    out = []
    for o in obs:
        cmd, state, info = ctrl.step(state, o)
        out.append((cmd, {k: v for k, v in info.items() if k not in ("solve_time_ms", "step_time_ms")}))
    return out


@pytest.fixture(scope="module", params=NAMES)
def controller(request):
    return make_controller(request.param, SUBJECT)


def test_commands_are_stim_pairs_and_info_keys_are_documented(controller):
    for cmd, info in _run(controller, _observations()):
        assert len(cmd) == 2 and all(isinstance(c, Stim) for c in cmd)
        assert set(info) <= set(INFO_KEYS), f"undocumented info keys: {set(info) - set(INFO_KEYS)}"
        assert set(REQUIRED_INFO) - {"solve_time_ms"} <= set(info)
        for k, v in info.items():
            assert isinstance(v, float) and math.isfinite(v), (k, v)
        assert info["solver_ok"] == 1.0


def test_same_observations_same_commands(controller):
    obs = _observations()
    assert _run(controller, obs) == _run(controller, obs)


def test_reset_starts_again(controller):
    obs = _observations()
    first = _run(controller, obs)
    _run(controller, list(reversed(obs)))  # anything in between
    assert _run(controller, obs) == first


def test_step_does_not_mutate_its_state(controller):
    obs = _observations()
    state = controller.reset(obs[0])
    a = controller.step(state, obs[0])
    b = controller.step(state, obs[0])
    assert a[0] == b[0]


def test_batched_step_equals_scalar_steps(controller):
    obs = _observations(n=40)
    offsets = np.radians([0.0, 3.0, -2.0])
    batch = as_batch(controller)
    scalar = []
    for d in offsets:
        shifted = [Observation(o.t, o.theta + d, o.theta_ref, o.theta_ref_rate, o.period) for o in obs]
        scalar.append(_run(controller, shifted))
    first = obs[0]
    ob = ObservationBatch(first.t, first.theta + offsets, np.full(3, first.theta_ref), np.zeros(3), first.period)
    state = batch.reset_batch(ob)
    for k, o in enumerate(obs):
        ob = ObservationBatch(o.t, o.theta + offsets, np.full(3, o.theta_ref), np.zeros(3), o.period)
        cmds, state, info = batch.step_batch(state, ob)
        for i in range(3):
            q, h = scalar[i][k][0]
            expected = [[q.current, q.pulse_width, q.frequency], [h.current, h.pulse_width, h.frequency]]
            np.testing.assert_allclose(cmds[i], expected, rtol=0, atol=1e-9)


def test_unknown_option_is_refused():
    for name in NAMES:
        with pytest.raises(ValueError, match="no option"):
            make_controller(name, SUBJECT, not_an_option=1)


def test_unknown_name_is_refused():
    with pytest.raises(ValueError, match="unknown controller"):
        make_controller("nope", SUBJECT)
