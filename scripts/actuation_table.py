"""The figures of docs/control-mpc-pp.md section 1b: the pulse-width controllers at 60 mA and at the
subject's full-recruitment current (the chapter's scenarios, an aggressive MPC, and holding 5 deg on a
plant whose quadriceps has 60 % of the model's F0), and the NMPC's prediction with and without the
joint stops.

python scripts/actuation_table.py [--subject healthy]
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np

from fesknee.control import nmpc as nmpc_mod
from fesknee.control.actuation import Actuation
from fesknee.control.base import Observation
from fesknee.control.registry import make_controller
from fesknee.model.params import load_subject
from fesknee.simulation.metrics import tracking_metrics
from fesknee.simulation.simulate import simulate_closed_loop
from fesknee.studies.scenarios import load_scenario

WEAK = {"quadriceps.max_force": 0.6}
"""The 'weak plant' case: the quadriceps at 60 % of the controller model's F0 (fatigue, say)."""


def run(subject, name, scenario, plant=None, **options):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # 60 mA warns that it cannot recruit fully
        c = make_controller(name, subject, **options)
    if scenario == "hold-5":  # 90 -> 5 deg at 1 s, held for 4 s
        ref, T, th0, tq = (lambda t: np.radians(90.0 if t < 1.0 else 5.0)), 5.0, np.radians(90.0), None
    else:
        sc = load_scenario(scenario)
        ref, T, th0, tq = (lambda t: np.radians(sc.reference_deg(t))), sc.duration, np.radians(sc.theta0_deg), sc.torque
    r = simulate_closed_loop(plant or subject, c, ref, T, theta0=float(th0), torque=tq)
    m = tracking_metrics(r)
    q = r.result.stim[:, 0, :]
    on = q[:, 0] > 0
    clamps = sum((getattr(r, "envelope_clamps", {}) or {}).values())
    ok = r.info.get("solver_ok")
    return {
        "current": c.config.actuation.current,
        "settling": ", ".join("—" if s is None else f"{s:.2f}" for s in m["settling_time_s"]),
        "overshoot": m["overshoot_deg"] or 0.0,
        "rmse": m["rmse_deg"],
        "asked": float(np.nanmax(r.info["alpha"])),
        "given": float(r.result.alpha[:, 0].max()),
        "pw": float(q[on, 1].max()),
        "clamps": clamps,
        "unsolved": int(np.sum(ok != 1.0)) if ok is not None else 0,
        "final": float(np.mean(r.result.theta_deg[-50:])),
    }


def lifting_restarts(subject) -> list[int]:
    """Samples where the NMPC restarted its guess on tests/test_nmpc.py's lifting sequence."""
    c = make_controller("nmpc-q", subject, codegen=False)
    th = np.radians(90.0 - 40.0 * (1 - np.exp(-np.arange(80) / 25.0)))
    obs = [Observation(t=0.01 * k, theta=float(th[k]), theta_ref=np.radians(45.0)) for k in range(80)]
    state, bad = c.reset(obs[0]), []
    for k, o in enumerate(obs):
        _, state, info = c.step(state, o)
        if info["solver_ok"] != 1.0:
            bad.append(k)
    return bad


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--subject", default="healthy")
    s = load_subject(ap.parse_args().subject)
    head = (
        "| controller | scenario | current [mA] | settling [s] | overshoot [deg] | RMSE [deg] | alpha asked | "
        "alpha given | PW max [us] | envelope clamps | θ last 0.5 s [deg] |\n" + "|---" * 11 + "|"
    )
    print(head)
    cases = [(n, "mpc-steps", {}) for n in ("mpc-q", "pp-q", "pp-classic", "nmpc-q")]
    cases += [("mpc-q (r 1, r_delta 0.5)", "mpc-steps", {"r": 1.0, "r_delta": 0.5})]
    cases += [(f"{n}, plant F0 x 0.6", "hold-5", {}) for n in ("mpc-q", "nmpc-q")]
    weak = s.with_scaled(WEAK)
    for label, scenario, opts in cases:
        name = label.split(" ")[0].rstrip(",")
        if name == "nmpc-q":
            opts = {**opts, "codegen": False}
        for current in (60.0, None):
            plant = weak if "x 0.6" in label else None
            r = run(s, name, scenario, plant, actuation=Actuation(mode="pulse_width", current=current), **opts)
            print(
                f"| {label} | {scenario} | {r['current']:g} | {r['settling']} | {r['overshoot']:.2f} | "
                f"{r['rmse']:.3f} | {r['asked']:.3f} | {r['given']:.3f} | {r['pw']:.1f} | {r['clamps']} | "
                f"{r['final']:.2f} |"
            )
    print()
    print(
        "| NMPC prediction model | restarts on the lifting sequence | mpc-steps settling [s] | RMSE [deg] | unsolved |"
    )
    print("|---|---|---|---|---|")
    keep = nmpc_mod.prediction_model
    for label, fn in (("with the joint stops (before)", lambda m: m), ("without (now)", keep)):
        nmpc_mod.prediction_model = fn
        try:
            r = run(s, "nmpc-q", "mpc-steps", codegen=False)
            print(f"| {label} | {lifting_restarts(s)} | {r['settling']} | {r['rmse']:.3f} | {r['unsolved']} |")
        finally:
            nmpc_mod.prediction_model = keep


if __name__ == "__main__":
    main()
