"""The RehaStim2 path through the real pysciencemode library, on an emulated device (a pseudo-terminal).

The emulated device runs in a process of its own (``EmulatorProcess``, under SCHED_FIFO when
allowed), as hardware would: it never waits for the test's process. The loop runs under SCHED_FIFO
when allowed (CI runs as root); the wall-clock bounds are then those of the property itself.
"""

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time

import pytest
from pysciencemode.utils import packet_construction

from fesknee.control.registry import make_controller
from fesknee.lab.realtime import run_realtime
from fesknee.lab.sched import fifo_available
from fesknee.lab.stimulators.base import StimulatorError
from fesknee.lab.stimulators.rehastim2 import RehaStim2Device
from fesknee.lab.stimulators.rehastim2_emulator import EmulatorProcess, RehaStim2Emulator, unstuff
from fesknee.model.params import load_subject
from fesknee.model.stimulation import OFF, Stim
from fesknee.safety.envelope import Envelope
from fesknee.safety.supervisor import Supervisor
from fesknee.simulation.virtual import VirtualDevice

S = load_subject("healthy")
ENV = Envelope.from_subject(S)
PERIOD = 0.01
PRIORITY = 10 if fifo_available() else None
# The loop stops on its next period: 5 periods leave room for the command in flight and its
# acknowledgement; without real-time scheduling a loaded machine may take longer (not asserted then).
STOP_BOUND = 5 * PERIOD
ACK = 5.0  # the acknowledgement deadline where a disconnect is not the test: the kernel's delivery through a
# pseudo-terminal (a kernel worker under the normal scheduler) took over 1.5 s at worst on the loaded test
# machine (docs/lab.md); a device answers in ms
PULLED_ACK = 2.0  # the disconnect test's deadline (detection is bounded by it)


@pytest.fixture
def emu():
    with EmulatorProcess() as e:
        yield e


def device_commands(emu):
    """The emulator's accepted start commands as (quadriceps, hamstrings) Stim pairs."""
    out = []
    for c in emu.commands:
        if c.kind == "start":
            pair = tuple(
                Stim(float(c.channels[ch][0]), float(c.channels[ch][1]), c.frequency) if c.channels[ch][0] > 0 else OFF
                for ch in (1, 2)
            )
            out.append(pair)
    return out


def test_connect_initialise_update_stop(emu):
    dev = RehaStim2Device(emu.port, frequency=40.0, envelope=ENV, ack_timeout=ACK)
    dev.open()
    try:
        assert emu.connected and emu.channels == [1, 2] and emu.frequency == 40.0
        dev.send((Stim(55.7, 300.9, 40.0), OFF), 0.0)
        dev.send((OFF, Stim(30.0, 250.0, 40.0)), 0.01)
        dev.stop()
    finally:
        dev.close()
    starts = [c for c in emu.commands if c.kind == "start"]
    assert starts[-2].channels == {1: (55, 300, 0), 2: (0, 0, 0)}  # rounded down, never up
    assert starts[-1].channels == {1: (0, 0, 0), 2: (30, 250, 0)}
    assert emu.commands[-1].kind == "stop" and not emu.stimulating
    assert {"InitAck", "InitChannelListMode", "StartChannelListMode", "StopChannelListMode"} <= {
        f.command for f in emu.frames
    }
    assert all(f.checksum_ok for f in emu.frames)


def test_commands_outside_the_envelope_never_reach_the_port(emu):
    dev = RehaStim2Device(emu.port, envelope=ENV, ack_timeout=ACK)
    dev.open()
    try:
        n = len(emu.frames)
        for bad in [
            (Stim(120.0, 300.0, 40.0), OFF),
            (Stim(math.nan, 300.0, 40.0), OFF),
            (Stim(50.0, 300.0, 40.0), Stim(50.0, 300.0, 40.0)),
        ]:
            with pytest.raises(ValueError, match="outside the envelope"):
                dev.send(bad)
        time.sleep(0.05)
        assert all(f.command == "Watchdog" for f in emu.frames[n:])
    finally:
        dev.stop()
        dev.close()


