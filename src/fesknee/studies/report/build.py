"""``build_report``: every part of the report run (the fatigue study in a second process meanwhile) and
the folder written all or nothing.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Iterable
from pathlib import Path

from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from ...model.params import Subject, load_subject, subject_to_toml
from . import beside, controllers, model
from .base import Section
from .beside import counterpart, study_calibration, study_fatigue, study_physiology
from .page import check_claims, claims_text, save_figure, write_page
from .sweeps import study_sweeps

__all__ = ["CHAPTER_STUDIES", "STEPS", "build_report", "MARKER"]

# --------------------------------------------------------------------------- the report


def _one(fn: Callable[[Subject], Section | None]) -> Callable[[Subject], list[Section]]:
    return lambda s: [x for x in [fn(s)] if x is not None]


CHAPTER_STUDIES: tuple[tuple[str, str, bool], ...] = (
    ("pendulum", "pendulum", False),
    ("identification", "identification (Fig. 4)", False),
    ("fig11", "full vs reduced (Fig. 11)", True),
    ("hosm", "HOSM (Fig. 8–9)", True),
    ("mpc", "MPC (Fig. 12–13)", True),
    ("fig14", "MPC robustness (Fig. 14)", True),
    ("comparison", "comparison (Fig. 15–16)", True),
)
"""The chapter's studies: (key, label, involves the active muscle). The last tells which are re-run on a
subject's ``-v0`` pair."""

STEPS = tuple(k for k, _, _ in CHAPTER_STUDIES) + ("sweeps", "physiology", "calibration", "fatigue")
"""Every part of the report, in its order (``build_report(only=...)`` picks some)."""


def _chapter_study(key: str) -> Callable[[Subject], list[Section]]:
    """The study function of ``key``, looked up when called (so that it can be replaced, e.g. in tests)."""

    def run(subject: Subject) -> list[Section]:
        if key == "comparison":
            return list(controllers.study_comparison(subject))
        module, fn = {
            "pendulum": (model, "study_pendulum"),
            "identification": (model, "study_identification"),
            "fig11": (model, "study_reduced_vs_full"),
            "hosm": (controllers, "study_hosm"),
            "mpc": (controllers, "study_mpc"),
            "fig14": (controllers, "study_robustness"),
        }[key]
        return [x for x in [getattr(module, fn)(subject)] if x is not None]

    return run


def _timed_fatigue() -> tuple[Section, float]:
    t0 = time.perf_counter()
    return study_fatigue(), time.perf_counter() - t0


def build_report(
    out: Path,
    subject: Subject,
    subject_arg: str = "healthy",
    sweep_n: int = 20,
    progress: bool = True,
    workers: int = 2,
    only: Iterable[str] | None = None,
) -> Path:
    """Run every study on ``subject`` and write ``out/index.html`` (all or nothing); return its path.

    Parameters
    ----------
    out : the report's folder (checked before the studies run, replaced only when they are done)
    subject : the subject of the chapter's studies
    subject_arg : how the user named it (a shipped name gets its ``-v0`` pair compared)
    sweep_n : runs per controller in the Monte-Carlo sweeps
    progress : show a progress bar
    workers : with 2 or more, the fatigue study runs in a second process meanwhile
    only : the parts to run, keys of :data:`STEPS` (default: all)
    """
    from ...files import check_output_dir, write_output_dir

    selected = set(STEPS if only is None else only)
    unknown = selected - set(STEPS)
    if unknown:
        raise ValueError(f"unknown report part(s) {sorted(unknown)}: use {', '.join(STEPS)}")
    out = Path(out)
    check_output_dir(out)
    final_dir = Path(os.path.abspath(out))
    start = time.perf_counter()

    def fill(tmp: Path) -> None:
        timings: dict[str, float] = {}
        sections: list[Section] = []
        pool = future = None
        if "fatigue" in selected and workers > 1 and beside._fatigue_module() is not None:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor

            pool = ProcessPoolExecutor(max_workers=1, mp_context=mp.get_context("spawn"))
            future = pool.submit(_timed_fatigue)
        try:
            chapter = [(k, label, muscle) for k, label, muscle in CHAPTER_STUDIES if k in selected]

            def chapter_step(k: str) -> Callable[[], list[Section]]:
                return lambda: _chapter_study(k)(subject)

            steps: list[tuple[str, Callable[[], list[Section]]]] = [(label, chapter_step(k)) for k, label, _ in chapter]
            if "sweeps" in selected:
                steps.append(
                    (
                        "Monte-Carlo sweeps",
                        lambda: _one(lambda _s: study_sweeps(subject_arg, sweep_n, tmp / "sweeps"))(subject),
                    )
                )
            if "physiology" in selected:
                steps.append(("physiology card", lambda: [study_physiology(subject)]))
            pair = counterpart(subject_arg) if "calibration" in selected else None
            if pair is not None:
                studies = [(label, _chapter_study(k), muscle) for k, label, muscle in chapter]
                steps.append(
                    (
                        f"calibrated vs v0 ({pair})",
                        lambda: [study_calibration(subject, load_subject(pair), list(sections), studies)],
                    )
                )
            if "fatigue" in selected and future is None:
                steps.append(("fatigue", lambda: [study_fatigue()]))
            with Progress(
                TextColumn("{task.description:<32}"), BarColumn(), TimeElapsedColumn(), disable=not progress
            ) as bar:
                task = bar.add_task("studies", total=len(steps) + (future is not None))
                for label, step in steps:
                    bar.update(task, description=label)
                    t0 = time.perf_counter()
                    sections += step()
                    timings[label] = time.perf_counter() - t0
                    bar.advance(task)
                if future is not None:
                    bar.update(task, description="fatigue (second process)")
                    t0 = time.perf_counter()
                    section, seconds = future.result()
                    sections.append(section)
                    timings["fatigue (second process, in parallel)"] = seconds
                    timings["waiting for the fatigue study"] = time.perf_counter() - t0
                    bar.advance(task)
        finally:
            if pool is not None:
                pool.shutdown(cancel_futures=True)
        if "calibration" in selected and pair is None:
            sections.append(
                Section(
                    "calibration",
                    "Calibrated muscle against the previous one",
                    "The claims judged on the calibrated muscle and on fesknee 0.1's.",
                    [],
                    {"skipped": f"{subject_arg} has no -v0 pair"},
                    note=f"Skipped: '{subject_arg}' is not a shipped subject with a -v0 (or calibrated) pair.",
                )
            )
        claims = [c for s in sections for c in s.claims]
        check_claims(claims)
        for s in sections:
            for f in s.figures:
                save_figure(f, tmp / "figures")
        (tmp / "claims.json").write_text(
            json.dumps([c.__dict__ | {"verdict": c.verdict} for c in claims], indent=1, ensure_ascii=False)
        )
        (tmp / "claims.md").write_text(claims_text(claims))
        (tmp / "subject.toml").write_text(subject_to_toml(subject))
        command = f"fesknee reproduce --out {out} --subject {subject_arg}"
        write_page(tmp, subject, sections, command, time.perf_counter() - start, timings, final_dir)
        (tmp / MARKER).write_text("written by fesknee reproduce\n")

    # the folder is checked before the studies run, and replaced all or nothing when they are done
    write_output_dir(out, fill, command="reproduce")
    return out / "index.html"


MARKER = ".fesknee-report"
"""File that marks a directory as a report fesknee may overwrite."""
