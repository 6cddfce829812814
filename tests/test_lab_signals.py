"""Every way a process ends sends the stop: every terminating signal ends a run as SIGTERM does.

On the loop (in this process, the virtual knee) for every catchable terminating signal, and through
``fesknee run`` on the emulated RehaStim2 and the emulated P24: the stop frame received by the device
after the signal, the recording converted and equal to what the device received, ``run.json`` written,
exit 128 + the signal's number. The whole matrix is ``-m slow``; a representative subset by default.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from fesknee.control.registry import make_controller
from fesknee.lab.realtime import run_realtime
from fesknee.lab.recording import read_recording
from fesknee.lab.signals import signal_exit_code, signal_name, terminating_signals
from fesknee.model.params import load_subject
from fesknee.model.stimulation import OFF, Stim
from fesknee.safety.envelope import Envelope
from fesknee.safety.supervisor import Supervisor
from fesknee.simulation.virtual import VirtualDevice

S = load_subject("healthy")
FESKNEE = os.path.join(os.path.dirname(sys.executable), "fesknee")
ACK = 5.0  # not a disconnect test: room for the pty on a loaded machine
DEFAULT = {signal.SIGHUP, signal.SIGQUIT, signal.SIGUSR2, signal.SIGRTMIN + 3}  # the default profile's subset


def _matrix(signals, default):
    return [s if s in default else pytest.param(s, marks=pytest.mark.slow) for s in signals]


def test_the_terminating_signals_are_every_catchable_one_that_ends_a_process():
    names = {signal_name(s) for s in terminating_signals()}
    assert {"SIGHUP", "SIGQUIT", "SIGTERM", "SIGINT", "SIGUSR1", "SIGUSR2", "SIGALRM", "SIGXCPU"} <= names
    assert {"SIGRTMIN", "SIGRTMAX"} <= {signal_name(s) for s in (signal.SIGRTMIN, signal.SIGRTMAX)}
    assert signal.SIGRTMIN + 5 in terminating_signals()
    # never the uncatchable ones, the hardware faults, or one that does not end a process
    for s in (signal.SIGKILL, signal.SIGSTOP, signal.SIGSEGV, signal.SIGBUS, signal.SIGCHLD, signal.SIGWINCH):
        assert s not in terminating_signals()
    assert signal_exit_code("SIGHUP") == 129 and signal_exit_code("SIGTERM") == 143
    assert signal_exit_code(signal_name(signal.SIGRTMIN + 3)) == 128 + signal.SIGRTMIN + 3


@pytest.mark.parametrize("sig", _matrix(terminating_signals(), DEFAULT | {signal.SIGUSR1}))
def test_every_terminating_signal_stops_the_loop_as_sigterm_does(sig):
    dev = VirtualDevice(S)
    started = threading.Event()

    def kill():
        assert started.wait(30)
        time.sleep(0.1)
        os.kill(os.getpid(), sig)

    threading.Thread(target=kill, daemon=True).start()
    before = signal.getsignal(sig)
    sup = Supervisor(make_controller("pid", S), Envelope.from_subject(S))
    rep = run_realtime(sup, dev, lambda t: 0.8, duration=20.0, deadman=0.5, observers=[lambda row: started.set()])
    assert rep.stop_reason == f"signal:{signal_name(sig)}", rep.stop_reason  # SIGUSR1 too: not the dead-man's
    assert not rep.deadman.get("tripped") and rep.periods < 1000
    assert dev.delivered[-1][1] == (OFF, OFF)  # the last command the device got: off
    assert signal.getsignal(sig) == before  # the previous handler is back


# --------------------------------------------------------------------------- through fesknee run


def _rehastim2():
    from fesknee.lab.stimulators.rehastim2_emulator import EmulatorProcess

    return EmulatorProcess()


def _p24():
    pytest.importorskip("science_mode_4")
    from fesknee.lab.stimulators.p24_emulator import P24EmulatorProcess

    return P24EmulatorProcess()


def _received(device, emu):
    """(each update's (q mA, q us, h mA, h us) as the device accepted it, the stop's arrival times)."""
    if device == "p24":
        rows, stops = [], []
        for d in emu.deliveries:
            if d.kind == "update":
                pair = [Stim(*d.channels[ch]) if ch in d.channels else OFF for ch in (1, 2)]
                rows.append((pair[0].current, pair[0].pulse_width, pair[1].current, pair[1].pulse_width))
            elif d.kind == "stop":
                stops.append(d.t)
        return rows, stops
    rows, stops = [], []
    for c in emu.commands:
        if c.kind == "start":
            q, h = (c.channels.get(ch, (0, 0, 0)) for ch in (1, 2))
            rows.append((q[0], q[1] if q[0] > 0 else 0, h[0], h[1] if h[0] > 0 else 0))
        elif c.kind == "stop":
            stops.append(c.t)
    return rows, stops


CASES = [("rehastim2", s) for s in terminating_signals()] + [("p24", s) for s in terminating_signals()]
DEFAULT_CASES = {("rehastim2", signal.SIGHUP), ("rehastim2", signal.SIGQUIT), ("p24", signal.SIGHUP)}


@pytest.mark.parametrize(
    "device, sig",
    [c if c in DEFAULT_CASES else pytest.param(*c, marks=pytest.mark.slow) for c in CASES],
    ids=[f"{d}-{signal_name(s)}" for d, s in CASES],
)
def test_fesknee_run_on_the_emulated_device_every_signal_a_stop_frame_and_the_recording_complete(device, sig, tmp_path):
    out = tmp_path / "run"
    with _rehastim2() if device == "rehastim2" else _p24() as emu:
        p = subprocess.Popen(
            [FESKNEE, "run", "--controller", "pid", "--device", device, "--port", emu.port, "--duration-s", "60"]
            + ["--ack-timeout-ms", str(1e3 * ACK), "--out", str(out)],
            stderr=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        try:
            assert p.stderr.readline().startswith("running"), p.stderr.read()
            assert emu.wait_for(lambda e: e.stimulating, timeout=20.0)
            time.sleep(0.3)
            sent = time.monotonic()
            p.send_signal(sig)
            _, err = p.communicate(timeout=60)
        finally:
            p.kill()
        assert emu.wait_for(lambda e: not e.stimulating, timeout=5.0)
        rows, stops = _received(device, emu)
    name = signal_name(sig)
    assert p.returncode == signal_exit_code(name) == 128 + sig, (p.returncode, err)
    assert [t for t in stops if t >= sent], stops  # a stop frame received after the signal
    summary = json.loads((out / "run.json").read_text())
    assert summary["stop_reason"] == f"signal:{name}" and summary["exit_code"] == 128 + sig
    assert (out / "recording.parquet").exists() and not (out / "recording.arrows").exists()  # converted
    df = read_recording(out)
    rec = df[["q_current_mA", "q_pulse_width_us", "h_current_mA", "h_pulse_width_us"]].to_numpy(dtype=float, copy=True)
    if device == "rehastim2":  # it takes whole mA and us, rounded down (never up)
        rec = np.floor(rec)
    rec[:, 1] = np.where(rec[:, 0] > 0, rec[:, 1], 0)
    rec[:, 3] = np.where(rec[:, 2] > 0, rec[:, 3], 0)
    got = np.array(rows, dtype=float)
    got[:, 1] = np.where(got[:, 0] > 0, got[:, 1], 0)
    got[:, 3] = np.where(got[:, 2] > 0, got[:, 3], 0)
    assert len(df) == summary["periods"] == summary["recorded_periods"]
    assert len(rec) == len(got) and np.array_equal(rec, got)  # every period the device received, recorded
    assert rec[:, 0].max() > 0  # it did stimulate


# --------------------------------------------------------------------------- a plugin that never comes back

PLUGIN = """
import sys, time
from fesknee.control import register_controller
from fesknee.control.registry import make_controller

class Stuck:
    def __init__(self, inner, where):
        self.inner, self.where, self.k = inner, where, 0
    def __getattr__(self, name):
        return getattr(self.inner, name)
    def _hang(self):
        while True:  # a plugin that catches everything, the dead-man's interrupt and the signals
            try:
                time.sleep(60)
            except BaseException:
                pass
    def reset(self, obs):
        if self.where == "reset":
            self._hang()
        return self.inner.reset(obs)
    def step(self, state, obs):
        self.k += 1
        if self.where == "step" and self.k > 60:
            self._hang()
        return self.inner.step(state, obs)

def design(subject, **kw):
    return Stuck(make_controller("pid", subject), WHERE)

register_controller("stuck", design)
from fesknee.cli.app import app
sys.argv = ["fesknee"] + sys.argv[1:]
app()
"""


@pytest.mark.parametrize("where", ["reset", "step"])
def test_a_plugin_that_never_comes_back_cannot_keep_the_process_or_the_stimulation(where, tmp_path):
    from fesknee.lab.signals import BACKSTOP_S

    code = PLUGIN.replace("WHERE", repr(where))
    p = subprocess.Popen(
        [
            sys.executable,
            "-c",
            code,
            "run",
            "--controller",
            "stuck",
            "--duration-s",
            "60",
            "--out",
            str(tmp_path / "r"),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert p.stderr.readline().startswith("running")
        time.sleep(2.0)
        sent = time.monotonic()
        if where == "reset":  # the warm-up blocks: before, SIGTERM was noted and never acted on
            p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=60)
        ended = time.monotonic()
    finally:
        p.kill()
    assert "did not come back" in err, err
    if where == "reset":
        assert p.returncode == 143 and ended - sent <= BACKSTOP_S + 5.0, (p.returncode, ended - sent)
    else:  # the step hangs after 60 periods: the dead-man stopped the device, the backstop ends the process
        assert p.returncode == 6, (p.returncode, err)
        df = read_recording(tmp_path / "r")
        assert 55 <= len(df) <= 61  # every period up to the hang, readable (as after a SIGKILL)
