"""Tracking and effort metrics of a closed-loop run (the keys of ``metrics.json``)."""

from __future__ import annotations

import numpy as np

SETTLING_BAND_DEG = 2.0
"""Band around the reference for the settling time [deg]."""


def _segments(time, ref_deg):
    """(start index, end index) of each reference step after the first sample."""
    change = np.where(np.abs(np.diff(ref_deg)) > 1e-9)[0] + 1
    bounds = list(change) + [len(time)]
    return [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]


def tracking_metrics(run, band_deg: float = SETTLING_BAND_DEG) -> dict:
    """Metrics of a :class:`~fesknee.simulation.closed_loop.ClosedLoopRun`.

    ``settling_time_s`` has one entry per reference step: time from the step until
    the angle stays within ``band_deg`` of the reference until the next step
    (``None`` if it never does). ``overshoot_deg`` is the largest excursion past a
    new reference in the direction of its step; ``steady_state_error_deg`` the
    largest mean |error| over the last 0.5 s of a step.
    """
    res = run.result
    t, th, ref = res.time, res.theta_deg, np.degrees(res.theta_ref)
    err = th - ref
    settling, overshoot, sse = [], 0.0, 0.0
    for a, b in _segments(t, ref):
        e = np.abs(err[a:b])
        outside = np.where(e > band_deg)[0]
        if len(outside) == 0:
            settling.append(0.0)
        elif outside[-1] == b - a - 1:
            settling.append(None)
        else:
            settling.append(float(round(t[a + outside[-1] + 1] - t[a], 6)))
        direction = np.sign(ref[a] - ref[a - 1])
        overshoot = max(overshoot, float(np.max(direction * (th[a:b] - ref[a]), initial=0.0)))
        tail = t[a:b] >= t[b - 1] - 0.5
        sse = max(sse, float(np.mean(e[tail])))
    metrics = {
        "rmse_deg": float(np.sqrt(np.mean(err**2))),
        "max_abs_error_deg": float(np.max(np.abs(err))),
        "settling_time_s": settling,
        "overshoot_deg": overshoot,
        "steady_state_error_deg": sse,
        "input_saturation_fraction": float(np.mean(run.info.get("saturated", np.zeros(len(t))))),
        "envelope_clamps": run.envelope_clamps,
        "charge_uC": charge_uC(res),
        "co_activation_samples": int(np.sum((res.stim[:, 0, 0] > 0) & (res.stim[:, 1, 0] > 0))),
    }
    if "s" in res.extra:
        metrics["sliding_time_s"] = sliding_times(t, res.extra["s"], ref)
    if "solve_time_ms" in run.info:
        st = run.info["solve_time_ms"]
        metrics["solve_time_ms"] = {
            "median": float(np.median(st)),
            "p99": float(np.percentile(st, 99)),
            "max": float(np.max(st)),
        }
    return metrics


def charge_uC(result) -> float:
    """Total charge delivered [uC]: sum over channels of I * PW * f * Ts."""
    dt = np.diff(result.time, append=result.time[-1])
    s = result.stim
    return float(np.sum(s[:, :, 0] * s[:, :, 1] * 1e-3 * s[:, :, 2] * dt[:, None]))


SLIDING_BAND = 0.1
"""Fraction of the step's peak |s| that counts as 'on the sliding surface'."""


def sliding_times(time, s, ref_deg, band: float = SLIDING_BAND) -> list:
    """Per reference step: time after which |s| stays within ``band`` x its peak in that step."""
    out = []
    for a, b in _segments(time, ref_deg):
        seg = np.abs(s[a:b])
        outside = np.where(seg > band * seg.max())[0]
        out.append(
            None
            if len(outside) == 0 or outside[-1] == b - a - 1
            else float(round(time[a + outside[-1] + 1] - time[a], 6))
        )
    return out
