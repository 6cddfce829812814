"""The whole chain on an emulated RehaStim P24: the loop, the faults, ``fesknee run --device p24``.

The emulated device runs in a process of its own (``P24EmulatorProcess``, under SCHED_FIFO when
allowed), as hardware would. Each fault ends with stimulation off: the tests time what the PC
controls -- the stop frame's write (``P24Device.written``) -- against the fault, and check that the
device received it afterwards (its time stamps are on the machine's monotonic clock); "within one
period" is asserted where the loop runs under SCHED_FIFO (CI runs as root). Acknowledgement
deadlines are seconds where a late answer is not the test (the pseudo-terminal, docs/lab.md).
"""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

logging.getLogger("science_mode_4").disabled = True
pytest.importorskip("science_mode_4")

from fesknee.control.registry import make_controller  # noqa: E402
from fesknee.lab.realtime import run_realtime  # noqa: E402
from fesknee.lab.recording import read_recording  # noqa: E402
from fesknee.lab.sched import fifo_available  # noqa: E402
from fesknee.lab.stimulators.p24 import P24Device  # noqa: E402
from fesknee.lab.stimulators.p24_emulator import Cmd, P24EmulatorProcess  # noqa: E402
from fesknee.model.params import load_subject  # noqa: E402
from fesknee.model.stimulation import OFF, Stim  # noqa: E402
from fesknee.safety.envelope import P24, Envelope  # noqa: E402
from fesknee.safety.supervisor import Supervisor  # noqa: E402
from fesknee.simulation.virtual import VirtualDevice  # noqa: E402

S = load_subject("healthy")
ENV = Envelope.from_subject(S, device=P24)
PERIOD = 0.01
REALTIME = fifo_available()
PRIORITY = 10 if REALTIME else None
ACK = 5.0
FAULT_ACK = 0.5  # where the missing answer is the test: detected within it
FESKNEE = os.path.join(os.path.dirname(sys.executable), "fesknee")


def commands(emu) -> list[tuple[Stim, Stim]]:
    """The device's accepted updates as (quadriceps on channel 1, hamstrings on channel 2)."""
    out = []
    for d in emu.deliveries:
        if d.kind == "update":
            out.append(tuple(Stim(*d.channels[ch]) if ch in d.channels else OFF for ch in (1, 2)))
    return out


def off_at(emu) -> float:
    """When the device stopped stimulating for good (the last delivery, which must be off)."""
    last = emu.deliveries[-1]
    assert not last.stimulating and not emu.stimulating, last
    return last.t


def run(dev, duration=1.0, controller=None, **kw):
    sup = Supervisor(controller or make_controller("pid", S), ENV)
    return run_realtime(
        sup,
        dev,
        lambda t: 0.8,
        duration=duration,
        sensor=VirtualDevice(S),
        handle_signals=False,
        priority=PRIORITY,
        **kw,
    )


@pytest.fixture
def emu():
    with P24EmulatorProcess() as e:
        yield e


def test_the_supervised_loop_delivers_every_period_once_inside_the_envelope(emu):
    dev = P24Device(emu.port, envelope=ENV, ack_timeout=ACK)
    dev.open()
    rep = run(dev, duration=1.0)
    cmds = commands(emu)
    assert rep.stop_reason == "completed", rep.stop_reason
    assert len(cmds) == rep.periods >= 50  # every period's command reached the device, none twice
    assert cmds == [c for t, c in dev.delivered if t is not None]  # what it delivers is what the driver sent
    assert any(c[0].on for c in cmds) and all(ENV.contains(c) for c in cmds)
    packets = emu.packets
    assert all(p.error == "" and not p.name.startswith("unknown") and p.answer not in ("", "lost") for p in packets)
    numbers = [p.number for p in packets]
    assert all(b == (a + 1) % 64 for a, b in zip(numbers, numbers[1:], strict=False))  # none lost, none repeated
    kinds = {p.name for p in packets}
    assert kinds == {"GET_STIM_STATUS", "GET_DEVICE_ID", "GET_EXTENDED_VERSION", "ML_INIT", "ML_UPDATE"} | {
        "ML_GET_CURRENT_DATA",
        "ML_STOP",
    }
    keepalives = [p.t for p in packets if p.command == Cmd.ML_GET_CURRENT_DATA]
    assert len(keepalives) >= 2 and max(np.diff(keepalives)) < 1.0  # well inside the device's 2 s
    off_at(emu)


