"""The IMU knee angle: on synthetic IMUs from a simulated knee run, and closed loop on the emulated knee."""

from __future__ import annotations

import math
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

os.environ["LSLAPICFG"] = str(Path(__file__).with_name("lsl_api.cfg"))

from fesknee.lab.imu_synth import synthesize  # noqa: E402
from fesknee.lab.sensors import make_sensor  # noqa: E402
from fesknee.lab.sensors.imu import KneeFusion  # noqa: E402

RATE = 100.0


@pytest.fixture(scope="module")
def movement(healthy):
    """A 60 s knee movement from a simulated run after the two calibration postures: 3 s at rest
    (90 deg), lifted to full extension (0 deg) and held 3 s, back to the run's start. The run is pid
    on a reference of period 4 s (two sines); its periodic part (4 to 16 s) is repeated to 60 s."""
    from fesknee.control.registry import make_controller
    from fesknee.simulation.simulate import simulate_closed_loop

    ref = lambda t: math.radians(60 + 25 * math.sin(2 * math.pi * 0.25 * t) + 10 * math.sin(2 * math.pi * 0.75 * t))  # noqa: E731
    run = simulate_closed_loop(healthy, make_controller("pid", healthy), ref, 16.0, safety="supervised")
    t_run, th_run = run.result.time, np.radians(run.result.theta_deg)
    cycle = (t_run >= 4.0) & (t_run < 16.0)
    th_cycle = np.tile(th_run[cycle], 5)[: int(60 * RATE)]

    def mj(a, b, n):
        x = np.linspace(0, 1, n)
        return a + (b - a) * (10 * x**3 - 15 * x**4 + 6 * x**5)

    postures = [np.full(300, np.pi / 2), mj(np.pi / 2, 0.0, 150), np.zeros(300), mj(0.0, th_cycle[0], 150)]
    theta = np.concatenate([*postures, th_cycle])
    return np.arange(len(theta)) / RATE, theta


def _calibrated_rms(t, theta, raw):
    """RMS error [deg] over the 60 s run of ``raw`` mapped by the two postures (rest 90, extension 0)."""
    rest, ext = np.nanmean(raw[100:300]), np.nanmean(raw[500:750])
    deg = 90.0 + (raw - rest) * (0.0 - 90.0) / (ext - rest)
    err = deg[900:] - np.degrees(theta[900:])
    assert np.all(np.isfinite(err))
    return float(np.sqrt(np.mean(err**2)))


def test_imu_knee_angle_within_2_deg_rms_over_60_s_with_gyro_bias_noise_and_misalignment(movement):
    t, theta = movement
    imu = synthesize(t, theta, seed=3, gyro_bias_deg_s=0.5, gyro_noise_deg_s=0.3, acc_noise_g=0.01, misalign_deg=5.0)
    assert np.allclose(np.abs(imu["shank"].gyro[:200].mean(axis=0)), 0.5, atol=0.1)  # the bias is there
    fusion, raw = KneeFusion(), np.full(len(t), np.nan)
    for k in range(len(t)):
        fusion.update("thigh", t[k], imu["thigh"].gyro[k], imu["thigh"].acc[k])
        a = fusion.update("shank", t[k], imu["shank"].gyro[k], imu["shank"].acc[k])
        raw[k] = np.nan if a is None else a
    rms = _calibrated_rms(t, theta, raw)
    assert rms <= 2.0, rms
    # the simple alternatives on the same data, calibrated the same way: integrating the gyroscopes'
    # difference drifts with the bias; the shank's inclination from its accelerometer alone sees the swing
    gyro = np.cumsum(imu["shank"].gyro[:, 1] - imu["thigh"].gyro[:, 1]) / RATE
    acc = imu["shank"].acc
    incline = np.degrees(np.arctan2(-acc[:, 0], acc[:, 2]))
    assert _calibrated_rms(t, theta, gyro) > 10 * rms and _calibrated_rms(t, theta, incline) > 2 * rms


def test_magnetometer_streams_are_used(movement):
    t, theta = movement
    n = 1500
    imu = synthesize(t[:n], theta[:n], seed=1, magnetometer=True)
    fusion = KneeFusion()
    got = []
    for k in range(n):
        fusion.update("thigh", t[k], imu["thigh"].gyro[k], imu["thigh"].acc[k], imu["thigh"].mag[k])
        got.append(fusion.update("shank", t[k], imu["shank"].gyro[k], imu["shank"].acc[k], imu["shank"].mag[k]))
    assert all(a is not None and math.isfinite(a) for a in got[1:])
    assert abs(np.mean(got[100:300]) - 90.0) < 8.0  # uncalibrated: within the two 5 deg misalignments


def test_imu_over_udp_pairs_segments_and_refuses_another_sender(movement):
    t, theta = movement
    imu = synthesize(t[:400], theta[:400], seed=2)
    s = make_sensor("imu:udp:127.0.0.1:0")
    s.open()
    try:
        port = s.address[1]
        tx, other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM), socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        other.bind(("127.0.0.2", 0))  # another machine, as far as the sensor can tell
        for k in range(200):
            for seg in ("thigh", "shank"):
                row = ",".join(f"{v:.6f}" for v in [t[k], *imu[seg].gyro[k], *imu[seg].acc[k]])
                tx.sendto(f"{seg},{row}".encode(), ("127.0.0.1", port))
            other.sendto(f"shank,{t[k]},0,0,0,0,0,1".encode(), ("127.0.0.1", port))
            time.sleep(0.001)
        time.sleep(0.2)
        m = s.read(0.0)
        events = s.drain_events()
    finally:
        s.close()
    assert s.received == {"thigh": 200, "shank": 200} and s.guards["shank"].refused == 200
    assert events.count("sensor:impostor") == 1
    assert 1 + len(m.earlier) >= 195 and abs(math.degrees(m.theta) - 90.0) < 8.0


def test_closed_loop_run_on_the_emulated_knee_with_two_imus(tmp_path):
    from fesknee.lab.recording import read_recording, read_samples
    from fesknee.lab.session import RunOptions, run_session

    name = f"fesknee-imu-{os.getpid()}"
    code = (
        "from fesknee.lab.knee_stream import stream_knee; "
        f"stream_knee({name!r}, 100.0, 60.0, 'simulate', {name + '-cmd'!r}, imu=True, chunk=2, priority=5, "
        "ready=lambda: print('ready', flush=True))"
    )
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, env=os.environ.copy())
    try:
        assert p.stdout.readline().strip() == "ready"
        res = run_session(
            RunOptions(
                sensor=f"imu:lsl:{name}-thigh,{name}-shank",
                lsl_outlet=f"{name}-cmd",
                duration_s=5.0,
                reference="50",
                out=str(tmp_path / "run"),
            ),
            echo=lambda m: None,
        )
    finally:
        p.terminate()
        p.wait(timeout=20)
    assert res.exit_code == 0, res.verdict
    df, samples = read_recording(tmp_path / "run"), read_samples(tmp_path / "run")
    assert df.theta_deg.iloc[:10].mean() > 80 and abs(df.theta_accepted_deg.iloc[-100:].mean() - 50.0) < 5.0
    assert df.info_fallback.mean() < 0.02 and len(samples) >= 0.95 * 100 * 5.0
