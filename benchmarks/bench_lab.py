"""Benchmark of the lab session (``fesknee run``): latency over LSL, the live view, stream loss, the dead-man.

Run::

    python benchmarks/bench_lab.py [--seconds 20] [--hangs 5] [--no-write]

Every run is ``fesknee run`` as a lab runs it (a process of its own, SCHED_FIFO priority 10 when the
machine allows it), its hardware in other processes: the knee angle streamed over LSL by
``fesknee.lab.knee_stream`` (a simulated knee following the run's commands), the RehaStim2 emulated
by ``fesknee.lab.stimulators.rehastim2_emulator.EmulatorProcess``. LSL stays on loopback (``tests/lsl_api.cfg``).

1. Sensor-to-command latency over LSL (the age of the sample when the stimulator acknowledged the
   command), median and p99 per period, by stream rate and device; the recorded angles are compared
   with the samples the outlet process logged.
2. Deadline misses and jitter without and with ``--live`` (a headless Chromium showing the page when
   one is installed, else a poller of ``/data`` at 20 Hz), same length, back to back, twice.
3. Stream loss mid-run (the outlet process ends): the quadriceps current from the recording, against
   the supervisor's documented hold and ramp; a figure (``docs/lab-stream-loss.png``).
4. ``--fault controller-hang@1``: when the dead-man tripped after its deadline, and when the stop
   reached the device (virtual; emulated RehaStim2: the frame's arrival in the device's process).
5. Round trips through a pseudo-terminal and through a pipe between two SCHED_FIFO processes: what
   the emulated device's link itself adds.

Writes ``BENCHMARKS.md`` and ``docs/lab.md`` between ``<!-- lab:start -->`` and ``<!-- lab:end -->``.
Timings on a shared machine are rough: the load average is given with them.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import sections

ROOT = Path(__file__).resolve().parent.parent
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ["LSLAPICFG"] = str(ROOT / "tests" / "lsl_api.cfg")

from fesknee.lab.recording import read_recording  # noqa: E402
from fesknee.lab.sched import fifo_available  # noqa: E402
from fesknee.lab.stimulators.rehastim2_emulator import EmulatorProcess  # noqa: E402
from fesknee.safety.supervisor import SupervisorConfig  # noqa: E402

FESKNEE = [sys.executable, "-c", "from fesknee.cli import main; main()"]
FIGURE = ROOT / "docs" / "lab-stream-loss.png"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
PERIOD = 0.01
CMD = f"bench-cmd-{os.getpid()}"  # LSL names of this run: another on the machine uses others


def load() -> str:
    return " / ".join(f"{v:.1f}" for v in os.getloadavg())


def pct(a, q) -> float:
    a = np.asarray(a, float)
    a = a[np.isfinite(a)]
    return float(np.percentile(a, q)) if len(a) else float("nan")


class Knee:
    """The knee outlet process (``stream_knee``), logging every sample it sent."""

    def __init__(self, name: str, rate: float, log: Path, mode="simulate", commands=None):
        commands = commands or CMD
        code = (
            "from fesknee.lab.knee_stream import stream_knee; "
            f"stream_knee({name!r}, {rate}, 600.0, {mode!r}, {commands!r}, log={str(log)!r}, priority=5, "
            "ready=lambda: print('ready', flush=True))"
        )
        self.log = log
        self.p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
        if self.p.stdout.readline().strip() != "ready":
            raise RuntimeError("the knee outlet did not start")

    def stop(self) -> dict[float, float]:
        self.p.terminate()
        self.p.wait(timeout=30)
        return {float(a): float(b) for a, b in (x.split(",") for x in self.log.read_text().splitlines())}


def fesknee_run(args, on_start=None, timeout=600):
    """``fesknee run ARGS``; ``on_start(line)`` is called with each stderr line (from a thread)."""
    p = subprocess.Popen(
        [*FESKNEE, "run", "--controller", "pid", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    err: list[str] = []

    def read():
        for line in p.stderr:
            err.append(line)
            if on_start is not None:
                on_start(line)

    th = threading.Thread(target=read, daemon=True)
    th.start()
    out, _ = p.communicate(timeout=timeout)
    th.join(timeout=5)
    return p.returncode, out, "".join(err)


# -- 1. latency over LSL ----------------------------------------------------------------------------


def latency(seconds: float, rate: float, device: str, tmp: Path, mode: str = "simulate") -> dict:
    name = f"bench-knee-{int(rate)}-{device}-{mode}-{os.getpid()}"
    knee = Knee(name, rate, tmp / f"{name}.csv", mode=mode)
    out = tmp / f"lat-{int(rate)}-{device}-{mode}"
    args = ["--sensor", f"lsl:{name}", "--lsl-outlet", CMD, "--duration-s", str(seconds)]
    args += ["--reference", "60", "--out", str(out)]
    try:
        if device == "rehastim2":
            with EmulatorProcess() as emu:
                code, _, err = fesknee_run([*args, "--device", "rehastim2", "--port", emu.port])
        else:
            code, _, err = fesknee_run(args)
    finally:
        streamed = knee.stop()
    df = read_recording(out)
    summary = json.loads((out / "run.json").read_text())
    rows = df[np.isfinite(df.sensor_time_native_s)]
    diff = max(abs(streamed[a] - b) for a, b in zip(rows.sensor_time_native_s, rows.theta_deg, strict=True))
    lat = df.latency_ms.to_numpy()
    processing = (df.step_ms + df.ack_ms).to_numpy()
    age = lat - processing
    stamps = np.array(sorted(streamed))
    if code:  # say what happened, for the person reading the benchmark's output
        print(f"run ended with exit {code}: {summary['stop_reason']}; dead-man {summary['deadman']}", flush=True)
        print(df[["k", "t_s", "jitter_ms", "read_ms", "step_ms", "ack_ms", "latency_ms"]].tail(4).to_string())
    return {
        "rate": rate,
        "mode": mode,
        "sent_hz": (len(stamps) - 1) / (stamps[-1] - stamps[0]),
        "stop": summary["stop_reason"],
        "device": device,
        "exit": code,
        "periods": len(df),
        "misses": summary["deadline_misses"],
        "lat50": pct(lat, 50),
        "lat99": pct(lat, 99),
        "latmax": pct(lat, 100),
        "age50": pct(age, 50),
        "age99": pct(age, 99),
        "proc50": pct(processing, 50),
        "proc99": pct(processing, 99),
        "max_diff_deg": diff,
        "with_sample": len(rows) / len(df),
        "final_deg": float(df.theta_deg.iloc[-50:].mean()),
        "stderr": err if code else "",
    }


# -- 2. with and without --live ---------------------------------------------------------------------


def live_pair(seconds: float, live: bool, tmp: Path, tag: str) -> dict:
    out = tmp / f"live-{tag}-{int(live)}"
    args = ["--duration-s", str(seconds), "--reference", "60", "--out", str(out)]
    if live:
        args += ["--live", "--live-port", "0"]
    viewer: dict = {}
    stats: dict = {}
    done = threading.Event()

    def on_line(line):
        if line.startswith("live view:"):
            url = line.split(":", 1)[1].strip()
            viewer["url"] = url
            if CHROMIUM:
                profile = tempfile.mkdtemp(dir=tmp)
                viewer["browser"] = subprocess.Popen(
                    [
                        CHROMIUM,
                        "--headless",
                        "--no-sandbox",
                        "--disable-gpu",
                        "--disable-background-networking",
                        "--host-resolver-rules=MAP * ~NOTFOUND , EXCLUDE 127.0.0.1",
                        "--disable-component-update",
                        "--disable-sync",
                        "--no-first-run",
                        f"--user-data-dir={profile}",
                        "--remote-debugging-port=0",
                        url,
                    ],
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                )
            threading.Thread(target=poll, args=(url,), daemon=True).start()

    def poll(url):
        since = 0
        while not done.is_set():
            try:
                if not CHROMIUM:  # play the page: fetch the new rows 20 times a second
                    with urllib.request.urlopen(f"{url}data?since={since}", timeout=2) as r:
                        since = json.loads(r.read())["n"]
                    stats["rate_hz"] = 20
                with urllib.request.urlopen(f"{url}stats", timeout=2) as r:
                    s = json.loads(r.read())
                    if s:
                        stats.update(s)
            except OSError:
                pass
            time.sleep(0.05 if not CHROMIUM else 1.0)

    try:
        code, _, err = fesknee_run(args, on_start=on_line if live else None)
    finally:
        done.set()
        if "browser" in viewer:
            viewer["browser"].kill()
            viewer["browser"].wait()
    s = json.loads((out / "run.json").read_text())
    return {
        "live": live,
        "exit": code,
        "periods": s["periods"],
        "misses": s["deadline_misses"],
        "jit50": s["jitter_ms"]["p50"],
        "jit99": s["jitter_ms"]["p99"],
        "jitmax": s["jitter_ms"]["max"],
        "step99": s["step_ms"]["p99"],
        "page_hz": stats.get("rate_hz"),
        "viewer": ("headless Chromium" if CHROMIUM else "poller") if live else "",
        "load": load(),
    }


# -- 3. stream loss ---------------------------------------------------------------------------------


def stream_loss(tmp: Path, lose_at: float = 2.0) -> dict:
    knee = Knee(f"bench-loss-{os.getpid()}", 1000.0, tmp / "loss.csv")
    out = tmp / "loss"

    def on_line(line):
        if line.startswith("running"):
            threading.Timer(lose_at, knee.p.terminate).start()

    try:
        code, _, err = fesknee_run(
            ["--sensor", f"lsl:bench-loss-{os.getpid()}", "--lsl-outlet", CMD, "--duration-s", "5", "--reference", "60"]
            + ["--out", str(out)],
            on_start=on_line,
        )
    finally:
        knee.stop()
    df = read_recording(out)
    got = np.isfinite(df.sample_time_s.to_numpy())
    k0 = int(np.nonzero(got)[0][-1]) + 1
    q = df.q_current_mA.to_numpy()
    zero = k0 + int(np.argmax(q[k0:] == 0)) if (q[k0:] == 0).any() else None
    cfg = SupervisorConfig()
    return {
        "exit": code,
        "k0": k0,
        "t0": float(df.t_s.iloc[k0]),
        "before_mA": float(q[k0 - 1]),
        "periods_to_zero": None if zero is None else zero - k0,
        "bound": cfg.hold_periods + cfg.ramp_periods,
        "hold": cfg.hold_periods,
        "ramp": cfg.ramp_periods,
        "monotone": bool((np.diff(q[k0 : k0 + cfg.hold_periods + cfg.ramp_periods + 1]) <= 1e-9).all()),
        "stays_zero": bool((q[k0 + cfg.hold_periods + cfg.ramp_periods :] == 0).all()),
        "lost_event": next((i - k0 for i in range(k0, len(df)) if "sensor:lsl_lost" in df.events.iloc[i]), None),
        "table": [
            (i - k0, float(q[i]), df.events.iloc[i] or "")
            for i in [k0 - 1, k0, k0 + 2, k0 + 4, k0 + 5, k0 + 10, k0 + 15, k0 + 20, k0 + 24, k0 + 25]
        ],
        "df": df,
    }


def loss_figure(r: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    df, k0 = r["df"], r["k0"]
    k = np.arange(len(df)) - k0
    sel = (k >= -50) & (k <= 60)
    fig, ax = plt.subplots(2, 1, figsize=(8, 5.2), sharex=True)
    ax[0].plot(k[sel], df.theta_deg[sel], ".", ms=3, label="sensor (LSL) [deg]")
    ax[0].plot(k[sel], df.theta_ref_deg[sel], "--", label="reference [deg]")
    ax[0].set_ylabel("knee flexion [deg]")
    ax[0].legend(loc="upper right", fontsize=8)
    ax[1].step(k[sel], df.q_current_mA[sel], where="post", label="quadriceps current delivered [mA]")
    h, ramp = r["hold"], r["ramp"]
    ax[1].axvspan(0, h, color="0.85", label=f"hold ({h} periods)")
    ax[1].axvspan(h, h + ramp, color="0.93", label=f"ramp to zero ({ramp} periods)")
    ax[1].axvline(0, color="r", lw=1)
    ax[1].set_xlabel("periods since the last sample (10 ms each)")
    ax[1].set_ylabel("current [mA]")
    ax[1].legend(loc="upper right", fontsize=8)
    fig.suptitle("LSL stream lost mid-run: pid on the virtual device (recording)", fontsize=10)
    fig.tight_layout()
    fig.savefig(FIGURE, dpi=110)
    plt.close(fig)


# -- 4. controller hang -----------------------------------------------------------------------------


def hang(device: str, tmp: Path, i: int, at: float = 1.0) -> dict:
    out = tmp / f"hang-{device}-{i}"
    args = ["--duration-s", "3", "--reference", "60", "--fault", f"controller-hang@{at}", "--out", str(out)]
    if device == "rehastim2":
        with EmulatorProcess() as emu:
            code, _, err = fesknee_run([*args, "--device", "rehastim2", "--port", emu.port])
            cmds = emu.commands
        stop = cmds[-1]
        assert stop.kind == "stop", stop
    else:
        code, _, err = fesknee_run(args)
    s = json.loads((out / "run.json").read_text())
    d = s["deadman"]
    deadline = s["clock_epoch_s"] + d["deadline_s"]
    r = {
        "exit": code,
        "late_ms": d["late_ms"],
        "written_ms": d["late_ms"] + d["stop_sent_ms"],
        "hang_to_trip_ms": 1e3 * (d["at_s"] - at),
    }
    if device == "rehastim2":
        r["device_ms"] = 1e3 * (stop.t - deadline)
        r["hang_to_device_ms"] = 1e3 * (stop.t - (s["clock_epoch_s"] + at))
    else:
        r["device_ms"] = r["late_ms"]  # the virtual device switches off inside the trip
        r["hang_to_device_ms"] = r["hang_to_trip_ms"]
    return r


# -- 5. the pseudo-terminal under the emulated device ------------------------------------------------

ECHO = """
import os, select, sys, time, tty
kind, n = sys.argv[1], int(sys.argv[2])
if kind == "pty":
    m, s = os.openpty(); tty.setraw(s); a_r = a_w = m; b_r = b_w = s