def test_stop_file_stops_the_device_within_one_period(emu, tmp_path):
    dev = P24Device(emu.port, envelope=ENV, ack_timeout=ACK)
    dev.open()
    stop = tmp_path / "STOP"
    threading.Timer(0.5, stop.touch).start()
    rep = run(dev, duration=10.0, stop_file=stop)
    assert rep.stop_reason == "stop_file"
    written = [t for w, t in dev.written if w == "MidLevelStop"]
    assert written and rep.stop_requested_at <= written[-1] <= off_at(emu)
    if REALTIME:
        assert written[-1] - rep.stop_requested_at <= PERIOD


class Hanging:
    """PID until ``at`` s of run time, then a step that never returns (until interrupted)."""

    name = "hanging"

    def __init__(self, at):
        self.pid, self.at, self.hung_at = make_controller("pid", S), at, None

    def reset(self, obs):
        return self.pid.reset(obs)

    def step(self, state, obs):
        if obs.t >= self.at:
            self.hung_at = time.monotonic()
            while True:
                time.sleep(0.001)
        return self.pid.step(state, obs)


def test_a_hung_controller_is_stopped_by_the_deadman_on_the_device(emu):
    dev = P24Device(emu.port, envelope=ENV, ack_timeout=ACK)
    dev.open()
    ctrl = Hanging(0.4)
    rep = run(dev, duration=5.0, controller=ctrl, deadman=2 * PERIOD)
    assert rep.stop_reason == "deadman" and rep.deadman["tripped"]
    deadline = rep.epoch + rep.deadman["deadline_s"]
    written = [t for w, t in dev.written if w == "MidLevelStop"]
    assert len(written) == 1 and ctrl.hung_at < deadline <= written[0] <= off_at(emu)
    assert commands(emu)[-1][0].on  # it was stimulating when the step hung
    if REALTIME:
        assert written[0] - deadline <= PERIOD


def _pulled_mid_run(emu, dev, fault, *args, duration=5.0):
    """Run the loop in a thread; once it runs, ask the device for ``fault``; the report and the time."""
    at = {}

    def inject():
        end = time.monotonic() + 20.0
        while len(dev.delivered) < 20 and time.monotonic() < end:
            time.sleep(0.01)
        at["t"] = time.monotonic()
        emu.call(fault, *args)

    threading.Thread(target=inject, daemon=True).start()
    out = {}
    th = threading.Thread(target=lambda: out.setdefault("rep", run(dev, duration=duration)), daemon=True)
    th.start()
    th.join(30.0)
    assert not th.is_alive(), f"the loop never noticed {fault}"
    assert "t" in at, "the link failed before the fault"
    return out["rep"], at["t"]


@pytest.mark.parametrize("fault, args", [("lose_acks", (-1,)), ("delay_acks", (2.0,))])
def test_lost_or_late_acknowledgements_end_with_the_device_stopped(emu, fault, args):
    dev = P24Device(emu.port, envelope=ENV, ack_timeout=FAULT_ACK)
    dev.open()
    rep, at = _pulled_mid_run(emu, dev, fault, *args)
    assert rep.stop_reason.startswith("device_error") and "no acknowledgement" in rep.stop_reason
    assert rep.stop_requested_at - at <= FAULT_ACK + 2 * PERIOD  # the first update after the fault timed out
    written = [t for w, t in dev.written if w == "MidLevelStop"]
    assert written and rep.stop_requested_at <= written[-1]  # the stop was still written ...
    assert emu.wait_for(lambda e: e.deliveries[-1].kind == "stop", timeout=5.0)  # ... and the device heard it
    assert written[-1] <= off_at(emu)
    if REALTIME:
        assert written[-1] - rep.stop_requested_at <= PERIOD
    assert all(ENV.contains(c) for c in commands(emu))


def test_an_error_code_ends_the_run_with_the_device_stopped(emu):
    dev = P24Device(emu.port, envelope=ENV, ack_timeout=ACK)
    dev.open()
    rep, at = _pulled_mid_run(emu, dev, "fail_updates", 2)
    assert rep.stop_reason.startswith("device_error") and "PARAMETER_ERROR" in rep.stop_reason
    written = [t for w, t in dev.written if w == "MidLevelStop"]
    assert written and rep.stop_requested_at <= written[-1] <= off_at(emu)
    if REALTIME:
        assert written[-1] - rep.stop_requested_at <= PERIOD


