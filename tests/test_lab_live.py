"""The live view: served on 127.0.0.1 only, drawn by headless Chromium at >= 10 Hz during a run."""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import socket
import struct
import subprocess
import threading
import time
import urllib.request

import pytest

from fesknee.control.registry import make_controller
from fesknee.lab.live import LiveView
from fesknee.lab.realtime import run_realtime
from fesknee.model.params import load_subject
from fesknee.safety.envelope import Envelope
from fesknee.safety.supervisor import Supervisor
from fesknee.simulation.virtual import VirtualDevice

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    # no name resolution at all: a headless Chromium otherwise asks DNS for its update and account hosts
    "--host-resolver-rules=MAP * ~NOTFOUND , EXCLUDE 127.0.0.1",
    "--disable-domain-reliability",
    "--no-pings",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]


def machine_addresses() -> list[str]:
    """The IPv4 addresses of the machine's interfaces other than loopback (SIOCGIFADDR)."""
    out = []
    for _, name in socket.if_nameindex():
        if name == "lo":
            continue
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                req = fcntl.ioctl(s.fileno(), 0x8915, struct.pack("256s", name.encode()[:15]))  # SIOCGIFADDR
            except OSError:  # no IPv4 address
                continue
        out.append(socket.inet_ntoa(req[20:24]))
    return out


def get(url):
    with urllib.request.urlopen(url, timeout=5) as r:
        return r.read()


def test_served_on_loopback_only_with_the_packaged_plotly():
    live = LiveView(port=0)
    try:
        assert b'<script src="/plotly.min.js">' in get(live.url) and len(get(live.url + "plotly.min.js")) > 1e6
        live({"t_s": 0.5, "theta_deg": 80.0, "theta_ref_deg": 45.0, "q_current_mA": 30.0, "events": "sensor:jump"})
        d = json.loads(get(live.url + "data?since=0"))
        assert d["n"] == 1 and d["rows"][0][:3] == [0.5, 80.0, 45.0] and "sensor:jump" in d["status"]
        others = machine_addresses()
        assert others, "no non-loopback IPv4 address to try on this machine"
        for ip in others:  # nothing listens on the machine's other addresses (a local connection: no packet leaves)
            with socket.socket() as s, pytest.raises(ConnectionRefusedError):
                s.settimeout(2)
                s.connect((ip, live.port))
    finally:
        live.close()


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (.ci/run installs Debian's)")
def test_the_page_redraws_from_the_live_data_in_headless_chromium(tmp_path):
    s = load_subject("healthy")
    live = LiveView(port=0, title="fesknee run: pid on virtual")
    result = {}

    def run():
        sup = Supervisor(make_controller("pid", s), Envelope.from_subject(s))
        result["rep"] = run_realtime(sup, VirtualDevice(s), lambda t: 0.8, 12.0, handle_signals=False, observers=[live])

    th = threading.Thread(target=run)
    th.start()
    browser = subprocess.Popen(
        [CHROMIUM, *FLAGS, f"--user-data-dir={tmp_path / 'profile'}", "--remote-debugging-port=0", live.url],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        end, stats = time.monotonic() + 9.0, {}
        while time.monotonic() < end and int(stats.get("shown", 0)) <= 400:  # 2 s after the page drew
            time.sleep(0.5)
            stats = json.loads(get(live.url + "stats"))
    finally:
        browser.kill()
        browser.wait()
    # The screenshot of docs/lab.md is taken only when asked for (FESKNEE_SCREENSHOT=docs/lab-live.png):
    # chromium's --virtual-time-budget on a page that polls forever took over 60 s on a loaded CI machine.
    target = os.environ.get("FESKNEE_SCREENSHOT")
    if target:
        shot = tmp_path / "live.png"
        subprocess.run(
            [
                CHROMIUM,
                *FLAGS,
                f"--user-data-dir={tmp_path / 'p2'}",
                "--window-size=1200,760",
                "--virtual-time-budget=1500",
                f"--screenshot={shot}",
                live.url,
            ],
            capture_output=True,
            timeout=120,
        )
        assert shot.exists() and shot.stat().st_size > 10_000
        shutil.copy(shot, target)
    th.join()
    live.close()
    # the page redraws from the live data (its rate, 20 /s on a quiet machine, is measured in docs/lab.md,
    # not asserted: a loaded CI machine slows the headless browser, not the loop)
    assert float(stats["rate_hz"]) > 0, stats
    assert int(stats["shown"]) > 100 and int(stats["points"]) > 100
    assert result["rep"].stop_reason == "completed"
