"""The report's parts on their own, fast: claims checks, the calibrated-vs-v0 section, the fatigue section
(present, absent, broken), the chain named by each part."""

from __future__ import annotations

import inspect
import re
import types

import numpy as np
import pytest

from fesknee.model.params import load_subject
from fesknee.studies.figspec import FigureSpec, Panel, Trace
from fesknee.studies.report import base, beside, build, controllers, model, sweeps
from fesknee.studies.report.base import Claim, Section
from fesknee.studies.report.build import build_report
from fesknee.studies.report.page import check_claims


def _claim(cid, holds, reason="", doc=""):
    return Claim("§x", f"claim {cid}", "chapter", "measured 1.0", holds, cid, reason, doc)


def test_a_failing_or_unassessed_claim_without_its_reason_is_refused():
    check_claims([_claim("C1", True), _claim("C2", False, "off by 3°", "docs/model.md")])
    with pytest.raises(ValueError, match=r"\['C2'\] do not hold"):
        check_claims([_claim("C1", True), _claim("C2", False, "off by 3°")])
    with pytest.raises(ValueError, match=r"\['C3'\] do not hold"):
        check_claims([_claim("C3", None, "", "docs/model.md")])
    with pytest.raises(ValueError, match="unique ids"):
        check_claims([_claim("C1", True), _claim("C1", True)])


def test_late_steps_are_named_with_their_times():
    assert controllers._late([0.5, None, 1.8], 1.5) == "step 2: never; step 3: 1.80 s"
    assert controllers._late([0.5, 1.5], 1.5) == "none"


def test_counterpart_pairs_shipped_subjects_only(tmp_path):
    assert beside.counterpart("healthy") == "healthy-v0"
    assert beside.counterpart("paraplegic2-v0") == "paraplegic2"
    assert beside.counterpart(str(tmp_path / "me.toml")) is None


def test_pendulum_is_judged_on_any_subject_with_the_healthy_passive_knee():
    v0 = load_subject("healthy-v0")
    (c,) = model.study_pendulum(v0).claims
    assert c.holds is True, c
    (c,) = model.study_pendulum(load_subject("paraplegic1")).claims
    assert c.holds is None and re.search(r"\d", c.reason) and c.doc


def _fake_studies():
    """Two muscle studies and one passive one whose verdicts depend on the subject: 'flip' changes with the
    calibration, 'same' does not."""

    def flip(s):
        cal = not s.name.endswith("-v0")
        fig = FigureSpec("figA", "A", [Panel("y", [Trace("y", [0, 1], [0, 1 if cal else 2])])])
        holds = cal
        return [
            Section("a", "A", "", [fig], {}, [_claim("C5.1", holds, "" if holds else "off by 2°", "docs/model.md")])
        ]

    def same(s):
        fig = FigureSpec("figB", "B", [Panel("y", [Trace("y", [0, 1], [0, 1])])])
        return [Section("b", "B", "", [fig], {}, [_claim("C6.3", True)])]

    def passive(s):
        raise AssertionError("a passive study is not re-run when the passive knee is the same")

    return [("flip", flip, True), ("same", same, True), ("passive", passive, False)]


def test_calibration_section_shows_both_figures_of_a_changed_claim_only():
    healthy, v0 = load_subject("healthy"), load_subject("healthy-v0")
    studies = _fake_studies()
    sections = [s for _, fn, muscle in studies if muscle for s in fn(healthy)]
    sec = beside.study_calibration(healthy, v0, sections, studies)
    assert sec.measured["changed"] == ["C5.1"]
    assert {f.key for f in sec.figures} == {"pair-healthy-figA", "pair-healthy-v0-figA"}
    (table,) = sec.tables
    rows = {r[0]: dict(zip(table.columns, r, strict=False)) for r in table.rows}
    assert rows["C5.1"]["verdict change"] == "changes" and rows["C6.3"]["verdict change"] == "same"
    assert table.rows[0][3] == "does not hold" and table.rows[0][5] == "holds"  # v0 column, then calibrated
    assert "not re-run: passive" in sec.note and "1 of 2 claims change their verdict (C5.1)" in sec.note
    # the same from the v0 side: the columns stay v0 then calibrated
    sections = [s for _, fn, muscle in studies if muscle for s in fn(v0)]
    sec = beside.study_calibration(v0, healthy, sections, studies)
    assert sec.tables[0].rows[0][3] == "does not hold" and sec.tables[0].rows[0][5] == "holds"


def test_calibration_section_on_the_real_fig11_puts_each_subjects_figures_in_its_column():
    """docs/model.md: Fig. 11 agrees to 1.15° on healthy-v0 and 0.23° on the calibrated healthy subject."""
    healthy, v0 = load_subject("healthy"), load_subject("healthy-v0")
    studies = [("fig11", build._chapter_study("fig11"), True)]
    sec = beside.study_calibration(healthy, v0, build._chapter_study("fig11")(healthy), studies)
    row = next(r for r in sec.tables[0].rows if r[0] == "C3.1")
    assert "1.15°" in row[2] and "0.23°" in row[4], row
    assert not sec.figures  # no verdict changes: no figure pair


