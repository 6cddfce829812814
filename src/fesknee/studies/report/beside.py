"""The sections beside the chapter: the physiology card, the claims that change with the calibrated
muscle (a subject against its ``-v0`` pair) and the fatigue study.
"""

from __future__ import annotations

import dataclasses
import importlib
import io

import numpy as np

from ...model.params import Subject, list_subjects
from ..figspec import FigureSpec, Panel, Trace
from .base import DOCS, Claim, Section, StaticFigure, Table, _fmt, _same_passive, default_safety

__all__ = ["study_physiology", "counterpart", "study_calibration", "FATIGUE_PROTOCOLS", "study_fatigue"]

# --------------------------------------------------------------------------- beside the chapter


def _render(key: str, title: str, fig) -> StaticFigure:
    """A matplotlib figure rendered once as PNG and SVG (picklable, drawn the same in the page and the files)."""
    png, svg = io.BytesIO(), io.BytesIO()
    fig.savefig(png, format="png", dpi=100)
    fig.savefig(svg, format="svg")
    return StaticFigure(key, title, png.getvalue(), svg.getvalue())


def study_physiology(subject: Subject) -> Section:
    """The physiology card (:mod:`fesknee.studies.physiology`): each property beside its literature band."""
    from ..physiology import physiology_report

    figs, rows = physiology_report(subject)
    n_in = sum(r.inside for r in rows)
    table = Table(
        f"Physiology card of {subject.name}: {n_in} of {len(rows)} properties inside their band",
        ["property", "value", "unit", "band", "population", "in/out", "source"],
        [[r.label, r.value_text, r.unit, f"[{r.low:g}, {r.high:g}]", r.population, r.verdict, r.source] for r in rows],
    )
    static = [
        _render(f"physiology-{k}", f"Physiology card — {k.replace('_', ' ')} ({subject.name})", f)
        for k, f in figs.items()
    ]
    return Section(
        "physiology",
        "Physiology card (the active muscle against the literature)",
        "The chapter gives no active-muscle figures; these are the literature's bands for an FES-driven quadriceps "
        "and hamstrings.",
        static,
        {"rows": [dataclasses.asdict(r) | {"verdict": r.verdict} for r in rows], "in_band": n_in},
        note=f"Full model at an isometric clamp, isokinetic drive, single pulses and trains. The same with "
        f"`fesknee physiology {subject.name} --out DIR` (physiology.json, table and figures); bands and sources in "
        f"one data file ({DOCS['physiology']}).",
        safety="open loop",
        tables=[table],
    )


def counterpart(name: str) -> str | None:
    """The shipped subject to compare ``name`` with: ``X`` ↔ ``X-v0`` (the muscle before calibration)."""
    shipped = set(list_subjects())
    if name not in shipped:
        return None
    other = name[:-3] if name.endswith("-v0") else f"{name}-v0"
    return other if other in shipped else None


def _paired(fig, subject_name: str):
    """A copy of a study's figure for the calibration section: its key and title name the subject."""
    return dataclasses.replace(fig, key=f"pair-{subject_name}-{fig.key}", title=f"{fig.title} — {subject_name}")