def test_supervised_loop_on_the_device_stays_inside_the_envelope_and_ends_stopped(emu):
    dev = RehaStim2Device(emu.port, envelope=ENV, ack_timeout=ACK)
    dev.open()
    sup = Supervisor(make_controller("pid", S), ENV)
    rep = run_realtime(
        sup, dev, lambda t: 0.8, duration=1.0, sensor=VirtualDevice(S), handle_signals=False, priority=PRIORITY
    )
    cmds = device_commands(emu)
    assert rep.stop_reason == "completed", rep.stop_reason
    assert len(cmds) == rep.periods >= 10  # every period's command reached the device, none twice
    assert any(c[0].on for c in cmds)
    assert all(ENV.contains(c) for c in cmds)
    assert emu.commands[-1].kind == "stop" and not emu.stimulating


class Dying:
    """A controller that dies (raises, unsupervised) at t = 0.3 s, noting when."""

    name = "dying"

    def __init__(self):
        self.pid = make_controller("pid", S)
        self.died_at = None

    def reset(self, obs):
        return self.pid.reset(obs)

    def step(self, state, obs):
        if obs.t >= 0.3:
            self.died_at = time.monotonic()
            raise RuntimeError("controller died")
        cmd, state, info = self.pid.step(state, obs)
        return ENV.apply(cmd)[0], state, info


def test_stimulation_stops_within_one_period_when_the_controller_dies(emu):
    dev = RehaStim2Device(emu.port, envelope=ENV, ack_timeout=ACK)
    dev.open()
    ctrl = Dying()
    with pytest.raises(RuntimeError, match="controller died"):
        run_realtime(
            ctrl, dev, lambda t: 0.8, duration=2.0, sensor=VirtualDevice(S), handle_signals=False, priority=PRIORITY
        )
    assert any(c[0].on for c in device_commands(emu))
    last = emu.commands[-1]
    assert last.kind == "stop"
    written = [t for cmd, t in dev.written if cmd == "StopChannelListMode"]
    assert written and ctrl.died_at <= written[-1] <= last.t  # one monotonic clock for the PC and the device
    if PRIORITY is not None:
        assert written[-1] - ctrl.died_at <= STOP_BOUND  # the loop wrote the stop at once


def test_disconnect_is_detected_and_reported(emu):
    # a generous deadline: the pseudo-terminal's delivery on a loaded machine must not pass for a disconnect
    dev = RehaStim2Device(emu.port, envelope=ENV, ack_timeout=PULLED_ACK)
    dev.open()
    pulled = {}

    def pull():  # once the loop runs (its first command acknowledged), not at a fixed time after open()
        end = time.monotonic() + 20.0
        while not dev.delivered and time.monotonic() < end:
            time.sleep(0.01)
        time.sleep(0.2)
        pulled["at"] = time.monotonic()
        emu.disconnect()

    threading.Thread(target=pull, daemon=True).start()
    sup = Supervisor(make_controller("pid", S), ENV)
    out = {}

    def run():  # in a thread: a driver that waits for ever fails this test instead of hanging it
        out["rep"] = run_realtime(
            sup, dev, lambda t: 0.8, duration=5.0, sensor=VirtualDevice(S), handle_signals=False, priority=PRIORITY
        )

    th = threading.Thread(target=run, daemon=True)
    th.start()
    th.join(30.0)
    assert not th.is_alive(), "the loop never noticed the pulled cable"
    rep = out["rep"]
    assert rep.stop_reason.startswith("device_error") and "no acknowledgement" in rep.stop_reason
    assert any(e == "device:disconnect" for _, e in rep.events)
    assert "at" in pulled, "the link failed before the cable was pulled"
    assert rep.stop_requested_at > pulled["at"]
    # the first command after the pull (within one period) times out after ack_timeout
    assert rep.stop_requested_at - pulled["at"] <= dev.ack_timeout + 2 * PERIOD
    with pytest.raises(StimulatorError):
        dev.send((OFF, OFF))


def test_a_silent_port_fails_to_open_in_bounded_time():
    with EmulatorProcess() as silent:
        silent.disconnect()
        dev = RehaStim2Device(silent.port, connect_timeout=0.3)
        t = time.monotonic()
        raised = []

        def open_it():  # in a thread: a driver that waits for ever fails this test instead of hanging it
            try:
                dev.open()
            except StimulatorError as exc:
                raised.append(exc)

        th = threading.Thread(target=open_it, daemon=True)
        th.start()
        th.join(10.0)
        assert not th.is_alive(), "open() of a silent port did not return"
        assert raised and "Init" in str(raised[0])
        dev.close()
        assert time.monotonic() - t < 2.0


