"""The lab under what a lab does wrong: files that lie, outputs that cannot be written, two runs on one
folder, a live view asked by another site, escape sequences in a subject, unbounded input.

Each test is a row of ``docs/reliability.md`` ("The lab"): it failed on the code before the row's fix
(the row's "before" column) and passes now. The command line is driven through ``CliRunner`` (whose
``exception`` must be the clean ``SystemExit`` of the exit code) or the console script in a subprocess
where a process boundary is what is tested.
"""

from __future__ import annotations

import http.client
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
import tty
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from fesknee.cli.app import app
from fesknee.lab.calibration import Calibration, load_calibration
from fesknee.lab.live import LiveView
from fesknee.lab.references import parse_reference
from fesknee.lab.sensors import make_sensor
from fesknee.lab.sensors.base import StreamSensor
from fesknee.model.params import ParameterError, load_subject
from fesknee.studies.scenarios import load_scenario

# (what the fixes added is imported inside the tests, so that this file also runs -- and fails, row by
# row -- on the code before them: PYTHONPATH=OLD/src pytest tests/test_lab_hostile.py)
LOCK_NAME = ".fesknee-run.lock"

FESKNEE = os.path.join(os.path.dirname(sys.executable), "fesknee")
NOISE = {"rest_sd": 0.5, "extension_sd": 0.5, "samples": 200}
RUN = ["run", "--controller", "pid"]


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def refused(res, *words) -> str:
    """Exit 2 through a clean SystemExit, before the session started, naming ``words``."""
    assert res.exit_code == 2, (res.exit_code, res.output, res.exception)
    assert isinstance(res.exception, SystemExit), res.exception
    assert "running " not in res.output, res.output  # nothing ran
    line = res.stderr.strip().splitlines()[-1]
    assert line.startswith("fesknee: error: "), res.stderr
    for w in words:
        assert w in line, (w, line)
    return line


# --------------------------------------------------------------------------- calibrations that lie


def cal_file(tmp_path, **fields) -> Path:
    f = tmp_path / "cal.json"
    f.write_text(json.dumps({"sensor": "udp:0", "raw_rest": 512.0, "raw_extension": 312.0, **NOISE, **fields}))
    return f


@pytest.mark.parametrize(
    "fields, message",
    [
        ({"raw_rest": 0.0, "raw_extension": 1e300}, "outside the physical range"),  # every reading -> 90 deg
        ({"raw_rest": 0.0, "raw_extension": 1e-9}, "outside the physical range"),
        ({"rest_sd": 30.0}, "not told apart"),  # the postures within the noise
        ({"samples": 0}, "samples"),  # no noise figures
        ({"rest_sd": None}, "rest_sd"),
    ],
)
def test_a_calibration_is_revalidated_when_loaded(tmp_path, fields, message):
    f = cal_file(tmp_path, **fields)
    if fields.get("rest_sd", 0) is None:
        d = json.loads(f.read_text())
        del d["rest_sd"]
        f.write_text(json.dumps(d))
    with pytest.raises(ValueError, match=message):
        load_calibration(f)
    res = invoke(*RUN, "--sensor", "udp:0", "--calibration", f, "--duration-s", "1", "--out", tmp_path / "run")
    refused(res, "cal.json", message)
    assert not (tmp_path / "run").exists()


def test_the_scale_bound_is_what_kept_the_1e300_calibration_from_driving_the_knee():
    with pytest.raises(ValueError, match="physical range"):
        Calibration(sensor="udp:0", raw_rest=0.0, raw_extension=1e300, **NOISE)
    # the same map one unit from the bound is a calibration (a 28-bit encoder's counts)
    c = Calibration(sensor="udp:0", raw_rest=0.0, raw_extension=90.0 / 2e-6, **NOISE)
    assert math.isclose(c.to_deg(45.0 / 2e-6), 45.0)


def test_a_calibration_made_on_another_sensor_is_refused(tmp_path):
    from fesknee.lab.calibration import same_sensor

    f = cal_file(tmp_path, sensor="serial:/dev/ttyUSB0?column=1")
    res = invoke(*RUN, "--sensor", "udp:0", "--calibration", f, "--duration-s", "1")
    refused(res, "measured on the sensor 'serial:/dev/ttyUSB0?column=1', not on 'udp:0'")
    assert same_sensor("udp:9000?column=1&frozen_s=2", "udp:9000?max_sample_age_ms=50&column=1")
    assert not same_sensor("lsl:knee?channel=0", "lsl:knee?channel=1")


