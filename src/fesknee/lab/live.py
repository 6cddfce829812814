"""The live view: a local web page showing the run as it happens (``fesknee run --live [PORT]``).

:class:`LiveView` is an observer of :func:`~fesknee.lab.realtime.run_realtime`: each period it
copies a few numbers (:data:`COLUMNS`) into a ring buffer in shared memory and, when something
happened, the period's events into a status area -- a few microseconds, no lock, no socket. A
separate *process* serves the page with the standard library's HTTP server, bound to 127.0.0.1
only: ``/`` (the page), ``/plotly.min.js`` (the copy inside the installed plotly package; nothing
is fetched from the network), ``/data?since=N`` (the rows after N, JSON) and ``/stats`` (the
page's own report of its update rate). The page polls every 50 ms (20 Hz) and draws angle against
reference, the currents and pulse widths, and the supervisor's status. The loop never waits for
the server, and the server never holds the loop's GIL.

It is for this machine's browser only: a request whose ``Host`` is not ``127.0.0.1`` or
``localhost`` (with the server's port) is refused (403: a page of another site that a DNS
rebinding pointed at 127.0.0.1 cannot read the session); ``/ack`` keeps only its three numbers
(:data:`ACK_KEYS`); a malformed query is a 400 with one line, never a traceback; at most
:data:`MAX_CONNECTIONS` connections are served at once, each closed after
:data:`IDLE_TIMEOUT_S` s of silence. The server process ends when the run's process does, even
when that is killed by SIGKILL (it watches its pipe to the run: :func:`_serve`).

Examples
--------
>>> live = LiveView(port=0)
>>> live({"t_s": 0.0, "theta_deg": 90.0, "theta_ref_deg": 45.0, "events": "sensor:jump"})
>>> live.rows, live.port > 0
(1, True)
>>> live.close()
"""

from __future__ import annotations

import contextlib
import json
import math
import multiprocessing as mp
import struct
from collections.abc import Mapping
from multiprocessing import shared_memory
from typing import Any

import numpy as np

from .period import PeriodRecord, columns_of

__all__ = ["LiveView", "COLUMNS", "HISTORY", "ACK_KEYS", "MAX_CONNECTIONS", "IDLE_TIMEOUT_S", "allowed_host"]

COLUMNS = (
    "t_s",
    "theta_deg",
    "theta_ref_deg",
    "q_current_mA",
    "h_current_mA",
    "q_pulse_width_us",
    "h_pulse_width_us",
    "info_fallback",
    "latency_ms",
    "jitter_ms",
)
"""The numbers the page receives each period."""
HISTORY = 4096
"""Rows kept in the ring buffer (41 s at 100 Hz)."""
ACK_KEYS = ("rate_hz", "points", "shown")
"""What the page reports on ``/ack`` (numbers); any other key is ignored."""
MAX_CONNECTIONS = 16
"""Connections served at once; more are closed at once."""
IDLE_TIMEOUT_S = 10.0
"""A connection silent this long is closed [s]."""


def allowed_host(header: str | None, port: int) -> bool:
    """True when a request's ``Host`` header names this machine's live view: ``127.0.0.1`` or
    ``localhost``, with ``port`` or without a port.

    Examples
    --------
    >>> allowed_host("127.0.0.1:8765", 8765), allowed_host("localhost", 8765), allowed_host("LocalHost:8765", 8765)
    (True, True, True)
    >>> allowed_host("evil.example:8765", 8765), allowed_host("127.0.0.1:9999", 8765), allowed_host(None, 8765)
    (False, False, False)
    """
    if not header:
        return False
    host, sep, given = header.strip().lower().rpartition(":")
    if not sep:
        host, given = given, ""
    if host not in ("127.0.0.1", "localhost"):
        return False
    return given == "" or given == str(port)


_STATUS = 1024
_HEAD = 16  # counter (int64), status sequence (int64)


def _buf(shm: shared_memory.SharedMemory) -> memoryview:
    """The segment's bytes (``None`` only once closed: a use after close is a bug, said here)."""
    if shm.buf is None:
        raise RuntimeError(f"shared memory {shm.name} used after close")
    return shm.buf


