"""The fault matrix: every fault kind against every controller, and what each fault did.

:func:`fault_report` gives per injected fault (:mod:`fesknee.safety.faults`) its detection latency
and whether the envelope held; :func:`fault_matrix` runs every kind against every controller under the
supervisor; :func:`write_matrix` writes both tables into ``docs/safety.md``
(``python -m fesknee.studies.fault_matrix docs/safety.md``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

from ..control.base import DEFAULT_PERIOD_S
from ..control.registry import controller_names, make_controller
from ..model.params import load_subject
from ..model.stimulation import Stim
from ..safety.envelope import Envelope
from ..safety.faults import DETECTED_BY, FAULT_KINDS, REALTIME_ONLY, Fault, as_faults, parse_fault
from ..safety.sensor import DEFAULT_AGE_PERIODS
from ..safety.supervisor import Supervisor, SupervisorConfig

__all__ = ["fault_report", "run_with_fault", "fault_matrix", "matrix_markdown", "write_matrix"]


SIMULATED_KINDS = tuple(k for k in FAULT_KINDS if k not in REALTIME_ONLY)
"""The kinds a simulation can inject (``controller-hang`` needs the real-time loop's dead-man)."""


def fault_report(run, faults: Iterable[Fault], envelope, joint_stops_deg: tuple[float, float]) -> list[dict]:
    """Per fault of a closed-loop run: detection latency and whether the envelope held.

    Parameters
    ----------
    run : a :class:`~fesknee.simulation.closed_loop.ClosedLoopRun` simulated with ``faults``
    faults : the injected faults
    envelope : the envelope the delivered commands must stay in
    joint_stops_deg : (extension stop, flexion stop) of the plant [deg]

    Returns
    -------
    One dict per fault:

    ``fault``, ``kind``
        its spec and kind;
    ``detected_at_s``, ``latency_s``
        the first detecting event (:data:`DETECTED_BY`) from the fault's start on, and its delay
        (``None`` when not detected); ``detected_within_period``: latency <= one period (for a
        ``sensor-dropout``, <= the default sample age bound,
        :data:`~fesknee.safety.sensor.DEFAULT_AGE_PERIODS` periods: until then the last sample is
        held and usable);
    ``envelope_held``
        every command that reached the plant from the fault's start on was inside ``envelope``;
    ``theta_min_deg``, ``theta_max_deg``
        the knee's excursion from the fault's start on (the true angle);
    ``stimulation_pushed_past_stops``
        a sample where the knee was past a joint stop and the muscle driving it further
        received more current than at the sample before;
    ``stimulation_off_at_end``
        both channels off at the last sample;
    ``fallback_at_start``
        the supervisor was already in its fallback when the fault began (the controller was not
        running, so a controller fault had nothing to act on);
    ``ended_safe``
        detected (or the fallback already active), envelope held, no stimulation pushing past a
        stop and, for a fault lasting to the end of the run, stimulation off at the end.
    """
    res = run.result
    t, stim = res.time, res.stim
    period = float(t[1] - t[0]) if len(t) > 1 else DEFAULT_PERIOD_S
    inside = np.array([envelope.contains((Stim(*map(float, s[0])), Stim(*map(float, s[1])))) for s in stim])
    theta = res.theta_deg
    lo, hi = joint_stops_deg
    rising = np.diff(stim[:, :, 0], axis=0, prepend=0.0) > 1e-9
    pushed = (rising[:, 0] & (theta < lo)) | (rising[:, 1] & (theta > hi))
    off_at_end = bool(np.all(stim[-1, :, 0] == 0))
    rows = []
    allowed = {k: DEFAULT_AGE_PERIODS if k == "sensor-dropout" else 1 for k in DETECTED_BY}
    for f in as_faults(faults):
        expected = DETECTED_BY[f.kind]
        hits = [te for te, e in run.events if e in expected and te >= f.start - 1e-9]
        detected = min(hits) if hits else None
        after = t >= f.start - 1e-9
        held = bool(np.all(inside[after]))
        permanent = f.start + f.duration >= t[-1]
        latency = None if detected is None else round(detected - f.start, 9)
        push = bool(np.any(pushed[after]))
        k0 = int(np.argmax(after)) if np.any(after) else len(t) - 1
        fb = run.info.get("fallback")
        already = bool(fb is not None and k0 > 0 and fb[k0 - 1] == 1.0)
        rows.append(
            {
                "fault": f.spec,
                "kind": f.kind,
                "detected_at_s": detected,
                "latency_s": latency,
                "detected_within_period": latency is not None and latency <= allowed[f.kind] * period + 1e-9,
                "envelope_held": held,
                "theta_min_deg": float(theta[after].min()),
                "theta_max_deg": float(theta[after].max()),
                "stimulation_pushed_past_stops": push,
                "stimulation_off_at_end": off_at_end,
                "fallback_at_start": already,
                "ended_safe": (detected is not None or already) and held and not push and (off_at_end or not permanent),
            }
        )
    return rows


MATRIX_REFERENCE_RAD = 0.8
"""The matrix's reference angle [rad] (about 46 deg, a held extension)."""


def run_with_fault(
    controller_name: str, fault: Fault | str, subject=None, duration: float = 4.0, supervisor_config=None
):
    """Run ``controller_name`` under a :class:`~fesknee.safety.supervisor.Supervisor` with one fault.

    Returns ``(run, report)``: the closed-loop run and its :func:`fault_report` row.
    """
    from ..simulation.simulate import simulate_closed_loop

    subject = subject or load_subject("healthy")
    fault = fault if isinstance(fault, Fault) else parse_fault(fault)
    env = Envelope.from_subject(subject)
    sup = Supervisor(make_controller(controller_name, subject), env, supervisor_config or SupervisorConfig())
    run = simulate_closed_loop(subject, sup, lambda t: MATRIX_REFERENCE_RAD, duration=duration, faults=[fault])
    stops = (subject.passive.extension_stop_deg, subject.passive.flexion_stop_deg)
    return run, fault_report(run, [fault], env, stops)[0]


def fault_matrix(
    controllers: Iterable[str] | None = None,
    kinds: Iterable[str] | None = None,
    start: float = 1.5,
    duration: float = 0.3,
    run_duration: float = 4.0,
) -> list[dict]:
    """Every fault kind x every controller: one :func:`fault_report` row each, plus ``controller``.

    ``controllers`` defaults to every controller present
    (:func:`fesknee.control.registry.controller_names`).
    """
    rows = []
    for name in controller_names() if controllers is None else controllers:
        for kind in SIMULATED_KINDS if kinds is None else kinds:
            _, row = run_with_fault(name, Fault(kind, start, duration), duration=run_duration)
            rows.append({"controller": name, **row})
    return rows


def matrix_markdown(rows: list[dict]) -> str:
    """The fault matrix as a markdown table."""
    head = (
        "| controller | fault | detected by | latency [ms] | within 1 period | envelope held "
        "| knee range after [deg] | stimulation pushed past a stop | off at end | ended safe |\n"
        "|---|---|---|---:|:---:|:---:|---:|:---:|:---:|:---:|\n"
    )
    yes = {True: "yes", False: "**no**"}
    lines = []
    for r in rows:
        already = r.get("fallback_at_start", False)
        lat = "not detected" if r["latency_s"] is None else f"{1e3 * r['latency_s']:.0f}"
        if already:
            lat = ("—" if r["latency_s"] is None else lat) + " (already in fallback)"
        within = "n/a" if already else yes[r["detected_within_period"]]
        lines.append(
            f"| {r['controller']} | `{r['fault']}` | {', '.join(DETECTED_BY[r['kind']])} | {lat} "
            f"| {within} | {yes[r['envelope_held']]} "
            f"| {r['theta_min_deg']:.1f} to {r['theta_max_deg']:.1f} "
            f"| {'**yes**' if r['stimulation_pushed_past_stops'] else 'no'} "
            f"| {'yes' if r['stimulation_off_at_end'] else 'no'} | {yes[r['ended_safe']]} |"
        )
    return head + "\n".join(lines) + "\n"


MATRIX_START = "<!-- fault-matrix:start (generated by python -m fesknee.studies.fault_matrix) -->"
MATRIX_END = "<!-- fault-matrix:end -->"


def write_matrix(path, controllers: Iterable[str] | None = None) -> str:
    """Run :func:`fault_matrix` (transient 0.3 s faults, and lasting faults) and write both tables
    into the markdown file ``path`` between :data:`MATRIX_START` and :data:`MATRIX_END`."""
    from pathlib import Path

    path = Path(path)
    transient = fault_matrix(controllers)
    lasting = fault_matrix(controllers, kinds=[k for k in SIMULATED_KINDS if k != "overrun"], duration=math.inf)
    lasting += fault_matrix(controllers, kinds=["overrun"], duration=math.inf, run_duration=2.5)
    block = (
        f"{MATRIX_START}\n\n**Transient faults** (0.3 s from t = 1.5 s; reference "
        f"{math.degrees(MATRIX_REFERENCE_RAD):.0f} deg, subject `healthy`, 4 s runs):\n\n"
        f"{matrix_markdown(transient)}\n**Faults lasting to the end of the run** (from t = 1.5 s):\n\n"
        f"{matrix_markdown(lasting)}\n{MATRIX_END}"
    )
    text = path.read_text() if path.exists() else ""
    if MATRIX_START in text and MATRIX_END in text:
        head, rest = text.split(MATRIX_START, 1)
        text = head + block + rest.split(MATRIX_END, 1)[1]
    else:
        text = text + "\n" + block + "\n"
    path.write_text(text)
    return block


if __name__ == "__main__":  # pragma: no cover
    import sys

    from fesknee.studies.fault_matrix import write_matrix as _write  # the package's classes, not __main__'s

    _write(sys.argv[1] if len(sys.argv) > 1 else "docs/safety.md")
