"""``fesknee reproduce``: every study of the chapter, one self-contained HTML report.

Each study is a function returning :class:`~fesknee.studies.report.base.Section` objects: figures
(plotly embedded offline, and PNG + SVG for papers), tables, and rows of the claims table
(:class:`~fesknee.studies.report.base.Claim`: the chapter's claim, what it reports, what we measure,
and a verdict computed from the measurement by the criterion written in the row). A claim that does
not hold, is not assessed, or changes with the calibrated muscle carries one sentence giving the
reason with its numbers and the doc section that explains it (``docs/*.md#anchor``).

The chapter's closed-loop studies and the Monte-Carlo sweeps run on the raw chain
(``safety="envelope"``), passed explicitly whatever the library's default; every section says which
chain it ran on. One module per part: :mod:`.base` (what a section is), :mod:`.model`,
:mod:`.controllers`, :mod:`.sweeps`, :mod:`.beside` (physiology, calibrated against ``-v0``,
fatigue), :mod:`.page` (the HTML) and :mod:`.build` (:func:`build_report`). What each section shows
and how claims are numbered: ``docs/report.md``.
"""

from ..._lazy import lazy_exports

_EXPORTS = {
    "build_report": "build",
    "STEPS": "build",
    "MARKER": "build",
    "Claim": "base",
    "Section": "base",
    "check_claims": "page",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
