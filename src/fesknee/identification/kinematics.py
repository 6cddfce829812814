"""Knee kinematics from three markers: angle, thigh inclination, filtering, derivatives, release.

Conventions (docs/conventions.md): the knee angle ``theta`` is a flexion angle, 0 deg when
hip, knee and ankle markers are aligned (full extension) and about 90 deg when a
seated subject's shank hangs. The lab's vertical is ``+z`` (Vicon's default) unless
told otherwise.

Examples
--------
>>> import numpy as np
>>> hip = np.array([[-400.0, 0, 500]]); knee = np.array([[0.0, 0, 500]])
>>> ankle = np.array([[0.0, 0, 70]])       # shank hanging straight down
>>> float(knee_angle(hip, knee, ankle)[0])
90.0
>>> abs(float(thigh_inclination(hip, knee)[0]))  # thigh horizontal
0.0
"""

from __future__ import annotations

import numpy as np
from scipy.signal import butter, filtfilt

__all__ = [
    "knee_angle",
    "thigh_inclination",
    "shank_angle_to_vertical",
    "lowpass",
    "derivatives",
    "detect_release",
    "DEFAULT_CUTOFF_HZ",
]

DEFAULT_CUTOFF_HZ = 5.0
"""Default low-pass cutoff [Hz]; see :func:`lowpass` and ``docs/identification.md`` for why."""


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _up(up) -> np.ndarray:
    u = np.asarray(up, dtype=float)
    return u / np.linalg.norm(u)


def knee_angle(hip, knee, ankle) -> np.ndarray:
    """Knee flexion angle [deg] from hip, knee and ankle marker positions.

    The angle between the thigh direction (hip to knee) and the shank direction
    (knee to ankle): 0 when the three markers are aligned, growing with flexion.
    It is signed in the sagittal plane (negative past full extension) when the
    plane is well defined by the trial's own motion; see :func:`_sagittal_normal`.

    Parameters
    ----------
    hip, knee, ankle : (n, 3) arrays, any one length unit

    Returns
    -------
    (n,) array of knee flexion angles [deg]

    Examples
    --------
    >>> import numpy as np
    >>> h, k = np.array([[-1.0, 0, 0]]), np.array([[0.0, 0, 0]])
    >>> a = np.array([[np.cos(np.radians(-60)), 0, np.sin(np.radians(-60))]])
    >>> round(float(knee_angle(h, k, a)[0]), 6)
    60.0
    """
    hip, knee, ankle = (np.atleast_2d(np.asarray(a, dtype=float)) for a in (hip, knee, ankle))
    thigh = _unit(knee - hip)
    shank = _unit(ankle - knee)
    cos = np.clip(np.sum(thigh * shank, axis=1), -1.0, 1.0)
    sin = np.linalg.norm(np.cross(thigh, shank), axis=1)
    normal = _sagittal_normal(thigh, shank)
    if normal is not None:
        sin = np.cross(thigh, shank) @ normal
    return np.degrees(np.arctan2(sin, cos))


def _sagittal_normal(thigh: np.ndarray, shank: np.ndarray) -> np.ndarray | None:
    """Unit normal of the plane of motion, oriented so that flexion is positive.

    The mean of thigh x shank over the frames where the knee is clearly flexed
    (> 10 deg); ``None`` when no frame is (then the unsigned angle is used).
    """
    c = np.cross(thigh, shank)
    norm = np.linalg.norm(c, axis=1)
    good = norm > np.sin(np.radians(10))
    if not np.any(good):
        return None
    n = np.mean(c[good] / norm[good, None], axis=0)
    if np.linalg.norm(n) < 0.5:
        return None
    return n / np.linalg.norm(n)


