"""The report's page: the claims table, the tables and figures of each section, the versions, one
self-contained HTML file.
"""

from __future__ import annotations

import base64
import html
import importlib.metadata as md
import json
import os
import platform
import re
from pathlib import Path

from ...model.params import PARAM_NAMES, Subject
from ..figspec import plotly_js, save_static, to_plotly_html
from .base import CHAIN_LABEL, DOCS, SAFETY, SAFETY_TEXT, Claim, Section, StaticFigure, Table, _fmt

__all__ = ["REPOSITORY", "doc_link", "claim_order", "claims_text", "save_figure", "write_page", "check_claims"]

# --------------------------------------------------------------------------- page

_CSS = """body{font-family:system-ui,sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:1em 0;font-size:.9em}td,th{border:1px solid #ccc;padding:.3em .5em;
vertical-align:top}th{background:#f3f3f3}.holds{background:#e6f4e6}.fails{background:#fbe6e6}
.na{background:#f3f3f3}section{border-top:2px solid #ddd;margin-top:2em}code{background:#f5f5f5;padding:0 .2em}
.claim{background:#f8f8ff;border-left:4px solid #88a;padding:.4em .8em}figure{margin:1em 0}
.chain{font-size:.9em;color:#555}.why{font-size:.9em}img{max-width:100%}"""

_ROW_CLASS = {True: "holds", False: "fails", None: "na"}

REPOSITORY = Path(__file__).resolve().parents[4]
"""The source checkout this fesknee runs from (its ``docs/`` exist only in a checkout)."""


def doc_link(doc: str, page_dir: Path | None) -> str:
    """``docs/x.md#anchor`` as HTML: a link relative to the page when the repository's file exists, else text."""
    path, _, anchor = doc.partition("#")
    target = REPOSITORY / path
    text = f"<code>{html.escape(doc)}</code>"
    if page_dir is None or not target.is_file():
        return text
    href = os.path.relpath(target, Path(page_dir).resolve()) + (f"#{anchor}" if anchor else "")
    return f"<a href='{html.escape(href)}'>{text}</a>"


def _why(c: Claim, page_dir: Path | None) -> str:
    if c.holds is True or not c.reason:
        return ""
    return f"{html.escape(c.reason)} — {doc_link(c.doc, page_dir)}" if c.doc else html.escape(c.reason)


def claim_order(c: Claim) -> tuple:
    """Sort key of a claim id: C2.10 after C2.9, C6.1a before C6.1b."""
    return tuple(int(p) if p.isdigit() else p for p in re.findall(r"\d+|[a-z]+", c.id))


def _claims_table(claims: list[Claim], page_dir: Path | None = None) -> str:
    claims = sorted(claims, key=claim_order)
    rows = "".join(
        f"<tr class='{_ROW_CLASS[c.holds]}' data-claim='{html.escape(c.id)}'><td>{html.escape(c.id)}</td>"
        f"<td>{html.escape(c.section)}</td><td>{html.escape(c.claim)}</td><td>{html.escape(c.chapter)}</td>"
        f"<td>{html.escape(c.measured)}</td><td>{html.escape(CHAIN_LABEL.get(c.chain, c.chain))}</td>"
        f"<td>{c.verdict}</td><td class='why'>{_why(c, page_dir)}</td></tr>"
        for c in claims
    )
    return (
        "<table id='claims'><tr><th>id</th><th>section</th><th>claim</th><th>the chapter reports</th>"
        "<th>we measure</th><th>chain</th><th>verdict</th><th>why it does not hold (and where it is explained)</th>"
        "</tr>"
        f"{rows}</table>"
    )


def claims_text(claims: list[Claim]) -> str:
    """The claims table as plain text (Markdown), as ``claims.md`` and the closing notes carry it."""
    esc = lambda s: str(s).replace("|", "\\|")  # noqa: E731
    lines = ["| id | claim | we measure | chain | verdict | why (doc) |", "|---|---|---|---|---|---|"]
    for c in sorted(claims, key=claim_order):
        why = "" if c.holds is True or not c.reason else f"{c.reason} ({c.doc})"
        chain = CHAIN_LABEL.get(c.chain, c.chain)
        lines.append(f"| {c.id} | {esc(c.claim)} | {esc(c.measured)} | {chain} | {c.verdict} | {esc(why)} |")
    return "\n".join(lines) + "\n"


def _table_html(t: Table) -> str:
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in t.columns)
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(_fmt(v) if not isinstance(v, str) else v)}</td>" for v in r) + "</tr>"
        for r in t.rows
    )
    return f"<table><caption>{html.escape(t.caption)}</caption><tr>{head}</tr>{body}</table>"


def _params_table(subject: Subject) -> str:
    rows = []
    for full in PARAM_NAMES:
        part, fieldname = full.split(".")
        info = type(getattr(subject, part)).model_fields[fieldname]
        unit = (info.json_schema_extra or {}).get("unit", "")
        rows.append(
            f"<tr><td>{full}</td><td>{subject.get(full):g}</td><td>{html.escape(unit)}</td>"
            f"<td>{html.escape(subject.sources.get(full, '—'))}</td></tr>"
        )
    return "<table><tr><th>parameter</th><th>value</th><th>unit</th><th>source</th></tr>" + "".join(rows) + "</table>"


def _versions() -> dict:
    names = [
        "fesknee",
        "numpy",
        "scipy",
        "casadi",
        "osqp",
        "daqp",
        "control",
        "pydantic",
        "matplotlib",
        "plotly",
        "pandas",
        "pyarrow",
        "dask",
        "distributed",
        "ezc3d",
        "typer",
        "rich",
    ]
    out = {"python": platform.python_version()}
    for n in names:
        try:
            out[n] = md.version(n)
        except md.PackageNotFoundError:
            out[n] = "not installed"
    return out