def study_calibration(subject: Subject, other: Subject, sections: list[Section], studies) -> Section:
    """The claims of the muscle's studies on ``subject`` and on ``other`` (its ``-v0`` or calibrated pair):
    every claim's figures on both, and both figures of each study whose verdict changes.

    ``sections`` are the report's sections on ``subject``; ``studies`` the (key, study) pairs that involve the
    active muscle, re-run here on ``other`` (the passive studies are re-run only if the passive parameters differ).
    """
    other_is_v0 = other.name.endswith("-v0")
    cal, v0 = (subject.name, other.name) if other_is_v0 else (other.name, subject.name)
    mine = {c.id: (c, s) for s in sections for c in s.claims}
    theirs: dict[str, tuple[Claim, Section]] = {}
    rerun = []
    for label, fn, muscle in studies:
        if not muscle and _same_passive(subject, other):
            continue
        rerun.append(label)
        for s in fn(other):
            if s is not None:
                for c in s.claims:
                    theirs[c.id] = (c, s)
    rows, changed, figs = [], [], []
    for cid, (c, s) in mine.items():
        if cid not in theirs:
            continue
        o = theirs[cid][0]
        on_cal, on_v0 = (c, o) if other_is_v0 else (o, c)
        flip = c.holds != o.holds
        rows.append(
            [
                cid,
                c.claim,
                on_v0.measured,
                on_v0.verdict,
                on_cal.measured,
                on_cal.verdict,
                "changes" if flip else "same",
            ]
        )
        if flip:
            changed.append(cid)
            figs += [_paired(f, subject.name) for f in s.figures]
            figs += [_paired(f, other.name) for f in theirs[cid][1].figures]
    # a figure once even when several claims of its study change
    seen, unique = set(), []
    for f in figs:
        if f.key not in seen:
            seen.add(f.key)
            unique.append(f)
    table = Table(
        f"The chapter's claims on {v0} (fesknee 0.1's muscle) and {cal} (calibrated to the physiology card)",
        ["id", "claim", f"measured on {v0}", "verdict", f"measured on {cal}", "verdict", "verdict change"],
        rows,
    )
    skipped = [label for label, _, muscle in studies if label not in rerun]
    summary = (
        f"{len(changed)} of {len(rows)} claims change their verdict ({', '.join(changed)})"
        if changed
        else f"No verdict of the {len(rows)} claims compared changes"
    )
    return Section(
        "calibration",
        f"Calibrated muscle against the previous one ({cal} vs {v0})",
        "The chapter does not give the active muscle; its values are ours (docs/model.md). The claims are judged on "
        "both parameter sets.",
        unique,
        {"changed": changed, "rerun_on": other.name, "studies_rerun": rerun},
        note=f"{summary}; both figures of each study whose verdict changes are shown. Re-run on {other.name}: "
        f"{', '.join(rerun)} (the studies that involve the active muscle)"
        + (f"; not re-run: {', '.join(skipped)} (no active muscle, identical passive parameters)" if skipped else "")
        + f". What moves and why: {DOCS['calibration']}.",
        tables=[table],
    )


def _fatigue_module():
    """:mod:`fesknee.studies.fatigue`, or None where this fesknee has no fatigue model."""
    try:
        return importlib.import_module("fesknee.studies.fatigue")
    except ModuleNotFoundError as exc:
        if exc.name in ("fesknee.studies.fatigue", "fesknee.model.fatigue"):
            return None
        raise


def _rows_table(caption: str, rows: list[dict]) -> Table:
    cols = list(rows[0]) if rows else []
    return Table(caption, cols, [[_fmt(r.get(c)) for c in cols] for r in rows])


FATIGUE_PROTOCOLS = {
    "continuous_33Hz": ("continuous 33 Hz, full recruitment", "time [s]"),
    "intermittent_33Hz": ("1 s on / 1 s off, 33 Hz", "time [s]"),
    "bickel": ("180 contractions (Bickel 2004)", "contraction"),
    "matched_12Hz": ("matched initial torque, 12 Hz", "time [s]"),
    "matched_50Hz": ("matched initial torque, 50 Hz", "time [s]"),
}
"""The calibration protocols of the fatigue study drawn in the report: title and x axis."""


