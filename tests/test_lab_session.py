"""fesknee run as a session: exit status by outcome, the dead-man on both devices, the recording after SIGKILL."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from typer.testing import CliRunner

from fesknee.cli.app import app
from fesknee.control.registry import make_controller
from fesknee.lab.realtime import run_realtime
from fesknee.lab.recording import read_recording
from fesknee.lab.references import parse_reference
from fesknee.lab.sched import fifo_available
from fesknee.model.params import load_subject
from fesknee.model.stimulation import OFF
from fesknee.safety.envelope import Envelope
from fesknee.safety.supervisor import Supervisor
from fesknee.simulation.virtual import VirtualDevice
from fesknee.studies.scenarios import load_scenario

S = load_subject("healthy")
ENV = Envelope.from_subject(S)
PERIOD = 0.01
FESKNEE = os.path.join(os.path.dirname(sys.executable), "fesknee")
REALTIME = fifo_available()  # CI runs as root: the loop, its threads and the dead-man under SCHED_FIFO
PRIORITY = 10 if REALTIME else None


def cli(*args):
    res = CliRunner().invoke(app, ["run", "--controller", "pid", *args])
    assert res.exception is None or isinstance(res.exception, SystemExit), res.exception
    return res


@pytest.mark.parametrize(
    "args, code, message",
    [
        (["--duration-s", "1"], 0, ""),
        (["--duration-s", "1", "--fault", "sensor-nan@0.05"], 5, "could not control"),
        (
            [
                "--duration-s",
                "1.5",
                "--fault",
                "sensor-nan@0.1:0.05",
                "--fault",
                "sensor-nan@0.3:0.05",
                "--fault",
                "sensor-nan@0.5:0.05",
            ],
            4,
            "latched",
        ),
        (["--duration-s", "1", "--fault", "controller-hang@0.3"], 6, "dead-man"),
    ],
)
def test_exit_status_says_how_the_run_ended(args, code, message):
    res = cli(*args)
    assert res.exit_code == code, res.output
    assert message in res.output
    if code:
        assert "events:" in res.output  # the events are summarised


@pytest.mark.parametrize(
    "args, message",
    [
        (["--duration-s", "1", "--report", "."], "is a folder"),
        (["--duration-s", "1e9"], "--duration-s must be within"),
        (["--duration-s", "nan"], "--duration-s must be within"),
        (["--duration-s", "1", "--reference", "500"], "within [-10, 160] deg"),
        (["--duration-s", "1", "--reference", "nope"], "not a number, a CSV file or a scenario"),
        (["--reference", "45"], "--duration-s is needed"),
        (["--duration-s", "1", "--sensor", "gonio:x"], "unknown sensor"),
        (["--duration-s", "1", "--fault", "device-disconnect@0.5"], "pull the link"),
        (["--duration-s", "1", "--deadman-ms", "5"], "--deadman-ms must be within"),
        (["--duration-s", "1", "--device", "usb"], "--device must be one of"),
        (["--duration-s", "1", "--calibration", "/nonexistent.json", "--sensor", "udp:0"], "no such file"),
    ],
)
def test_bad_input_is_exit_2_before_anything_runs(tmp_path, args, message):
    out = tmp_path / "run"
    res = cli(*args, "--out", str(out))
    assert res.exit_code == 2 and message in res.output, res.output
    assert not out.exists()


def test_out_is_never_a_previous_run(tmp_path):
    (tmp_path / "old.txt").write_text("x")
    res = cli("--duration-s", "1", "--out", str(tmp_path))
    assert res.exit_code == 2 and "not empty" in res.output


def test_reference_ramps_from_the_measured_angle_into_a_scenario():
    ref = parse_reference("mpc-steps", load_scenario).start(math.radians(80.0), ramp_rate_deg_s=20.0)
    assert math.isclose(math.degrees(ref(0.0)), 80.0) and math.isclose(ref.ramp_s, 0.5)
    assert math.isclose(math.degrees(ref(0.5 + 2.5)), 45.0) and math.isclose(ref.duration, 10.5)
    assert math.isclose(math.degrees(ref.rate(0.2)), 20.0)
    assert math.isclose(math.degrees(ref(0.25)), 85.0)  # halfway up the ramp at 20 deg/s


def test_reference_file(tmp_path):
    f = tmp_path / "ref.csv"
    f.write_text("time,theta_ref_deg\n0,90\n1,60\n2,60\n")
    ref = parse_reference(str(f))
    assert ref.value_deg(0.5) == 75.0 and ref.rate_deg_s(0.5) == -30.0 and ref.duration == 2.0
    f.write_text("time,theta_ref_deg\n0,90\n1,nan\n")
    with pytest.raises(ValueError, match="finite"):
        parse_reference(str(f))


class Hanging:
    """PID that hangs (a blocking call that never returns by itself) from ``at`` s, noting when."""

    name = "hanging"

    def __init__(self, at):
        self.pid, self.at, self.hung_at = make_controller("pid", S), at, None

    def reset(self, obs):
        return self.pid.reset(obs)

    def step(self, state, obs):
        if obs.t >= self.at:
            self.hung_at = time.monotonic()
            time.sleep(3600)
        return self.pid.step(state, obs)


def deadman_checks(rep, hung_at):
    """What every dead-man trip must show: its deadline was the loop's last beat + the timeout, set
    before the step hung; returns the deadline on the machine's monotonic clock [s]."""
    assert rep.stop_reason == "deadman" and rep.deadman["tripped"], rep.stop_reason
    d = rep.deadman
    assert math.isclose(d["timeout_ms"], 2e3 * PERIOD)
    assert math.isclose(
        d["since_last_beat_ms"] - d["late_ms"], d["timeout_ms"], abs_tol=1e-6
    )  # deadline = beat + timeout
    deadline = rep.epoch + d["deadline_s"]
    last_beat = deadline - d["timeout_ms"] / 1e3
    assert last_beat <= hung_at  # the deadline enforced is the one of the beat before the hang
    assert d["late_ms"] >= 0.0  # never before its deadline
    if REALTIME:  # the monitor's own latency (a loaded machine cannot delay a SCHED_FIFO thread)
        assert d["late_ms"] <= 1e3 * PERIOD, d
    return deadline


