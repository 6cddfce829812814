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


# ----------------------------------------------------------------------------------------------------
# Muscle-side metrics (issue 14.3): co-contraction of the forces, antagonist switches, chattering of the
# recruitment and input sensitivity. Each returns finite numbers or None ("not applicable"), never NaN.

CO_CONTRACTION_FRACTION = 0.05
"""A muscle counts as contracting when its force exceeds this fraction of its F0."""

CHATTER_MIN_FREQUENCY_HZ = 2.0
"""Oscillations of the recruitment above this frequency count as chattering [Hz]."""

CHATTER_MIN_AMPLITUDE = 1e-3
"""An oscillation of the recruitment smaller than this is below a stimulator's resolution [1]
(0.1 mA at 300 us is 1.25e-3 of the healthy subject's active range)."""

SENSITIVITY_CUTOFF_HZ = 2.0
"""Cut-off of the low-pass filter applied to the recruitment before the input sensitivity [Hz]."""


def _window_mask(time, window) -> np.ndarray:
    time = np.asarray(time, dtype=float)
    if window is None:
        return np.ones(len(time), dtype=bool)
    t0, t1 = window
    if not (np.isfinite(t0) and np.isfinite(t1) and t1 > t0):
        raise ValueError(f"window must be (t0, t1) with t0 < t1 [s], got {window!r}")
    return (time >= t0) & (time < t1)


def _finite(name: str, *arrays) -> None:
    for a in arrays:
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name}: the run has non-finite signals, so the metric has no meaning")


def signed_recruitment(result) -> np.ndarray:
    """(n,) delivered recruitment, quadriceps minus hamstrings (> 0 extends, < 0 flexes) [1]."""
    return np.asarray(result.alpha[:, 0], dtype=float) - np.asarray(result.alpha[:, 1], dtype=float)


def mechanical_co_contraction(run, max_force, fraction: float = CO_CONTRACTION_FRACTION, window=None) -> dict:
    """Time and impulse with both muscle *forces* above ``fraction`` of the plant's F0.

    ``max_force`` is the plant's (F0 quadriceps, F0 hamstrings) [N]. The impulse is the integral of
    the smaller of the two forces over those samples [N s] (the force that only cancels the other).

    >>> import numpy as np
    >>> from types import SimpleNamespace as NS
    >>> t = np.arange(0, 1.0, 0.01); x = np.zeros((100, 6)); x[50:, 2] = 100.0; x[70:, 3] = 60.0
    >>> mechanical_co_contraction(NS(result=NS(time=t, states=x)), (1000.0, 800.0))
    {'co_contraction_time_s': 0.3, 'co_contraction_impulse_Ns': 18.0}
    """
    res = run.result
    mask = _window_mask(res.time, window)
    fq, fh = np.asarray(res.states[:, 2], dtype=float), np.asarray(res.states[:, 3], dtype=float)
    _finite("mechanical_co_contraction", fq[mask], fh[mask])
    f0q, f0h = (float(f) for f in max_force)
    if not (f0q > 0 and f0h > 0 and 0 < fraction < 1):
        raise ValueError(f"need F0 > 0 and 0 < fraction < 1, got {max_force!r}, {fraction!r}")
    dt = np.diff(res.time, append=res.time[-1] + (res.time[-1] - res.time[-2] if len(res.time) > 1 else 0.0))
    both = mask & (fq > fraction * f0q) & (fh > fraction * f0h)
    return {
        "co_contraction_time_s": round(float(np.sum(dt[both])), 9),
        "co_contraction_impulse_Ns": round(float(np.sum(np.minimum(fq, fh)[both] * dt[both])), 9),
    }


def antagonist_switches_per_s(run, window=None) -> float | None:
    """Changes of the stimulated muscle (quadriceps <-> hamstrings) per second within ``window``.

    Samples where neither muscle is stimulated are skipped: quadriceps, off, hamstrings is one
    switch. None when the window holds fewer than two samples.
    """
    res = run.result
    mask = _window_mask(res.time, window)
    if mask.sum() < 2:
        return None
    stim = np.asarray(res.stim, dtype=float)[mask]
    _finite("antagonist_switches_per_s", stim)
    on = (stim[:, :, 0] > 0) & (stim[:, :, 1] > 0) & (stim[:, :, 2] > 0)
    side = np.where(on[:, 0] & ~on[:, 1], 1, np.where(on[:, 1] & ~on[:, 0], -1, 0))
    side = side[side != 0]
    t = np.asarray(res.time, dtype=float)[mask]
    duration = float(t[-1] - t[0] + (t[1] - t[0]))
    return float(np.sum(side[1:] != side[:-1]) / duration)


