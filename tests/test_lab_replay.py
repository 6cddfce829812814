"""Replay of an XDF recording (what LabRecorder writes): read, played at its own rate, run on, refused when damaged.

The XDF file is written here, chunk by chunk, as the format's specification describes it (pyxdf reads
XDF but writes none, and LabRecorder is a C++ program, so the test holds its own small writer):

    "XDF:" then chunks: [NumLengthBytes: 1, 4 or 8][Length: of Tag + Content][Tag: uint16][Content]
    tags: 1 FileHeader (XML), 2 StreamHeader (StreamId uint32 + XML), 3 Samples (StreamId,
    NumSamples as a variable-length integer, per sample [TimeStampBytes 0 or 8][TimeStamp double]
    [values]), 4 ClockOffset (StreamId, CollectionTime double, OffsetValue double), 6 StreamFooter
    (StreamId + XML); all little-endian.
"""

from __future__ import annotations

import json
import math
import os
import struct
import subprocess
import sys
import time

import numpy as np
import pytest

from fesknee.lab.calibration import Calibration
from fesknee.lab.recording import read_recording
from fesknee.lab.sensors import make_sensor
from fesknee.lab.sensors.base import SensorError
from fesknee.lab.sensors.replay import load_angle

FESKNEE = os.path.join(os.path.dirname(sys.executable), "fesknee")
RATE = 200.0  # Hz: more than one sample per control period
T0 = 5000.25  # the recorder's clock at the first sample [s]
NOISE = {"rest_sd": 0.5, "extension_sd": 0.5, "samples": 400}  # the calibration's noise figures [counts]


def varlen(n: int) -> bytes:
    return struct.pack("<BB", 1, n) if n < 256 else struct.pack("<BI", 4, n)


def chunk(tag: int, content: bytes) -> bytes:
    body = struct.pack("<H", tag) + content
    return struct.pack("<BI", 4, len(body)) + body


def stream_header(sid: int, name: str, kind: str, channels: int, rate: float) -> bytes:
    xml = (
        f'<?xml version="1.0"?><info><name>{name}</name><type>{kind}</type>'
        f"<channel_count>{channels}</channel_count><nominal_srate>{rate}</nominal_srate>"
        f"<channel_format>double64</channel_format><source_id>{name}-1</source_id>"
        f"<created_at>{T0 - 1}</created_at></info>"
    )
    return chunk(2, struct.pack("<I", sid) + xml.encode())


def samples(sid: int, stamps, values) -> bytes:
    out = struct.pack("<I", sid) + varlen(len(stamps))
    for ts, row in zip(stamps, values, strict=True):
        out += struct.pack("<Bd", 8, ts) + struct.pack(f"<{len(row)}d", *row)
    return chunk(3, out)


def footer(sid: int, stamps, count=None) -> bytes:
    xml = (
        f'<?xml version="1.0"?><info><first_timestamp>{stamps[0]}</first_timestamp>'
        f"<last_timestamp>{stamps[-1]}</last_timestamp><sample_count>{len(stamps) if count is None else count}"
        "</sample_count></info>"
    )
    return chunk(6, struct.pack("<I", sid) + xml.encode())


def knee_counts(t):
    """The goniometer's raw counts: 512 at rest (90 deg), 2.222 counts per degree of extension."""
    return 512.0 - 200.0 / 90.0 * 30.0 * (1 - np.cos(2 * np.pi * 0.5 * t))


