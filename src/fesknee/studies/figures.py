"""Matplotlib figures of simulation results (computing and plotting stay apart)."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure


def plot_trajectory(result, title: str = "", others: dict | None = None, path=None):
    """Angle (with reference), forces and stimulation currents against time; optionally saved."""
    fig = Figure(figsize=(8, 7.5))  # no pyplot: no backend switch, nothing left open
    axes = fig.subplots(3, 1, sharex=True)
    ax = axes[0]
    ax.plot(result.time, result.theta_deg, label="θ", color="C0")
    if np.any(np.isfinite(result.theta_ref)):
        ax.plot(result.time, np.degrees(result.theta_ref), "--", color="k", lw=1, label="θ_d")
    for i, (name, other) in enumerate((others or {}).items()):
        ax.plot(other.time, other.theta_deg, ":", color=f"C{i + 3}", label=f"θ ({name})")
    ax.set_ylabel("knee flexion [deg]")
    ax.invert_yaxis()
    ax.legend(loc="best", fontsize=8)
    ax = axes[1]
    ax.plot(result.time, result.force_q, label="F_q", color="C1")
    ax.plot(result.time, result.force_h, label="F_h", color="C2")
    for i, (name, other) in enumerate((others or {}).items()):
        ax.plot(other.time, other.force_q, ":", color=f"C{i + 3}", label=f"F_q ({name})")
    ax.set_ylabel("force [N]")
    ax.legend(loc="best", fontsize=8)
    ax = axes[2]
    ax.step(result.time, result.stim[:, 0, 0], where="post", label="I_q", color="C1")
    ax.step(result.time, result.stim[:, 1, 0], where="post", label="I_h", color="C2")
    ax.set_ylabel("current [mA]")
    ax.set_xlabel("time [s]")
    ax.legend(loc="best", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig
