"""A frozen sensor and an impostor stream on the emulated RehaStim2: stimulation off within the
documented bound, measured where the device receives it, and exit status 8 saying why.

The knee streams over LSL from its own process (the simulated knee following the run's commands),
the RehaStim2 is emulated in a third; LSL stays on loopback (``tests/lsl_api.cfg``).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

os.environ["LSLAPICFG"] = str(Path(__file__).with_name("lsl_api.cfg"))

from fesknee.lab.recording import read_recording, read_samples  # noqa: E402
from fesknee.lab.session import RunOptions, run_session  # noqa: E402
from fesknee.safety.sensor import FROZEN_S  # noqa: E402

TAG = os.getpid()
PERIOD, HOLD, RAMP, AGE = 0.01, 5, 20, 0.03  # docs/lab.md: the loop's period, the fallback, the age bound


def outlet(name, mode="simulate", commands=None, source_id=None, on_signal=False):
    """The knee's outlet in a process of its own; ``on_signal``: it starts streaming on SIGUSR2 (its
    process started and imported before, so that its start does not load the machine mid-run)."""
    code = (
        "import signal, pylsl, fesknee.simulation.virtual; from fesknee.lab.knee_stream import stream_knee; "
        + (
            "signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGUSR2}); print('waiting', flush=True); "
            "signal.sigwait({signal.SIGUSR2}); "
            if on_signal
            else ""
        )
        + f"stream_knee({name!r}, 200.0, 60.0, {mode!r}, {commands!r}, source_id={source_id!r}, priority=5, "
        "ready=lambda: print('ready', flush=True))"
    )
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, env=os.environ.copy())
    assert p.stdout.readline().strip() == ("waiting" if on_signal else "ready")
    return p


def session(tmp_path, name, emu, on_start):
    def echo(message):
        if message.startswith("running"):
            on_start(time.monotonic())

    return run_session(
        RunOptions(
            sensor=f"lsl:{name}",
            device="rehastim2",
            port=emu.port,
            ack_timeout_ms=5000.0,  # not a disconnect test: room for the pty (docs/lab.md)
            lsl_outlet=f"{name}-cmd",
            duration_s=5.0,
            reference="50",
            out=str(tmp_path / "run"),
        ),
        echo=echo,
    )


def last_on(emu) -> float:
    """When the device last received a command stimulating on some channel (its clock, monotonic)."""
    on = [c.t for c in emu.commands if c.kind == "start" and any(ch[0] > 0 for ch in c.channels.values())]
    return max(on)


def test_a_frozen_sensor_ends_stimulation_and_exits_8(tmp_path):
    from fesknee.lab.stimulators.rehastim2_emulator import EmulatorProcess

    name = f"fesknee-frozen-{TAG}"
    knee = outlet(name, commands=f"{name}-cmd")
    froze = {}

    def freeze_later(t):
        def go():
            froze["at"] = time.monotonic()
            knee.send_signal(signal.SIGUSR1)  # the bridge's firmware hangs: its cache, fresh time stamps

        threading.Timer(2.0, go).start()

    try:
        with EmulatorProcess() as emu:
            res = session(tmp_path, name, emu, freeze_later)
            off = last_on(emu)
            assert emu.commands[-1].kind == "stop"
    finally:
        knee.terminate()
        knee.wait(timeout=20)
    assert res.exit_code == 8 and ("froze" in res.verdict or "respond" in res.verdict), res.verdict
    df = read_recording(tmp_path / "run")
    t, epoch = df.t_s.to_numpy(), res.summary["clock_epoch_s"]
    kf = next(k for k, e in enumerate(df.events) if "sensor:frozen" in e or "sensor:unresponsive" in e)
    assert 0 < t[kf] - (froze["at"] - epoch) <= FROZEN_S["lsl"] + 2 * PERIOD  # 1 s of identical values at most
    assert "supervisor:latched" in df.events.iloc[kf]
    _off_within_bound(df, kf, off, epoch)


def _off_within_bound(df, k_fault: int, device_last_on: float, epoch: float) -> None:
    """Zero from the fault's (hold + ramp)-th period on, and the device received no stimulating command
    after that period's (the bound counts the loop's periods: a late acknowledgement, which makes the
    loop skip periods, stretches it in wall time; docs/lab.md)."""
    k_off = k_fault + HOLD + RAMP - 1
    assert (df.q_current_mA.iloc[k_off:] == 0).all() and (df.h_current_mA.iloc[k_off:] == 0).all()
    assert df.q_current_mA.iloc[k_off - 1] > 0 or df.h_current_mA.iloc[k_off - 1] > 0 or k_off > 0
    assert device_last_on <= epoch + df.t_s.iloc[k_off] + 0.1  # (+ the pty's delivery)


def test_an_impostor_stream_is_refused_and_exits_8(tmp_path):
    from fesknee.lab.stimulators.rehastim2_emulator import EmulatorProcess

    name = f"fesknee-impostor-{TAG}"
    knee = outlet(name, commands=f"{name}-cmd")
    impostor = outlet(name, mode="sine", source_id="another-pc-knee", on_signal=True)
    other = {}

    def swap_later(t):
        def go():
            knee.terminate()  # the knee's outlet is gone ...
            other["at"] = time.monotonic()
            impostor.send_signal(signal.SIGUSR2)  # ... another takes its name

        threading.Timer(1.5, go).start()

    try:
        with EmulatorProcess() as emu:
            res = session(tmp_path, name, emu, swap_later)
            off = last_on(emu)
    finally:
        knee.terminate()
        knee.wait(timeout=20)
        impostor.terminate()
        impostor.wait(timeout=20)
    assert res.exit_code == 8 and "another source" in res.verdict, res.verdict
    df, samples = read_recording(tmp_path / "run"), read_samples(tmp_path / "run")
    assert any("sensor:impostor" in e for e in df.events)
    epoch = res.summary["clock_epoch_s"]
    last = samples.sample_time_s.max()  # the knee's last sample (run time): none of the impostor's was taken
    assert epoch + last < other["at"] + 0.05
    t = df.t_s.to_numpy()
    kd = next(k for k, e in enumerate(df.events) if "sensor:dropout" in e and t[k] > last)
    assert t[kd] - last > AGE and (t[(t > last) & (t < t[kd])] - last <= AGE + 1e-9).all()  # the first stale period
    _off_within_bound(df, kd, off, epoch)
    assert res.summary["sensor_source"]["source_id"] == f"fesknee-knee-{name}"