@pytest.mark.parametrize("depth", [40, 100_000])
def test_deeply_nested_json_and_toml_are_refused_not_a_recursion_error(tmp_path, depth):
    from fesknee.files import InputFileError, loads_json, loads_toml

    with pytest.raises(InputFileError, match="nested deeper than 32"):
        loads_json("[" * depth + "]" * depth, source="x.json")
    with pytest.raises(InputFileError, match="nested deeper than 32"):
        loads_toml("a = " + "[" * depth + "]" * depth, source="x.toml")
    with pytest.raises(InputFileError, match="nested deeper than 32"):
        loads_toml("[" + ".".join(["a"] * depth) + "]\nb = 1", source="x.toml")  # dotted keys nest too
    f = tmp_path / "cal.json"
    n = min(depth, 20_000)  # inside the calibration's 64 KiB
    f.write_text('{"sensor": ' + "[" * n + "]" * n + "}")
    refused(invoke(*RUN, "--sensor", "udp:0", "--calibration", f, "--duration-s", "1"), "cal.json", "nested deeper")
    subject = tmp_path / "deep.toml"
    subject.write_text("name = " + "[" * depth + "]" * depth + "\n")
    with pytest.raises(ParameterError, match="deep.toml: arrays or tables nested deeper than 32"):
        load_subject(str(subject))
    refused(invoke("subjects", subject), "deep.toml", "nested deeper")


# --------------------------------------------------------------------------- replays and references


def test_a_replay_states_its_unit_or_is_refused(tmp_path):
    t = np.arange(0.0, 3.0, 0.01)
    rad = tmp_path / "rad.csv"
    pd.DataFrame({"time": t, "knee_rad": 1.2 + 0 * t}).to_csv(rad, index=False)
    s = make_sensor(f"replay:{rad}?column=knee_rad")
    assert s.unit == "rad" and math.isclose(math.degrees(s.peek().theta), math.degrees(1.2))  # 68.75 deg, not 1.2
    plain = tmp_path / "plain.csv"
    pd.DataFrame({"time": t, "angle": 1.2 + 0 * t}).to_csv(plain, index=False)
    refused(invoke(*RUN, "--sensor", f"replay:{plain}?column=angle", "--duration-s", "1"), "does not state the unit")
    s = make_sensor(f"replay:{plain}?column=angle&unit=rad")  # stated on the command line
    assert math.isclose(s.peek().theta, 1.2)
    with pytest.raises(ValueError, match="states its unit as rad, not \\?unit=deg"):
        make_sensor(f"replay:{rad}?column=knee_rad&unit=deg")


def test_a_reference_file_longer_than_a_session_is_refused(tmp_path):
    f = tmp_path / "long.csv"
    f.write_text("time,theta_ref_deg\n0,60\n8000,60\n")
    res = invoke(*RUN, "--reference", f, "--out", tmp_path / "run")
    refused(res, "lasts 8000 s", "at most 7200 s")
    assert not (tmp_path / "run").exists()


def test_a_one_row_reference_is_bad_input(tmp_path):
    f = tmp_path / "one.csv"
    f.write_text("time,theta_ref_deg\n0,88.4\n")  # at the knee's rest angle: a run of no length
    refused(invoke(*RUN, "--reference", f), "1 row(s)", "--reference 60")


def test_the_shipped_session_scenario_is_a_usable_reference():
    """The 30-minute scenario has 180001 knots; they were converted from tuples at every call (36 ms of a
    10 ms period). The reference now keeps arrays: with its tuples taken away it still answers."""
    ref = parse_reference("session", load_scenario)
    assert len(ref.times) == 180001
    a, r = ref.value_deg(0.5), ref.rate_deg_s(0.5)  # halfway through the first 1 s extension
    object.__setattr__(ref, "values_deg", None)  # poisoned: a call that still converts them fails
    object.__setattr__(ref, "times", None)
    assert ref.value_deg(0.5) == a and ref.rate_deg_s(0.5) == r and 30.0 < a < 90.0 and r < 0


# --------------------------------------------------------------------------- outputs and the stop file


