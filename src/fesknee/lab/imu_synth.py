"""Synthetic IMUs on the thigh and the shank of a seated knee, from a knee-angle trajectory.

:func:`synthesize` turns a knee flexion trajectory -- a simulated knee run, or any angles -- into
what two IMUs strapped on the segments would send: per segment, the gyroscope [deg/s] and the
accelerometer [g] (and, with ``magnetometer``, the earth's field [uT]) in each sensor's own frame,
with a gyroscope bias, white noise on every channel and a sensor misaligned on its segment.

Geometry (the chapter's seated knee; world frame north-west-up, x forward, y to the subject's left,
z up): the thigh lies still along +x; the knee axis is +y; the shank hangs from the knee, its
direction ``(cos theta, 0, -sin theta)`` at flexion ``theta`` (90 deg: hanging, 0 deg: extended), so
that the shank's frame is the thigh's rotated by ``theta`` about y. Each IMU's x axis points along
its segment (distally), y along the knee axis; the shank IMU sits ``shank_imu_m`` below the knee.
The shank's specific force is ``r theta'' (-sin, 0, -cos) + r theta'^2 (-cos, 0, sin) + g`` (the
tangential and centripetal accelerations on top of gravity), seen in the sensor frame; the thigh's is
gravity alone. A misaligned sensor's frame is its segment's rotated by a fixed rotation of
``misalign_deg`` about a random axis (seeded).

Examples
--------
>>> import numpy as np
>>> t = np.arange(0, 1, 0.01)
>>> imu = synthesize(t, np.radians(90 - 30 * t), seed=0, gyro_bias_deg_s=0.0, gyro_noise_deg_s=0.0,
...                  acc_noise_g=0.0, misalign_deg=0.0)
>>> np.round(imu["shank"].gyro[50], 3).tolist(), np.round(imu["thigh"].acc[0], 3).tolist()
([0.0, -30.0, 0.0], [0.0, 0.0, 1.0])
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = ["IMUData", "IMUGenerator", "synthesize", "G", "FIELD_UT"]

G = 9.80665
"""Standard gravity [m/s^2] (an accelerometer at rest reads 1 g)."""

FIELD_UT = (20.0, 0.0, -44.0)
"""The earth's magnetic field in the world frame [uT] (north and down components of a mid latitude)."""


@dataclass(frozen=True)
class IMUData:
    """One IMU's samples: ``time`` (n,) [s], ``gyro`` (n, 3) [deg/s], ``acc`` (n, 3) [g], ``mag``
    (n, 3) [uT] or ``None``, in the sensor's own frame."""

    time: np.ndarray
    gyro: np.ndarray
    acc: np.ndarray
    mag: np.ndarray | None = None

    def rows(self) -> np.ndarray:
        """(n, 7 or 10): time, gyro, acc[, mag] -- one line of an IMU stream per sample."""
        parts = [self.time[:, None], self.gyro, self.acc] + ([self.mag] if self.mag is not None else [])
        return np.hstack(parts)