else:
    r1, w1 = os.pipe(); r2, w2 = os.pipe(); a_w, b_r, b_w, a_r = w1, r1, w2, r2
fifo = lambda p: os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(p))
if os.fork() == 0:
    fifo(20)
    while True:
        select.select([b_r], [], []); d = os.read(b_r, 64)
        if d == b"q": os._exit(0)
        os.write(b_w, d)
fifo(10)
for _ in range(n):
    t = time.monotonic(); os.write(a_w, b"x"); select.select([a_r], [], []); os.read(a_r, 64)
    print(1e3 * (time.monotonic() - t)); time.sleep(0.002)
os.write(a_w, b"q"); os.wait()
"""


def echo(kind: str, n: int) -> dict:
    """Round trips of one byte between two SCHED_FIFO processes, through a pseudo-terminal or a pipe."""
    if not fifo_available():
        return {}
    p = subprocess.run([sys.executable, "-c", ECHO, kind, str(n)], capture_output=True, text=True, timeout=600)
    a = np.array([float(x) for x in p.stdout.split()])
    return {
        "kind": kind,
        "n": len(a),
        **{q: pct(a, v) for q, v in (("p50", 50), ("p99", 99), ("p999", 99.9))},
        "max": float(a.max()),
        "over10": int((a > 10).sum()),
        "load": load(),
    }


# -- report -----------------------------------------------------------------------------------------


def section(lat, live, loss, hangs, seconds, echoes) -> str:
    f = "{:.3f}".format
    lines = [
        "## Lab session (`fesknee run`): latency over LSL, the live view, stream loss, the dead-man",
        "",
        "Command: `python benchmarks/bench_lab.py`. Each run is `fesknee run` in a process of its own "
        f"({'SCHED_FIFO priority 10' if fifo_available() else 'normal scheduling: SCHED_FIFO not allowed here'}), "
        "`pid` on the healthy subject, reference 60 deg, period 10 ms; the knee streamed over LSL by another "
        "process (`fesknee.lab.knee_stream`, the simulated knee following the run's commands from its LSL "
        "outlet); the RehaStim2 emulated in a third process. LSL on loopback only (`tests/lsl_api.cfg`).",
        "",
        f"### Sensor-to-command latency over LSL ({seconds:g} s runs)",
        "",
        "Latency = the age of the period's sample when the stimulator acknowledged the command "
        "(sample time stamp mapped by LSL's `time_correction` -> command sent), = sample age at the read "
        "(half a sample interval on average, plus transport) + processing (controller step, supervisor, "
        "envelope, send and acknowledgement).",
        "",
        "| knee outlet | rate asked / sent [Hz] | device | periods | misses | latency p50 [ms] | latency p99 [ms] "
        "| max [ms] | sample age p50 / p99 [ms] | processing p50 / p99 [ms] | recorded = streamed (max diff) "
        "| exit (how it ended) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    mode = {"simulate": "simulated knee following the commands", "sine": "known trajectory (sine)"}
    for r in lat:
        lines.append(
            f"| {mode[r['mode']]} | {r['rate']:g} / {r['sent_hz']:.0f} | {r['device']} | {r['periods']} | "
            f"{r['misses']} | {f(r['lat50'])} | **{f(r['lat99'])}** | {r['latmax']:.2f} | "
            f"{f(r['age50'])} / {f(r['age99'])} | {f(r['proc50'])} / {f(r['proc99'])} | "
            f"{r['max_diff_deg']:.1e} deg | {r['exit']} ({r['stop']}) |"
        )
    best = [r for r in lat if r["device"] == "virtual"]
    lines += [
        "",
        "Target p99 <= 2 ms: "
        + "; ".join(
            f"{r['rate']:g} Hz {r['mode']} on {r['device']}: {r['lat99']:.2f} ms "
            f"({'met' if r['lat99'] <= 2.0 else 'not met'})"
            for r in lat
        )
        + ". The latency counts the sample's age, at most one interval of the stream as it is sent (the "
        "simulated knee integrates the model at every sample and sends fewer than asked at 1 kHz): a 2 ms p99 "
        "needs a stream of about 1 kHz or more; fesknee's own part is the processing column."
        if best
        else "",
        "",
        f"### Deadline misses with and without `--live` ({live[0]['periods'] if live else 0} periods each, "
        "back to back)",
        "",
        "| run | `--live` | page viewer | page updates [Hz] | periods | deadline misses | jitter p50 [ms] "
        "| jitter p99 [ms] | jitter max [ms] | step p99 [ms] | load avg |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for i, r in enumerate(live):
        lines.append(
            f"| {i // 2 + 1} | {'yes' if r['live'] else 'no'} | {r['viewer'] or '-'} | "
            f"{r['page_hz'] if r['page_hz'] is not None else '-'} | {r['periods']} | {r['misses']} | "
            f"{f(r['jit50'])} | {f(r['jit99'])} | {r['jitmax']:.2f} | {f(r['step99'])} | {r['load']} |"
        )
    lines += [
        "",
        "### Stream loss mid-run (the LSL outlet's process ends about 2 s into a 5 s run)",
        "",
        f"Quadriceps current delivered, from the recording, against the periods since the last sample (k0 = "
        f"period {loss['k0']}, t = {loss['t0']:.2f} s); the supervisor holds the last safe command for "
        f"{loss['hold']} periods, then ramps the current to zero over {loss['ramp']} "
        f"(`SupervisorConfig.hold_periods`, `ramp_periods`; `docs/safety.md`):",
        "",
        "| periods since the last sample | quadriceps current [mA] | events |",
        "|---|---|---|",
    ]
    lines += [f"| {k} | {c:.2f} | {e.replace(';', ', ') or '-'} |" for k, c, e in loss["table"]]
    z = loss["periods_to_zero"]
    lines += [
        "",
        f"Zero after **{z} periods** (documented bound: {loss['bound']}: "
        f"{'met' if z is not None and z <= loss['bound'] else 'NOT met'}); never rising while lost: "
        f"{loss['monotone']}; zero for the rest of the run: {loss['stays_zero']}; `sensor:lsl_lost` noted "
        f"{loss['lost_event']} periods after the last sample; exit status {loss['exit']} (could not control). "
        f"Figure: `docs/lab-stream-loss.png`.",
        "",
        "### Controller hang (`--fault controller-hang@1`): the dead-man on both devices",
        "",
        "Dead-man timeout 20 ms (two periods) after the loop's last beat. 'Trip after deadline': when the "
        "monitor stopped stimulation, after the deadline it enforces; 'device after deadline': when the device "
        "had stimulation off (virtual: inside the trip; emulated RehaStim2: the StopChannelListMode frame's "
        "arrival in the device's process, same monotonic clock; it includes the pseudo-terminal's delivery).",
        "",
        "| device | runs | exit | trip after deadline median / max [ms] | device off after deadline "
        "median / max [ms] | hang start -> device off median / max [ms] | within one period of the deadline |",
        "|---|---|---|---|---|---|---|",
    ]
    for dev, rs in hangs.items():
        dev_ms = [r["device_ms"] for r in rs]
        lines.append(
            f"| {dev} | {len(rs)} | {sorted({r['exit'] for r in rs})} | "
            f"{np.median([r['late_ms'] for r in rs]):.2f} / {max(r['late_ms'] for r in rs):.2f} | "
            f"{np.median(dev_ms):.2f} / {max(dev_ms):.2f} | "
            f"{np.median([r['hang_to_device_ms'] for r in rs]):.1f} / {max(r['hang_to_device_ms'] for r in rs):.1f} | "
            f"{sum(x <= 1e3 * PERIOD for x in dev_ms)} of {len(rs)} |"
        )
    if echoes:
        lines += [
            "",
            "### What the emulated device's link adds: the kernel's pseudo-terminal",
            "",
            "One byte there and back between two SCHED_FIFO processes (10 and 20), 2 ms apart, through a "
            "pseudo-terminal (what the emulator and pysciencemode talk over) and through a pipe, back to back. "
            "A pseudo-terminal hands its bytes over in a kernel worker that runs under the normal scheduler, so "
            "on a loaded machine its delivery waits for a core even between real-time processes: the tests "
            "therefore time the PC's side by the frame's write (`RehaStim2Device.written`) and give "
            "acknowledgements a deadline of seconds where a disconnect is not what they test.",
            "",
            "| link | round trips | p50 [ms] | p99 [ms] | p99.9 [ms] | max [ms] | over 10 ms | load avg |",
            "|---|---|---|---|---|---|---|---|",
        ]
        lines += [
            f"| {e['kind']} | {e['n']} | {e['p50']:.3f} | {e['p99']:.3f} | {e['p999']:.2f} | {e['max']:.2f} | "
            f"{e['over10']} | {e['load']} |"
            for e in echoes
        ]
    lines += [
        "",
        f"_Measured {datetime.now(UTC):%Y-%m-%d %H:%M} UTC: {platform.machine()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}; load average at the end {load()} (1 / 5 / 15 min)._",
    ]
    return "\n".join(lines)


def write_section(text: str, path: Path) -> None:
    """This benchmark's section of ``path`` (:func:`sections.write_section`)."""
    sections.write_section("lab", text, path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="length of the latency and live runs [s]")
    ap.add_argument("--hangs", type=int, default=5, help="controller-hang runs per device")
    ap.add_argument("--echoes", type=int, default=5000, help="round trips through the pty and the pipe (0: none)")
    ap.add_argument("--no-write", action="store_true", help="print only; leave BENCHMARKS.md and docs/lab.md")
    args = ap.parse_args(argv)
    if not (1.0 <= args.seconds <= 600.0) or not 1 <= args.hangs <= 50:
        ap.error("--seconds must be within [1, 600], --hangs within [1, 50]")
    with tempfile.TemporaryDirectory(prefix="fesknee-bench-lab-") as d:
        tmp = Path(d)
        lat = [
            latency(args.seconds, rate, dev, tmp, mode)
            for rate, dev, mode in (
                (500.0, "virtual", "simulate"),
                (1000.0, "virtual", "simulate"),
                (1000.0, "rehastim2", "simulate"),
                (1000.0, "virtual", "sine"),
                (1000.0, "rehastim2", "sine"),
            )
        ]
        for r in lat:
            print(f"latency {r['rate']:g} Hz {r['device']}: p50 {r['lat50']:.3f} p99 {r['lat99']:.3f} ms", flush=True)
        live = []
        for i in range(2):
            for on in (False, True):
                live.append(live_pair(args.seconds, on, tmp, str(i)))
                print(f"live={on}: {live[-1]['misses']} misses, jitter p99 {live[-1]['jit99']:.3f} ms", flush=True)
        loss = stream_loss(tmp)
        loss_figure(loss)
        print(f"stream loss: zero after {loss['periods_to_zero']} periods (bound {loss['bound']})", flush=True)
        hangs = {dev: [hang(dev, tmp, i) for i in range(args.hangs)] for dev in ("virtual", "rehastim2")}
        for dev, rs in hangs.items():
            print(f"hang {dev}: device off after deadline {[round(r['device_ms'], 2) for r in rs]} ms", flush=True)
    echoes = [e for e in (echo(k, args.echoes) for k in ("pty", "pipe")) if e] if args.echoes else []
    text = section(lat, live, loss, hangs, args.seconds, echoes)
    print(text)
    if not args.no_write:
        write_section(text, ROOT / "BENCHMARKS.md")
        write_section(text.replace("## Lab session", "## Measured", 1), ROOT / "docs" / "lab.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