@pytest.mark.parametrize(
    "make, option, message",
    [
        (lambda d: "/proc/fesknee-report.json", "--report", "pseudo-filesystem"),
        (lambda d: (d / "dang").symlink_to(d / "nowhere" / "x") or d / "dang", "--out", "symbolic link"),
        (lambda d: str(d / "missing" / "STOP"), "--stop-file", "could never appear"),
        (lambda d: "/proc/fesknee-run", "--out", "pseudo-filesystem"),
    ],
)
def test_outputs_that_cannot_be_written_are_found_before_the_session(tmp_path, make, option, message):
    refused(invoke(*RUN, "--duration-s", "1", option, make(tmp_path)), message)


def test_a_second_run_on_the_same_out_is_refused_and_the_first_keeps_its_recording(tmp_path):
    out = tmp_path / "run"
    first = subprocess.Popen([FESKNEE, *RUN, "--duration-s", "2", "--out", str(out)], stderr=subprocess.PIPE, text=True)
    try:
        assert first.stderr.readline().startswith("running")
        assert (out / LOCK_NAME).exists()
        res = invoke(*RUN, "--duration-s", "1", "--out", out)
        line = refused(res)
        assert "being written by another run" in line or "not empty" in line
        first.wait(timeout=120)
    finally:
        first.kill()
    assert first.returncode == 0
    summary = json.loads((out / "run.json").read_text())
    from fesknee.lab.recording import read_recording

    assert len(read_recording(out)) == summary["periods"] == summary["recorded_periods"] >= 190
    assert not (out / LOCK_NAME).exists()


def test_the_lock_is_exclusive_and_leaves_nothing_behind(tmp_path):
    from fesknee.lab.run_folder import RunFolderLock

    out = tmp_path / "run"
    with RunFolderLock(out), pytest.raises(ValueError, match="being written by another run"):
        RunFolderLock(out).acquire()
    assert not out.exists()  # the lock made the folder and nothing else was written
    out.mkdir()
    (out / "recording.arrows").write_bytes(b"x")
    with pytest.raises(ValueError, match="not empty"):
        RunFolderLock(out).acquire()


# --------------------------------------------------------------------------- export re-validates


def _tamper_run(folder: Path, what: str) -> None:
    meta = json.loads((folder / "run.json").read_text())
    rec = folder / "recording.parquet"
    df = pd.read_parquet(rec)
    if what == "negative period":
        (folder / "run.json").write_text(json.dumps({**meta, "period_s": -0.01}))
    elif what == "run.json a list":
        (folder / "run.json").write_text("[1, 2]")
    elif what == "run.json nested":
        (folder / "run.json").write_text("[" * 100_000 + "]" * 100_000)
    elif what == "no k":
        df.drop(columns=["k"]).to_parquet(rec, index=False)
    elif what == "huge k":
        df.assign(k=df.k * 10**9).to_parquet(rec, index=False)
    elif what == "k not whole":
        df.assign(k=df.k.astype(float).where(df.k != 3)).to_parquet(rec, index=False)
    elif what == "text angle":
        df.assign(theta_deg="x").to_parquet(rec, index=False)
    elif what == "garbage samples":
        (folder / "samples.parquet").write_bytes(b"garbage")


TAMPERED = {
    "negative period": "not a loop period",  # before: exit 0, a C3D at -100 Hz
    "run.json a list": "a JSON object is expected",  # before: AttributeError traceback
    "run.json nested": "nested deeper",  # before: RecursionError traceback
    "no k": "no column(s) k",  # before: KeyError traceback, the CSV half-written
    "huge k": "disagree",  # before: an allocation of 4.28 TiB, traceback
    "k not whole": "whole numbers",
    "text angle": "not numbers",
    "garbage samples": "not a readable Parquet file",  # before: exit 0 without the samples
}


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("export") / "run"
    res = invoke(*RUN, "--duration-s", "0.3", "--out", out)
    assert res.exit_code == 0, res.output
    return out


@pytest.mark.parametrize("what", list(TAMPERED))
def test_export_revalidates_what_it_reads(run_folder, tmp_path, what):
    import shutil

    folder = tmp_path / "run"
    shutil.copytree(run_folder, folder)
    _tamper_run(folder, what)
    res = invoke("export", folder, "--csv", tmp_path / "r.csv", "--c3d", tmp_path / "r.c3d")
    refused(res, TAMPERED[what])
    assert not list(tmp_path.glob("r.*"))  # nothing written, not even the CSV before the C3D


