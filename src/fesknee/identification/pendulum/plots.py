"""Figures of identification results (the chapter's Fig. 4: measured against re-simulated)."""

from __future__ import annotations

import numpy as np

__all__ = ["plot_pendulum_fit"]


def plot_pendulum_fit(result: dict, path, title: str = "") -> None:
    """Measured knee angle against the re-simulated one for each fitted structure; error below.

    ``result`` is the dict returned by :func:`fesknee.identification.workflow.identify_recording`
    (keys ``fit``, ``fits``, ``recording``). Writes a PNG to ``path`` (a file name or a binary
    file object). A figure object of its own (no pyplot, no backend switched).
    """
    from ..._figure import subplots

    rec, chosen, fits = result["recording"], result["fit"], result["fits"]
    fig, (ax, axe) = subplots(2, 1, figsize=(9, 6), sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    ax.plot(rec.time, rec.theta_deg, ".", ms=2.5, color="0.35", label="measured (markers)")
    for name, f in fits.items():
        lw = 1.8 if f is chosen else 1.0
        ls = "-" if f is chosen else "--"
        lab = f"{name}: RMSE {f.fit_rmse_deg:.2f} deg" + (" (chosen)" if f is chosen and len(fits) > 1 else "")
        ax.plot(f.time, f.theta_sim, ls, lw=lw, label=lab)
        axe.plot(f.time, f.theta_sim - f.theta_meas, ls, lw=0.8)
    ax.axvline(chosen.release_time, color="k", lw=0.6, ls=":")
    ax.annotate("release", (chosen.release_time, np.nanmin(rec.theta_deg)), fontsize=8)
    ax.set_ylabel("knee flexion angle [deg]")
    p = ", ".join(f"{k}={np.degrees(v) if k == 'theta_r' else v:.4g}" for k, v in chosen.params.items())
    ax.set_title((title + "\n" if title else "") + f"{chosen.structure} ({chosen.method}): {p}", fontsize=9)
    ax.legend(fontsize=8, loc="lower right")
    axe.axhline(0, color="k", lw=0.5)
    axe.set_ylabel("sim - meas [deg]")
    axe.set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110, format="png")
