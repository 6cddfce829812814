"""Sensors: the spec registry, line formats, serial on a pty pair, UDP on loopback, replay, calibration."""

from __future__ import annotations

import json
import math
import os
import socket
import subprocess
import sys
import threading
import time
import tty

import numpy as np
import pytest

from fesknee.lab.calibration import Calibration, load_calibration
from fesknee.lab.sensors import LineFormat, make_sensor, parse_spec, register_sensor, sensor_schemes
from fesknee.lab.sensors.base import Sample, SensorError, StreamSensor
from fesknee.lab.sensors.replay import ReplaySensor
from fesknee.lab.sensors.replay import from_spec as replay_from_spec


def test_line_format_reads_columns_time_and_refuses_garbage():
    fmt = LineFormat.from_options({"column": "2", "sep": ";", "time_column": "0", "time_scale": "1e-3"})
    assert fmt.parse(b"250;x;-12.5\r\n") == (0.25, -12.5)
    for bad in ("1;2", "a;b;c", ""):
        with pytest.raises(ValueError):
            fmt.parse(bad)
    with pytest.raises(ValueError, match="time_scale"):
        LineFormat.from_options({"time_scale": "0"})


def test_registry_unknown_scheme_option_and_a_users_sensor():
    with pytest.raises(ValueError, match="unknown sensor 'gonio'"):
        make_sensor("gonio:/dev/x")
    with pytest.raises(ValueError, match="no option"):
        make_sensor("lsl:knee?chanel=1")
    made = {}

    def factory(target, gain="1"):
        made.update(target=target, gain=float(gain))
        return "my-sensor"

    register_sensor("mine", factory, replace=True)
    assert "mine" in sensor_schemes() and make_sensor("mine:abc?gain=2.5") == "my-sensor"
    assert made == {"target": "abc", "gain": 2.5}
    with pytest.raises(ValueError, match="shipped"):
        register_sensor("lsl", factory)
    assert parse_spec("virtual") == ("virtual", "", {})


FESKNEE = os.path.join(os.path.dirname(sys.executable), "fesknee")


def _pty():
    master, slave = os.openpty()
    tty.setraw(slave)
    return master, os.ttyname(slave), slave


def wait_until(predicate, timeout=10.0):
    """Poll ``predicate`` until it holds (a loaded machine may take a while to run the reader thread)."""
    end = time.monotonic() + timeout
    while not predicate() and time.monotonic() < end:
        time.sleep(0.005)
    return predicate()


def test_serial_sensor_on_a_pty_pair_reads_lines_and_skips_bad_ones():
    master, port, slave = _pty()
    s = make_sensor(f"serial:{port}?column=1&sep=,")
    s.open()
    try:
        before = time.monotonic()
        os.write(master, b"1,10.5\n2,oops\n3,11.25\n")
        assert wait_until(lambda: s.received + s.bad_lines == 3)
        got = s.poll()
        values = sorted({x.value for x in got})
        assert values == [10.5, 11.25]
        assert all(before <= x.time <= time.monotonic() for x in got)
        assert s.bad_lines == 1 and "sensor:bad_line" in s.drain_events()
    finally:
        s.close()
        os.close(master)
        os.close(slave)


def test_serial_time_column_is_mapped_to_the_loop_clock():
    master, port, slave = _pty()
    s = make_sensor(f"serial:{port}?time_column=0&time_scale=1e-3&column=1&sep=,")
    s.open()
    try:
        before = time.monotonic()
        for k in range(5):  # the board stamps its samples 10 ms apart (its clock: ms since power-up)
            os.write(master, f"{1000 + 10 * k},{k}\n".encode())
            time.sleep(0.01)  # never shorter than 10 ms: sample k is written at before + 0.01 k or later
        assert wait_until(lambda: s.received == 5)
        got = s.poll()
        polled = time.monotonic()
        assert [x.value for x in got] == [0, 1, 2, 3, 4] and [x.sensor_time for x in got] == [1, 1.01, 1.02, 1.03, 1.04]
        times = np.array([x.time for x in got])
        assert np.allclose(np.diff(times), 0.01, rtol=0, atol=1e-9)  # the board's clock, not the arrival jitter
        assert (times >= before + 0.01 * np.arange(5) - 1e-9).all()  # never before it was written ...
        assert (times <= polled).all()  # ... nor after it arrived (the least-delayed sample sets the offset)
        # a burst: five lines in one write (a USB adapter's latency timer batches lines): the later ones are the
        # less delayed, and they set the offset of the whole batch
        before = time.monotonic()
        os.write(master, b"".join(f"{2000 + 10 * k},{5 + k}\n".encode() for k in range(5)))
        assert wait_until(lambda: s.received == 10)
        burst = s.poll()
        polled = time.monotonic()
        times = np.array([x.time for x in burst])
        assert np.allclose(np.diff(times), 0.01, rtol=0, atol=1e-9)
        assert before <= times[-1] <= polled  # the newest sample: between its write and the read
    finally:
        s.close()
        os.close(master)
        os.close(slave)