def test_a_pulled_cable_is_detected_and_the_devices_watchdog_stops_it():
    with P24EmulatorProcess(watchdog_timeout=0.5) as emu:  # (the real device's 2 s, shortened for the test)
        dev = P24Device(emu.port, envelope=ENV, ack_timeout=FAULT_ACK, keepalive=0.1)
        dev.open()
        rep, at = _pulled_mid_run(emu, dev, "disconnect")
        assert rep.stop_reason.startswith("device_error") and "no acknowledgement" in rep.stop_reason
        assert 0 < rep.stop_requested_at - at <= FAULT_ACK + 2 * PERIOD
        assert any(e == "device:stop_failed" for _, e in rep.events)  # its stop could not arrive
        assert emu.wait_for(lambda e: e.deliveries[-1].kind == "watchdog_stop", timeout=5.0)
        keepalives = [p.t for p in emu.packets if p.command == Cmd.ML_GET_CURRENT_DATA]
        assert 0.5 <= off_at(emu) - keepalives[-1] <= 0.5 + 0.1  # the device's own rule, not the PC's


def test_fesknee_run_on_the_emulated_p24_sigterm_and_the_recording_equals_what_the_device_received(emu, tmp_path):
    out = tmp_path / "run"
    p = subprocess.Popen(
        [FESKNEE, "run", "--controller", "pid", "--device", "p24", "--port", emu.port, "--duration-s", "60"]
        + ["--ack-timeout-ms", str(1e3 * ACK), "--out", str(out)],
        stderr=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert p.stderr.readline().startswith("running"), p.stderr.read()
        assert emu.wait_for(lambda e: e.stimulating, timeout=10.0)
        time.sleep(0.5)
        sent = time.monotonic()
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=30)
    finally:
        p.kill()
    assert p.returncode == 143, err
    stops = [d for d in emu.deliveries if d.kind == "stop" and d.t >= sent]
    updates = [d for d in emu.deliveries if d.kind == "update" and sent < d.t < stops[0].t]
    assert stops and len(updates) <= 1  # the stop is the loop's next command after the signal
    off_at(emu)
    summary = json.loads((out / "run.json").read_text())
    assert summary["stop_reason"] == "signal:SIGTERM" and summary["commands_inside_envelope"]
    assert summary["stimulator"]["device_id"] == "P24EMULATE" and summary["stimulator"]["period_ms"] == 25.0
    df = read_recording(out)
    got = np.array([(c[0].current, c[0].pulse_width, c[1].current, c[1].pulse_width) for c in commands(emu)])
    rec = df[["q_current_mA", "q_pulse_width_us", "h_current_mA", "h_pulse_width_us"]].to_numpy()
    assert len(rec) == len(got) and np.array_equal(rec, got)  # every period, exactly what the device received
    on = df.q_current_mA.to_numpy() > 0
    assert on.any() and np.all(df.q_frequency_Hz.to_numpy()[on] == 40.0)
    assert all(ENV.contains(c) for c in commands(emu))


def test_emulate_p24_prints_what_to_do_next():
    p = subprocess.Popen([FESKNEE, "emulate", "p24"], stdout=subprocess.PIPE, text=True)
    try:
        first, second, third = (p.stdout.readline() for _ in range(3))
    finally:
        p.send_signal(signal.SIGTERM)  # (not SIGINT: a background process may inherit it ignored)
        rest, _ = p.communicate(timeout=60)
    port = first.split(" on ")[1].split(" ")[0]
    assert port.startswith("/dev/pts/") and "fesknee run --device p24 --port " + port in third
    assert p.returncode == 0 and rest.startswith("stopped: 0 updates received, 0 packets")


@pytest.mark.slow
@pytest.mark.parametrize(
    "extra, code, reason",
    [
        (["--fault", "controller-hang@0.5"], 6, "deadman"),
        (["--stop-file", "{tmp}/STOP"], 7, "stop_file"),
        ([], 0, "completed"),
    ],
)
def test_fesknee_run_on_the_emulated_p24_each_way_to_end(tmp_path, extra, code, reason):
    extra = [a.format(tmp=tmp_path) for a in extra]
    with P24EmulatorProcess() as emu:
        p = subprocess.Popen(
            [FESKNEE, "run", "--controller", "pid", "--device", "p24", "--port", emu.port, "--duration-s", "3"]
            + ["--ack-timeout-ms", str(1e3 * ACK), "--out", str(tmp_path / "run"), *extra],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            if "--stop-file" in extra:  # once it stimulates (a stop file there before the run is refused)
                assert emu.wait_for(lambda e: e.stimulating, timeout=30.0)
                (tmp_path / "STOP").touch()
            _, err = p.communicate(timeout=120)
        finally:
            p.kill()
        off_at(emu)
        cmds = commands(emu)
    assert p.returncode == code, err
    summary = json.loads((tmp_path / "run" / "run.json").read_text())
    assert summary["stop_reason"] == reason and summary["commands_inside_envelope"]
    df = read_recording(tmp_path / "run")
    assert len(df) == len(cmds) == summary["periods"]
    assert np.array_equal(df.q_current_mA.to_numpy(), [c[0].current for c in cmds])
