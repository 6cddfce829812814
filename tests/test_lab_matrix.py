"""A goniometer at a lab's own rates over LSL: rates x chunks x jitter, each case in its own processes.

Each case: the knee outlet (:func:`fesknee.lab.knee_stream.stream_knee`, a sine) in one process,
``fesknee run`` in another, over LSL on loopback (``tests/lsl_api.cfg``). While the stream lives the
fallback replaces the controller in < 1 % of the periods, nothing latches, and >= 99.5 % of the
streamed samples are in the recording's samples table; then the outlet ends and stimulation is off
within the documented bound (the sample age bound, then the supervisor's hold and ramp).

The full matrix (6 rates x 3 chunks x 2 jitters) is ``pytest -m slow``; two representative rows run
by default. ``python tests/test_lab_matrix.py --docs`` runs the matrix and writes its table into
``docs/lab.md``.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

os.environ["LSLAPICFG"] = str(Path(__file__).with_name("lsl_api.cfg"))

RATES = (60, 100, 148, 250, 500, 1000)
CHUNKS = (1, 4, 10)
JITTERS = (0.0, 3.0)
PERIOD, HOLD, RAMP = 0.01, 5, 20  # the loop's period, the supervisor's documented hold and ramp
FESKNEE = str(Path(sys.executable).with_name("fesknee"))


def age_bound_ms(rate: float, chunk: int, jitter_ms: float) -> float:
    """The ``max_sample_age_ms`` a lab sets for this stream (docs/lab.md): the default 3 periods, or
    twice the chunk interval plus the bridge's jitter when that is longer."""
    return max(3 * PERIOD * 1e3, 2e3 * chunk / rate + jitter_ms)


def run_case(rate: int, chunk: int, jitter_ms: float, folder: Path, live_s: float = 4.0) -> dict:
    """One case; its figures (see the module docstring)."""
    tag = f"m{os.getpid()}-{rate}-{chunk}-{int(jitter_ms)}"
    log = folder / "sent.csv"
    code = (
        "from fesknee.lab.knee_stream import stream_knee; "
        f"stream_knee({tag!r}, {rate}, 120.0, 'sine', None, log={str(log)!r}, priority=5, chunk={chunk}, "
        f"jitter_ms={jitter_ms}, seed={rate + chunk}, ready=lambda: print('ready', flush=True))"
    )
    outlet = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, env=os.environ.copy())
    age = age_bound_ms(rate, chunk, jitter_ms)
    try:
        assert outlet.stdout is not None and outlet.stdout.readline().strip() == "ready"
        args = [FESKNEE, "run", "--controller", "pid", "--device", "virtual", "--reference", "60"]
        args += ["--sensor", f"lsl:{tag}?max_sample_age_ms={age:g}", "--duration-s", f"{live_s + 1.5:g}"]
        args += ["--out", str(folder / "run")]
        run = subprocess.Popen(args, stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=os.environ.copy())
        assert run.stderr is not None
        line = run.stderr.readline()  # "running ...": the loop starts
        assert line.startswith("running"), line + run.stderr.read()
        threading.Timer(live_s, outlet.send_signal, (signal.SIGTERM,)).start()  # the stream dies
        out, err = run.communicate(timeout=120)
    finally:
        outlet.terminate()
        outlet.wait(timeout=30)
    return figures(folder, rate, chunk, jitter_ms, age, run.returncode)


def figures(folder: Path, rate, chunk, jitter_ms, age_ms, exit_code) -> dict:
    """The case's figures from the recording, the samples table and the outlet's log."""
    from fesknee.lab.recording import read_recording, read_samples

    df, samples = read_recording(folder / "run"), read_samples(folder / "run")
    summary = json.loads((folder / "run" / "run.json").read_text())
    sent = np.array([float(line.split(",")[0]) for line in (folder / "sent.csv").read_text().splitlines()])
    sent = sent[sent >= summary["clock_epoch_s"]]  # streamed during the run (LSL's clock is the loop's)
    last = float(samples.sample_time_s.max())  # the last sample the run received (run time)
    t = df.t_s.to_numpy()
    live = t <= last
    events = [e for e in df.events if e]
    kd = next((k for k in np.flatnonzero(~live) if "sensor:dropout" in df.events.iloc[k]), None)
    off_from = None if kd is None else kd + HOLD + RAMP - 1
    q = df.q_current_mA.to_numpy()
    age = df.sample_age_ms.to_numpy()[live]
    lat = df.latency_ms.to_numpy()[live]
    lat = lat[np.isfinite(lat)]
    recorded = np.isin(sent, samples.sensor_time_native_s.to_numpy())
    return {
        "rate": rate,
        "chunk": chunk,
        "jitter_ms": jitter_ms,
        "max_sample_age_ms": age_ms,
        "live_periods": int(live.sum()),
        "fallback_fraction": float(df.info_fallback.to_numpy()[live].mean()),
        "latched": any("supervisor:latched" in e for e in events),
        "streamed": len(sent),
        "recorded_fraction": float(recorded.mean()),
        "age_p50_ms": float(np.percentile(age, 50)),
        "age_p99_ms": float(np.percentile(age, 99)),
        "latency_p50_ms": float(np.percentile(lat, 50)),
        "latency_p99_ms": float(np.percentile(lat, 99)),
        "dropout_after_ms": None if kd is None else 1e3 * (t[kd] - last),
        "off_after_ms": None if off_from is None or off_from >= len(t) else 1e3 * (t[off_from] - last),
        "off_within_bound": off_from is not None and off_from < len(t) and bool((q[off_from:] == 0).all()),
        "bound_ms": age_ms + (HOLD + RAMP) * PERIOD * 1e3,
        "deadline_misses": summary["deadline_misses"],
        "exit_code": exit_code,
    }