def _fatigue_figures(d: dict) -> list[FigureSpec]:
    figs = []
    for key, entry in d["calibration"]["curves"].items():
        title, xlabel = FATIGUE_PROTOCOLS.get(key, (key.replace("_", " "), "time [s]"))
        traces = [
            Trace(f"{name}: force", c["time_s"], c["force_ratio"]) for name, c in entry.items() if name != "reference"
        ]
        if entry.get("reference") is not None:
            ref = entry["reference"]
            traces.append(Trace("source (Ding 2003's model)", ref["time_s"], ref["force_ratio"], dash="dash"))
        figs.append(
            FigureSpec(
                f"fatigue-{key}",
                f"Fatigue model beside its source — {title}",
                [Panel("force / initial", traces)],
                xlabel=xlabel,
            )
        )
    hold = d["hold"]["signals"]
    first = next(iter(hold.values()))
    fitness = [Trace(n, g["time_s"], g["fitness_q"]) for n, g in hold.items()]
    fitness += [
        Trace(f"{n} (estimate)", g["time_s"], g["fitness_estimate_q"], dash="dot")
        for n, g in hold.items()
        if "fitness_estimate_q" in g
    ]
    figs.append(
        FigureSpec(
            "fatigue-hold",
            f"hold-45-fatigue — {d['subject']}: angle, quadriceps fitness, stimulation frequency",
            [
                Panel(
                    "knee flexion [deg]",
                    [Trace(n, g["time_s"], g["theta_deg"]) for n, g in hold.items()]
                    + [Trace("θ_d", first["time_s"], first["theta_ref_deg"], dash="dash")],
                    invert=True,
                ),
                Panel("fitness μ_q", fitness),
                Panel("frequency [Hz]", [Trace(n, g["time_s"], g["frequency_Hz"], step=True) for n, g in hold.items()]),
            ],
        )
    )
    ilc = d["ilc"]
    figs.append(
        FigureSpec(
            "fatigue-ilc",
            f"repeated-extension — {d['subject']}: RMSE per trial (ILC learning curve)",
            [Panel("RMSE [deg]", [Trace(case, np.arange(1, len(v) + 1), v) for case, v in ilc["rmse_deg"].items()])],
            xlabel="trial",
        )
    )
    return figs


def study_fatigue(subject: str = "paraplegic1") -> Section:
    """The fatigue section, from :func:`fesknee.studies.fatigue.fatigue_section_data` on ``subject``, or a
    note where this fesknee has no fatigue study."""
    mod = _fatigue_module()
    title = "Fatigue (beyond the chapter: its studies run without fatigue)"
    claim = "The chapter's conclusion: avoid hyperstimulation and defer muscular fatigue."
    if mod is None or not hasattr(mod, "fatigue_section_data"):
        return Section(
            "fatigue",
            title,
            claim,
            [],
            {"skipped": "fesknee.studies.fatigue is not part of this fesknee"},
            note="Skipped: this fesknee has no fatigue study (fesknee.studies.fatigue.fatigue_section_data).",
            safety="passive",
        )
    d = mod.fatigue_section_data(subject)
    ilc = d["ilc"]
    ilc_rows = [
        [
            case,
            _fmt(float(v[0])) if len(v) else "—",
            _fmt(float(v[-1])) if len(v) else "—",
            _fmt(ilc["half_of_first_deg"].get(case)),
            _fmt(ilc["first_under_half"].get(case)) if ilc["first_under_half"].get(case) else "never",
            _fmt(ilc["fitness_end"].get(case)),
        ]
        for case, v in ilc["rmse_deg"].items()
    ]
    tables = [
        _rows_table("The fatigue model beside its published figures", d["calibration"]["rows"]),
        _rows_table(
            f"hold-45-fatigue on {d['subject']}: time to failure (angle out of ±{d['hold']['band_deg']:g}° for more "
            "than 1 s; — = held to the end), charge, fitness at the end",
            d["hold"]["rows"],
        ),
        Table(
            f"repeated-extension on {d['subject']}: ILC learning",
            [
                "case",
                "RMSE trial 1 [deg]",
                "RMSE last trial [deg]",
                "half of trial 1",
                "first trial under half",
                "fitness at the end",
            ],
            ilc_rows,
        ),
    ]
    chain = default_safety()
    return Section(
        "fatigue",
        title,
        claim,
        _fatigue_figures(d),
        {"calibration": d["calibration"]["rows"], "hold": d["hold"]["rows"], "ilc": d["ilc"]["rows"]},
        note=f"fesknee.studies.fatigue.fatigue_section_data('{d['subject']}') (its own subjects, whatever --subject; "
        f"{d.get('runtime_s', float('nan')):.0f} s). Its closed loops run on the library's default chain: {chain}. "
        "The model, its sources and the choices: docs/fatigue.md.",
        safety=chain,
        tables=tables,
    )
