"""What a report section is (:class:`Section`, its :class:`Claim`, :class:`Table` and figures), the chain the
chapter's studies run on, and the helpers every section shares.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from ...control.registry import controller_names
from ...model.params import Subject
from ..closed_loop import run_closed_loop
from ..figspec import Panel, Trace

__all__ = [
    "SAFETY",
    "SAFETY_TEXT",
    "CHAIN_LABEL",
    "DOCS",
    "Claim",
    "Table",
    "StaticFigure",
    "Section",
    "default_safety",
]

SAFETY = "envelope"
"""The chain the chapter's closed-loop studies run on: the stateless envelope alone (no supervisor)."""

SAFETY_TEXT = {
    "envelope": 'raw chain (safety="envelope": the stateless stimulation envelope alone, no supervisor), '
    "as the chapter's unsupervised studies",
    "supervised": 'supervised (safety="supervised": the supervisor of fesknee run — sensor checks, fallback, '
    "slew limit, knee-angle guard — around the envelope)",
    "open loop": "open loop: no controller, so no safety chain (the stimulation is the study's own)",
    "passive": "no stimulation",
}

CHAIN_LABEL = {"envelope": "raw", "supervised": "supervised", "open loop": "open loop", "passive": "passive"}
"""The chain of a claim in one word, as the claims tables show it (raw: the envelope alone)."""

DOCS = {
    "convention": "docs/model.md#1-convention",
    "pendulum": "docs/model.md#passive-pendulum-eq-11-released-at-rest-from-45-no-stimulation",
    "pendulum-id": "docs/identification.md#least-squares-on-eq-11",
    "geometry": "docs/identification.md#geometry-table-1",
    "force-length": "docs/identification.md#forcelength-eq-12",
    "anthropometry": "docs/identification.md#anthropometry-table-2",
    "reduced": "docs/model.md#reduced-versus-full-model-fig-11",
    "hosm": "docs/control-hosm.md",
    "hosm-chapter": "docs/control-hosm.md#hosm-chapter-the-chapters-exact-form-and-how-it-behaves-on-our-model",
    "mpc": "docs/control-mpc-pp.md#mpc-steps-90---45-deg-at-2-s---60-deg-at-6-s",
    "mpc-robustness": "docs/control-mpc-pp.md#robustness-mpc-steps-plant-parameters-scaled-controller-on-the-"
    "nominal-model",
    "pp": "docs/control-mpc-pp.md#3-pole-placement-pp-q-pp-classic",
    "claims": "docs/control-mpc-pp.md#5-the-chapters-claims-against-these-figures",
    "sweeps": "docs/robustness.md#definitions",
    "physiology": "docs/model.md#the-card",
    "calibration": "docs/model.md#what-changes-in-the-chapters-studies",
    "report": "docs/report.md",
}
"""The doc sections the claims' reasons link (``path#anchor``, GitHub's heading anchors; tested)."""


@dataclass(frozen=True)
class Claim:
    """One row of the claims table.

    ``id`` numbers the chapter's claims (C1 pendulum, C2 identification, C3 reduced model, C4 HOSM, C5 MPC,
    C6 Fig. 15, C7 Fig. 16; ``docs/report.md``);
    ``reason`` is one sentence with numbers saying why the claim does not hold, is not assessed, or
    changed; ``doc`` the ``docs/*.md#anchor`` section that explains it; ``chain`` the safety chain the
    verdict was measured on (a key of :data:`SAFETY_TEXT`; its :class:`Section` fills it when empty).
    """

    section: str
    claim: str
    chapter: str
    measured: str
    holds: bool | None  # None: not assessed
    id: str = ""
    reason: str = ""
    doc: str = ""
    chain: str = ""

    @property
    def verdict(self) -> str:
        return {True: "holds", False: "does not hold", None: "not assessed"}[self.holds]


@dataclass(frozen=True)
class Table:
    """A table of a section: caption, column names, rows of cells (text, escaped when written)."""

    caption: str
    columns: list[str]
    rows: list[list]


@dataclass(frozen=True)
class StaticFigure:
    """A figure a study drew itself (matplotlib), rendered once: PNG (shown in the page) and SVG bytes."""

    key: str
    title: str
    png: bytes
    svg: bytes


@dataclass
class Section:
    """One study of the report."""

    key: str
    title: str
    chapter_claim: str
    figures: list
    measured: dict
    claims: list[Claim] = field(default_factory=list)
    note: str = ""
    safety: str = SAFETY
    tables: list[Table] = field(default_factory=list)

    def __post_init__(self) -> None:
        """Each claim measured on this section's chain unless it says otherwise."""
        self.claims[:] = [c if c.chain else replace(c, chain=self.safety) for c in self.claims]


def _fmt(v) -> str:
    if v is None:
        return "—"
    if isinstance(v, (bool, np.bool_)):
        return str(bool(v))
    if isinstance(v, (float, np.floating)):
        return "not finite" if not math.isfinite(v) else f"{v:.3g}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    if isinstance(v, dict):
        return ", ".join(f"{k} {_fmt(x)}" for k, x in v.items())
    return str(v)


def _pct(v) -> str:
    return "—" if v is None else f"{100 * v:.1f} %"


def _deg(x) -> np.ndarray:
    return np.degrees(np.asarray(x))


def _angle_panel(outputs: dict, with_ref: bool = True) -> Panel:
    traces = [Trace(f"θ {n}", o.result.time, o.result.theta_deg) for n, o in outputs.items()]
    first = next(iter(outputs.values())).result
    if with_ref and np.any(np.isfinite(first.theta_ref)):
        traces.append(Trace("θ_d", first.time, _deg(first.theta_ref), dash="dash", step=True))
    return Panel("knee flexion [deg]", traces, invert=True)


def _settled(m) -> bool:
    return all(t is not None for t in m["settling_time_s"])


def _available(*names) -> list[str]:
    have = set(controller_names())
    return [n for n in names if n in have]


def _closed(scenario, subject: Subject, controller: str):
    """A closed-loop study run on the raw chain (:data:`SAFETY`), whatever the library's default."""
    return run_closed_loop(scenario, subject, controller=controller, safety=SAFETY)


def default_safety() -> str:
    """The chain a study gets when it does not name one (the library's default)."""
    from ...safety.chain import DEFAULT_SAFETY

    return DEFAULT_SAFETY


def _same_passive(a: Subject, b: Subject) -> bool:
    """Same segment, passive joint and geometry parameters: the passive studies give the same numbers."""
    return a.segment == b.segment and a.passive == b.passive and a.geometry == b.geometry