def test_udp_sensor_on_loopback():
    s = make_sensor("udp:127.0.0.1:0?column=0")
    s.open()
    try:
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for v in (1.0, 2.0, 3.5):
            tx.sendto(f"{v}".encode(), s.address)
        tx.sendto(b"nan-ish", s.address)
        tx.close()
        assert wait_until(lambda: s.received + s.bad_datagrams == 4)
        m = s.read(0.0)
        assert math.isclose(m.theta, math.radians(3.5)) and m.sample_time is not None
        assert s.read(0.01).sample_time is None  # nothing new: a dropout, not a repeat
        assert s.bad_datagrams == 1
    finally:
        s.close()


def test_a_read_returns_every_sample_since_the_last_one_and_the_udp_source_is_kept():
    s = make_sensor("udp:127.0.0.1:0?column=0")
    s.open()
    try:
        tx, other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM), socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        other.bind(("127.0.0.2", 0))  # another host as far as the sensor can tell
        for v in (1.0, 2.0, 3.0):
            tx.sendto(f"{v}".encode(), s.address)
        assert wait_until(lambda: s.received == 3)
        other.sendto(b"80.0", s.address)
        assert wait_until(lambda: s.refused == 1)
        m = s.read(0.0)
        assert [round(math.degrees(th), 9) for _, th in m.earlier] == [1.0, 2.0] and math.isclose(
            m.theta, math.radians(3)
        )
        assert [x.value for x in s.last_samples] == [1.0, 2.0, 3.0]  # the recording's samples table gets all three
        assert s.drain_events() == ["sensor:impostor"] and s.received == 3
    finally:
        s.close()


def test_serial_id_column_refuses_another_board():
    master, port, slave = _pty()
    s = make_sensor(f"serial:{port}?id_column=0&column=1&sep=,")
    s.open()
    try:
        os.write(master, b"knee-7,10.0\nknee-7,11.0\nknee-9,50.0\nknee-7,12.0\n")
        assert wait_until(lambda: s.received == 3 and s.guard.refused == 1)
        assert [x.value for x in s.poll()] == [10.0, 11.0, 12.0] and s.guard.identity == "knee-7"
    finally:
        s.close()
        os.close(master)
        os.close(slave)


@pytest.mark.parametrize("ppm", [-1000.0, -100.0, 100.0, 1000.0])
def test_clock_map_follows_a_drifting_board_clock(ppm):
    """60 s of a board whose clock runs ``ppm`` fast or slow, delays of 0.2-5 ms: the mapped time stays
    within the least delay + the window's drift (5 s x ppm) of the true time, and never after arrival."""
    from fesknee.lab.sensors.base import ClockMap

    rng = np.random.default_rng(int(ppm) % 7)
    cm, worst = ClockMap(), 0.0
    for k in range(6000):
        true = 100.0 + 0.01 * k
        stamp = 7.0 + 0.01 * k * (1 + ppm * 1e-6)
        arrival = true + 0.0002 + rng.exponential(0.001)
        cm.learn(stamp, arrival)
        mapped = cm(stamp, arrival)
        assert mapped <= arrival + 1e-12
        if k > 500:
            worst = max(worst, abs(mapped - true))
    assert worst < 0.0002 + 0.002 + 5.0 * abs(ppm) * 1e-6, worst  # no growth with the run's length


def test_replay_csv_plays_at_its_own_rate(tmp_path):
    f = tmp_path / "knee.csv"
    t = np.arange(0, 1.0, 0.01)
    f.write_text("time,theta_deg\n" + "\n".join(f"{a:.2f},{90 - 10 * a:.4f}" for a in t))
    s = replay_from_spec(str(f))
    assert isinstance(s, ReplaySensor) and math.isclose(s.duration, 0.99)
    epoch = time.monotonic()
    s.sync(epoch)
    time.sleep(0.3)
    asked = time.monotonic() - epoch
    m = s.read(0.3)
    read = time.monotonic() - epoch
    # the newest sample whose time had come: at most one sample interval (10 ms) older than the read
    assert asked - 0.01 - 1e-9 <= m.sample_time <= read
    assert math.isclose(math.degrees(m.theta), 90 - 10 * m.sample_time, abs_tol=1e-3)


@pytest.mark.parametrize(
    "content, message",
    [("time,theta\n0,1\n1,2\n", "no 'theta_deg' column"), ("time,theta_deg\n1,1\n0,2\n", "strictly increasing")],
)
def test_replay_bad_files_say_why(tmp_path, content, message):
    f = tmp_path / "bad.csv"
    f.write_text(content)
    with pytest.raises(SensorError, match=message):
        replay_from_spec(str(f))
    with pytest.raises(SensorError, match="no such file"):
        replay_from_spec(str(tmp_path / "none.csv"))