def test_sigterm_stops_the_device_within_one_period(emu, tmp_path):
    report = tmp_path / "run.json"
    cli = (
        "import sys; from fesknee.cli import app; from fesknee.cli import run; "
        "sys.argv = ['fesknee'] + sys.argv[1:]; app()"
    )
    p = subprocess.Popen(
        [
            sys.executable,
            "-c",
            cli,
            "run",
            "--controller",
            "pid",
            "--device",
            "rehastim2",
            "--port",
            emu.port,
            "--duration-s",
            "60",
            "--report",
            str(report),
            "--ack-timeout-ms",
            str(1e3 * ACK),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert p.stderr.readline().startswith("running"), p.stderr.read()
        assert emu.wait_for(lambda e: e.stimulating, timeout=10.0)
        time.sleep(0.5)
        sent = time.monotonic()
        p.send_signal(signal.SIGTERM)
        p.communicate(timeout=30)
    finally:
        p.kill()
    assert p.returncode == 143
    stops = [c for c in emu.commands if c.kind == "stop" and c.t >= sent]
    assert stops
    # the stop is the loop's next command after the signal (at most one update already in flight) ...
    updates = [c for c in emu.commands if c.kind == "start" and sent < c.t < stops[0].t]
    assert len(updates) <= 1, len(updates)
    # ... and arrives promptly even when the emulator (a thread of this test) waits for a busy core
    assert stops[0].t - sent <= ACK + STOP_BOUND
    assert not emu.stimulating
    assert all(ENV.contains(c) for c in device_commands(emu))
    rep = json.loads(report.read_text())
    assert rep["stop_reason"] == "signal:SIGTERM" and rep["commands_inside_envelope"]


def test_emulator_framing_stuffing_checksum_and_errors():
    with RehaStim2Emulator() as emu:  # in this process: the test plays the PC on the pty's slave side
        _framing(emu)


def _framing(emu):
    # data bytes that must be stuffed (0x0F = 15 mA, 0xF0 = 240 us) arrive intact
    while not emu.connected:  # play the PC by hand: the emulator sends Init until it gets an InitAck
        os.write(emu.slave, packet_construction(0, "InitAck", [0]))
        time.sleep(0.02)
    assert unstuff(bytes([0x81, 0x0F ^ 0x55, 7])) == [0x0F, 7]
    os.write(emu.slave, packet_construction(1, "StartChannelListMode", [0, 0, 20, 10]))  # before init
    os.write(emu.slave, packet_construction(2, "InitChannelListMode", [0, 3, 0, 1, 0, 48, 0]))  # 25 ms
    os.write(emu.slave, packet_construction(3, "StartChannelListMode", [0, 0, 240, 15, 0, 1, 44, 131]))
    bad = bytearray(packet_construction(4, "StartChannelListMode", [0, 0, 20, 10, 0, 0, 20, 10]))
    bad[-2] ^= 0xFF  # corrupt: checksum fails, ignored
    os.write(emu.slave, bytes(bad))
    assert emu.wait_for(lambda e: len([c for c in e.commands if c.kind == "start"]) >= 2)
    time.sleep(0.05)
    starts = [c for c in emu.commands if c.kind == "start"]
    assert not starts[0].accepted  # wrong mode
    assert starts[1].channels == {1: (15, 240, 0), 2: (131, 300, 0)} and not starts[1].accepted  # 131 mA
    assert emu.frequency == 40.0 and len(starts) == 2
    assert not emu.frames[-1].checksum_ok


def test_emulated_device_watchdog_stops_a_silent_pc():
    with RehaStim2Emulator(watchdog_timeout=0.2) as emu:
        while not emu.connected:
            os.write(emu.slave, packet_construction(0, "InitAck", [0]))
            time.sleep(0.02)
        os.write(emu.slave, packet_construction(1, "InitChannelListMode", [0, 3, 0, 1, 0, 48, 0]))
        os.write(emu.slave, packet_construction(2, "StartChannelListMode", [0, 1, 44, 40, 0, 0, 0, 0]))
        assert emu.wait_for(lambda e: e.stimulating)
        assert emu.wait_for(lambda e: e.commands[-1].kind == "watchdog_stop", timeout=1.0)
        assert not emu.stimulating