class LiveView:
    """A shared-memory ring and the server process (see the module docstring).

    Parameters
    ----------
    port : TCP port on 127.0.0.1 (0: any free port; see :attr:`port`)
    title : shown on the page
    """

    def __init__(self, port: int = 8765, title: str = "fesknee run"):
        if not (isinstance(port, int) and 0 <= port <= 65535):
            raise ValueError(f"--live port must be within [0, 65535], got {port}")
        n = len(COLUMNS)
        self._shm = shared_memory.SharedMemory(create=True, size=_HEAD + _STATUS + 8 * n * HISTORY)
        self._ring = np.ndarray((HISTORY, n), dtype=np.float64, buffer=_buf(self._shm), offset=_HEAD + _STATUS)
        self._ring[:] = np.nan
        struct.pack_into("qq", _buf(self._shm), 0, 0, 0)
        self.rows = 0
        self._status_seq = 0
        self._cols = list(enumerate(COLUMNS))
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe()
        self._proc = ctx.Process(
            target=_serve, args=(self._shm.name, port, title, child), name="fesknee-live", daemon=True
        )
        self._proc.start()
        child.close()  # the server's end: only the server holds it, so its EOF says this process ended
        self._conn = parent
        if not parent.poll(30):
            self.close()
            raise RuntimeError("the live view's server did not start within 30 s")
        msg = parent.recv()
        if isinstance(msg, str):
            self.close()
            raise ValueError(f"--live: cannot serve on 127.0.0.1:{port} ({msg})")
        self.port = int(msg)
        self.url = f"http://127.0.0.1:{self.port}/"

    def __call__(self, record: PeriodRecord | Mapping[str, Any]) -> None:
        """Publish one period, a :class:`~fesknee.lab.period.PeriodRecord` or its columns (never blocks)."""
        row = columns_of(record)
        slot = self._ring[self.rows % HISTORY]
        for i, k in self._cols:
            v = row.get(k, math.nan)
            slot[i] = v if isinstance(v, (int, float)) else math.nan
        ev = row.get("events") or row.get("faults")
        if ev:
            text = f"t = {row.get('t_s', math.nan):.2f} s: {row.get('events', '')}"
            if row.get("faults"):
                text += f" (injected: {row['faults']})"
            data = text.encode()[:_STATUS]
            _buf(self._shm)[_HEAD : _HEAD + _STATUS] = data.ljust(_STATUS, b"\0")
            self._status_seq += 1
            struct.pack_into("q", _buf(self._shm), 8, self._status_seq)
        self.rows += 1
        struct.pack_into("q", _buf(self._shm), 0, self.rows)  # after the row: the reader sees whole rows

    def close(self) -> None:
        """Stop the server and free the shared memory."""
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout=5)
        self._conn.close()
        del self._ring
        self._shm.close()
        with contextlib.suppress(FileNotFoundError):
            self._shm.unlink()


def _watch_parent(conn) -> None:  # pragma: no cover - runs in the child
    """End this process when the run's process ends: its end of the pipe closes (even after SIGKILL)."""
    import os

    try:
        while True:
            conn.recv()
    except (EOFError, OSError):
        os._exit(0)