def check(row: dict) -> None:
    assert row["fallback_fraction"] < 0.01, row
    assert not row["latched"], row
    assert row["recorded_fraction"] >= 0.995, row
    assert row["off_within_bound"], row  # zero from the (hold + ramp)-th period after the dropout on
    assert row["dropout_after_ms"] is not None and row["dropout_after_ms"] > row["max_sample_age_ms"], row


@pytest.mark.parametrize("rate, chunk, jitter_ms", [(60, 4, 3.0), (148, 10, 0.0)])
def test_representative_rows(tmp_path, rate, chunk, jitter_ms):
    check(run_case(rate, chunk, jitter_ms, tmp_path, live_s=3.0))


@pytest.mark.slow
@pytest.mark.parametrize("jitter_ms", JITTERS)
@pytest.mark.parametrize("chunk", CHUNKS)
@pytest.mark.parametrize("rate", RATES)
def test_matrix(tmp_path, rate, chunk, jitter_ms):
    check(run_case(rate, chunk, jitter_ms, tmp_path))


def table(rows: list[dict]) -> str:
    """The docs' table of the matrix."""
    head = (
        "| rate [Hz] | chunk | jitter [ms] | age bound [ms] | live periods | fallback | latched | recorded / streamed "
        "| sample age p50 / p99 [ms] | latency p50 / p99 [ms] | off after the last sample [ms] (bound) | misses |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|---|\n"
    )
    lines = []
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['rate']} | {r['chunk']} | {r['jitter_ms']:g} | failed: {r['error']} |" + " |" * 8)
            continue
        off = "-" if r["off_after_ms"] is None else f"{r['off_after_ms']:.0f}"
        lines.append(
            f"| {r['rate']} | {r['chunk']} | {r['jitter_ms']:g} | {r['max_sample_age_ms']:.0f} | {r['live_periods']} "
            f"| {100 * r['fallback_fraction']:.2f} % | {'yes' if r['latched'] else 'no'} "
            f"| {100 * r['recorded_fraction']:.2f} % of {r['streamed']} "
            f"| {r['age_p50_ms']:.1f} / {r['age_p99_ms']:.1f} | {r['latency_p50_ms']:.1f} / {r['latency_p99_ms']:.1f} "
            f"| {off} ({r['bound_ms']:.0f}){'' if r['off_within_bound'] else ' NOT MET'} | {r['deadline_misses']} |"
        )
    return head + "\n".join(lines) + "\n"


def main() -> None:  # pragma: no cover -- the docs' table
    import platform
    import tempfile

    rows = []
    for rate in RATES:
        for chunk in CHUNKS:
            for jitter in JITTERS:
                with tempfile.TemporaryDirectory() as d:
                    try:
                        rows.append(run_case(rate, chunk, jitter, Path(d)))
                    except Exception as exc:  # noqa: BLE001 -- the table says which case failed, and why
                        rows.append({"rate": rate, "chunk": chunk, "jitter_ms": jitter, "error": repr(exc)[:200]})
                print(rows[-1], flush=True)
    load = " / ".join(f"{x:.1f}" for x in os.getloadavg())
    text = (
        "Command: `python tests/test_lab_matrix.py --docs` (each case: the outlet and `fesknee run --controller pid "
        "--device virtual --reference 60` in processes of their own, 4 s live, then the outlet ends). "
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, {platform.machine()}, {os.cpu_count()} cores, "
        f"load average {load}.\n\n" + table(rows)
    )
    doc = Path(__file__).parents[1] / "docs" / "lab.md"
    s = doc.read_text()
    a, b = "<!-- sensor-matrix:start -->\n", "<!-- sensor-matrix:end -->"
    i, j = s.index(a) + len(a), s.index(b)
    doc.write_text(s[:i] + text + s[j:])
    failed = [r for r in rows if not _ok(r)]
    print(f"{len(rows) - len(failed)} of {len(rows)} rows meet every promise")


def _ok(row: dict) -> bool:
    if "error" in row:
        return False
    try:
        check(row)
        return True
    except AssertionError:
        return False


if __name__ == "__main__" and "--docs" in sys.argv:
    main()
elif __name__ == "__main__":
    print(__doc__)
    math.nan  # noqa: B018 -- (math is used by the figures' consumers)
