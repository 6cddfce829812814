"""Tracking and effort metrics of a closed-loop run (the keys of ``metrics.json``).

A *step* is a jump of the reference (:func:`reference_jumps`; a ramp, a minimum-jerk
move or a sinusoid is tracked, not stepped), and also the start of a run whose angle is
more than the settling band away from the reference (a step from theta0 at t = 0).
Each step is labelled by its time, the angle it starts from and the reference it goes
to, and carries its own settling time, 10-90 % rise time, overshoot, integral of
|error| (IAE) and largest error after the transient (after the angle first reached
the settling band). A run whose state is not finite has no metrics:
:func:`tracking_metrics` raises :class:`NonFiniteRun`, so a diverged run can never
score as perfect. :data:`METRIC_DEFINITIONS` says what every key means.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Protocol, TypedDict

import numpy as np
import numpy.typing as npt

from ..model.state import F_H, F_Q

if TYPE_CHECKING:
    from fesknee.model.params import Subject
    from fesknee.simulation.plants import ExternalPlant
    from fesknee.simulation.result import SimulationResult

FloatArray = npt.NDArray[np.float64]

SETTLING_BAND_DEG = 2.0
"""Band around the reference for the settling time [deg]."""

STEADY_STATE_WINDOW_S = 0.5
"""The steady-state error is the mean |error| over the last this-many seconds of a step [s]."""

CHANNELS = ("quadriceps", "hamstrings")
"""Event sources that are the envelope's (``"quadriceps:current_limit"`` ...)."""

METRIC_DEFINITIONS: dict[str, str] = {
    "rmse_deg": "root mean square of theta - theta_ref over the whole run [deg]",
    "max_abs_error_deg": "largest |theta - theta_ref| over the whole run, the steps themselves included [deg]",
    "max_error_after_transient_deg": "largest |theta - theta_ref| after each step's transient (from the first "
    f"entry into the +-{SETTLING_BAND_DEG:g} deg band to the next step), over the steps [deg]; null if a step "
    "never reached the band",
    "iae_deg_s": "integral of |theta - theta_ref| dt over the steps, from the first step to the end of the run, "
    "as the sum of |error| x sampling period [deg s]; 0 without a step",
    "settling_time_s": f"per step, in order: time from the step until theta stays within +-{SETTLING_BAND_DEG:g} deg "
    "of the reference up to the next step [s]; null if it never does",
    "rise_time_s": "per step, in order: time from 10 % to 90 % of the way from from_deg to to_deg [s]; null if "
    "90 % is never reached before the next step",
    "overshoot_deg": "largest excursion past a step's new reference in the step's direction, over the steps "
    "[deg]; null without a step",
    "steady_state_error_deg": f"largest, over the steps, mean |theta - theta_ref| over the last "
    f"{STEADY_STATE_WINDOW_S:g} s of the step [deg]; null without a step",
    "steps": "one entry per step: time_s, from_deg (the previous reference; theta0 for a step at the start), "
    "to_deg (the new reference) and that step's settling_time_s, rise_time_s, overshoot_deg, iae_deg_s, "
    "max_error_after_transient_deg, steady_state_error_deg",
    "input_saturation_fraction": "fraction of samples where the controller's request reached full recruitment",
    "charge_uC": "total charge delivered, sum over channels of I PW f dt [uC]",
    "co_activation_samples": "samples with both channels stimulated",
    "envelope_clamps": "interventions of the stimulation envelope by 'channel:reason' (current, pulse width, "
    "charge, slew, angle guard, co-contraction); events of other sources are under 'events'",
    "events": "sensor, controller, supervisor and device events by 'source:reason' (not envelope clamps)",
    "solver_failures": "samples where the controller reported a failed optimisation (solver_ok = 0)",
    "sliding_time_s": "per step: time after which |s| stays within 10 % of its peak in that step [s]; null if never",
    "solve_time_ms": "median, p99 and max wall time of the controller's optimisation per step [ms]",
    "time_to_failure_s": "first time [s from the start of the run] the angle leaves the +-5 deg band around the "
    "reference for more than 1 s, counted in each reference segment (between jumps of the reference; a smooth "
    "move is one segment with its hold) from the angle's first entry into the band "
    "(a segment of at least 1 s whose band is never entered fails at its start); null if it never fails "
    "(fatigue scenarios)",
    "fitness_end": "fitness mu of each muscle at the end of the run (1 rested; docs/fatigue.md); null without a "
    "fatigue state",
    "fitness_min": "lowest fitness mu of each muscle during the run; null without a fatigue state",
    "trial_rmse_deg": "per trial, in order: root mean square of theta - theta_ref [deg]; a trial starts where the "
    "reference starts moving towards extension (a step down or the start of a move; and at t = 0 when the run "
    "starts more than 2 deg too flexed) and lasts until the next (fatigue scenarios)",
    "charge_per_trial_uC": "per trial (as for trial_rmse_deg): charge delivered, sum over channels of I PW f dt [uC]",
}
"""What each key of :func:`tracking_metrics` means (written into ``metrics.json``)."""


