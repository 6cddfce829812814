"""The measured tables of docs/control-mpc-pp.md section 3d: the two-muscle mpc, nmpc and pp.

    python scripts/two_muscle_results.py                  # both tables (about 2 min)
    python scripts/two_muscle_results.py --tables steps   # one of them

``steps``: ``hosm-steps`` (90 -> 130 -> 90 -> 50 -> 90 deg) on the three subjects, both chains, the
two-muscle controllers beside hosm and the quadriceps-only mpc-q; ``chapter``: the chapter's scenarios
on the healthy subject, each two-muscle controller beside its single-input form (raw chain, as the
chapter's studies). Markdown on stdout, deterministic (the solve times aside, which are not printed).
"""

from __future__ import annotations

import argparse

from fesknee.model.params import load_subject
from fesknee.studies.closed_loop import run_closed_loop
from fesknee.studies.scenarios import load_scenario

SUBJECTS = ("healthy", "paraplegic1", "paraplegic2")


def _fmt(v, nd=2):
    if v is None:
        return "—"
    if isinstance(v, (list, tuple)):
        return ", ".join(_fmt(x, nd) for x in v)
    return f"{v:.{nd}f}"


def steps_table() -> None:
    print(
        "| subject | chain | controller | settling per step [s] | overshoot [deg] | RMSE [deg] | "
        "both muscles on [samples] | envelope clamps | failed solves |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    sc = load_scenario("hosm-steps")
    for subj in SUBJECTS:
        s = load_subject(subj)
        for chain in ("supervised", "envelope"):
            for name in ("mpc", "nmpc", "pp", "hosm", "mpc-q"):
                m = run_closed_loop(sc, s, controller=name, safety=chain).metrics
                clamps = sum(m["envelope_clamps"].values())
                print(
                    f"| {subj} | {'raw' if chain == 'envelope' else chain} | {name} | {_fmt(m['settling_time_s'])} | "
                    f"{_fmt(m['overshoot_deg'])} | {_fmt(m['rmse_deg'])} | {m['co_activation_samples']} | {clamps} | "
                    f"{m['solver_failures']} |"
                )


def chapter_table() -> None:
    print("| scenario | controller | settling [s] | overshoot [deg] | ss error [deg] | RMSE [deg] | input deviation |")
    print("|---|---|---|---|---|---|---|")
    s = load_subject("healthy")
    for scen in ("mpc-steps", "extension-45", "perturbation"):
        sc = load_scenario(scen)
        for name in ("mpc", "mpc-q", "nmpc", "nmpc-q", "pp", "pp-q"):
            m = run_closed_loop(sc, s, controller=name, safety="envelope").metrics
            print(
                f"| {scen} | {name} | {_fmt(m['settling_time_s'])} | {_fmt(m['overshoot_deg'])} | "
                f"{_fmt(m['steady_state_error_deg'], 4)} | {_fmt(m['rmse_deg'], 3)} | "
                f"{_fmt(m['perturbation_input_deviation'], 3)} |"
            )


TABLES = {"steps": steps_table, "chapter": chapter_table}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tables", default=",".join(TABLES), help=f"comma-separated, of: {', '.join(TABLES)}")
    for name in parser.parse_args().tables.split(","):
        print(f"\n### {name}\n")
        TABLES[name]()


if __name__ == "__main__":
    main()
