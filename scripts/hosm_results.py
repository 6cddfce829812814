"""The measured tables of docs/control-hosm.md (hosm, hosm-pcl, hosm-chapter beside pid and mpc).

    python scripts/hosm_results.py                       # every table, healthy and both paraplegic subjects
    python scripts/hosm_results.py --tables holds,noise  # some of them

Tables: ``steps`` (settling and sliding per step, nominal plant; sliding from the plant's own s),
``holds`` (chattering at the 45 deg hold, switches at the 90 deg holds, mechanical co-contraction),
``hold90`` (long 90 deg holds after an extension and after a flexion),
``sensitivity`` (the ``perturbation`` scenario), ``corners`` (the 16 corners of the +-25 % box on
mpc-steps), ``noise`` (measurement noise and quantisation), ``timing`` (CPU time per step, rough).
Markdown on stdout; every table but ``timing`` is deterministic.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from fesknee.control.registry import make_controller
from fesknee.model.params import ParameterError, load_subject
from fesknee.simulation.metrics import (
    antagonist_switches_per_s,
    chattering,
    mechanical_co_contraction,
    sliding_times,
    tracking_metrics,
)
from fesknee.simulation.simulate import simulate_closed_loop
from fesknee.studies.closed_loop import run_closed_loop
from fesknee.studies.scenarios import load_scenario

SUBJECTS = ("healthy", "paraplegic1", "paraplegic2")
PARAMS = ("m", "com", "I", "F_v")


def _fmt(v, nd=2):
    if v is None:
        return "—"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x, nd) for x in v) + "]"
    return f"{v:.{nd}f}"


def _lam(name, model):
    c = make_controller(name, model)
    return c.gains.lam if hasattr(c, "gains") else c.config.lam


def steps_table():
    print(
        "| subject | scenario | controller | settling_time_s | sliding_time_s (controller's s) | sliding_time_s "
        "(plant's s) | overshoot_deg | steady_state_error_deg |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for subj in SUBJECTS:
        s = load_subject(subj)
        for scen in ("hosm-steps", "mpc-steps"):
            for name in ("hosm", "hosm-pcl"):
                out = run_closed_loop(load_scenario(scen), s, controller=name)
                r, m = out.result, out.metrics
                lam = _lam(name, s)
                true_s = -r.states[:, 5] + lam * (r.theta_ref - r.states[:, 4])
                plant_s = sliding_times(r.time, true_s, np.degrees(r.theta_ref))
                print(
                    f"| {subj} | {scen} | {name} | {_fmt(m['settling_time_s'])} | {_fmt(m['sliding_time_s'])} | "
                    f"{_fmt(plant_s)} | {m['overshoot_deg']:.2f} | {m['steady_state_error_deg']:.2f} |"
                )


def holds_table():
    print(
        "| subject | controller | 45° hold: α TV [1/s] | 45° hold: dominant f [Hz] (amplitude) | "
        "90° holds: switches/s (0–1, 4.5–6, 9.5–10 s of hosm-steps; 0–2 s of mpc-steps) | "
        "co-contraction time [s] / impulse [N s] (hosm-steps) |"
    )
    print("|---|---|---|---|---|---|")
    for subj in SUBJECTS:
        s = load_subject(subj)
        f0 = (s.quadriceps.max_force, s.hamstrings.max_force)
        for name in ("hosm", "hosm-pcl", "hosm-chapter", "pid", "mpc-q"):
            mpc_steps = run_closed_loop(load_scenario("mpc-steps"), s, controller=name).run
            hosm_steps = run_closed_loop(load_scenario("hosm-steps"), s, controller=name).run
            c = chattering(mpc_steps, (3.5, 6.0))
            sw = [antagonist_switches_per_s(hosm_steps, w) for w in ((0.0, 1.0), (4.5, 6.0), (9.5, 10.0))]
            sw.append(antagonist_switches_per_s(mpc_steps, (0.0, 2.0)))
            cc = mechanical_co_contraction(hosm_steps, f0)
            freq = (
                "—"
                if c["alpha_dominant_frequency_hz"] is None
                else f"{c['alpha_dominant_frequency_hz']:.1f} ({c['alpha_oscillation_amplitude']:.4f})"
            )
            print(
                f"| {subj} | {name} | {c['alpha_total_variation_per_s']:.3f} | {freq} | {_fmt(sw, 1)} | "
                f"{cc['co_contraction_time_s']:.2f} / {cc['co_contraction_impulse_Ns']:.1f} |"
            )


def hold90_table():
    """Long 90 deg holds after an extension and after a flexion: how often the muscle changes."""
    ref = lambda t: math.radians(50.0 if 1 <= t < 3 else (130.0 if 8 <= t < 10 else 90.0))  # noqa: E731
    print(
        "| subject | controller | changes of muscle, 90° hold 3–8 s (after 50°) | 90° hold 10–14 s (after 130°) | "
        "error at the end of each hold [deg] | co-contraction time [s] |"
    )
    print("|---|---|---|---|---|---|")
    for subj in SUBJECTS:
        s = load_subject(subj)
        for name in ("hosm", "hosm-pcl", "pid", "mpc-q"):
            if name == "mpc-q":  # quadriceps only: it cannot reach 130 deg
                continue
            run = simulate_closed_loop(s, make_controller(name, s), ref, 14.0)
            r = run.result
            counts = [round(antagonist_switches_per_s(run, w) * (w[1] - w[0])) for w in ((3.0, 8.0), (10.0, 14.0))]
            err = [float(np.mean(r.theta_deg[(r.time >= b - 0.5) & (r.time < b)]) - 90.0) for b in (8.0, 14.0)]
            cc = mechanical_co_contraction(run, (s.quadriceps.max_force, s.hamstrings.max_force))
            print(f"| {subj} | {name} | {counts[0]} | {counts[1]} | {_fmt(err)} | {cc['co_contraction_time_s']:.2f} |")


def sensitivity_table():
    print(
        "| subject | controller | settling_time_s | perturbation_input_deviation (old) | input_sensitivity "
        "(low-passed, minus unperturbed) | max deviation of θ after the push [deg] |"
    )
    print("|---|---|---|---|---|---|")
    for subj in SUBJECTS:
        s = load_subject(subj)
        for name in ("hosm", "hosm-pcl", "pid", "pp-q", "mpc-q"):
            out = run_closed_loop(load_scenario("perturbation"), s, controller=name)
            r, m = out.result, out.metrics
            after = r.time >= 5.0
            dev = float(np.max(np.abs(r.theta_deg[after] - 45.0)))
            print(
                f"| {subj} | {name} | {_fmt(m['settling_time_s'])} | {_fmt(m['perturbation_input_deviation'], 3)} | "
                f"{_fmt(m['muscle']['input_sensitivity'], 3)} | {dev:.2f} |"
            )


def corners_table():
    print(
        "| subject | controller | corners succeeded (of the valid ones) | worst settling [s] | worst sse [deg] | "
        "worst overshoot [deg] | co-contraction time, worst [s] |"
    )
    print("|---|---|---|---|---|---|---|")
    for subj in SUBJECTS:
        model = load_subject(subj)
        for name in ("hosm", "hosm-pcl"):
            ok, valid, st_, sse, ov, cc = 0, 0, [], [], [], []
            for corner in np.ndindex(2, 2, 2, 2):
                f = {p: (0.75, 1.25)[c] for p, c in zip(PARAMS, corner, strict=True)}
                try:
                    plant = model.with_scaled(f)
                except ParameterError:  # no rigid shank (I < 0.5 m l^2)
                    continue
                valid += 1
                out = run_closed_loop(load_scenario("mpc-steps"), plant, controller=name, model=model)
                m = out.metrics
                settled = all(t is not None for t in m["settling_time_s"])
                ok += settled and m["steady_state_error_deg"] < 1.0
                st_.append(max(m["settling_time_s"]) if settled else math.inf)
                sse.append(m["steady_state_error_deg"])
                ov.append(m["overshoot_deg"])
                cc.append(m["muscle"]["co_contraction_time_s"])
            print(
                f"| {subj} | {name} | {ok} of {valid} | {max(st_):.2f} | {max(sse):.2f} | {max(ov):.2f} | "
                f"{max(cc):.2f} |"
            )


def noise_table():
    print("| controller | sensor | settling_time_s | steady_state_error_deg | overshoot_deg | 45° hold: α TV [1/s] |")
    print("|---|---|---|---|---|---|")
    s = load_subject("healthy")
    plant = s.with_scaled({"m": 1.2, "com": 1.1})
    sc = load_scenario("mpc-steps")
    controllers = {
        "hosm": make_controller("hosm", s),
        "hosm (sensor_noise_deg=0)": make_controller("hosm", s, sensor_noise_deg=0.0),
        "hosm (sensor_noise_deg=0.2)": make_controller("hosm", s, sensor_noise_deg=0.2),
        "hosm-pcl": make_controller("hosm-pcl", s),
        "mpc-q": make_controller("mpc-q", s),
    }
    for label, ctrl in controllers.items():
        for noise, quant in ((0.0, 0.0), (0.0, 0.1), (0.1, 0.0), (0.3, 0.0)):
            run = simulate_closed_loop(
                plant,
                ctrl,
                lambda t: math.radians(sc.reference_deg(t)),
                sc.duration,
                noise_deg=noise,
                quantization_deg=quant,
                seed=1,
            )
            m = tracking_metrics(run)
            tv = chattering(run, (3.5, 6.0))["alpha_total_variation_per_s"]
            sensor = "ideal" if noise == quant == 0 else (f"noise sd {noise}°" if noise else f"quantised {quant}°")
            print(
                f"| {label} | {sensor} | {_fmt(m['settling_time_s'])} | {m['steady_state_error_deg']:.2f} | "
                f"{m['overshoot_deg']:.2f} | {tv:.3f} |"
            )


def timing_table():
    """CPU time per step (rough: run it on a quiet machine), scalar and batched per plant."""
    import time

    from fesknee.control.base import Observation, ObservationBatch

    s = load_subject("healthy")
    print("| controller | scalar step [µs] | batched, N = 10 [µs/plant] | N = 100 | N = 1000 |")
    print("|---|---|---|---|---|")
    for name in ("hosm", "hosm-pcl", "pid"):
        c = make_controller(name, s)
        obs = [Observation(0.01 * k, math.radians(90 - 0.3 * k), math.radians(45)) for k in range(200)]
        state = c.reset(obs[0])
        t0 = time.process_time()
        for o in obs:
            _, state, _ = c.step(state, o)
        row = [(time.process_time() - t0) / len(obs) * 1e6]
        for n in (10, 100, 1000):
            th = np.linspace(1.2, 1.7, n)
            batch = [ObservationBatch(0.01 * k, th - 0.003 * k, np.full(n, 0.8), np.zeros(n)) for k in range(50)]
            state = c.reset_batch(batch[0])
            t0 = time.process_time()
            for o in batch:
                _, state, _ = c.step_batch(state, o)
            row.append((time.process_time() - t0) / len(batch) / n * 1e6)
        print(f"| {name} | " + " | ".join(f"{v:.1f}" for v in row) + " |")


TABLES = {
    "steps": steps_table,
    "holds": holds_table,
    "hold90": hold90_table,
    "sensitivity": sensitivity_table,
    "corners": corners_table,
    "noise": noise_table,
    "timing": timing_table,
}

if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tables", default=",".join(TABLES), help=f"comma-separated: {', '.join(TABLES)}")
    args = ap.parse_args()
    for name in args.tables.split(","):
        if name not in TABLES:
            raise SystemExit(f"unknown table '{name}': use {', '.join(TABLES)}")
        print(f"\n### {name}\n")
        TABLES[name]()