class NonFiniteRun(ValueError):
    """The simulated state became NaN or infinite: the run has no meaningful metric."""

    def __init__(self, t: float, what: str):
        self.t, self.what = float(t), what
        super().__init__(
            f"the simulation went non-finite at t = {self.t:g} s ({what}): the plant or the controller "
            "diverged, so there is no meaningful result"
        )


_STATE = ("K_q", "K_h", "F_q", "F_h", "theta", "omega")


class Run(Protocol):
    """What the metrics read of a run: its ``result`` (a :class:`~fesknee.simulation.closed_loop.ClosedLoopRun`
    or any object with one); ``info`` and ``events`` are read when present."""

    @property
    def result(self) -> SimulationResult: ...


def check_finite(result: SimulationResult) -> None:
    """Raise :class:`NonFiniteRun` at the first sample where the state, stimulation or time is not finite."""
    bad = ~np.isfinite(result.states).all(axis=1)
    bad |= ~np.isfinite(result.stim.reshape(len(result.time), -1)).all(axis=1)
    bad |= ~np.isfinite(result.time)
    if bad.any():
        k = int(np.argmax(bad))
        cols = [n for n, v in zip(_STATE, result.states[k], strict=True) if not np.isfinite(v)] or ["stimulation"]
        raise NonFiniteRun(result.time[k] if np.isfinite(result.time[k]) else k, ", ".join(cols))


def reference_jumps(ref_deg: npt.ArrayLike) -> list[int]:
    """Indices i where the sampled reference *jumps* (a step) between samples i - 1 and i: it changes, and
    by more than twice as much as between the samples on either side. A ramp, a minimum-jerk move or a
    sinusoid changes by similar amounts from sample to sample: it is tracked, not stepped.

    >>> reference_jumps([90, 90, 45, 45, 45]), reference_jumps([90, 89, 88, 87, 87])
    ([2], [])
    """
    d = np.abs(np.diff(np.asarray(ref_deg, dtype=float)))
    if not len(d):
        return []
    near = np.maximum(np.concatenate(([0.0], d[:-1])), np.concatenate((d[1:], [0.0])))
    return [int(i) + 1 for i in np.where((d > 1e-9) & (d > 2.0 * near))[0]]


def _segments(time: Sequence[float] | FloatArray, ref_deg: npt.ArrayLike) -> list[tuple[int, int]]:
    """(start index, end index) of each reference step after the first sample."""
    change = reference_jumps(ref_deg)
    bounds = list(change) + [len(time)]
    return [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]


def reference_steps(
    time: Sequence[float] | FloatArray,
    theta_deg: Sequence[float] | FloatArray,
    ref_deg: Sequence[float] | FloatArray,
    band_deg: float = SETTLING_BAND_DEG,
) -> list[tuple[int, int, float]]:
    """(start, end, from_deg) of each step: every change of the reference, and the run's start when
    theta(0) is more than ``band_deg`` from the reference (a step from theta0)."""
    steps = [(a, b, float(ref_deg[a - 1])) for a, b in _segments(time, ref_deg)]
    first_end = steps[0][0] if steps else len(time)
    if len(time) and abs(theta_deg[0] - ref_deg[0]) > band_deg:
        steps.insert(0, (0, first_end, float(theta_deg[0])))
    return steps