def chattering(run, window=None, min_frequency_hz: float = CHATTER_MIN_FREQUENCY_HZ) -> dict:
    """Chattering of the delivered signed recruitment within ``window``.

    ``alpha_total_variation_per_s``: sum of |Δα| per second [1/s]. ``alpha_dominant_frequency_hz``:
    the frequency of the largest peak of the spectrum of α (mean removed, Hann window) above
    ``min_frequency_hz``, and ``alpha_oscillation_amplitude`` its amplitude [1]; both None when that
    peak is below :data:`CHATTER_MIN_AMPLITUDE` (no oscillation a stimulator could deliver) or the
    window is too short to resolve ``min_frequency_hz``.
    """
    res = run.result
    mask = _window_mask(res.time, window)
    a = signed_recruitment(res)[mask]
    t = np.asarray(res.time, dtype=float)[mask]
    _finite("chattering", a, t)
    keys = ("alpha_total_variation_per_s", "alpha_dominant_frequency_hz", "alpha_oscillation_amplitude")
    out: dict = dict.fromkeys(keys)
    if len(a) < 2:
        return out
    dt = float(t[1] - t[0])
    duration = len(a) * dt
    tv = float(np.sum(np.abs(np.diff(a))) / duration)
    out["alpha_total_variation_per_s"] = tv
    freqs = np.fft.rfftfreq(len(a), dt)
    above = freqs > min_frequency_hz
    if tv < 1e-9 or not above.any() or 1.0 / duration > min_frequency_hz:
        return out
    w = np.hanning(len(a))
    spectrum = np.abs(np.fft.rfft((a - a.mean()) * w)) * 2.0 / np.sum(w)
    k = int(np.argmax(np.where(above, spectrum, -1.0)))
    if spectrum[k] < CHATTER_MIN_AMPLITUDE:
        return out
    out["alpha_dominant_frequency_hz"] = float(freqs[k])
    out["alpha_oscillation_amplitude"] = float(spectrum[k])
    return out


def input_sensitivity(run, unperturbed, window=None, cutoff_hz: float = SENSITIVITY_CUTOFF_HZ) -> float | None:
    """Largest |low-passed α - low-passed α of the same controller's unperturbed run| in ``window`` [1].

    α is the delivered signed recruitment; the filter is a zero-phase 2nd-order Butterworth at
    ``cutoff_hz`` (so the controller's own chattering, which both runs share, does not count). The
    default window runs from the first to the last sample with an external torque, plus 1 s; None
    when ``run`` has no external torque and no window is given.
    """
    from scipy.signal import butter, filtfilt

    res, ref = run.result, unperturbed.result
    if len(res.time) != len(ref.time) or not np.allclose(res.time, ref.time):
        raise ValueError("input_sensitivity: the two runs must share one time grid")
    if window is None:
        pushed = np.nonzero(np.asarray(res.tau_ext, dtype=float) != 0)[0]
        if len(pushed) == 0:
            return None
        window = (float(res.time[pushed[0]]), float(res.time[pushed[-1]]) + 1.0)
    mask = _window_mask(res.time, window)
    a, b = signed_recruitment(res), signed_recruitment(ref)
    _finite("input_sensitivity", a, b)
    fs = 1.0 / float(res.time[1] - res.time[0])
    if not 0 < cutoff_hz < fs / 2:
        raise ValueError(f"cutoff_hz must be within (0, {fs / 2:g}) Hz, got {cutoff_hz!r}")
    num, den = butter(2, cutoff_hz / (fs / 2))
    diff = filtfilt(num, den, a) - filtfilt(num, den, b)
    return float(np.max(np.abs(diff[mask]))) if mask.any() else None


def muscle_metrics(run, plant, unperturbed=None, window=None) -> dict:
    """Every metric above for one run on ``plant`` (a :class:`~fesknee.model.params.Subject`)."""
    out = mechanical_co_contraction(run, (plant.quadriceps.max_force, plant.hamstrings.max_force), window=window)
    out["antagonist_switches_per_s"] = antagonist_switches_per_s(run, window)
    out.update(chattering(run, window))
    out["input_sensitivity"] = input_sensitivity(run, unperturbed) if unperturbed is not None else None
    return out