def _fake_fatigue_module():
    """fatigue_section_data's layout (fesknee.studies.fatigue), with a few numbers."""
    t = np.arange(0.0, 3.0)
    sig = {
        "time_s": t,
        "theta_deg": 45 + t,
        "theta_ref_deg": 45 + 0 * t,
        "fitness_q": 1 - 0.1 * t,
        "frequency_Hz": 40 + 0 * t,
        "alpha_q": 0.2 + 0 * t,
    }
    data = {
        "subject": "paraplegic1",
        "calibration": {
            "rows": [{"subject": "healthy", "property": "continuous 33 Hz: time to 50 % force", "model": 31.0}],
            "curves": {
                "continuous_33Hz": {
                    "reference": {"time_s": t, "force_ratio": 1 - 0.2 * t},
                    "healthy": {"time_s": t, "force_ratio": 1 - 0.25 * t},
                }
            },
        },
        "hold": {
            "rows": [{"controller": "pid", "time_to_failure_s": 41.5, "charge_uC": 1.2e5}],
            "signals": {"pid": sig, "fatigue-mpc": sig | {"fitness_estimate_q": 1 - 0.09 * t}},
            "band_deg": 5.0,
        },
        "ilc": {
            "rows": [{"trial": 1, "ilc, no fatigue": 3.0}, {"trial": 2, "ilc, no fatigue": 1.4}],
            "trial": np.arange(1, 3),
            "rmse_deg": {"ilc, no fatigue": np.array([3.0, 1.4])},
            "half_of_first_deg": {"ilc, no fatigue": 1.5},
            "first_under_half": {"ilc, no fatigue": 2},
            "fitness_end": {"ilc, no fatigue": None},
        },
        "runtime_s": 0.1,
    }
    return types.SimpleNamespace(fatigue_section_data=lambda subject="paraplegic1": data)


def test_fatigue_section_from_the_fatigue_study(monkeypatch):
    monkeypatch.setattr(beside, "_fatigue_module", _fake_fatigue_module)
    sec = beside.study_fatigue()
    assert [f.key for f in sec.figures] == ["fatigue-continuous_33Hz", "fatigue-hold", "fatigue-ilc"]
    hold = sec.figures[1]
    assert [t.name for t in hold.panels[1].traces] == ["pid", "fatigue-mpc", "fatigue-mpc (estimate)"]
    ttf = next(t for t in sec.tables if t.columns[0] == "controller")
    assert ttf.rows == [["pid", "41.5", "1.2e+05"]]
    ilc = sec.tables[2]
    assert ilc.rows == [["ilc, no fatigue", "3", "1.4", "1.5", "2", "—"]]
    assert sec.safety == base.default_safety() and base.default_safety() in sec.note


def test_fatigue_section_is_skipped_with_a_note_without_the_fatigue_study(monkeypatch):
    monkeypatch.setattr(beside, "_fatigue_module", lambda: None)
    sec = beside.study_fatigue()
    assert not sec.figures and not sec.tables and sec.note.startswith("Skipped")


def test_a_broken_fatigue_module_is_an_error_not_a_skip(monkeypatch):
    def missing(name):
        raise ModuleNotFoundError(f"No module named '{name}'", name=name)

    monkeypatch.setattr(beside.importlib, "import_module", lambda n: missing("fesknee.studies.fatigue"))
    assert beside._fatigue_module() is None
    monkeypatch.setattr(beside.importlib, "import_module", lambda n: missing("scipy.missing_part"))
    with pytest.raises(ModuleNotFoundError, match="scipy.missing_part"):
        beside._fatigue_module()


def test_report_with_the_fatigue_section_and_a_subject_without_a_v0_pair(monkeypatch, tmp_path):
    monkeypatch.setattr(beside, "_fatigue_module", _fake_fatigue_module)
    me = tmp_path / "me.toml"
    me.write_text(build.subject_to_toml(load_subject("healthy")))
    index = build_report(
        tmp_path / "r",
        load_subject(str(me)),
        subject_arg=str(me),
        progress=False,
        workers=1,
        only=["pendulum", "calibration", "fatigue"],
    )
    page = index.read_text()
    fatigue = re.search(r"<section id='fatigue'>(.*?)</section>", page, re.S).group(1)
    assert "time_to_failure_s" in fatigue and "data-figure='fatigue-ilc'" in fatigue
    assert (tmp_path / "r" / "figures" / "fatigue-ilc.png").read_bytes()[:4] == b"\x89PNG"
    calibration = re.search(r"<section id='calibration'>(.*?)</section>", page, re.S).group(1)
    assert "Skipped" in calibration and "-v0" in calibration