class StepMetrics(TypedDict):
    """One entry of ``steps`` (:data:`METRIC_DEFINITIONS`)."""

    time_s: float
    from_deg: float
    to_deg: float
    settling_time_s: float | None
    rise_time_s: float | None
    overshoot_deg: float
    iae_deg_s: float
    max_error_after_transient_deg: float | None
    steady_state_error_deg: float


def _step_metrics(
    t: FloatArray,
    dt: FloatArray,
    th: FloatArray,
    ref: FloatArray,
    a: int,
    b: int,
    start_deg: float,
    band_deg: float,
) -> StepMetrics:
    to = float(ref[a])
    e = th[a:b] - ref[a:b]
    ae = np.abs(e)
    ts = t[a:b] - t[a]
    outside = np.where(ae > band_deg)[0]
    if len(outside) == 0:
        settling = 0.0
    elif outside[-1] == b - a - 1:
        settling = None
    else:
        settling = float(round(ts[outside[-1] + 1], 6))
    size = to - start_deg
    direction = np.sign(size)
    progress = (th[a:b] - start_deg) / size if size != 0 else np.ones(b - a)
    i10, i90 = np.where(progress >= 0.1)[0], np.where(progress >= 0.9)[0]
    rise = float(round(ts[i90[0]] - ts[i10[0]], 6)) if len(i90) and len(i10) else None
    inside = np.where(ae <= band_deg)[0]
    after = float(np.max(ae[inside[0] :])) if len(inside) else None
    tail = ts >= ts[-1] - STEADY_STATE_WINDOW_S
    return {
        "time_s": float(round(t[a], 6)),
        "from_deg": round(float(start_deg), 6),
        "to_deg": round(to, 6),
        "settling_time_s": settling,
        "rise_time_s": rise,
        "overshoot_deg": float(np.max(direction * (th[a:b] - to), initial=0.0)) if direction else 0.0,
        "iae_deg_s": float(np.sum(ae * dt[a:b])),
        "max_error_after_transient_deg": after,
        "steady_state_error_deg": float(np.mean(ae[tail])),
    }


def _max_or_none(values: Sequence[float | None]) -> float | None:
    present = [v for v in values if v is not None]
    return float(max(present)) if values and len(present) == len(values) else None


def tracking_metrics(run: Run, band_deg: float = SETTLING_BAND_DEG) -> dict[str, Any]:
    """Metrics of a closed-loop run (``run.result``, ``run.info``, ``run.events``); see :data:`METRIC_DEFINITIONS`.

    Raises :class:`NonFiniteRun` when the run's state is not finite. A run without any step (it starts
    at its constant reference) has an empty ``steps`` list and no settling times.
    """
    res = run.result
    check_finite(res)
    t, th, ref = res.time, res.theta_deg, np.degrees(res.theta_ref)
    if not np.isfinite(ref).all():
        raise ValueError("tracking_metrics needs a finite reference at every sample (a closed-loop run)")
    err = th - ref
    bounds = reference_steps(t, th, ref, band_deg)
    dt = np.diff(t, append=t[-1] + (t[-1] - t[-2] if len(t) > 1 else 0.0))
    steps = [_step_metrics(t, dt, th, ref, a, b, start, band_deg) for a, b, start in bounds]
    events = getattr(run, "events", None)
    clamps: dict[str, int]
    others: dict[str, int]
    if events is None:  # an object with only the envelope's counts
        clamps, others = dict(getattr(run, "envelope_clamps", {}) or {}), {}
    else:
        clamps, others = {}, {}
        for _, e in events:
            bucket = clamps if e.split(":", 1)[0] in CHANNELS else others
            bucket[e] = bucket.get(e, 0) + 1
    info = getattr(run, "info", {}) or {}
    metrics: dict[str, Any] = {
        "rmse_deg": float(np.sqrt(np.mean(err**2))),
        "max_abs_error_deg": float(np.max(np.abs(err))),
        "max_error_after_transient_deg": _max_or_none([s["max_error_after_transient_deg"] for s in steps]),
        "iae_deg_s": float(sum(s["iae_deg_s"] for s in steps)),
        "settling_time_s": [s["settling_time_s"] for s in steps],
        "rise_time_s": [s["rise_time_s"] for s in steps],
        "overshoot_deg": _max_or_none([s["overshoot_deg"] for s in steps]),
        "steady_state_error_deg": _max_or_none([s["steady_state_error_deg"] for s in steps]),
        "steps": steps,
        "input_saturation_fraction": float(np.mean(np.nan_to_num(info.get("saturated", np.zeros(len(t)))))),
        "envelope_clamps": clamps,
        "events": others,
        "charge_uC": charge_uC(res),
        "co_activation_samples": int(np.sum((res.stim[:, 0, 0] > 0) & (res.stim[:, 1, 0] > 0))),
    }
    if "solver_ok" in info:
        ok = np.asarray(info["solver_ok"], dtype=float)
        metrics["solver_failures"] = int(np.sum(np.isfinite(ok) & (ok != 1.0)))
    if "s" in res.extra:
        metrics["sliding_time_s"] = sliding_times(t, res.extra["s"], ref, theta_deg=th)
    if "solve_time_ms" in info:
        st = np.asarray(info["solve_time_ms"], dtype=float)
        st = st[np.isfinite(st)]
        if len(st):
            metrics["solve_time_ms"] = {
                "median": float(np.median(st)),
                "p99": float(np.percentile(st, 99)),
                "max": float(np.max(st)),
            }
    return metrics