def _serve(shm_name: str, port: int, title: str, conn) -> None:  # pragma: no cover - runs in the child
    """The server process: the page, the data, the browser's stats (see the module docstring)."""
    import html
    import os
    import threading
    from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
    from urllib.parse import parse_qs, urlparse

    import plotly

    from ..safetext import printable
    from .sched import set_normal

    set_normal()  # never compete with the loop: the normal scheduler, whatever the parent ran under
    threading.Thread(target=_watch_parent, args=(conn,), name="fesknee-live-parent", daemon=True).start()
    shm = shared_memory.SharedMemory(name=shm_name)
    n = len(COLUMNS)
    ring = np.ndarray((HISTORY, n), dtype=np.float64, buffer=_buf(shm), offset=_HEAD + _STATUS)
    js_path = os.path.join(os.path.dirname(plotly.__file__), "package_data", "plotly.min.js")
    with open(js_path, "rb") as f:
        plotly_js = f.read()
    page = _PAGE.replace("{title}", html.escape(printable(title))).replace("{columns}", json.dumps(COLUMNS)).encode()
    stats: dict = {}
    served_port = [port]

    class BadQuery(ValueError):
        pass

    def number(q: dict, key: str, default: float, lo: float, hi: float) -> float:
        values = q.get(key)
        if not values:
            return default
        try:
            v = float(values[0])
        except ValueError:
            raise BadQuery(f"{key} must be a number") from None
        if not (math.isfinite(v) and lo <= v <= hi):
            raise BadQuery(f"{key} must be within [{lo:g}, {hi:g}]")
        return v

    class Handler(BaseHTTPRequestHandler):
        timeout = IDLE_TIMEOUT_S  # a silent connection is closed

        def log_message(self, *args):
            pass

        def _send(self, body: bytes, ctype: str, cache: bool = False, status: int = 200):
            self.send_response(status)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "max-age=3600" if cache else "no-store")
            self.send_header("X-Content-Type-Options", "nosniff")
            self.end_headers()
            self.wfile.write(body)

        def _refuse(self, status: int, text: str):
            self.close_connection = True
            return self._send(text.encode() + b"\n", "text/plain; charset=utf-8", status=status)

        def do_GET(self):
            if not allowed_host(self.headers.get("Host"), served_port[0]):
                return self._refuse(403, f"the live view answers only http://127.0.0.1:{served_port[0]}/")
            try:
                return self._get()
            except BadQuery as exc:
                return self._refuse(400, f"bad query: {exc}")
            except (BrokenPipeError, ConnectionError):
                return None
            except Exception:  # noqa: BLE001 -- one line to the client, never a traceback on the console
                return self._refuse(500, "internal error")

        def _get(self):
            url = urlparse(self.path)
            try:
                q = parse_qs(url.query, max_num_fields=20, strict_parsing=False)
            except ValueError:
                raise BadQuery("too many fields") from None
            if url.path == "/":
                return self._send(page, "text/html; charset=utf-8")
            if url.path == "/plotly.min.js":
                return self._send(plotly_js, "application/javascript", cache=True)
            if url.path == "/data":
                count, seq = struct.unpack_from("qq", _buf(shm), 0)
                since = int(number(q, "since", 0, 0, 2.0**62))
                since = max(since, count - min(HISTORY - 1, 1000))
                rows = [ring[i % HISTORY].tolist() for i in range(since, count)]
                rows = [[None if not math.isfinite(v) else round(v, 4) for v in r] for r in rows]
                status = bytes(_buf(shm)[_HEAD : _HEAD + _STATUS]).rstrip(b"\0").decode(errors="replace")
                body = json.dumps({"n": count, "rows": rows, "status": status, "status_seq": seq})
                return self._send(body.encode(), "application/json")
            if url.path == "/ack":
                stats.update({k: number(q, k, math.nan, 0, 1e12) for k in ACK_KEYS if k in q})
                return self._send(b"{}", "application/json")
            if url.path == "/stats":
                return self._send(json.dumps({k: v for k, v in stats.items() if v == v}).encode(), "application/json")
            return self._refuse(404, "not found")

    class Server(ThreadingHTTPServer):
        daemon_threads = True
        busy = threading.BoundedSemaphore(MAX_CONNECTIONS)

        def process_request(self, request, client_address):
            if not self.busy.acquire(blocking=False):  # too many at once: this one is closed
                self.shutdown_request(request)
                return
            super().process_request(request, client_address)

        def process_request_thread(self, request, client_address):
            try:
                super().process_request_thread(request, client_address)
            finally:
                self.busy.release()

        def handle_error(self, request, client_address):
            pass  # a client that went away: nothing to print on the run's console

    try:
        server = Server(("127.0.0.1", port), Handler)
    except OSError as exc:
        conn.send(str(exc))
        return
    served_port[0] = server.server_address[1]
    conn.send(served_port[0])
    server.serve_forever(poll_interval=0.2)