def test_replay_c3d_through_the_kinematics(tmp_path):
    from fesknee.identification.pendulum.io import MarkerTrial, write_c3d

    n, rate = 100, 100.0
    th = np.radians(np.linspace(90, 45, n))
    hip = np.tile([-400.0, 0, 500], (n, 1))
    knee = np.tile([0.0, 0, 500], (n, 1))
    ankle = np.stack([400 * np.sin(np.pi / 2 - th), np.zeros(n), 500 - 400 * np.cos(np.pi / 2 - th)], axis=1)
    trial = MarkerTrial(np.arange(n) / rate, {"HIP": hip, "KNEE": knee, "ANKLE": ankle}, "mm", rate)
    write_c3d(trial, tmp_path / "t.c3d")
    s = replay_from_spec(str(tmp_path / "t.c3d"))
    assert np.allclose(s.value, np.degrees(th), atol=1e-3)


class Fake(StreamSensor):
    """Raw samples from a list, released one batch per poll."""

    def __init__(self, batches):
        super().__init__()
        self.batches = list(batches)

    def poll(self):
        return self.batches.pop(0) if self.batches else []


def test_calibration_maps_an_inverted_scaled_sensor():
    from fesknee.lab.calibration import calibrate

    # a sensor counting the other way in radians, with noise: rest reads 0.2, extension 1.77
    rng = np.random.default_rng(1)
    phases = {"rest": 0.2, "extension": 0.2 + math.pi / 2}
    state = {"phase": "rest"}

    class Noisy(StreamSensor):
        def poll(self):
            now = time.monotonic()
            return [Sample(now, phases[state["phase"]] + 1e-3 * rng.standard_normal())]

    def confirm(text):
        state["phase"] = text.split(":")[0]

    cal = calibrate(Noisy(), "noisy", confirm, seconds=0.3)
    assert math.isclose(cal.to_deg(0.2), 90.0, abs_tol=0.1) and math.isclose(
        cal.to_deg(0.2 + math.pi / 2), 0.0, abs_tol=0.1
    )
    assert math.isclose(cal.scale_deg_per_unit, -math.degrees(1.0), rel_tol=1e-2)
    state["phase"] = "rest"
    phases["extension"] = 0.2  # the knee did not move: refused
    with pytest.raises(ValueError, match="did the knee move"):
        calibrate(Noisy(), "noisy", lambda text: None, seconds=0.3)


NOISE = {"rest_sd": 0.01, "extension_sd": 0.01, "samples": 100}  # a calibration's noise figures


def test_calibration_file_errors_name_the_file_and_field(tmp_path):
    f = tmp_path / "c.json"
    Calibration(sensor="x", raw_rest=1.0, raw_extension=3.0, **NOISE).write(f)
    assert load_calibration(f).to_deg(3.0) == 0.0
    f.write_text(json.dumps({"sensor": "x", "raw_rest": 1.0, "raw_extension": 1.0, **NOISE}))
    with pytest.raises(ValueError, match="c.json.*did not move"):
        load_calibration(f)
    f.write_text(json.dumps({"sensor": "x", "raw_rest": 1.0, "raw_extension": 2.0, "rest_deg": 400, **NOISE}))
    with pytest.raises(ValueError, match="rest_deg"):
        load_calibration(f)


def test_fesknee_calibrate_on_a_serial_pty(tmp_path):
    master, port, slave = _pty()
    out = tmp_path / "cal.json"
    p = subprocess.Popen(
        # 2 s per posture: a loaded machine may hold the pty's bytes back for a while (docs/lab.md)
        [FESKNEE, "calibrate", "--sensor", f"serial:{port}", "--out", str(out), "--average-s", "2"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    value = {"v": 512.0}  # counts: rest 512, extension 312 (200 counts per 90 deg, counting against flexion)
    done = threading.Event()

    def board():
        while not done.is_set():
            os.write(master, f"{value['v'] + np.random.default_rng().normal(0, 0.5):.2f}\n".encode())
            time.sleep(0.005)

    th = threading.Thread(target=board, daemon=True)
    th.start()
    try:
        assert "rest" in p.stderr.readline()
        p.stdin.write("\n")
        p.stdin.flush()
        assert "extension" in p.stderr.readline()
        value["v"] = 312.0
        time.sleep(0.1)
        p.stdin.write("\n")
        p.stdin.flush()
        out_text, err = p.communicate(timeout=30)
    finally:
        done.set()
        p.kill()
        os.close(master)
        os.close(slave)
    assert p.returncode == 0, err
    cal = load_calibration(out)
    assert math.isclose(cal.to_deg(512.0), 90.0, abs_tol=0.5) and math.isclose(cal.to_deg(312.0), 0.0, abs_tol=0.5)