def charge_uC(result: SimulationResult) -> float:
    """Total charge delivered [uC]: sum over channels of I * PW * f * Ts."""
    dt = np.diff(result.time, append=result.time[-1])
    s = result.stim
    return float(np.sum(s[:, :, 0] * s[:, :, 1] * 1e-3 * s[:, :, 2] * dt[:, None]))


SLIDING_BAND = 0.1
"""Fraction of the step's peak |s| that counts as 'on the sliding surface'."""


def sliding_times(
    time: FloatArray,
    s: FloatArray,
    ref_deg: FloatArray,
    band: float = SLIDING_BAND,
    theta_deg: FloatArray | None = None,
) -> list[float | None]:
    """Per reference step: time after which |s| stays within ``band`` x its peak in that step.

    With ``theta_deg`` the steps are those of :func:`reference_steps` (a start away from the reference
    included), as in :func:`tracking_metrics`; without, the changes of the reference only."""
    if theta_deg is None:
        bounds = _segments(time, ref_deg)
    else:
        bounds = [(a, b) for a, b, _ in reference_steps(time, theta_deg, ref_deg)]
    out = []
    for a, b in bounds:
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


def _window_mask(time: npt.ArrayLike, window: tuple[float, float] | None) -> npt.NDArray[np.bool_]:
    time = np.asarray(time, dtype=float)
    if window is None:
        return np.ones(len(time), dtype=bool)
    t0, t1 = window
    if not (np.isfinite(t0) and np.isfinite(t1) and t1 > t0):
        raise ValueError(f"window must be (t0, t1) with t0 < t1 [s], got {window!r}")
    return (time >= t0) & (time < t1)


def _finite(name: str, *arrays: npt.ArrayLike) -> None:
    for a in arrays:
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name}: the run has non-finite signals, so the metric has no meaning")


def signed_recruitment(result: SimulationResult) -> FloatArray:
    """(n,) delivered recruitment, quadriceps minus hamstrings (> 0 extends, < 0 flexes) [1]."""
    quadriceps: FloatArray = np.asarray(result.alpha[:, 0], dtype=float)
    hamstrings: FloatArray = np.asarray(result.alpha[:, 1], dtype=float)
    return quadriceps - hamstrings


def mechanical_co_contraction(
    run: Run,
    max_force: tuple[float, float],
    fraction: float = CO_CONTRACTION_FRACTION,
    window: tuple[float, float] | None = None,
) -> dict[str, float]:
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
    fq, fh = np.asarray(res.states[:, F_Q], dtype=float), np.asarray(res.states[:, F_H], dtype=float)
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


def antagonist_switches_per_s(run: Run, window: tuple[float, float] | None = None) -> float | None:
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


def chattering(
    run: Run, window: tuple[float, float] | None = None, min_frequency_hz: float = CHATTER_MIN_FREQUENCY_HZ
) -> dict[str, float | None]:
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
    out: dict[str, float | None] = dict.fromkeys(keys)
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


