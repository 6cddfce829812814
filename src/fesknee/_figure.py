"""Matplotlib figures without pyplot: no backend is switched, no figure is left open.

>>> fig, ax = subplots(figsize=(2, 2))
>>> type(fig).__name__
'Figure'
"""

from __future__ import annotations

from matplotlib.figure import Figure

__all__ = ["subplots"]


def subplots(*args, figsize=None, **kwargs):
    """``(figure, axes)`` like ``matplotlib.pyplot.subplots``, on a figure no backend manages."""
    fig = Figure(figsize=figsize)
    return fig, fig.subplots(*args, **kwargs)
