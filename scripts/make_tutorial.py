"""Writes docs/tutorial.ipynb (outputs stripped). Run: python scripts/make_tutorial.py"""

from pathlib import Path

import nbformat as nbf

cells = [
    (
        "md",
        """# fesknee tutorial: from a pendulum test to a robustness sweep

The Python API a researcher uses in Jupyter: load a subject, simulate the passive pendulum, identify
it from a motion-capture trial, design and compare two controllers, and run a small Monte-Carlo
sweep. Every function here is what the `fesknee` command calls. Install the notebook extra
(`pip install "fesknee[notebook]"`); figures render inline. Angles are radians in the API (names
ending in `_deg` hold degrees); figures plot knee flexion upwards (0 = full extension).""",
    ),
    (
        "code",
        """%matplotlib inline
import math
import numpy as np
import matplotlib.pyplot as plt
from fesknee import load_subject

subject = load_subject("paraplegic1")
print(subject.description)
print("I =", subject.segment.inertia, "kg m^2, F_v =", subject.passive.viscosity, "N m s/rad")""",
    ),
    ("md", "## 1. The passive pendulum (Eq. 11)\nReleased at rest from 45°, no stimulation."),
    (
        "code",
        """from fesknee import simulate_open_loop

res = simulate_open_loop(subject, duration=10.0, theta0_deg=45.0)
df = res.to_pandas()
ax = df.plot(x="t_s", y="theta_deg", figsize=(7, 3), legend=False)
ax.set_ylabel("knee flexion [deg] (0 = extended)")
print("first swing:", round(df.theta_deg.max(), 1), "deg")""",
    ),
    (
        "md",
        """## 2. Identify it from a motion-capture trial
A synthetic Vicon-style trial (hip, knee, ankle markers in mm, 50 Hz, 1 mm noise), written as C3D and
read back exactly as a lab's file would be; then linear least squares on Eq. 11.""",
    ),
    (
        "code",
        """import tempfile, pathlib
from fesknee.identification.pendulum.synth import synth_pendulum
from fesknee.identification.pendulum.io import write_c3d, read_recording
from fesknee.identification.workflow import identify_recording

folder = pathlib.Path(tempfile.mkdtemp())
c3d = write_c3d(synth_pendulum(subject, theta0_deg=45.0, noise_mm=1.0, rate=50.0, seed=7), folder / "trial.c3d")
rec = read_recording(c3d)
ident = identify_recording(rec, subject.segment)
print({k: round(v, 4) for k, v in ident["json"].items() if isinstance(v, float)})
fit = ident["fit"]
plt.figure(figsize=(7, 3)); plt.plot(fit.time, fit.theta_meas, label="measured")
plt.plot(fit.time, fit.theta_sim, "--", label="re-simulated"); plt.ylabel("knee flexion [deg] (0 = extended)")
plt.legend()""",
    ),
    (
        "md",
        """## 3. Design and compare two controllers
The identified subject is the controllers' **model**; the plant keeps the true parameters, so the
mismatch is real. Same 45° extension for both, from the shank's passive rest angle. Both run behind
the supervisor of `fesknee run` (the default, `safety="supervised"`; `safety="envelope"` is the
chapter's unsupervised chain).""",
    ),
    (
        "code",
        """from fesknee import make_controller, simulate_closed_loop, tracking_metrics
from fesknee.model.passive import passive_equilibrium
import pandas as pd

model = subject.replace(**{"passive.viscosity": ident["json"]["F_v"], "passive.stiffness": ident["json"]["K_e"]})
rest = passive_equilibrium(subject)  # [rad]
reference = lambda t: math.radians(45.0) if t >= 1.0 else rest
runs = {name: simulate_closed_loop(subject, make_controller(name, model), reference, duration=5.0, theta0=rest)
        for name in ("mpc", "hosm")}
table = pd.DataFrame({n: tracking_metrics(r) for n, r in runs.items()}).T
for n, m in table.iterrows():
    print(f"{n}: settled {m.steps[0]['settling_time_s']} s after the step (None: never)")
table[["rmse_deg", "rise_time_s", "overshoot_deg", "steady_state_error_deg", "charge_uC"]]""",
    ),
    (
        "code",
        """fig, ax = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
for n, r in runs.items():
    ax[0].plot(r.result.time, r.result.theta_deg, label=n)
    ax[1].plot(r.result.time, r.result.alpha[:, 0] - r.result.alpha[:, 1], label=n)
ax[0].set_ylabel("knee flexion [deg] (0 = extended)"); ax[1].set_ylabel("alpha_q - alpha_h"); ax[0].legend()""",
    ),
    (
        "md",
        """## 4. Your own controller
A controller is a design function and two pure methods, `reset(obs)` and `step(state, obs) ->
(command, state, info)` (`docs/extending.md`). Registered, it is used like the shipped ones; a package
declares it in the entry-point group `fesknee.controllers` for the command line.""",
    ),
    (
        "code",
        """from dataclasses import dataclass
from fesknee import Stim, register_controller

@dataclass(frozen=True)
class Proportional:
    name: str
    gain: float  # recruitment per rad

    def reset(self, obs):
        return None

    def step(self, state, obs):
        v = self.gain * (obs.theta - obs.theta_ref)  # > 0: too flexed, extend with the quadriceps
        pw = min(abs(v), 1.0) * 400.0  # pulse width [us] at 50 mA, 40 Hz
        stim = Stim(50.0, pw, 40.0) if pw > 1.0 else Stim()
        command = (stim, Stim()) if v > 0 else (Stim(), stim)
        return command, state, {"u": v, "saturated": float(abs(v) >= 1), "solver_ok": 1.0, "solve_time_ms": 0.0}

register_controller("my-p", lambda model, gain=0.8: Proportional("my-p", gain), replace=True)
mine = simulate_closed_loop(subject, make_controller("my-p", model), reference, duration=5.0, theta0=rest)
error = tracking_metrics(mine)["steady_state_error_deg"]
print("my-p: steady-state error", round(error, 1), "deg (no integral action)")""",
    ),
    (
        "md",
        """## 5. A small robustness sweep
Plants drawn ±25 % around the model (mass, centre of mass, inertia, viscosity), seeded; the same
table comes out on local processes or on a Dask cluster (`fesknee robustness --scheduler ...`).""",
    ),
    (
        "code",
        """from fesknee.studies.robustness import SweepSpec, run_sweep

spec = SweepSpec(controller="hosm", scenario="extension-45", n=6, spread=0.25, seed=0, subject="paraplegic1")
sweep = run_sweep(spec, folder / "sweep", workers=1)
print("success rate:", sweep.summary["success_rate"])
sweep.table.head()""",
    ),
    (
        "code",
        """sweep.table.plot.scatter(x=[c for c in sweep.table.columns if c.startswith("factor")][0], y="rmse_deg",
                         figsize=(5, 3))""",
    ),
]

nb = nbf.v4.new_notebook()
nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
nb.cells = [nbf.v4.new_markdown_cell(src) if kind == "md" else nbf.v4.new_code_cell(src) for kind, src in cells]
path = Path(__file__).resolve().parents[1] / "docs" / "tutorial.ipynb"
nbf.write(nb, path)
print(f"wrote {path}")