def thigh_inclination(hip, knee, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Thigh inclination below the horizontal [deg]: positive when the hip is above the knee.

    With the thigh inclined by ``alpha``, a hanging shank rests at a knee angle of
    ``90 - alpha`` and gravity's torque is ``m g l cos(theta + alpha)``.

    Examples
    --------
    >>> import numpy as np
    >>> round(float(thigh_inclination([[0, 0, 100.0]], [[100.0, 0, 0]])[0]), 6)
    45.0
    """
    hip, knee = np.atleast_2d(np.asarray(hip, float)), np.atleast_2d(np.asarray(knee, float))
    d = _unit(knee - hip)
    return np.degrees(np.arcsin(np.clip(-(d @ _up(up)), -1.0, 1.0))) + 0.0


def shank_angle_to_vertical(knee, ankle, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Unsigned angle [deg] between the shank (knee to ankle) and the downward vertical.

    Examples
    --------
    >>> round(float(shank_angle_to_vertical([[0, 0, 0.0]], [[0, 0, -1.0]])[0]), 6)
    0.0
    """
    knee, ankle = np.atleast_2d(np.asarray(knee, float)), np.atleast_2d(np.asarray(ankle, float))
    d = _unit(ankle - knee)
    return np.degrees(np.arccos(np.clip(-(d @ _up(up)), -1.0, 1.0)))


def lowpass(x, rate: float, cutoff: float = DEFAULT_CUTOFF_HZ, order: int = 4) -> np.ndarray:
    """Zero-phase Butterworth low-pass filter (``scipy.signal.butter`` + ``filtfilt``).

    ``filtfilt`` runs the filter forwards and backwards: no phase lag, and the
    magnitude response is squared, so the effective order is ``2 * order``.

    Parameters
    ----------
    x : (n,) samples
    rate : sampling rate [Hz]
    cutoff : -3 dB frequency of the single pass [Hz], below ``rate / 2``
    order : Butterworth order of the single pass

    Examples
    --------
    >>> import numpy as np
    >>> t = np.arange(0, 10, 0.02)
    >>> y = lowpass(np.sin(2 * np.pi * 1.2 * t) + np.sin(2 * np.pi * 20 * t), 50.0)
    >>> bool(np.max(np.abs(y[50:-50] - np.sin(2 * np.pi * 1.2 * t[50:-50]))) < 0.01)
    True
    """
    x = np.asarray(x, dtype=float)
    if not 0 < cutoff < rate / 2:
        raise ValueError(f"filter cutoff must be between 0 and rate/2 = {rate / 2:g} Hz, got {cutoff:g} Hz")
    b, a = butter(order, cutoff / (rate / 2))
    padlen = min(3 * max(len(a), len(b)) * 4, len(x) - 1)
    return filtfilt(b, a, x, padtype="odd", padlen=padlen, method="pad")


def derivatives(x, rate: float) -> tuple[np.ndarray, np.ndarray]:
    """First and second time derivatives by five-point central differences.

    Fourth-order accurate: at 50 Hz the error on a 1.2 Hz swing is below 1e-4
    relative (the three-point stencil's is about 4e-3 on the velocity and 2e-3 on
    the acceleration, enough to bias K_e noticeably). The two samples at each end
    use lower-order one-sided stencils (``numpy.gradient``).

    Examples
    --------
    >>> import numpy as np
    >>> t = np.arange(0, 2, 0.02)
    >>> v, a = derivatives(t**3, 50.0)
    >>> bool(np.allclose(v[2:-2], 3 * t[2:-2]**2)), bool(np.allclose(a[2:-2], 6 * t[2:-2]))
    (True, True)
    """
    x = np.asarray(x, dtype=float)
    h = 1.0 / rate
    v = np.gradient(x, h, edge_order=2)
    a = np.gradient(v, h, edge_order=2)
    if len(x) >= 5:
        v[2:-2] = (x[:-4] - 8 * x[1:-3] + 8 * x[3:-1] - x[4:]) / (12 * h)
        a[2:-2] = (-x[:-4] + 16 * x[1:-3] - 30 * x[2:-2] + 16 * x[3:-1] - x[4:]) / (12 * h * h)
    return v, a


def detect_release(
    time, theta_deg, rate: float, cutoff: float = DEFAULT_CUTOFF_HZ, min_swing_deg: float = 10.0
) -> float:
    """Time [s] when the shank is let go: the start of the first large swing.

    The first sample where the filtered angular speed exceeds half its maximum
    is inside the first swing; going back from there, the release is the last
    sample where the speed was below ``max(5 deg/s, 3 % of the peak)`` (the
    shank held still by the operator). Raises :class:`ValueError` when the angle
    never swings by ``min_swing_deg``.

    Examples
    --------
    >>> import numpy as np
    >>> t = np.arange(0, 6, 0.02)
    >>> th = np.where(t < 1, 45.0, 90 - 45 * np.cos(7.4 * (t - 1)) * np.exp(-0.3 * (t - 1)))
    >>> round(detect_release(t, th, 50.0), 1)
    1.0
    """
    time = np.asarray(time, float)
    th = lowpass(theta_deg, rate, cutoff)
    speed = np.abs(derivatives(th, rate)[0])
    if np.ptp(th) < min_swing_deg:
        raise ValueError(
            f"no release found: the knee angle moves by only {np.ptp(th):.1f} deg "
            f"(a pendulum test swings by tens of degrees); give --release-time-s if this is expected"
        )
    peak = speed.max()
    first = int(np.argmax(speed > 0.5 * peak))
    still = max(5.0, 0.03 * peak)
    before = np.nonzero(speed[:first] < still)[0]
    if len(before) == 0:
        raise ValueError(
            "no release found: the shank is already moving at the start of the recording "
            "(no still phase before the first swing); give --release-time-s"
        )
    return float(time[before[-1]])
