"""The one loop: N plants in lockstep give, for each, what one plant alone gives."""

from __future__ import annotations

import numpy as np
import pytest

from fesknee.control.registry import make_controller
from fesknee.model.stimulation import OFF, Stim
from fesknee.simulation.loop import NoisySensor, run_loop
from fesknee.simulation.metrics import tracking_metrics
from fesknee.simulation.open_loop import simulate_batch_open_loop, simulate_open_loop
from fesknee.simulation.plant import BatchState, PlantBatch, advance, advance_batch, initial_state
from fesknee.simulation.simulate import simulate_batch, simulate_closed_loop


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


def ref(t):
    return np.radians(90.0 if t < 0.3 else 50.0)


@pytest.mark.parametrize("name", ["pid", "nmpc"])
def test_closed_loop_batch_matches_single_runs(healthy, plants, name):
    c = make_controller(name, healthy, **({"codegen": False} if name == "nmpc" else {}))
    b = simulate_batch(plants, c, ref, 1.5, noise_deg=0.05, seeds=range(len(plants)))
    for i, pl in enumerate(plants):
        single = simulate_closed_loop(pl, c, ref, 1.5, noise_deg=0.05, seed=i)
        np.testing.assert_allclose(b.states[i], single.result.states, rtol=1e-9, atol=1e-9)
        np.testing.assert_array_equal(b.stim[i], single.result.stim)
        m_b, m_s = tracking_metrics(b.run(i)), tracking_metrics(single)
        assert m_b["rmse_deg"] == pytest.approx(m_s["rmse_deg"], rel=1e-9)


def test_a_run_does_not_depend_on_its_batch(healthy, plants):
    """Run 2 alone, and inside batches of 3 and 4 with other plants and seeds: the same numbers."""
    c = make_controller("pid", healthy)
    alone = simulate_batch([plants[2]], c, ref, 1.0, noise_deg=0.1, seeds=[22]).run(0)
    for batch, seeds in (([plants[0], plants[1], plants[2]], [5, 6, 22]), (plants, [9, 8, 22, 7])):
        other = simulate_batch(batch, c, ref, 1.0, noise_deg=0.1, seeds=seeds).run(2)
        np.testing.assert_allclose(other.result.states, alone.result.states, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(other.theta_meas, alone.theta_meas)


def test_faults_in_a_batch_act_on_every_run_as_alone(healthy, plants):
    c = make_controller("pid", healthy)
    faults = ["sensor-nan@0.4:0.1", "device-disconnect@0.8:0.1"]
    b = simulate_batch(plants[:2], c, ref, 1.5, safety="supervised", faults=faults, seeds=[0, 1])
    for i in range(2):
        single = simulate_closed_loop(plants[i], c, ref, 1.5, safety="supervised", faults=faults, seed=i)
        np.testing.assert_array_equal(b.stim[i], single.result.stim)
        assert b.run(i).events == single.events
        assert ("sensor:non_finite" in {e for _, e in single.events}) and any(
            e == "device:disconnect" for _, e in single.events
        )


def test_open_loop_batch_matches_single_runs(plants):
    def sched(t):
        return (Stim(60.0, 300.0, 40.0) if t < 0.6 else OFF, OFF)

    b = simulate_batch_open_loop(plants, sched, 1.0, theta0_deg=[90.0, 80.0, 70.0, 60.0])
    for i, (pl, th0) in enumerate(zip(plants, [90.0, 80.0, 70.0, 60.0], strict=True)):
        single = simulate_open_loop(pl, sched, 1.0, theta0_deg=th0)
        np.testing.assert_allclose(b.states[i], single.states, rtol=1e-9, atol=1e-9)


def test_open_loop_equals_the_plant_stepped_by_hand(healthy):
    """The loop adds nothing: advance() called sample by sample gives the same states."""
    cmd = (Stim(60.0, 300.0, 40.0), OFF)
    res = simulate_open_loop(healthy, lambda t: cmd, 0.5, theta0_deg=70.0)
    st = initial_state(np.radians(70.0))
    for k in range(1, 51):
        st = advance(st, cmd, 0.01 * k, healthy)
        np.testing.assert_allclose(res.states[k], st.x, rtol=1e-12, atol=1e-12)


def test_loop_checks_its_inputs(healthy, plants):
    c = make_controller("pid", healthy)
    for bad, match in ((0.0, "duration"), (float("inf"), "duration"), (0.015, "whole number")):
        with pytest.raises(ValueError, match=match):
            run_loop(plants, c, lambda t: 1.0, bad)
    with pytest.raises(ValueError, match="at least one"):
        run_loop([], c, lambda t: 1.0, 0.1)
    with pytest.raises(ValueError, match="seeds"):
        run_loop(plants, c, lambda t: 1.0, 0.1, seeds=[1, 2])
    with pytest.raises(ValueError, match="theta0"):
        run_loop(plants, c, lambda t: 1.0, 0.1, theta0=[1.0, 2.0])
    with pytest.raises(ValueError, match="noise_sd"):
        NoisySensor(noise_sd=-1.0)
    with pytest.raises(ValueError, match="safety"):
        simulate_closed_loop(healthy, c, lambda t: 1.0, 0.1, safety="none")
    with pytest.raises(TypeError, match="unexpected"):
        simulate_closed_loop(healthy, c, lambda t: 1.0, 0.1, theta0_deg=90.0)
    with pytest.raises(ValueError, match="after the end"):
        simulate_closed_loop(healthy, c, lambda t: 1.0, 0.5, faults=["sensor-nan@2.0"])


def test_advance_batch_matches_advance(plants):
    cmds = [(Stim(60.0, 200.0 + 50 * i, 40.0), OFF if i % 2 else Stim(30.0, 300.0, 25.0)) for i in range(4)]
    arr = np.array([[[c.current, c.pulse_width, c.frequency] for c in cmd] for cmd in cmds])
    singles = [initial_state(np.radians(60.0 + 5 * i)) for i in range(4)]
    batch = BatchState.of(singles)
    pb = PlantBatch.of(plants)
    for k in range(1, 6):
        singles = [advance(st, c, 0.01 * k, pl) for st, c, pl in zip(singles, cmds, plants, strict=True)]
        batch = advance_batch(batch, arr, 0.01 * k, pb)
        for i, b in enumerate(singles):
            a = batch.item(i)
            np.testing.assert_allclose(a.x, b.x, rtol=1e-12, atol=1e-12)
            assert a.quad == b.quad and a.ham == b.ham and a.t == b.t
