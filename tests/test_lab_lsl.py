"""The lab chain over LSL: an outlet in another process streams the knee, fesknee run controls.

Every LSL packet stays on loopback: LSLAPICFG points at tests/lsl_api.cfg (machine scope, known
peer 127.0.0.1, IPv6 off, servers listening on 127.0.0.1); see docs/lab.md for the packet capture.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

os.environ["LSLAPICFG"] = str(Path(__file__).with_name("lsl_api.cfg"))

from fesknee.lab.recording import read_recording  # noqa: E402
from fesknee.lab.session import RunOptions, run_session  # noqa: E402
from fesknee.safety.supervisor import SupervisorConfig  # noqa: E402

PERIOD = 0.01
TAG = os.getpid()  # stream names of this test process: another run of these tests on the machine uses others


def outlet(name, log, mode="sine", duration=60.0, stop_after=None, commands=None, rate=500.0):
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
    p = outlet(f"fesknee-test-sine-{TAG}", log)
    try:
        res = run_session(
            RunOptions(
                sensor=f"lsl:fesknee-test-sine-{TAG}", duration_s=2.0, reference="60", out=str(tmp_path / "run")
            ),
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


def test_a_late_loop_is_not_a_lost_stream(tmp_path):
    from fesknee.lab.sensors import make_sensor

    p = outlet(f"fesknee-test-late-{TAG}", tmp_path / "sent.csv")
    s = make_sensor(f"lsl:fesknee-test-late-{TAG}?lost_after=0.1")
    try:
        s.open()
        assert s.wait_for_sample(5.0)
        s.read(0.0)
        time.sleep(0.5)  # the loop does not read for five times lost_after: the samples wait in the inlet
        events = s.drain_events()
        m = s.read(0.5)
    finally:
        s.close()
        finish(p)
    assert "sensor:lsl_lost" not in events and m.sample_time is not None


def test_stream_loss_ramps_stimulation_to_zero_and_the_recording_shows_it(tmp_path):
    log = tmp_path / "sent.csv"
    p = outlet(f"fesknee-test-loss-{TAG}", log)

    def lose_the_stream_later(message):  # run_session says "running ..." as the loop starts
        if message.startswith("running"):
            threading.Timer(1.0, p.terminate).start()  # the outlet's process ends: the stream is gone

    try:
        res = run_session(
            RunOptions(
                sensor=f"lsl:fesknee-test-loss-{TAG}", duration_s=4.0, reference="60", out=str(tmp_path / "run")
            ),
            echo=lose_the_stream_later,
        )
    finally:
        finish(p)
    df = read_recording(tmp_path / "run")
    got = np.isfinite(df.sample_time_s.to_numpy())
    k0 = int(np.nonzero(got)[0][-1]) + 1  # the stream's end: no sample from here on
    assert 0.3 < df.t_s.iloc[k0] < 3.0 and not got[k0:].any()
    last = df.sample_time_s.iloc[k0 - 1]  # the last sample's time stamp (run time)
    assert df.q_current_mA.iloc[k0 - 1] > 0  # it was stimulating when the stream went
    age, hold, ramp = 0.03, 5, 20  # the documented age bound (3 periods), hold and ramp (docs/lab.md)
    assert (SupervisorConfig().hold_periods, SupervisorConfig().ramp_periods) == (hold, ramp)
    kd = next(k for k in range(k0, len(df)) if "sensor:dropout" in df.events.iloc[k])
    t = df.t_s.to_numpy()
    assert t[kd] - last > age and (t[k0:kd] - last <= age + 1e-9).all()  # the first period its sample is too old
    assert (df.q_current_mA.iloc[kd + hold + ramp - 1 :] == 0).all()  # then off within hold + ramp periods
    assert (np.diff(df.q_current_mA.iloc[k0:]) <= 1e-9).all()  # never rises while lost
    assert any("sensor:lsl_lost" in e for e in df.events.iloc[k0:])
    assert res.exit_code == 5  # could not control for the second half of the run


def test_closed_loop_over_lsl_on_the_emulated_rehastim2(tmp_path):
    from fesknee.lab.stimulators.rehastim2_emulator import EmulatorProcess
    from fesknee.model.params import load_subject
    from fesknee.safety.envelope import Envelope

    env = Envelope.from_subject(load_subject("healthy"))
    log = tmp_path / "sent.csv"
    p = outlet(f"fesknee-test-knee-{TAG}", log, mode="simulate", commands=f"fesknee-test-cmd-{TAG}")
    try:
        with EmulatorProcess() as emu:  # the device in its own process, as hardware
            res = run_session(
                RunOptions(
                    sensor=f"lsl:fesknee-test-knee-{TAG}",
                    device="rehastim2",
                    port=emu.port,
                    ack_timeout_ms=5000.0,  # not a disconnect test: room for the pty (docs/lab.md)
                    lsl_outlet=f"fesknee-test-cmd-{TAG}",
                    duration_s=4.0,
                    reference="60",
                    out=str(tmp_path / "run"),
                ),
                echo=lambda m: None,
            )
            starts = [c for c in emu.commands if c.kind == "start" and c.accepted]
            assert emu.commands[-1].kind == "stop"
    finally:
        finish(p)
    assert res.exit_code == 0, res.verdict
    df = read_recording(tmp_path / "run")
    streamed = sent(log)
    rows = df[np.isfinite(df.sensor_time_native_s)]
    assert max(abs(streamed[a] - b) for a, b in zip(rows.sensor_time_native_s, rows.theta_deg, strict=True)) < 1e-9
    assert len(df) == res.summary["periods"] > 200  # (of 400: a period whose acknowledgement the kernel delays
    # past the next period's start is a deadline miss, and the schedule re-anchors)
    assert df.theta_deg.iloc[0] > 85 and df.theta_deg.iloc[-50:].max() < 75  # the streamed knee followed the commands
    assert len(starts) == len(df) and any(c.channels[1][0] > 0 for c in starts)  # each period's command arrived
    assert res.summary["commands_inside_envelope"] and res.summary["last_command_off"]
    assert all(c.channels[1][0] <= env.max_current[0] for c in starts)
