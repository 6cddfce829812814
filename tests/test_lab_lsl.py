"""The lab chain over LSL: an outlet in another process streams the knee, fesknee run controls.

Every LSL packet stays on loopback: LSLAPICFG points at tests/lsl_api.cfg (machine scope, known
peer 127.0.0.1, IPv6 off, servers listening on 127.0.0.1); see docs/lab.md for the packet capture.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

os.environ["LSLAPICFG"] = str(Path(__file__).with_name("lsl_api.cfg"))
pytest.importorskip("pylsl")

from fesknee.lab.recording import read_recording  # noqa: E402
from fesknee.lab.session import RunOptions, run_session  # noqa: E402

PERIOD = 0.01


def outlet(name, log, mode="sine", duration=8.0, stop_after=None, commands=None, rate=500.0):
    """Start the knee outlet in its own process; wait until it streams."""
    code = (
        "import sys; from fesknee.lab.knee_stream import stream_knee; "
        f"stream_knee({name!r}, {rate}, {duration}, {mode!r}, {commands!r}, stop_after={stop_after!r}, "
        f"log={str(log)!r}, priority=5, ready=lambda: print('ready', flush=True))"
    )
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, env=os.environ.copy())
    assert p.stdout.readline().strip() == "ready"
    return p


def sent(log: Path) -> dict[float, float]:
    return {float(a): float(b) for a, b in (line.split(",") for line in log.read_text().splitlines())}


def finish(p):
    p.terminate()
    p.wait(timeout=20)


def test_recorded_angles_equal_the_streamed_ones(tmp_path):
    log = tmp_path / "sent.csv"
    p = outlet("fesknee-test-sine", log)
    try:
        res = run_session(
            RunOptions(sensor="lsl:fesknee-test-sine", duration_s=2.0, reference="60", out=str(tmp_path / "run")),
            echo=lambda m: None,
        )
    finally:
        finish(p)
    df = read_recording(tmp_path / "run")
    streamed = sent(log)
    rows = df[np.isfinite(df.sensor_time_native_s)]
    assert len(rows) >= 0.9 * len(df) and len(df) >= 150
    diffs = [abs(streamed[ts] - th) for ts, th in zip(rows.sensor_time_native_s, rows.theta_deg, strict=True)]
    assert max(diffs) < 1e-9  # each recorded angle is a sample the outlet sent, at its time stamp
    lat = df.latency_ms[np.isfinite(df.latency_ms)]
    assert (lat > 0).all()  # sample older than its command: the time mapping is causal
    assert res.exit_code == 0, res.verdict
    assert res.summary["latency_ms"]["p99"] is not None


def test_stream_loss_ramps_stimulation_to_zero_and_the_recording_shows_it(tmp_path):
    log = tmp_path / "sent.csv"
    p = outlet("fesknee-test-loss", log, stop_after=2.0)
    try:
        res = run_session(
            RunOptions(sensor="lsl:fesknee-test-loss", duration_s=4.0, reference="60", out=str(tmp_path / "run")),
            echo=lambda m: None,
        )
    finally:
        finish(p)
    df = read_recording(tmp_path / "run")
    got = np.isfinite(df.sample_time_s.to_numpy())
    k0 = int(np.nonzero(got)[0][-1]) + 1  # the stream's end: no sample from here on
    assert 0.3 < df.t_s.iloc[k0] < 3.0 and not got[k0:].any()
    assert df.q_current_mA.iloc[k0 - 1] > 0  # it was stimulating when the stream went
    hold, ramp = 5, 20  # SupervisorConfig's hold_periods and ramp_periods
    assert (df.q_current_mA.iloc[k0 + hold + ramp :] == 0).all()
    assert (np.diff(df.q_current_mA.iloc[k0 : k0 + hold + ramp + 1]) <= 1e-9).all()  # never rises while lost
    assert any("sensor:dropout" in e for e in df.events.iloc[k0 - 3 : k0 + 1])
    assert any("sensor:lsl_lost" in e for e in df.events.iloc[k0:])
    assert res.exit_code == 5  # could not control for the second half of the run


def test_closed_loop_over_lsl_on_the_emulated_rehastim2(tmp_path):
    pytest.importorskip("pysciencemode")
    from fesknee.lab.emulator import RehaStim2Emulator
    from fesknee.model.params import load_subject
    from fesknee.safety.envelope import Envelope

    env = Envelope.from_subject(load_subject("healthy"))
    log = tmp_path / "sent.csv"
    p = outlet("fesknee-test-knee", log, mode="simulate", commands="fesknee-test-cmd")
    old = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)
    try:
        with RehaStim2Emulator() as emu:
            res = run_session(
                RunOptions(
                    sensor="lsl:fesknee-test-knee",
                    device="rehastim2",
                    port=emu.port,
                    ack_timeout_ms=1000.0,
                    lsl_outlet="fesknee-test-cmd",
                    duration_s=4.0,
                    reference="60",
                    out=str(tmp_path / "run"),
                ),
                echo=lambda m: None,
            )
            starts = [c for c in emu.commands if c.kind == "start" and c.accepted]
            assert emu.commands[-1].kind == "stop"
    finally:
        sys.setswitchinterval(old)
        finish(p)
    df = read_recording(tmp_path / "run")
    streamed = sent(log)
    rows = df[np.isfinite(df.sensor_time_native_s)]
    assert max(abs(streamed[a] - b) for a, b in zip(rows.sensor_time_native_s, rows.theta_deg, strict=True)) < 1e-9
    assert len(df) > 300, res.verdict
    assert df.theta_deg.iloc[0] > 85 and df.theta_deg.iloc[-50:].max() < 75  # the streamed knee followed the commands
    assert len(starts) > 100 and any(c.channels[1][0] > 0 for c in starts)
    assert res.summary["commands_inside_envelope"] and res.summary["last_command_off"]
    assert all(c.channels[1][0] <= env.max_current[0] for c in starts)