_PAGE = """<!doctype html>
<html><head><meta charset="utf-8"><title>{title}</title>
<script src="/plotly.min.js"></script>
<style>
body{font-family:sans-serif;margin:12px;background:#fafafa}
#status{display:flex;gap:24px;font-size:15px;margin:6px 0 10px}
.box{padding:6px 10px;border-radius:6px;background:#e8eef7}
.bad{background:#f7d4d4}.ok{background:#d9f2dc}
#plots{display:grid;grid-template-columns:1fr;gap:4px}
</style></head><body>
<h3 style="margin:4px 0">{title}</h3>
<div id="status">
 <div class="box" id="control">control: waiting</div>
 <div class="box" id="fitness">fitness: n/a (no fatigue model in this run)</div>
 <div class="box" id="rate">page updates: -</div>
 <div class="box" id="loop">loop: -</div>
</div>
<div class="box" id="events" style="font-size:13px">events: none</div>
<div id="plots"><div id="angle" style="height:300px"></div><div id="stim" style="height:240px"></div></div>
<script>
const C = {columns}, ix = Object.fromEntries(C.map((c, i) => [c, i]));
const WINDOW = 1000;  // points shown (10 s at 100 Hz)
let since = 0, updates = [], lastSeq = -1;
const lay = (title, y) => ({title: {text: title, font: {size: 14}}, margin: {l: 60, r: 20, t: 30, b: 35},
  xaxis: {title: "run time [s]"}, yaxis: {title: y}, legend: {orientation: "h"}});
Plotly.newPlot("angle", [{x: [], y: [], name: "measured knee flexion", line: {color: "#1f77b4"}},
  {x: [], y: [], name: "reference", line: {color: "#d62728", dash: "dash"}}],
  lay("knee angle (flexion; 0 = full extension, 90 = rest)", "angle [deg]"));
Plotly.newPlot("stim", [{x: [], y: [], name: "quadriceps current [mA]"},
  {x: [], y: [], name: "hamstrings current [mA]"},
  {x: [], y: [], name: "quadriceps pulse width / 10 [us]", line: {dash: "dot"}},
  {x: [], y: [], name: "hamstrings pulse width / 10 [us]", line: {dash: "dot"}}],
  lay("stimulation delivered (after the envelope)", "mA, us/10"));
async function tick() {
  try {
    const r = await fetch("/data?since=" + since, {cache: "no-store"});
    const d = await r.json();
    const rows = d.rows;
    since = d.n;
    if (rows.length) {
      const col = (k, s = 1) => rows.map(x => x[ix[k]] === null ? null : x[ix[k]] / s);
      const t = col("t_s");
      Plotly.extendTraces("angle", {x: [t, t], y: [col("theta_deg"), col("theta_ref_deg")]}, [0, 1], WINDOW);
      Plotly.extendTraces("stim", {x: [t, t, t, t], y: [col("q_current_mA"), col("h_current_mA"),
        col("q_pulse_width_us", 10), col("h_pulse_width_us", 10)]}, [0, 1, 2, 3], WINDOW);
      const last = rows[rows.length - 1], fb = last[ix.info_fallback] === 1;
      const c = document.getElementById("control");
      c.textContent = fb ? "control: FALLBACK (supervisor)" : "control: controller";
      c.className = "box " + (fb ? "bad" : "ok");
      document.getElementById("loop").textContent = "loop: t = " + (last[ix.t_s] || 0).toFixed(2) + " s, latency " +
        (last[ix.latency_ms] === null ? "-" : last[ix.latency_ms].toFixed(2)) + " ms";
    }
    if (d.status_seq !== lastSeq) {
      lastSeq = d.status_seq;
      if (d.status) document.getElementById("events").textContent = "last events: " + d.status;
    }
    const now = performance.now();
    updates.push(now); updates = updates.filter(u => now - u < 1000);
    document.getElementById("rate").textContent = "page updates: " + updates.length + " /s";
  } catch (e) { document.getElementById("control").textContent = "control: no data (run ended?)"; }
}
setInterval(tick, 50);
setInterval(() => fetch("/ack?rate_hz=" + updates.length + "&points=" + since + "&shown=" +
  document.getElementById("angle").data[0].x.length, {cache: "no-store"}).catch(() => {}), 1000);
</script></body></html>
"""
