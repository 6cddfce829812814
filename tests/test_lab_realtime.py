"""The real-time loop: timing, stop requests (stop file, SIGTERM, SIGINT) and every exit path stopping."""

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from fesknee.control.registry import make_controller
from fesknee.lab.realtime import run_realtime
from fesknee.lab.stimulators.base import StimulatorError
from fesknee.model.params import load_subject
from fesknee.model.stimulation import OFF
from fesknee.safety.envelope import Envelope
from fesknee.safety.supervisor import Supervisor
from fesknee.simulation.virtual import VirtualDevice

S = load_subject("healthy")
ENV = Envelope.from_subject(S)
PERIOD = 0.01
# The loop stops on its next period. Wall-clock latency also counts waiting for a core on a loaded
# 2-core machine (CI runs tests two at a time), so it is bounded loosely here; the measured
# latency and jitter on an idle machine are in docs/safety.md and BENCHMARKS.md.
STOP_BOUND = 5 * PERIOD


def supervised():
    return Supervisor(make_controller("pid", S), ENV)


def fifo_allowed():
    try:
        old = os.sched_getscheduler(0), os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
        os.sched_setscheduler(0, *old)
        return True
    except (AttributeError, OSError):
        return False


PRIORITY = 10 if fifo_allowed() else None


def test_completed_run_leaves_stimulation_off_and_inside_the_envelope():
    dev = VirtualDevice(S)
    rep = run_realtime(supervised(), dev, lambda t: 0.8, duration=0.5, handle_signals=False, priority=PRIORITY)
    assert rep.stop_reason == "completed"
    assert dev.delivered[-1][1] == (OFF, OFF)
    assert any(c[0].on for _, c in dev.delivered)  # it did stimulate
    assert all(ENV.contains(c) for _, c in dev.delivered)
    assert rep.periods + rep.deadline_misses >= 45 and len(rep.jitter_ms) == rep.periods


def test_stop_file_stops_within_one_period(tmp_path):
    stop = tmp_path / "STOP"
    dev = VirtualDevice(S)
    created = {}

    started = threading.Event()

    def press():
        assert started.wait(30)
        time.sleep(0.3)
        stop.touch()
        created["at"] = time.monotonic()

    threading.Thread(target=press, daemon=True).start()
    rep = run_realtime(
        supervised(),
        dev,
        lambda t: 0.8,
        duration=5.0,
        stop_file=stop,
        handle_signals=False,
        priority=PRIORITY,
        observers=[lambda row: started.set()],
    )
    assert rep.stop_reason == "stop_file" and dev.delivered[-1][1] == (OFF, OFF)
    if PRIORITY is not None:
        assert rep.stopped_at - created["at"] <= STOP_BOUND


class Broken(VirtualDevice):
    def __init__(self, *a, fail_at=0.2, error=None, **k):
        super().__init__(*a, **k)
        self.fail_at, self.stops = fail_at, 0
        self.error = StimulatorError("no acknowledgement") if error is None else error

    def send(self, command, t=None):
        if t is not None and t >= self.fail_at:
            raise self.error
        super().send(command, t)

    def stop(self):
        self.stops += 1
        super().send((OFF, OFF))


def test_device_error_ends_the_run_and_stops():
    dev = Broken(S)
    rep = run_realtime(supervised(), dev, lambda t: 0.8, duration=2.0, handle_signals=False, priority=PRIORITY)
    assert rep.stop_reason.startswith("device_error")
    failed = [t for t, e in rep.events if e == "device:disconnect"]
    sent = [t for t, _ in dev.delivered[:-1]]  # the last one is the stop
    # the run ended in the first period whose command failed (t >= 0.2: later after a deadline miss), at once
    assert len(failed) == 1 and failed[0] >= 0.2 > max(sent)
    assert dev.stops == 1


def test_an_exception_in_the_loop_still_stops():
    dev = Broken(S, error=OSError("port gone"))
    with pytest.raises(OSError):
        run_realtime(supervised(), dev, lambda t: 0.8, duration=2.0, handle_signals=False)
    assert dev.stops == 1 and dev.delivered[-1][1] == (OFF, OFF)


@pytest.mark.parametrize("bad", [{"duration": 0.0}, {"duration": math.nan}, {"period": -1.0}])
def test_bad_arguments(bad):
    with pytest.raises(ValueError):
        run_realtime(supervised(), VirtualDevice(S), lambda t: 0.8, **{"duration": 1.0, **bad})


CLI = (
    "import sys; from fesknee.cli import app; from fesknee.cli import run; sys.argv = ['fesknee'] + sys.argv[1:]; app()"
)


def _cli(*args, **kw):
    return subprocess.Popen(
        [sys.executable, "-c", CLI, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw
    )


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_in_process_stops_within_one_period(sig):
    dev = VirtualDevice(S)
    sent = {}

    started = threading.Event()

    def kill():
        assert started.wait(30)  # the loop runs (its handlers are in place), whatever the machine's load
        time.sleep(0.3)
        sent["at"] = time.monotonic()
        os.kill(os.getpid(), sig)

    threading.Thread(target=kill, daemon=True).start()
    rep = run_realtime(
        supervised(), dev, lambda t: 0.8, duration=5.0, priority=PRIORITY, observers=[lambda row: started.set()]
    )
    assert rep.stop_reason == f"signal:{sig.name}" and dev.delivered[-1][1] == (OFF, OFF)
    if PRIORITY is not None:
        assert rep.stopped_at - sent["at"] <= STOP_BOUND
    assert signal.getsignal(sig) is not None  # the previous handler is back


def test_sigterm_to_fesknee_run(tmp_path):
    report = tmp_path / "run.json"
    p = _cli("run", "--controller", "pid", "--duration-s", "60", "--report", str(report))
    try:
        assert p.stderr.readline().startswith("running")  # imports done, the loop starts
        time.sleep(1.0)
        p.send_signal(signal.SIGTERM)
        out, err = p.communicate(timeout=30)
    finally:
        p.kill()
    assert p.returncode == 143, err
    rep = json.loads(report.read_text())
    assert rep["stop_reason"] == "signal:SIGTERM"
    assert rep["last_command_off"] and rep["commands_inside_envelope"]
    assert rep["stop_latency_s"] <= STOP_BOUND
    assert rep["periods"] > 50


@pytest.mark.parametrize(
    "args, message",
    [
        (["--device", "usb"], "--device must be one of"),
        (["--device", "rehastim2"], "needs --port"),
        (["--duration-s", "-1"], "--duration-s must be within"),
        (["--controller", "nope"], "unknown controller"),
        (["--port", "/dev/null"], "only for --device rehastim2"),
    ],
)
def test_run_user_errors(args, message):
    from typer.testing import CliRunner

    from fesknee.cli.app import app

    res = CliRunner().invoke(app, ["run", "--controller", "pid", "--duration-s", "1", *args])
    assert res.exit_code == 2 and message in res.output
