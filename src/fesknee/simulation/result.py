"""One result object with named signals, convertible to a pandas DataFrame."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..model.state import F_H, F_Q, K_H, K_Q, OMEGA, THETA

TRAJECTORY_COLUMNS = (
    "t_s",
    "theta_deg",
    "theta_ref_deg",
    "omega_deg_s",
    "F_q_N",
    "F_h_N",
    "alpha_q",
    "alpha_h",
    "I_q_mA",
    "I_h_mA",
    "PW_q_us",
    "PW_h_us",
)
"""Columns of ``trajectory.csv``, in order."""

FITNESS_COLUMNS = ("fitness_q", "fitness_h")
"""Columns added to ``trajectory.csv`` after :data:`TRAJECTORY_COLUMNS` when the plant fatigued: the
muscles' fitness mu [1] (``docs/fatigue.md``)."""


@dataclass(frozen=True)
class SimulationResult:
    """Signals sampled at ``time``.

    Attributes
    ----------
    time : (n,) [s]
    states : (n, 6) full-model state (K_q, K_h, F_q, F_h, theta [rad], omega [rad/s])
    stim : (n, 2, 3) command held from each sample: (quadriceps, hamstrings) x (mA, us, Hz)
    alpha : (n, 2) recruitment of the command (quadriceps, hamstrings)
    theta_ref : (n,) reference [rad], NaN where there is none
    tau_ext : (n,) external torque [N m]
    extra : further named (n,) signals (for instance ``s``, the sliding variable)
    fitness : (n, 2) fitness mu of (quadriceps, hamstrings) when the plant fatigued, else None
    """

    time: np.ndarray
    states: np.ndarray
    stim: np.ndarray
    alpha: np.ndarray
    theta_ref: np.ndarray
    tau_ext: np.ndarray
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    fitness: np.ndarray | None = None

    @property
    def theta_deg(self) -> np.ndarray:
        """Knee flexion angle [deg]."""
        theta: np.ndarray = np.degrees(self.states[:, THETA])
        return theta

    @property
    def omega_deg_s(self) -> np.ndarray:
        """Knee angular velocity [deg/s]."""
        omega: np.ndarray = np.degrees(self.states[:, OMEGA])
        return omega

    @property
    def force_q(self) -> np.ndarray:
        """Quadriceps force F_c [N]."""
        return self.states[:, F_Q]

    @property
    def force_h(self) -> np.ndarray:
        """Hamstrings force F_c [N]."""
        return self.states[:, F_H]

    def trajectory_frame(self) -> pd.DataFrame:
        """The columns of :data:`TRAJECTORY_COLUMNS` (``theta_ref_deg`` NaN where none), then
        :data:`FITNESS_COLUMNS` when the plant fatigued."""
        df = pd.DataFrame(
            {
                "t_s": self.time,
                "theta_deg": self.theta_deg,
                "theta_ref_deg": np.degrees(self.theta_ref),
                "omega_deg_s": self.omega_deg_s,
                "F_q_N": self.force_q,
                "F_h_N": self.force_h,
                "alpha_q": self.alpha[:, 0],
                "alpha_h": self.alpha[:, 1],
                "I_q_mA": self.stim[:, 0, 0],
                "I_h_mA": self.stim[:, 1, 0],
                "PW_q_us": self.stim[:, 0, 1],
                "PW_h_us": self.stim[:, 1, 1],
            },
            columns=list(TRAJECTORY_COLUMNS),
        )
        if self.fitness is not None:
            df["fitness_q"], df["fitness_h"] = self.fitness[:, 0], self.fitness[:, 1]
        return df

    def to_pandas(self) -> pd.DataFrame:
        """All signals: the trajectory columns, K_c, frequencies, tau_ext and the extras."""
        df = self.trajectory_frame()
        df["K_q_N_m"] = self.states[:, K_Q]
        df["K_h_N_m"] = self.states[:, K_H]
        df["f_q_Hz"] = self.stim[:, 0, 2]
        df["f_h_Hz"] = self.stim[:, 1, 2]
        df["tau_ext_N_m"] = self.tau_ext
        for k, v in self.extra.items():
            df[k] = v
        return df

    def write_csv(self, path: str | Path, extra_columns: tuple[str, ...] = ()) -> None:
        """Write the trajectory columns (plus named extras) sampled as stored."""
        df = self.trajectory_frame()
        for k in extra_columns:
            df[k] = self.extra[k]
        df.to_csv(path, index=False, float_format="%.6g", na_rep="")

    def resample(self, every: int) -> SimulationResult:
        """Every ``every``-th sample (for instance 1 kHz -> 100 Hz with ``every=10``)."""
        sl = slice(None, None, every)
        return SimulationResult(
            self.time[sl],
            self.states[sl],
            self.stim[sl],
            self.alpha[sl],
            self.theta_ref[sl],
            self.tau_ext[sl],
            {k: v[sl] for k, v in self.extra.items()},
            None if self.fitness is None else self.fitness[sl],
        )