def _measured_html(measured: dict) -> str:
    return (
        "<details><summary>measured figures (JSON)</summary><pre>"
        + html.escape(json.dumps(measured, indent=1, default=_fmt))
        + "</pre></details>"
    )


def _figure_html(f) -> str:
    if isinstance(f, StaticFigure):
        img = base64.b64encode(f.png).decode("ascii")
        body = f"<img alt='{html.escape(f.title)}' src='data:image/png;base64,{img}'>"
    else:
        body = to_plotly_html(f)
    return (
        f"<figure data-figure='{f.key}'>{body}<figcaption>{html.escape(f.title)} — static: "
        f"<a href='figures/{f.key}.png'>PNG</a>, <a href='figures/{f.key}.svg'>SVG</a></figcaption></figure>"
    )


def save_figure(f, folder: Path) -> None:
    """Write ``key.png`` and ``key.svg`` of a figure of the report into ``folder``."""
    if isinstance(f, StaticFigure):
        folder.mkdir(parents=True, exist_ok=True)
        (folder / f"{f.key}.png").write_bytes(f.png)
        (folder / f"{f.key}.svg").write_bytes(f.svg)
    else:
        save_static(f, folder)


def write_page(
    out: Path,
    subject: Subject,
    sections: list[Section],
    command: str,
    elapsed_s: float,
    timings: dict | None = None,
    page_dir: Path | None = None,
) -> Path:
    """Write ``index.html`` (plotly.js embedded once) into ``out`` and return its path.

    ``page_dir`` is where the page will live (links to ``docs/`` are relative to it); ``timings`` the
    seconds each study took.
    """
    claims = [c for s in sections for c in s.claims]
    n_hold = sum(c.holds is True for c in claims)
    n_fail = sum(c.holds is False for c in claims)
    chains = sorted({s.safety for s in sections if s.safety in ("envelope", "supervised")})
    body = [
        f"<h1>fesknee — the chapter's study, subject <code>{html.escape(subject.name)}</code></h1>",
        f"<p>Regenerate with <code>{html.escape(command)}</code> (took {elapsed_s:.0f} s). Every figure is also "
        "in <code>figures/</code> as PNG and SVG; the claims as <code>claims.json</code> and "
        "<code>claims.md</code>.</p>",
        "<p class='chain'>Safety chain: the chapter's closed-loop studies and the sweeps run on the "
        f"{html.escape(SAFETY_TEXT[SAFETY])}; each section names its chain"
        + (f" (used here: {', '.join(chains)})" if chains else "")
        + ".</p>",
        f"<h2>Claims</h2><p>{n_hold} of {len(claims)} claims hold on our model, {n_fail} do not, "
        f"{len(claims) - n_hold - n_fail} are not assessed. What each section is and how the claims are numbered: "
        f"{doc_link(DOCS['report'], page_dir)}.</p>",
        _claims_table(claims, page_dir),
    ]
    for s in sections:
        figs = "".join(_figure_html(f) for f in s.figures)
        rows = "".join(
            f"<tr class='{_ROW_CLASS[c.holds]}'><td>{html.escape(c.id)}</td><td>{html.escape(c.claim)}</td>"
            f"<td>{html.escape(c.measured)}</td><td>{c.verdict}</td><td class='why'>{_why(c, page_dir)}</td></tr>"
            for c in s.claims
        )
        body.append(
            f"<section id='{s.key}'><h2>{html.escape(s.title)}</h2><p class='claim'>Chapter: "
            f"{html.escape(s.chapter_claim)}</p><p class='chain'>Chain: "
            f"{html.escape(SAFETY_TEXT.get(s.safety, s.safety))}</p>"
            + (f"<p>{html.escape(s.note)}</p>" if s.note else "")
            + "".join(_table_html(t) for t in s.tables)
            + figs
            + (
                "<table class='section-claims'><tr><th>id</th><th>claim</th><th>we measure</th><th>verdict</th>"
                f"<th>why</th></tr>{rows}</table>"
                if rows
                else ""
            )
            + _measured_html(s.measured)
            + "</section>"
        )
    body.append("<section id='parameters'><h2>Parameters used</h2>" + _params_table(subject) + "</section>")
    if timings:
        rows = "".join(f"<tr><td>{html.escape(k)}</td><td>{v:.1f}</td></tr>" for k, v in timings.items())
        body.append(
            "<section id='timings'><h2>Time per study</h2><table><tr><th>study</th><th>wall time [s]</th></tr>"
            f"{rows}</table></section>"
        )
    versions = "".join(f"<tr><td>{k}</td><td>{v}</td></tr>" for k, v in _versions().items())
    body.append(f"<section id='versions'><h2>Versions</h2><table>{versions}</table></section>")
    page = (
        "<!doctype html><html lang='en'><head><meta charset='utf-8'><title>fesknee report</title>"
        f"<style>{_CSS}</style><script>{plotly_js()}</script></head><body>" + "".join(body) + "</body></html>"
    )
    index = out / "index.html"
    index.write_text(page, encoding="utf-8")
    return index


def check_claims(claims: list[Claim]) -> None:
    """Every claim has a unique id; every claim that does not hold or is not assessed gives its reason and doc."""
    ids = [c.id for c in claims]
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup or not all(ids):
        raise ValueError(f"claims need unique ids: duplicated {dup}, {ids.count('')} without an id")
    bare = [c.id for c in claims if c.holds is not True and not (c.reason and c.doc)]
    if bare:
        raise ValueError(f"claims {bare} do not hold or are not assessed, and give no reason with its doc section")