def test_export_of_an_untampered_run_keeps_its_period(run_folder, tmp_path):
    import ezc3d

    res = invoke("export", run_folder, "--c3d", tmp_path / "r.c3d")
    assert res.exit_code == 0, res.output
    c = ezc3d.c3d(str(tmp_path / "r.c3d"))
    assert c["parameters"]["POINT"]["RATE"]["value"][0] == 100.0


# --------------------------------------------------------------------------- the live view


def _get(port: int, path: str, host: str | None = "127.0.0.1") -> tuple[int, bytes]:
    c = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    c.putrequest("GET", path, skip_host=True)
    if host is not None:
        c.putheader("Host", f"{host}:{port}" if ":" not in host and host != "localhost" else host)
    c.endheaders()
    r = c.getresponse()
    body = r.read()
    c.close()
    return r.status, body


def test_the_live_view_is_for_this_machines_browser_only(capfd):
    acks = ("rate_hz", "points", "shown")  # what the page reports
    live = LiveView(port=0)
    try:
        live({"t_s": 0.0, "theta_deg": 90.0, "theta_ref_deg": 45.0, "events": ""})
        p = live.port
        assert _get(p, "/data?since=0")[0] == 200 and _get(p, "/", host="localhost")[0] == 200
        for host in ("evil.example", "127.0.0.1.evil.example", None, "127.0.0.1:1"):  # DNS rebinding and such
            status, body = _get(p, "/data?since=0", host=host)
            assert status == 403 and b"rows" not in body, (host, status)
        for query in ("since=abc", "since=-5", "since=1e400", "since=nan"):
            status, body = _get(p, f"/data?{query}")
            assert status == 400 and b"bad query" in body, (query, status, body)
        for i in range(50):
            _get(p, "/ack?" + "&".join(f"k{i}_{j}=x" for j in range(19)) + "&rate_hz=12")
        stats = json.loads(_get(p, "/stats")[1])
        assert set(stats) <= set(acks) and stats["rate_hz"] == 12.0  # no state from what was asked
        status, _ = _get(p, "/ack?" + "&".join(f"k{j}=1" for j in range(5000)))
        assert status == 400  # too many fields
    finally:
        live.close()
    assert "Traceback" not in capfd.readouterr().err  # the server printed no traceback


def test_the_live_server_dies_with_its_parent(tmp_path):
    code = (
        "import sys, time\n"
        "from fesknee.lab.live import LiveView\n"
        "if __name__ == '__main__':\n"
        "    live = LiveView(port=0)\n"
        "    print(live.port, live._proc.pid, flush=True)\n"
        "    time.sleep(600)\n"
    )
    script = tmp_path / "parent.py"
    script.write_text(code)
    parent = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    try:
        port, child = map(int, parent.stdout.readline().split())
        assert _get(port, "/data?since=0")[0] == 200
        parent.send_signal(signal.SIGKILL)
        parent.wait(timeout=10)
        end = time.monotonic() + 20
        while time.monotonic() < end and _alive(child):
            time.sleep(0.05)
        assert not _alive(child)  # before: still serving the run's page, the port taken
        with socket.socket() as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind(("127.0.0.1", port))  # the port is free again
    finally:
        parent.kill()


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


# --------------------------------------------------------------------------- text from files on a terminal


def test_escape_sequences_in_a_subject_never_reach_the_terminal(tmp_path):
    text = invoke("subjects", "healthy", "--toml").output
    text = text.replace('description = "', 'description = "\\u001b[2J\\u001b[1A', 1)
    text = text.replace("max_current = 100.0", "max_current = 126.0", 1)
    text = text.replace(
        '"quadriceps.max_current" = "', '"quadriceps.max_current" = "\\u001b[8m\\u202e\\u001b]0;x\\u0007', 1
    )
    f = tmp_path / "evil.toml"
    f.write_text(text)
    for args in (["subjects", f], ["subjects", f, "--toml"]):
        out = invoke(*args).output
        assert "\x1b" not in out and "\u202e" not in out and "\x07" not in out, args
        assert "\\x1b" in out or "\\u001b" in out  # shown, escaped
    assert "126" in invoke("subjects", f).output  # the raised limit is on the screen
    name = tmp_path / "x\x1b[2Jy.toml"
    res = invoke("simulate", "--scenario", "extension-45", "--subject", name, "--out", tmp_path / "o")
    assert res.exit_code == 2 and "\x1b" not in res.output and "\\x1b[2J" in res.output


