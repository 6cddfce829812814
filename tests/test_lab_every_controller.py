"""Every shipped controller fits its period on ``fesknee run``: each with each shipped reference on the
virtual device at the default dead-man (20 ms), completed without a trip.

A scenario's reference is played for at most ``CAP_S`` seconds (the long ones -- a 30-minute session,
a 180 s hold -- repeat the operating points of their first seconds). ``pytest -m slow``; one case by
default (mpc on mpc-steps: its 45 -> 60 deg step re-linearises). ``python
tests/test_lab_every_controller.py --docs`` writes the largest step time per controller into
``docs/lab.md``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import pytest

from fesknee.control.registry import controller_names
from fesknee.lab.session import RunOptions, run_session
from fesknee.studies.scenarios import list_scenarios, load_scenario

CAP_S = 15.0
REFERENCES = ["45", *(n for n in list_scenarios() if load_scenario(n).kind == "closed-loop")]


def run(controller: str, reference: str) -> dict:
    from fesknee.model.params import load_subject

    model = load_subject("healthy")
    sc = None if reference[0].isdigit() else load_scenario(reference)
    duration = 8.0 if sc is None else min(sc.duration + 0.5, CAP_S)
    res = run_session(
        RunOptions(
            controller=controller,
            reference=reference,
            scenario_loader=lambda n: load_scenario(n).resolved(model),
            duration_s=duration,
        ),
        echo=lambda m: None,
    )
    return {"controller": controller, "reference": reference, "exit_code": res.exit_code, **res.summary}


def check(s: dict) -> None:
    assert not s["deadman"].get("tripped"), (s["controller"], s["reference"], s["deadman"])
    assert s["stop_reason"] == "completed", (s["controller"], s["reference"], s["stop_reason"])


@pytest.mark.parametrize("controller, reference", [("mpc", "mpc-steps")])
def test_representative(controller, reference):
    check(run(controller, reference))


@pytest.mark.slow
@pytest.mark.parametrize("reference", REFERENCES)
@pytest.mark.parametrize("controller", controller_names())
def test_every_controller_with_every_reference(controller, reference):
    check(run(controller, reference))


def main() -> None:  # pragma: no cover -- the docs' table
    import os

    rows: dict[str, list] = {}
    for c in controller_names():
        for r in REFERENCES:
            s = run(c, r)
            rows.setdefault(c, []).append((r, s["step_ms"]["max"], s["deadman"].get("tripped"), s["stop_reason"]))
            print(c, r, rows[c][-1], flush=True)
    text = (
        "Command: `python tests/test_lab_every_controller.py --docs` (`fesknee run --device virtual`, healthy "
        f"subject, default dead-man 20 ms; a scenario played for at most {CAP_S:g} s; "
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, load average "
        + " / ".join(f"{x:.1f}" for x in os.getloadavg())
        + ").\n\n| controller | runs completed | dead-man trips | largest step [ms] (reference) |\n|---|---|---|---|\n"
    )
    for c, rs in rows.items():
        done = sum(1 for _, _, trip, why in rs if why == "completed" and not trip)
        worst = max(rs, key=lambda x: x[1] or 0)
        text += f"| {c} | {done} of {len(rs)} | {sum(1 for x in rs if x[2])} | {worst[1]:.2f} ({worst[0]}) |\n"
    doc = Path(__file__).parents[1] / "docs" / "lab.md"
    s = doc.read_text()
    a, b = "<!-- every-controller:start -->\n", "<!-- every-controller:end -->"
    i, j = s.index(a) + len(a), s.index(b)
    doc.write_text(s[:i] + text + s[j:])


if __name__ == "__main__" and "--docs" in sys.argv:
    main()