def test_deadman_stops_the_virtual_device_within_one_period_of_its_deadline():
    dev = VirtualDevice(S)
    ctrl = Hanging(0.5)
    rep = run_realtime(Supervisor(ctrl, ENV), dev, lambda t: 0.8, duration=5.0, deadman=2 * PERIOD, priority=PRIORITY)
    deadline = deadman_checks(rep, ctrl.hung_at)
    before = [c for t, c in dev.delivered if t < 0.5]
    assert before[-1][0].on  # it was stimulating when the step hung
    assert dev.held == (OFF, OFF) and dev.tripped_at is not None
    off_at = rep.epoch + dev.tripped_at  # when the device switched off (run time it was given)
    assert deadline <= off_at
    if REALTIME:
        assert off_at - deadline <= PERIOD  # stimulation off within one period of the dead-man's deadline


def test_deadman_on_the_emulated_rehastim2():
    from fesknee.lab.stimulators.rehastim2 import RehaStim2Device
    from fesknee.lab.stimulators.rehastim2_emulator import EmulatorProcess

    with EmulatorProcess() as emu:  # the device in its own process, as hardware
        dev = RehaStim2Device(emu.port, envelope=ENV, ack_timeout=5.0)  # room for the pty
        dev.open()
        ctrl = Hanging(0.5)
        rep = run_realtime(
            Supervisor(ctrl, ENV),
            dev,
            lambda t: 0.8,
            duration=5.0,
            sensor=VirtualDevice(S),
            deadman=2 * PERIOD,
            priority=PRIORITY,
        )
        assert emu.wait_for(lambda e: e.commands and e.commands[-1].kind == "stop", timeout=5.0)
        stop = emu.commands[-1]
        starts = [c for c in emu.commands if c.kind == "start" and c.t < stop.t]
    deadline = deadman_checks(rep, ctrl.hung_at)
    assert starts and any(a > 0 for a, _, _ in starts[-1].channels.values())  # stimulating when it hung
    assert starts[-1].t <= ctrl.hung_at  # no command after the hang: the stop is the dead-man's
    assert not emu.stimulating and dev.tripped_at is not None
    written = [t for cmd, t in dev.written if cmd == "StopChannelListMode" and t > ctrl.hung_at]
    assert len(written) == 1  # the dead-man's, and no other stop after it (open() sent one before the run)
    # the stop frame left the PC after the deadline, and reached the device (its own process, the same
    # monotonic clock) after it left ...
    assert deadline <= written[0] <= stop.t
    if REALTIME:  # ... within one period of the dead-man's deadline
        assert written[0] - deadline <= PERIOD, (written[0] - deadline, stop.t - deadline, rep.deadman)
    # (stop.t - written[0] is the kernel's delivery through the pseudo-terminal, a kernel worker under
    # the normal scheduler: measured up to ~0.9 s on the loaded machine, see docs/lab.md)