def test_escape_sequences_in_a_scenario_never_reach_the_terminal(tmp_path):
    src = invoke("scenarios", "extension-45", "--toml").output
    f = tmp_path / "evil.toml"
    f.write_text(src.replace('description = "', 'description = "\\u001b[2J', 1))
    for args in (["scenarios", f], ["scenarios", f, "--toml"]):
        out = invoke(*args).output
        assert "\x1b" not in out, args


# --------------------------------------------------------------------------- bounded input


def test_a_serial_board_without_end_of_line_is_bounded(tmp_path):
    master, slave = os.openpty()
    tty.setraw(slave)
    s = make_sensor(f"serial:{os.ttyname(slave)}")
    s.open()
    try:
        junk = b"7" * 1024
        for _ in range(64):  # 64 KiB: more than any line
            os.write(master, junk)
        end = time.monotonic() + 10
        while s.bad_lines == 0 and time.monotonic() < end:
            time.sleep(0.01)
        assert s.bad_lines >= 1  # before: held, growing without end, until a newline came
        os.write(master, b"\n42.5\n")
        end = time.monotonic() + 10
        while s.received == 0 and time.monotonic() < end:
            time.sleep(0.01)
        m = s.read(0.0)
        assert math.isclose(math.degrees(m.theta), 42.5)  # the next good line is read as it was sent
    finally:
        s.close()
        os.close(master)
        os.close(slave)


def test_a_sensors_events_are_bounded():
    s = StreamSensor()
    for _ in range(100_000):
        s.event("sensor:bad_line")
    assert len(s.drain_events()) == 1000


def test_the_p24_drivers_buffer_is_bounded_whatever_the_port_sends():
    pytest.importorskip("science_mode_4")
    import threading

    from fesknee.lab.stimulators.base import StimulatorError
    from fesknee.lab.stimulators.p24 import P24Device
    from fesknee.lab.stimulators.p24_emulator import P24Emulator
    from fesknee.model.stimulation import OFF, Stim

    with P24Emulator() as emu:
        dev = P24Device(emu.port, ack_timeout=1.0)
        dev.open()
        emu.lose_acks()  # the update is never answered: the driver waits its whole deadline ...
        done = threading.Event()

        def flood():  # ... while the port delivers bytes that hold no frame (no start byte 0xF0)
            junk = b"\x55" * 4096
            for _ in range(1024):  # 4 MiB
                if done.is_set():
                    return
                os.write(emu.master, junk)

        th = threading.Thread(target=flood, daemon=True)
        th.start()
        try:
            with pytest.raises(StimulatorError, match="no acknowledgement"):
                dev.send((Stim(20.0, 200.0, 40.0), OFF))
        finally:
            done.set()
            th.join(timeout=5)
        assert len(dev._buf) <= 1 << 16  # before: every byte that came, megabytes
        dev.close()


def test_the_udp_sensor_binds_loopback_by_default():
    """The earlier test gave 127.0.0.1 in its spec, so it never tested the default: this one gives none."""
    s = make_sensor("udp:0")
    s.open()
    try:
        assert s.address[0] == "127.0.0.1"
        others = []
        for _, name in socket.if_nameindex():
            try:
                import fcntl
                import struct

                with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as q:
                    req = fcntl.ioctl(q.fileno(), 0x8915, struct.pack("256s", name.encode()[:15]))
                others.append(socket.inet_ntoa(req[20:24]))
            except OSError:
                continue
        others = [a for a in others if not a.startswith("127.")]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            for a in others:  # sent to this machine's other addresses: not received
                tx.sendto(b"10.0", (a, s.address[1]))
            time.sleep(0.2)
            assert s.received == 0
            tx.sendto(b"20.0", s.address)
            end = time.monotonic() + 10
            while s.received == 0 and time.monotonic() < end:
                time.sleep(0.01)
        assert s.received == 1 and math.isclose(math.degrees(s.read(0.0).theta), 20.0)
    finally:
        s.close()