def test_the_library_default_chain_is_read_from_the_loop():
    from fesknee.safety.chain import DEFAULT_SAFETY
    from fesknee.simulation.run import describe

    assert base.default_safety() == inspect.signature(describe).parameters["safety"].default == DEFAULT_SAFETY
    assert base.SAFETY == "envelope"


def test_closed_loop_helper_asks_for_the_raw_chain(monkeypatch):
    seen = {}

    def fake(scenario, subject, controller=None, **kw):
        seen.update(kw, controller=controller)
        return "run"

    monkeypatch.setattr(base, "run_closed_loop", fake)
    assert base._closed("sc", load_subject("healthy"), "pid") == "run"
    assert seen == {"safety": "envelope", "controller": "pid"}


def test_pole_text_pairs_conjugates_and_gives_damping():
    assert controllers._poles_text((-4.5 + 4.6j, -4.5 - 4.6j, -20.0)) == "-4.5 ± 4.6j, -20 1/s"
    d = controllers.pp_design(load_subject("healthy"), "pp-classic")
    assert d["operating_deg"] == pytest.approx(45.0) and d["disturbance_state"] is False
    (zeta,) = d["damping_ratio"]
    assert zeta == pytest.approx(4.5 / abs(-4.5 + 4.6j)) and 0 < zeta < 1
    assert np.isclose(d["natural_frequency_rad_s"][0], np.hypot(4.5, 4.6))


@pytest.mark.slow
def test_the_real_fatigue_study_gives_its_section():
    if beside._fatigue_module() is None:
        pytest.skip("this fesknee has no fesknee.studies.fatigue")
    sec = beside.study_fatigue()
    assert sec.figures and sec.tables
    ttf = next(t for t in sec.tables if "time to failure" in t.caption)
    assert {r[0] for r in ttf.rows} >= {"pp", "pid", "hosm", "mpc", "fatigue-mpc"}
    assert {f.key for f in sec.figures} >= {"fatigue-continuous_33Hz", "fatigue-hold", "fatigue-ilc"}


def test_sweep_table_counts_success_over_valid_plants_and_each_cause(monkeypatch, tmp_path):
    """A sweep with a refused plant: the two success rates differ, and every cause has its column."""
    import pandas as pd

    from fesknee.studies.robustness import spec as sweep_spec
    from fesknee.studies.robustness import sweep

    def fake_run_sweep(spec, folder, workers=1):
        summary = {
            "runs": 4,
            "successes": 2,
            "invalid_plants": 1,
            "success_rate": 0.5,
            "success_rate_valid_plants": 2 / 3,
            "failures": {
                "count": 2,
                "by_cause": {c: int(c in ("invalid_plant", "not_settled")) for c in sweep_spec.FAILURE_CAUSES},
            },
            "rmse_deg": {"median": 6.5, "p95": 9.0},
        }
        return types.SimpleNamespace(table=pd.DataFrame({"rmse_deg": [6.0, 7.0, np.nan, 9.0]}), summary=summary)

    monkeypatch.setattr(sweep, "run_sweep", fake_run_sweep)
    sec = sweeps.study_sweeps("healthy", 4, tmp_path)
    table = sec.tables[0]
    rows = {r[0]: dict(zip(table.columns, r, strict=True)) for r in table.rows}
    mpc = rows["mpc-q"]
    assert mpc["success rate"] == "50.0 %" and mpc["success rate (valid plants)"] == "66.7 %"
    assert mpc["failed: invalid_plant"] == 1 and mpc["failed: not_settled"] == 1 and mpc["failed: non_finite"] == 0
    assert [r[0] for r in sec.tables[1].rows] == list(sweep_spec.FAILURE_CAUSES)
    assert sec.safety == "envelope"


def test_physiology_card_of_the_v0_muscle_says_out_where_the_value_leaves_its_band():
    """healthy-v0 (fesknee 0.1's muscle) is outside several bands (docs/model.md: 7 of 16 in band)."""
    sec = beside.study_physiology(load_subject("healthy-v0"))
    (table,) = sec.tables
    verdicts = []
    for label, value, _unit, band, _pop, verdict, source in table.rows:
        low, high = map(float, re.fullmatch(r"\[(.+), (.+)\]", band).groups())
        if value != "not reached" and min(abs(float(value) - low), abs(float(value) - high)) > 0.005 * abs(
            float(value)
        ):
            assert verdict == ("in" if low <= float(value) <= high else "OUT"), (label, value, band, verdict)
        assert source
        verdicts.append(verdict)
    assert 0 < verdicts.count("in") < len(verdicts), verdicts
    assert f"{verdicts.count('in')} of {len(verdicts)} properties inside their band" in table.caption
    assert {f.key for f in sec.figures} >= {"physiology-twitch_tetanus", "physiology-torque_angle"}