def test_fesknee_run_hang_on_the_emulated_rehastim2_exits_6(tmp_path):
    from fesknee.lab.stimulators.rehastim2_emulator import EmulatorProcess

    with EmulatorProcess() as emu:
        p = subprocess.run(
            [
                FESKNEE,
                "run",
                "--controller",
                "pid",
                "--device",
                "rehastim2",
                "--port",
                emu.port,
                "--ack-timeout-ms",
                "5000",
                "--duration-s",
                "5",
                "--fault",
                "controller-hang@0.5",
                "--out",
                str(tmp_path / "run"),
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert emu.commands[-1].kind == "stop" and not emu.stimulating
    assert p.returncode == 6, p.stderr
    summary = json.loads((tmp_path / "run" / "run.json").read_text())
    assert summary["deadman"]["tripped"] and summary["stop_reason"] == "deadman"
    assert summary["deadman"]["late_ms"] >= 0 and summary["realtime"] == REALTIME
    if REALTIME:
        assert summary["deadman"]["late_ms"] <= 1e3 * PERIOD
    df = read_recording(tmp_path / "run")
    assert len(df) == summary["periods"] and df.t_s.iloc[-1] < 0.5  # every period up to the hang, none after
    d = summary["deadman"]
    assert d["at_s"] >= 0.5 and d["deadline_s"] - 0.02 >= df.t_s.iloc[-1]  # tripped by the hang, not before
    assert math.isclose(d["since_last_beat_ms"] - d["late_ms"], d["timeout_ms"], abs_tol=1e-6)  # beat + timeout


def test_a_killed_run_leaves_a_readable_recording(tmp_path):
    out = tmp_path / "run"
    p = subprocess.Popen(
        [FESKNEE, "run", "--controller", "pid", "--duration-s", "60", "--out", str(out)],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert p.stderr.readline().startswith("running")
        time.sleep(1.5)
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=10)
    finally:
        p.kill()
    assert not (out / "recording.parquet").exists()  # no clean-up ran
    df = read_recording(out)
    assert len(df) >= 50
    assert np.array_equal(df.k.to_numpy(), np.arange(len(df)))  # every period up to the last, none torn
    assert np.isfinite(df[["theta_deg", "q_current_mA", "t_s"]].to_numpy()).all()
    res = CliRunner().invoke(
        app, ["export", str(out), "--csv", str(tmp_path / "r.csv"), "--c3d", str(tmp_path / "r.c3d")]
    )
    assert res.exit_code == 0, res.output
    import ezc3d

    c = ezc3d.c3d(str(tmp_path / "r.c3d"))
    assert np.allclose(c["data"]["points"][0, 0], df.theta_deg.to_numpy())
    assert "theta_deg" in (tmp_path / "r.csv").read_text().splitlines()[0]


def test_emulate_rehastim2_prints_what_to_do_next():
    p = subprocess.Popen([FESKNEE, "emulate", "rehastim2"], stdout=subprocess.PIPE, text=True)
    try:
        first, second, third = (p.stdout.readline() for _ in range(3))
    finally:
        # SIGTERM, not SIGINT: a process started in the background by a non-interactive shell (as CI may
        # start the tests) inherits SIGINT ignored, and so would the emulator
        p.send_signal(signal.SIGTERM)
        rest, _ = p.communicate(timeout=60)
    port = first.split(" on ")[1].split(" ")[0]
    assert port.startswith("/dev/pts/") and "fesknee run --device rehastim2 --port " + port in third
    assert p.returncode == 0 and rest.startswith("stopped: 0 channel updates received")


# --------------------------------------------------------------------------- one frequency, one period


def _on_frequencies(df, prefix=""):
    """The frequency columns [Hz] of the periods where a channel stimulates (both channels)."""
    out = []
    for ch in ("q", "h"):
        on = df[f"{prefix}{ch}_current_mA"] > 0
        out += list(df.loc[on, f"{prefix}{ch}_frequency_Hz"])
    return np.array(out)


def test_frequency_30_on_the_virtual_knee_is_what_every_part_holds(tmp_path):
    """--frequency 30: the controller is designed for it, the envelope holds it, the recording shows it
    and the simulated knee is stimulated at it."""
    res = cli("--duration-s", "1", "--frequency", "30", "--out", str(tmp_path / "run"))
    assert res.exit_code == 0, res.output
    summary = json.loads((tmp_path / "run" / "run.json").read_text())
    f = summary["frequency"]
    assert f["requested_hz"] == 30 and f["delivered_hz"] == 30 and f["controller_hz"] == 30
    assert f["envelope_hz"] == [30, 30]
    df = read_recording(tmp_path / "run")
    sent, requested = _on_frequencies(df), _on_frequencies(df, "req_")
    assert len(sent) > 10 and np.all(sent == 30) and np.all(requested == 30)
    assert not any("frequency_limit" in e for e in summary["events_summary"])  # nothing had to be clamped


def test_frequency_30_on_the_emulated_rehastim2_is_what_the_device_receives(tmp_path):
    """The RehaStim2 pulses every whole millisecond: 30 Hz is delivered as 1000/33 Hz, and the controller,
    the envelope, the recording and the frames the device received all say 1000/33 Hz."""
    from fesknee.lab.stimulators.rehastim2_emulator import EmulatorProcess

    delivered = 1000.0 / 33.0
    with EmulatorProcess() as emu:
        p = subprocess.run(
            [
                FESKNEE,
                "run",
                "--controller",
                "pid",
                "--device",
                "rehastim2",
                "--port",
                emu.port,
                "--ack-timeout-ms",
                "5000",
                "--deadman-ms",
                "1000",
                "--duration-s",
                "1",
                "--frequency",
                "30",
                "--out",
                str(tmp_path / "run"),
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
        starts = [c for c in emu.commands if c.kind == "start" and c.accepted]
    assert p.returncode == 0, p.stderr
    assert "delivers 30.3 Hz" in p.stderr  # said, not silently changed
    summary = json.loads((tmp_path / "run" / "run.json").read_text())
    f = summary["frequency"]
    assert f["requested_hz"] == 30 and math.isclose(f["delivered_hz"], delivered, rel_tol=1e-12)
    assert math.isclose(f["controller_hz"], delivered, rel_tol=1e-12)
    assert np.allclose(f["envelope_hz"], delivered, rtol=1e-12)
    df = read_recording(tmp_path / "run")
    sent = _on_frequencies(df)
    assert len(sent) > 10 and np.allclose(sent, delivered, rtol=1e-12)
    assert starts and all(math.isclose(c.frequency, delivered, rel_tol=1e-12) for c in starts)  # the frames


@pytest.mark.parametrize(
    "args, message",
    [
        (["--device", "rehastim2", "--port", "/dev/null", "--frequency", "95"], "pulse periods of whole 1 ms"),
        (["--device", "rehastim2", "--port", "/dev/null", "--frequency", "200"], "--frequency must be within"),
        (["--frequency", "0.5"], "--frequency must be within"),
        (["--controller", "fatigue-mpc", "--device", "rehastim2", "--port", "/dev/null"], "holds one frequency"),
        (["--controller", "fatigue-mpc", "--frequency", "30"], "chooses its stimulation frequency itself"),
        (["--period-ms", "0.1"], "--period-ms must be within"),
    ],
)
def test_a_frequency_or_period_that_cannot_be_held_is_refused_before_anything_opens(tmp_path, args, message):
    out = tmp_path / "run"
    res = CliRunner().invoke(app, ["run", "--controller", "pid", "--duration-s", "1", *args, "--out", str(out)])
    assert res.exit_code == 2 and message in res.output, res.output
    assert not out.exists()


def test_period_ms_and_a_scenarios_period_set_the_loop_period(tmp_path):
    res = cli("--duration-s", "1", "--period-ms", "20", "--out", str(tmp_path / "a"))
    assert res.exit_code == 0, res.output
    summary = json.loads((tmp_path / "a" / "run.json").read_text())
    df = read_recording(tmp_path / "a")
    assert summary["period_s"] == 0.02 and summary["periods"] == len(df) == 50
    assert np.allclose(np.diff(df.t_s), 0.02)
    text = load_scenario("extension-45").model_dump_json()  # the same scenario with a 20 ms period
    sc = json.loads(text)
    toml = tmp_path / "slow.toml"
    toml.write_text(
        f'name = "slow"\nkind = "closed-loop"\nduration = 2.0\nperiod_s = 0.02\ncontroller = "pid"\n'
        f"reference_default_deg = {sc['reference_default_deg'] if sc['reference_default_deg'] != 'rest' else 88.0}\n"
    )
    res = cli("--reference", f"scenario:{toml}", "--out", str(tmp_path / "b"))
    assert res.exit_code == 0, res.output
    assert json.loads((tmp_path / "b" / "run.json").read_text())["period_s"] == 0.02
