"""Benchmark of the two stimulators on their emulated ports: the P24 beside the RehaStim2, and the P24's faults.

Run::

    python benchmarks/bench_stimulators.py [--seconds 20] [--runs 3] [--faults 3] [--no-write]

1. ``fesknee run --device rehastim2`` and ``--device p24`` (a process of its own, SCHED_FIFO priority
   10 when the machine allows it; the knee simulated in the loop's process; each device emulated in
   a process of its own), alternating, ``--runs`` runs of ``--seconds`` each: periods, deadline
   misses, jitter, and the command-to-ack time of every period from the recording (``ack_ms``: the
   driver's send, from the command to its acknowledgement); for the P24 also its split into the
   library's encoding and the wait from the write to the acknowledgement (``run.json``).
2. Each fault on the emulated P24 (the loop in this process, as the tests run it, so that the PC's
   write of the stop frame is timed): a normal run, the stop file, SIGTERM, a controller hang (the
   dead-man), lost acknowledgements, late acknowledgements, an error code, a pulled cable. For each:
   the reference (the stop request, or the dead-man's deadline), when the stop frame was written,
   when the device had stimulation off (its own process, the same monotonic clock).

Writes ``BENCHMARKS.md`` and ``docs/lab.md`` between ``<!-- stimulators:start -->`` and
``<!-- stimulators:end -->``. Timings on a shared machine are rough: the load average is given.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import signal
import subprocess
import sys
import tempfile
import threading
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import sections
from bench_lab import load, pct

ROOT = Path(__file__).resolve().parent.parent
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
logging.getLogger("science_mode_4").disabled = True

from fesknee.control.registry import make_controller  # noqa: E402
from fesknee.lab.realtime import run_realtime  # noqa: E402
from fesknee.lab.recording import read_recording  # noqa: E402
from fesknee.lab.sched import fifo_available  # noqa: E402
from fesknee.lab.stimulators.p24 import P24Device  # noqa: E402
from fesknee.lab.stimulators.p24_emulator import Cmd, P24EmulatorProcess  # noqa: E402
from fesknee.lab.stimulators.rehastim2_emulator import EmulatorProcess  # noqa: E402
from fesknee.model.params import load_subject  # noqa: E402
from fesknee.safety.envelope import P24, Envelope  # noqa: E402
from fesknee.safety.supervisor import Supervisor  # noqa: E402
from fesknee.simulation.virtual import VirtualDevice  # noqa: E402

FESKNEE = [sys.executable, "-c", "from fesknee.cli import main; main()"]
PERIOD = 0.01
ACK_MS = 5000.0  # no run may end on the pseudo-terminal's delivery on a loaded machine (docs/lab.md)
FAULT_ACK = 0.05  # the default --ack-timeout-ms where a missing answer is the fault
S = load_subject("healthy")
ENV = Envelope.from_subject(S, device=P24)
PRIORITY = 10 if fifo_available() else None


# -- 1. the two devices, same machine, same run ------------------------------------------------------


def device_run(device: str, seconds: float, tmp: Path, i: int) -> dict:
    out = tmp / f"{device}-{i}"
    emu = P24EmulatorProcess() if device == "p24" else EmulatorProcess()
    with emu:
        args = ["run", "--controller", "pid", "--device", device, "--port", emu.port, "--reference", "60"]
        args += ["--duration-s", str(seconds), "--ack-timeout-ms", str(ACK_MS), "--out", str(out)]
        p = subprocess.run([*FESKNEE, *args], capture_output=True, text=True, timeout=seconds + 300)
    s = json.loads((out / "run.json").read_text())
    df = read_recording(out)
    ack = df.ack_ms.to_numpy()
    r = {
        "device": device,
        "exit": p.returncode,
        "periods": s["periods"],
        "misses": s["deadline_misses"],
        "jit99": s["jitter_ms"]["p99"],
        "ack50": pct(ack, 50),
        "ack99": pct(ack, 99),
        "ackmax": float(np.nanmax(ack)),
        "lat50": s["latency_ms"]["p50"],
        "lat99": s["latency_ms"]["p99"],
        "load": load(),
    }
    st = s.get("stimulator", {})
    if device == "p24":
        r["enc50"], r["wait50"], r["wait99"] = (
            st["encode_ms"]["p50"],
            st["write_to_ack_ms"]["p50"],
            st["write_to_ack_ms"]["p99"],
        )
    return r


# -- 2. the faults on the P24 ---------------------------------------------------------------------------


class Hanging:
    """PID until ``at`` s, then a step that never returns (until the dead-man interrupts it)."""

    name = "hanging"

    def __init__(self, at):
        self.pid, self.at = make_controller("pid", S), at

    def reset(self, obs):
        return self.pid.reset(obs)

    def step(self, state, obs):
        if obs.t >= self.at:
            while True:
                time.sleep(0.001)
        return self.pid.step(state, obs)


def fault_run(fault: str, tmp: Path, i: int) -> dict:
    """One run of ``fault`` on a fresh emulated P24 (see the module docstring)."""
    emu = P24EmulatorProcess()
    with emu:
        ack = FAULT_ACK if fault in ("lost acknowledgements", "late acknowledgements", "pulled cable") else ACK_MS / 1e3
        dev = P24Device(emu.port, envelope=ENV, ack_timeout=ack)
        dev.open()
        ctrl = Hanging(1.0) if fault == "controller hang" else make_controller("pid", S)
        stop_file = tmp / f"STOP-{fault.replace(' ', '-')}-{i}"
        at: dict = {}

        def inject():
            time.sleep(1.0)
            at["t"] = time.monotonic()
            if fault == "stop file":
                stop_file.touch()
            elif fault == "SIGTERM":
                os.kill(os.getpid(), signal.SIGTERM)
            elif fault == "lost acknowledgements":
                emu.call("lose_acks", -1)
            elif fault == "late acknowledgements":
                emu.call("delay_acks", 0.5)
            elif fault == "error code":
                emu.call("fail_updates", 2, 1)
            elif fault == "pulled cable":
                emu.call("disconnect")

        if fault not in ("normal run", "controller hang"):
            threading.Thread(target=inject, daemon=True).start()
        rep = run_realtime(
            Supervisor(ctrl, ENV),
            dev,
            lambda t: 1.05,
            duration=2.0 if fault == "normal run" else 5.0,
            sensor=VirtualDevice(S),
            stop_file=stop_file,
            priority=PRIORITY,
            deadman=2 * PERIOD,
        )
        end = time.monotonic() + 5.0
        while time.monotonic() < end and (not emu.deliveries or emu.deliveries[-1].stimulating):
            time.sleep(0.01)
        deliveries, packets = emu.deliveries, emu.packets
    last = deliveries[-1]
    if fault == "normal run":  # the last period's command
        ref = [t for w, t in dev.written if w != "MidLevelStop"][-1]
    elif fault == "controller hang":
        ref = rep.epoch + rep.deadman["deadline_s"]
    else:
        ref = rep.stop_requested_at
    stops = [t for w, t in dev.written if w == "MidLevelStop" and t >= ref - 1e-9]
    r = {
        "fault": fault,
        "reason": rep.stop_reason.split(":")[0],
        "detect_ms": 1e3 * (ref - at["t"]) if "t" in at else float("nan"),
        "written_ms": 1e3 * (stops[0] - ref) if stops else float("nan"),
        "off_ms": 1e3 * (last.t - ref),
        "off_kind": last.kind,
        "stimulating": bool(last.stimulating),
        "updates_after": sum(1 for d in deliveries if d.kind == "update" and d.t > ref),
        "inside": all(ENV.contains(c) for _, c in dev.delivered),
    }
    if fault == "pulled cable":
        keep = [p.t for p in packets if p.command == Cmd.ML_GET_CURRENT_DATA]
        r["keepalive_to_off_s"] = last.t - keep[-1]
    return r


FAULTS = (
    "normal run",
    "stop file",
    "SIGTERM",
    "controller hang",
    "lost acknowledgements",
    "late acknowledgements",
    "error code",
    "pulled cable",
)


def section(runs: list[dict], faults: dict[str, list[dict]], seconds: float) -> str:
    f = "{:.3f}".format
    sched = "SCHED_FIFO priority 10" if fifo_available() else "normal scheduling: SCHED_FIFO not allowed here"
    lines = [
        "## Stimulators on their emulated ports: the RehaStim P24 beside the RehaStim2, the P24's faults",
        "",
        f"Command: `python benchmarks/bench_stimulators.py`. Each device emulated in a process of its own "
        f"(SCHED_FIFO 20 when allowed), linked by a pseudo-terminal; the loop {sched}, `pid` on the healthy "
        "subject, reference 60 deg, period 10 ms, the knee simulated in the loop's process.",
        "",
        f"### `fesknee run --device rehastim2` and `--device p24`, alternating ({seconds:g} s runs)",
        "",
        "Command-to-ack = the driver's send per period from the recording (`ack_ms`: from the command to "
        "its acknowledgement, through the driver's library, the pseudo-terminal and the emulated device); "
        "for the P24 also science_mode_4's encoding of the update and the wait from the write to the "
        f"acknowledgement (`run.json`: `stimulator`). `--ack-timeout-ms {ACK_MS:g}`: no run ends on a late "
        "delivery of the pseudo-terminal.",
        "",
        "| run | device | periods | deadline misses | jitter p99 [ms] | command-to-ack p50 [ms] | p99 [ms] | "
        "max [ms] | P24: encoding p50 / write-to-ack p50 / p99 [ms] | sensor-to-command p50 / p99 [ms] | exit "
        "| load avg |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for i, r in enumerate(runs):
        split = f"{f(r['enc50'])} / {f(r['wait50'])} / {f(r['wait99'])}" if r["device"] == "p24" else "-"
        lines.append(
            f"| {i // 2 + 1} | {r['device']} | {r['periods']} | {r['misses']} | {f(r['jit99'])} | "
            f"{f(r['ack50'])} | **{f(r['ack99'])}** | {r['ackmax']:.2f} | {split} | {f(r['lat50'])} / "
            f"{f(r['lat99'])} | {r['exit']} | {r['load']} |"
        )
    for dev in ("rehastim2", "p24"):
        rs = [r for r in runs if r["device"] == dev]
        lines.append(
            f"| all | **{dev}** | {sum(r['periods'] for r in rs)} | {sum(r['misses'] for r in rs)} | - | "
            f"median of runs {f(float(np.median([r['ack50'] for r in rs])))} | "
            f"{f(float(np.median([r['ack99'] for r in rs])))} | {max(r['ackmax'] for r in rs):.2f} | | | | |"
        )
    n = len(next(iter(faults.values())))
    lines += [
        "",
        f"### Each fault on the emulated P24 ({n} runs each): stimulation off",
        "",
        "Reference: the stop request (the loop noticed the stop file, the signal, the missing or refused "
        "acknowledgement), the dead-man's deadline (last beat + 20 ms), or a completed run's last command. "
        "'Stop written': the PC's write of MidLevelStop after the reference; 'device off': "
        "the device's last delivery (a stop, in its own process: it includes the pseudo-terminal's "
        "delivery). Lost, late and refused acknowledgements with the default `--ack-timeout-ms 50`; "
        "'fault -> request' is the detection.",
        "",
        "| fault | how the run ended | fault -> request median / max [ms] | request -> stop written median / max "
        "[ms] | request -> device off median / max [ms] | updates after the request | stop written within one "
        "period | device off within one period | device off by | every command inside the envelope |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]

    def mm(v) -> str:
        a = np.asarray(v, float)
        return "-" if not np.isfinite(a).any() else f"{np.nanmedian(a):.2f} / {np.nanmax(a):.2f}"

    for fault, rs in faults.items():
        within = sum(1 for r in rs if np.isfinite(r["written_ms"]) and r["written_ms"] <= 1e3 * PERIOD)
        off = sum(1 for r in rs if r["off_ms"] <= 1e3 * PERIOD and not r["stimulating"])
        after = "-" if fault == "normal run" else max(r["updates_after"] for r in rs)
        by = sorted({r["off_kind"] for r in rs})
        if fault == "pulled cable":
            by_text = (
                f"the device's watchdog, {mm([r['keepalive_to_off_s'] * 1e3 for r in rs])} ms after the last "
                "keep-alive (the stop cannot arrive)"
            )
        else:
            by_text = ", ".join(by)
        lines.append(
            f"| {fault} | {', '.join(sorted({r['reason'] for r in rs}))} | {mm([r['detect_ms'] for r in rs])} | "
            f"{mm([r['written_ms'] for r in rs])} | {mm([r['off_ms'] for r in rs])} | "
            f"{after} | {within} of {len(rs)} | {off} of {len(rs)} | {by_text} | "
            f"{all(r['inside'] for r in rs)} |"
        )
    lines += [
        "",
        f"_Measured {datetime.now(UTC):%Y-%m-%d %H:%M} UTC: {platform.machine()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}; load average at the end {load()} (1 / 5 / 15 min)._",
    ]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="length of each device run [s]")
    ap.add_argument("--runs", type=int, default=3, help="runs per device (alternating)")
    ap.add_argument("--faults", type=int, default=3, help="runs per fault")
    ap.add_argument("--no-write", action="store_true", help="print only; leave BENCHMARKS.md and docs/lab.md")
    args = ap.parse_args(argv)
    if not (1.0 <= args.seconds <= 600.0) or not 1 <= args.runs <= 20 or not 1 <= args.faults <= 20:
        ap.error("--seconds must be within [1, 600], --runs and --faults within [1, 20]")
    signal.signal(signal.SIGTERM, signal.default_int_handler)  # replaced by the loop's handler in its runs
    with tempfile.TemporaryDirectory(prefix="fesknee-bench-stim-") as d:
        tmp = Path(d)
        runs = []
        for i in range(args.runs):
            for dev in ("rehastim2", "p24"):
                runs.append(device_run(dev, args.seconds, tmp, i))
                r = runs[-1]
                print(f"{dev}: {r['misses']} misses, ack p50 {r['ack50']:.3f} p99 {r['ack99']:.3f} ms", flush=True)
        faults = {}
        for fault in FAULTS:
            faults[fault] = [fault_run(fault, tmp, i) for i in range(args.faults)]
            print(fault, [(r["reason"], round(r["written_ms"], 2), round(r["off_ms"], 2)) for r in faults[fault]])
    text = section(runs, faults, args.seconds)
    print(text)
    if not args.no_write:
        sections.write_section("stimulators", text, ROOT / "BENCHMARKS.md")
        sections.write_section(
            "stimulators", text.replace("## Stimulators", "## Measured: stimulators", 1), ROOT / "docs" / "lab.md"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