def synthesize(
    time: np.ndarray,
    theta: np.ndarray,
    seed: int = 0,
    gyro_bias_deg_s: float = 0.5,
    gyro_noise_deg_s: float = 0.2,
    acc_noise_g: float = 0.005,
    misalign_deg: float = 5.0,
    shank_imu_m: float = 0.2,
    magnetometer: bool = False,
    mag_noise_ut: float = 0.5,
) -> dict[str, IMUData]:
    """The thigh's and the shank's IMU samples for the knee flexion ``theta`` [rad] at ``time`` [s]
    (see the module docstring); each gyroscope axis has a bias of +-``gyro_bias_deg_s`` (random sign)."""
    t = np.asarray(time, dtype=float)
    th = np.asarray(theta, dtype=float)
    if t.ndim != 1 or th.shape != t.shape or len(t) < 3 or not np.all(np.diff(t) > 0):
        raise ValueError("time and theta must be 1-D, of one length >= 3, time strictly increasing")
    rng = np.random.default_rng(seed)
    omega = np.gradient(th, t)
    alpha = np.gradient(omega, t)
    n = len(t)
    zero = np.zeros(n)
    world_f = np.array([0.0, 0.0, G])  # specific force of a body at rest in a north-west-up frame
    segments = {
        "thigh": (Rotation.identity(n), np.zeros((n, 3)), np.tile(world_f, (n, 1))),
        "shank": (
            Rotation.from_rotvec(np.column_stack([zero, th, zero])),
            np.column_stack([zero, omega, zero]),  # the shank turns about the knee axis y
            shank_imu_m * alpha[:, None] * np.column_stack([-np.sin(th), zero, -np.cos(th)])
            + shank_imu_m * (omega**2)[:, None] * np.column_stack([-np.cos(th), zero, np.sin(th)])
            + world_f,
        ),
    }
    out = {}
    for name, (seg, w_seg, f_world) in segments.items():
        axis = rng.normal(size=3)
        mis = Rotation.from_rotvec(np.radians(misalign_deg) * axis / np.linalg.norm(axis))
        sensor = seg * mis  # the sensor's frame in the world
        gyro = mis.inv().apply(np.degrees(w_seg))  # body rates: the segment's, seen in the sensor frame
        gyro = gyro + gyro_bias_deg_s * rng.choice([-1.0, 1.0], size=3) + gyro_noise_deg_s * rng.normal(size=(n, 3))
        acc = sensor.inv().apply(f_world) / G + acc_noise_g * rng.normal(size=(n, 3))
        mag = None
        if magnetometer:
            mag = sensor.inv().apply(np.tile(FIELD_UT, (n, 1))) + mag_noise_ut * rng.normal(size=(n, 3))
        out[name] = IMUData(t.copy(), gyro, acc, mag)
    return out


class IMUGenerator:
    """:func:`synthesize` one sample at a time (a streaming emulator): the misalignments and biases
    are drawn once from ``seed``; :meth:`sample` gives each segment's (gyro [deg/s], acc [g])."""

    def __init__(
        self,
        seed: int = 0,
        gyro_bias_deg_s: float = 0.5,
        gyro_noise_deg_s: float = 0.2,
        acc_noise_g: float = 0.005,
        misalign_deg: float = 5.0,
        shank_imu_m: float = 0.2,
    ):
        self.rng = np.random.default_rng(seed)
        self.noise = (gyro_noise_deg_s, acc_noise_g)
        self.r = shank_imu_m
        self.mis, self.bias = {}, {}
        for name in ("thigh", "shank"):
            axis = self.rng.normal(size=3)
            self.mis[name] = Rotation.from_rotvec(np.radians(misalign_deg) * axis / np.linalg.norm(axis))
            self.bias[name] = gyro_bias_deg_s * self.rng.choice([-1.0, 1.0], size=3)

    def sample(self, theta: float, omega: float, alpha: float) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """The two IMUs at knee flexion ``theta`` [rad], rate ``omega`` [rad/s], acceleration ``alpha`` [rad/s^2]."""
        s, c, r = np.sin(theta), np.cos(theta), self.r
        g = np.array([0.0, 0.0, G])
        f_shank = r * alpha * np.array([-s, 0.0, -c]) + r * omega**2 * np.array([-c, 0.0, s]) + g
        segs = {
            "thigh": (Rotation.identity(), np.zeros(3), g),
            "shank": (Rotation.from_rotvec([0.0, theta, 0.0]), np.array([0.0, omega, 0.0]), f_shank),
        }
        out = {}
        for name, (seg, w, f) in segs.items():
            mis = self.mis[name]
            gyro = mis.inv().apply(np.degrees(w)) + self.bias[name] + self.noise[0] * self.rng.normal(size=3)
            acc = (seg * mis).inv().apply(f) / G + self.noise[1] * self.rng.normal(size=3)
            out[name] = (gyro, acc)
        return out