def input_sensitivity(
    run: Run,
    unperturbed: Run,
    window: tuple[float, float] | None = None,
    cutoff_hz: float = SENSITIVITY_CUTOFF_HZ,
) -> float | None:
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


def muscle_metrics(
    run: Run, plant: Subject | ExternalPlant, unperturbed: Run | None = None, window: tuple[float, float] | None = None
) -> dict[str, float | None]:
    """Every metric above for one run on ``plant`` (a :class:`~fesknee.model.params.Subject`, or an external
    plant: its channels' summed maximal isometric forces ``max_force``)."""
    from fesknee.model.params import Subject

    f0 = (plant.quadriceps.max_force, plant.hamstrings.max_force) if isinstance(plant, Subject) else plant.max_force
    out: dict[str, float | None] = dict(mechanical_co_contraction(run, f0, window=window))
    out["antagonist_switches_per_s"] = antagonist_switches_per_s(run, window)
    out.update(chattering(run, window))
    out["input_sensitivity"] = input_sensitivity(run, unperturbed) if unperturbed is not None else None
    return out


# ---------------------------------------------------------------- fatigue scenarios

FAILURE_BAND_DEG = 5.0
"""Half-width of the band around a hold target the angle must stay in [deg] (time to failure)."""

FAILURE_TIME_S = 1.0
"""Longest excursion out of the band that is not yet a failure [s]."""


def _excursion_failure(
    t: FloatArray, dt: FloatArray, err: FloatArray, a: int, b: int, band_deg: float, hold_s: float
) -> float | None:
    """Time of the first failure in the segment [a, b), or None (see ``time_to_failure_s``)."""
    out = err[a:b] > band_deg
    inside = np.flatnonzero(~out)
    seg_end = t[b - 1] + dt[b - 1]
    if len(inside) == 0:
        return float(t[a]) if seg_end - t[a] > hold_s else None
    k = inside[0]
    while k < b - a:
        nxt = np.flatnonzero(out[k:])
        if len(nxt) == 0:
            return None
        start = k + nxt[0]
        back = np.flatnonzero(~out[start:])
        end_t = t[a + start + back[0]] if len(back) else seg_end
        if end_t - t[a + start] > hold_s + 1e-9:
            return float(t[a + start])
        if not len(back):
            return None
        k = start + back[0]
    return None


MIN_TRIAL_S = 1.0
"""Shortest trial [s]: a start closer than this to the previous one belongs to the same trial."""


def _jumps(ref_deg: npt.ArrayLike) -> list[int]:
    """Indices where the sampled reference jumps (a step): it changes, by more than twice as much as
    between the samples on either side (a smooth move changes by similar amounts: no segment boundary)."""
    d = np.abs(np.diff(np.asarray(ref_deg, dtype=float)))
    if not len(d):
        return []
    near = np.maximum(np.concatenate(([0.0], d[:-1])), np.concatenate((d[1:], [0.0])))
    return [int(i) + 1 for i in np.flatnonzero((d > 1e-9) & (d > 2.0 * near))]


def time_to_failure(
    time: npt.ArrayLike,
    theta_deg: npt.ArrayLike,
    ref_deg: npt.ArrayLike,
    band_deg: float = FAILURE_BAND_DEG,
    hold_s: float = FAILURE_TIME_S,
) -> float | None:
    """The first time [s] the angle leaves ``band_deg`` around the reference for more than ``hold_s``
    (``METRIC_DEFINITIONS['time_to_failure_s']``), or None if it never does.

    >>> t = np.arange(0, 10, 0.01)
    >>> th = np.where(t < 6.0, 45.0, 52.0)          # held, then 7 deg off from 6 s
    >>> time_to_failure(t, th, np.full_like(t, 45.0))
    6.0
    >>> time_to_failure(t, np.where((t > 6) & (t < 6.5), 52.0, 45.0), np.full_like(t, 45.0)) is None
    True
    """
    t = np.asarray(time, dtype=float)
    th, ref = np.asarray(theta_deg, dtype=float), np.asarray(ref_deg, dtype=float)
    if not (np.isfinite(th).all() and np.isfinite(ref).all()):
        raise ValueError("time_to_failure needs a finite angle and reference at every sample")
    if len(t) < 2:
        return None
    dt = np.diff(t, append=t[-1] + (t[-1] - t[-2]))
    err = np.abs(th - ref)
    bounds = _jumps(ref)
    for a, b in zip([0, *bounds], [*bounds, len(t)], strict=True):
        f = _excursion_failure(t, dt, err, a, b, band_deg, hold_s)
        if f is not None:
            return round(f, 6)
    return None


