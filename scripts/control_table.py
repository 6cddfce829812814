"""Print a Markdown table of closed-loop metrics: controllers x scenarios x subjects.

python scripts/control_table.py --controllers hosm,hosm-chapter,pid --subjects healthy,paraplegic1,paraplegic2
"""

from __future__ import annotations

import argparse

from fesknee.model.params import load_subject
from fesknee.studies.closed_loop import run_closed_loop
from fesknee.studies.scenarios import load_scenario


def fmt(v):
    if v is None:
        return "—"
    if isinstance(v, float):
        return f"{v:.2f}"
    if isinstance(v, list):
        return "[" + ", ".join(fmt(x) for x in v) + "]"
    return str(v)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--controllers", default="hosm,hosm-chapter,pid")
    ap.add_argument("--scenarios", default="hosm-steps,extension-45,perturbation,mpc-steps")
    ap.add_argument("--subjects", default="healthy")
    a = ap.parse_args()
    cols = [
        "rmse_deg",
        "settling_time_s",
        "sliding_time_s",
        "overshoot_deg",
        "steady_state_error_deg",
        "input_saturation_fraction",
        "perturbation_input_deviation",
        "charge_uC",
    ]
    print("| subject | scenario | controller | " + " | ".join(cols) + " |")
    print("|" + "---|" * (3 + len(cols)))
    for subj in a.subjects.split(","):
        s = load_subject(subj)
        for scn in a.scenarios.split(","):
            for c in a.controllers.split(","):
                m = run_closed_loop(load_scenario(scn), s, controller=c).metrics
                print(f"| {subj} | {scn} | {c} | " + " | ".join(fmt(m.get(k)) for k in cols) + " |", flush=True)


if __name__ == "__main__":
    main()