def write_xdf(path, seconds=3.0, footer_count=None):
    """Two streams, interleaved in chunks: EMG (2 channels, 1 kHz) and the goniometer (2 channels,
    200 Hz: a temperature, then the knee in counts). Returns the goniometer's (stamps, knee counts)."""
    rng = np.random.default_rng(7)
    n = int(seconds * RATE)
    g_t = T0 + np.arange(n) / RATE
    g_v = np.stack([25.0 + 0.01 * np.arange(n), knee_counts(g_t - T0)], axis=1)
    e_t = T0 + np.arange(5 * n) / 1000.0
    e_v = rng.normal(0.0, 1e-4, (5 * n, 2))
    data = b"XDF:" + chunk(1, b'<?xml version="1.0"?><info><version>1.0</version></info>')
    data += stream_header(1, "emg", "EMG", 2, 1000.0) + stream_header(2, "goniometer", "Angle", 2, RATE)
    for a, b in ((0, n // 3), (n // 3, 2 * n // 3), (2 * n // 3, n)):
        data += samples(1, e_t[5 * a : 5 * b], e_v[5 * a : 5 * b]) + samples(2, g_t[a:b], g_v[a:b])
        data += chunk(4, struct.pack("<Idd", 2, g_t[b - 1], 0.0)) + chunk(4, struct.pack("<Idd", 1, g_t[b - 1], 0.0))
    data += footer(1, e_t) + footer(2, g_t, footer_count)
    path.write_bytes(data)
    return g_t, g_v[:, 1]


def test_xdf_stream_and_channel_are_read_as_written(tmp_path):
    f = tmp_path / "session.xdf"
    stamps, knee = write_xdf(f)
    t, v = load_angle(f, stream="goniometer", channel="1")
    assert np.array_equal(v, knee)  # the knee channel of the goniometer, not the EMG or the temperature
    assert np.allclose(t, stamps, rtol=0, atol=1e-9)  # regular stamps: pyxdf's dejitter keeps them
    t_e, v_e = load_angle(f, type="EMG", channel="0")
    assert len(t_e) == 5 * len(t) and np.abs(v_e).max() < 1e-3
    with pytest.raises(SensorError, match="no stream matches"):
        load_angle(f, stream="mocap")
    with pytest.raises(SensorError, match="no channel 2"):
        load_angle(f, stream="goniometer", channel="2")
    with pytest.raises(SensorError, match="more than one stream"):
        load_angle(f)  # two streams: say which


def test_xdf_replay_plays_at_its_own_rate(tmp_path):
    f = tmp_path / "session.xdf"
    stamps, knee = write_xdf(f)
    spec = f"replay:{f}?stream=goniometer&channel=1"
    s = make_sensor(spec)
    s.calibration = Calibration(sensor=spec, raw_rest=512.0, raw_extension=312.0, **NOISE)
    epoch = time.monotonic()
    s.sync(epoch)
    time.sleep(0.4)
    asked = time.monotonic() - epoch
    m = s.read(0.4)
    i = int(round(m.sample_time * RATE))
    assert math.isclose(m.sample_time, stamps[i] - stamps[0], abs_tol=1e-9)
    assert asked - 1 / RATE - 1e-9 <= m.sample_time <= time.monotonic() - epoch  # the newest sample due
    assert math.isclose(s.last_sample.value, knee[i]) and math.isclose(
        math.degrees(m.theta), 90.0 - (512.0 - knee[i]) * 90.0 / 200.0, abs_tol=1e-9
    )


def test_fesknee_run_rehearses_on_an_xdf_recording(tmp_path):
    f = tmp_path / "session.xdf"
    stamps, knee = write_xdf(f)
    cal = tmp_path / "cal.json"
    Calibration(sensor=f"replay:{f}?stream=goniometer&channel=1", raw_rest=512.0, raw_extension=312.0, **NOISE).write(
        cal
    )
    out = tmp_path / "run"
    p = subprocess.run(
        [
            FESKNEE,
            "run",
            "--controller",
            "pid",
            "--sensor",
            f"replay:{f}?stream=goniometer&channel=1",
            "--calibration",
            str(cal),
            "--duration-s",
            "2",
            "--reference",
            "60",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 0, p.stderr
    df = read_recording(out)
    got = df[np.isfinite(df.sensor_time_native_s)]
    assert len(got) >= 0.9 * len(df) >= 0.9 * 150
    i = np.rint(got.sensor_time_native_s.to_numpy() * RATE).astype(int)
    assert np.allclose(got.sensor_time_native_s, stamps[i] - stamps[0], rtol=0, atol=1e-9)
    assert np.array_equal(got.sensor_raw.to_numpy(), knee[i])  # each recorded value is the file's sample
    assert np.allclose(got.theta_deg, 90.0 - (512.0 - knee[i]) * 0.45, rtol=0, atol=1e-9)  # calibrated
    assert (np.diff(i) >= 1).all()  # played forwards, a new sample every period
    assert json.loads((out / "run.json").read_text())["calibration"]["raw_rest"] == 512.0


@pytest.mark.parametrize(
    "damage, message",
    [
        (lambda b: b[: len(b) - 900], "damaged"),  # cut inside the last samples chunk
        (lambda b: b"XDX:" + b[4:], "not a readable XDF file"),
    ],
)
def test_damaged_xdf_files_are_refused(tmp_path, damage, message):
    f = tmp_path / "session.xdf"
    write_xdf(f)
    f.write_bytes(damage(f.read_bytes()))
    with pytest.raises(SensorError, match=message):
        load_angle(f, stream="goniometer", channel="1")


def test_a_footer_that_counts_other_samples_is_refused(tmp_path):
    f = tmp_path / "session.xdf"
    write_xdf(f, footer_count=601)
    with pytest.raises(SensorError, match="600 samples, its footer says 601"):
        load_angle(f, stream="goniometer", channel="1")
    out = tmp_path / "run"
    p = subprocess.run(
        [
            FESKNEE,
            "run",
            "--controller",
            "pid",
            "--sensor",
            f"replay:{f}?stream=goniometer&channel=1",
            "--duration-s",
            "1",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 2 and "footer says 601" in p.stderr and "Traceback" not in p.stderr
    assert not out.exists()
