"""One description of a figure, drawn twice: interactive (plotly) and static (matplotlib PNG + SVG).

>>> spec = FigureSpec("demo", "A demo", [Panel("y", [Trace("a", [0, 1], [1, 2])])])
>>> "plotly" in to_plotly_html(spec)
True
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class Trace:
    """One line: name, x, y, and an optional dash style ('solid', 'dash', 'dot') and step drawing."""

    name: str
    x: object
    y: object
    dash: str = "solid"
    step: bool = False


@dataclass(frozen=True)
class Panel:
    """One set of axes sharing x with the others: y label, traces, y axis inverted or not."""

    ylabel: str
    traces: list[Trace]
    invert: bool = False


@dataclass(frozen=True)
class FigureSpec:
    """A figure: file stem, title, panels stacked vertically, x label."""

    key: str
    title: str
    panels: list[Panel]
    xlabel: str = "time [s]"
    kind: str = "line"
    extra: dict = field(default_factory=dict)


_DASH_MPL = {"solid": "-", "dash": "--", "dot": ":", "dashdot": "-."}


def save_static(spec: FigureSpec, folder: Path) -> tuple[Path, Path]:
    """Write ``key.png`` and ``key.svg`` with matplotlib; return both paths."""
    from matplotlib.figure import Figure  # no pyplot: no backend switch, nothing left open

    n = len(spec.panels)
    fig = Figure(figsize=(8, 2.4 * n + 0.6))
    axes = fig.subplots(n, 1, sharex=spec.kind == "line", squeeze=False)
    for ax, panel in zip(axes[:, 0], spec.panels, strict=True):
        for i, tr in enumerate(panel.traces):
            x, y = np.asarray(tr.x, float), np.asarray(tr.y, float)
            style = dict(
                label=tr.name,
                ls=_DASH_MPL.get(tr.dash, "-"),
                lw=1.2,
                color="k" if tr.dash == "dash" and tr.name.startswith("θ_d") else f"C{i}",
            )
            if spec.kind == "hist":
                ax.hist(y[np.isfinite(y)], bins=30, alpha=0.6, label=tr.name)
            elif spec.kind == "scatter":
                ax.plot(x, y, "o", ms=3, label=tr.name)
            elif tr.step:
                ax.step(x, y, where="post", **style)
            else:
                ax.plot(x, y, **style)
        ax.set_ylabel(panel.ylabel)
        if panel.invert:
            ax.invert_yaxis()
        ax.grid(alpha=0.3)
        if panel.traces:
            ax.legend(fontsize=7, loc="best")
    axes[-1, 0].set_xlabel(spec.xlabel)
    fig.suptitle(spec.title, fontsize=10)
    fig.tight_layout()
    folder.mkdir(parents=True, exist_ok=True)
    png, svg = folder / f"{spec.key}.png", folder / f"{spec.key}.svg"
    fig.savefig(png, dpi=110)
    fig.savefig(svg)
    return png, svg


def _plotly_figure(spec: FigureSpec):
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    n = len(spec.panels)
    fig = make_subplots(rows=n, cols=1, shared_xaxes=spec.kind == "line", vertical_spacing=0.06)
    for row, panel in enumerate(spec.panels, start=1):
        for tr in panel.traces:
            x = np.asarray(tr.x, float)
            y = np.asarray(tr.y, float)
            if spec.kind == "hist":
                fig.add_trace(go.Histogram(x=y[np.isfinite(y)], name=tr.name, opacity=0.6, nbinsx=30), row=row, col=1)
            else:
                mode = "markers" if spec.kind == "scatter" else "lines"
                line = (
                    None
                    if spec.kind == "scatter"
                    else dict(dash=tr.dash, shape="hv" if tr.step else "linear", width=1.5)
                )
                fig.add_trace(go.Scatter(x=x, y=y, name=tr.name, mode=mode, line=line), row=row, col=1)
        fig.update_yaxes(title_text=panel.ylabel, autorange="reversed" if panel.invert else True, row=row, col=1)
    fig.update_xaxes(title_text=spec.xlabel, row=n, col=1)
    fig.update_layout(
        title=spec.title,
        height=230 * n + 90,
        margin=dict(l=60, r=20, t=50, b=40),
        legend=dict(font=dict(size=10)),
        barmode="overlay",
    )
    return fig


def to_plotly_html(spec: FigureSpec) -> str:
    """An HTML fragment (a div and its script) drawing the figure with the page's embedded plotly.js."""
    fig = _plotly_figure(spec)
    return fig.to_html(
        full_html=False,
        include_plotlyjs=False,
        div_id=f"fig-{spec.key}",
        config={"displaylogo": False, "responsive": True},
    )


def plotly_js() -> str:
    """The plotly.js bundle shipped with the plotly package (embedded once per report, no network)."""
    from plotly.offline import get_plotlyjs

    return get_plotlyjs()
