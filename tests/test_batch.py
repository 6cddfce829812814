"""Batch simulation: N plants together give what the single-plant simulator gives for each."""

from __future__ import annotations

import numpy as np
import pytest

from fesknee.control.registry import make_controller
from fesknee.model.stimulation import OFF, Stim
from fesknee.simulation.batch import simulate_batch, simulate_batch_open_loop
from fesknee.simulation.closed_loop import simulate_closed_loop
from fesknee.simulation.metrics import tracking_metrics
from fesknee.simulation.open_loop import simulate_open_loop


@pytest.fixture(scope="module")
def plants(healthy):
    rng = np.random.default_rng(7)
    out = []
    for _ in range(4):
        f = 1 + 0.2 * (2 * rng.random(4) - 1)
        out.append(
            healthy.replace(
                **{
                    "segment.mass": healthy.segment.mass * f[0],
                    "segment.com_distance": healthy.segment.com_distance * f[1],
                    "segment.inertia": healthy.segment.inertia * f[2],
                    "passive.viscosity": healthy.passive.viscosity * f[3],
                }
            )
        )
    return out


@pytest.mark.parametrize("name", ["pid", "nmpc"])
def test_closed_loop_batch_matches_single_runs(healthy, plants, name):
    c = make_controller(name, healthy, **({"codegen": False} if name == "nmpc" else {}))
    ref = lambda t: np.radians(90.0 if t < 0.3 else 50.0)  # noqa: E731
    b = simulate_batch(plants, c, ref, 1.5, noise_deg=0.05, seeds=range(len(plants)))
    for i, pl in enumerate(plants):
        single = simulate_closed_loop(pl, c, ref, 1.5, noise_deg=0.05, seed=i)
        np.testing.assert_allclose(b.states[i], single.result.states, rtol=1e-9, atol=1e-9)
        np.testing.assert_array_equal(b.stim[i], single.result.stim)
        m_b, m_s = tracking_metrics(b.run(i)), tracking_metrics(single)
        assert m_b["rmse_deg"] == pytest.approx(m_s["rmse_deg"], rel=1e-9)


def test_open_loop_batch_matches_single_runs(plants):
    def sched(t):
        return (Stim(60.0, 300.0, 40.0) if t < 0.6 else OFF, OFF)

    b = simulate_batch_open_loop(plants, sched, 1.0, theta0_deg=[90.0, 80.0, 70.0, 60.0])
    for i, (pl, th0) in enumerate(zip(plants, [90.0, 80.0, 70.0, 60.0])):
        single = simulate_open_loop(pl, sched, 1.0, theta0_deg=th0)
        np.testing.assert_allclose(b.states[i], single.states, rtol=1e-9, atol=1e-9)


def test_batch_checks_its_inputs(healthy, plants):
    c = make_controller("pid", healthy)
    with pytest.raises(ValueError, match="controllers"):
        simulate_batch(plants, [c, c], lambda t: 1.0, 0.1)
    with pytest.raises(ValueError, match="duration"):
        simulate_batch(plants, c, lambda t: 1.0, 0.0)
    with pytest.raises(ValueError, match="at least one"):
        simulate_batch([], c, lambda t: 1.0, 0.1)


def test_advance_batch_matches_advance(healthy, plants):
    from fesknee.simulation.batch import advance_batch
    from fesknee.simulation.plant import advance, initial_state

    cmds = [(Stim(60.0, 200.0 + 50 * i, 40.0), OFF if i % 2 else Stim(30.0, 300.0, 25.0)) for i in range(4)]
    states = [initial_state(np.radians(60.0 + 5 * i)) for i in range(4)]
    for k in range(1, 6):
        singles = [advance(st, c, 0.01 * k, pl) for st, c, pl in zip(states, cmds, plants)]
        states = advance_batch(states, cmds, 0.01 * k, plants)
        for a, b in zip(states, singles):
            np.testing.assert_allclose(a.x, b.x, rtol=1e-12, atol=1e-12)
            assert a.quad == b.quad and a.ham == b.ham and a.t == b.t