def trial_starts(
    time: npt.ArrayLike, theta_deg: npt.ArrayLike, ref_deg: npt.ArrayLike, band_deg: float = SETTLING_BAND_DEG
) -> list[int]:
    """Sample indices where a trial starts: where the reference starts moving towards extension (theta_ref
    decreasing after a sample where it was not: a step down, or the start of a move), and 0 when the run
    starts more than ``band_deg`` flexed past the reference; a start less than :data:`MIN_TRIAL_S` after the
    previous one is part of its trial."""
    th, ref = np.asarray(theta_deg, dtype=float), np.asarray(ref_deg, dtype=float)
    t = np.asarray(time, dtype=float)
    drop = np.diff(ref) < -1e-9  # the reference moving towards extension; a trial starts where that begins
    found = [int(i) + 1 for i in np.flatnonzero(drop & ~np.concatenate([[False], drop[:-1]]))]
    if len(th) and th[0] - ref[0] > band_deg:
        found.insert(0, 0)
    starts: list[int] = []
    for i in found:  # a start within MIN_TRIAL_S of the previous one belongs to the same trial
        if not starts or t[i] - t[starts[-1]] >= MIN_TRIAL_S - 1e-9:
            starts.append(i)
    return starts


def trial_rmse(time: npt.ArrayLike, theta_deg: npt.ArrayLike, ref_deg: npt.ArrayLike) -> list[float]:
    """RMSE of theta - theta_ref [deg] over each trial (:func:`trial_starts`), in order.

    >>> t = np.arange(0, 12, 0.01)
    >>> ref = np.where((t % 6) < 3, 30.0, 90.0)
    >>> [round(e, 3) for e in trial_rmse(t, ref + np.where(t < 6, 3.0, 1.0), ref)]
    [3.0, 1.0]
    """
    th, ref = np.asarray(theta_deg, dtype=float), np.asarray(ref_deg, dtype=float)
    starts = trial_starts(time, th, ref)
    ends = [*starts[1:], len(th)]
    return [float(np.sqrt(np.mean((th[a:b] - ref[a:b]) ** 2))) for a, b in zip(starts, ends, strict=True)]


def fatigue_metrics(run: Run) -> dict[str, Any]:
    """The fatigue scenarios' metrics of a closed-loop run: ``time_to_failure_s``, ``fitness_end``,
    ``fitness_min``, ``trial_rmse_deg``, ``charge_per_trial_uC`` (:data:`METRIC_DEFINITIONS`).

    Raises :class:`NonFiniteRun` when the run's state is not finite.
    """
    res = run.result
    check_finite(res)
    t, th, ref = res.time, res.theta_deg, np.degrees(res.theta_ref)
    fit = getattr(res, "fitness", None)
    if fit is not None and not np.isfinite(fit).all():
        raise NonFiniteRun(t[int(np.argmax(~np.isfinite(fit).all(axis=1)))], "fitness")
    starts = trial_starts(t, th, ref)
    ends = [*starts[1:], len(t)]
    dt = np.diff(t, append=t[-1])
    q = res.stim[:, :, 0] * res.stim[:, :, 1] * 1e-3 * res.stim[:, :, 2] * dt[:, None]
    return {
        "time_to_failure_s": time_to_failure(t, th, ref),
        "fitness_end": None if fit is None else dict(zip(CHANNELS, map(float, fit[-1]), strict=True)),
        "fitness_min": None if fit is None else dict(zip(CHANNELS, map(float, fit.min(axis=0)), strict=True)),
        "trial_rmse_deg": trial_rmse(t, th, ref),
        "charge_per_trial_uC": [float(q[a:b].sum()) for a, b in zip(starts, ends, strict=True)],
    }
