"""Fitting text and legends to a figure: titles wrapped between their clauses, and one legend
under all the panels.

A title is a list of clauses; they are joined on one line while it fits the figure's width
(measured with the Agg renderer's text metrics) and broken between clauses where not, a
clause too long for a line of its own broken at its spaces. Cost: one text measurement per
clause and per line. The legend below is measured once and ``tight_layout`` keeps the panels
above it.
"""

from __future__ import annotations

import textwrap
from collections.abc import Sequence

from matplotlib.artist import Artist
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.font_manager import FontProperties

__all__ = ["layout_with_legend_below", "text_width_px", "wrap_clauses"]


def text_width_px(fig: Figure, text: str, fontsize: float) -> float:
    """The width of one line of text in the figure, pixels.

    Examples
    --------
    >>> from needlesteer.plot.canvas import new_figure
    >>> fig = new_figure(4.0, 1.0, 100)
    >>> text_width_px(fig, "ab", 9) < text_width_px(fig, "abab", 9)
    True
    """
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    w, _, _ = renderer.get_text_width_height_descent(text, FontProperties(size=fontsize), False)
    return float(w)


def wrap_clauses(
    fig: Figure, clauses: Sequence[str], fontsize: float, width: float = 0.94, sep: str = "; "
) -> str:
    """The clauses joined by ``sep``, broken into lines between clauses to fit.

    Parameters
    ----------
    fig : Figure
    clauses : sequence of str
    fontsize : float
        Points.
    width : float
        The lines' width, a fraction of the figure's width.
    sep : str
        Between clauses; a line broken after a clause ends with ``sep`` stripped of spaces.

    Returns
    -------
    str
        The lines joined by newlines; a clause too long for one line is broken at its spaces.

    Examples
    --------
    >>> from needlesteer.plot.canvas import new_figure
    >>> fig = new_figure(8.0, 1.0, 100)
    >>> wrap_clauses(fig, ["a short one", "another"], 9)
    'a short one; another'
    >>> print(wrap_clauses(fig, ["x" * 60, "y" * 60], 9))
    xxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxx;
    yyyyyyyyyyyyyyyyyyyyyyyyyyyyyyyyyyyyyyyyyyyyyyyyyyyyyyyyyyyy
    """
    limit = fig.bbox.width * width
    lines: list[str] = []
    line = ""
    for clause in clauses:
        trial = clause if not line else line + sep + clause
        if not line or text_width_px(fig, trial, fontsize) <= limit:
            line = trial
            continue
        lines.append(line + sep.rstrip())
        line = clause
    lines.append(line)
    out: list[str] = []
    for ln in lines:
        if text_width_px(fig, ln, fontsize) <= limit:
            out.append(ln)
            continue
        per_char = text_width_px(fig, ln, fontsize) / max(len(ln), 1)
        out += textwrap.wrap(ln, max(int(limit / per_char), 10), break_on_hyphens=False)
    return "\n".join(out)


def layout_with_legend_below(
    fig: Figure, axes: Sequence[Axes], ncol: int, fontsize: float = 7.0
) -> None:
    """``tight_layout`` with one legend of the axes' labelled artists (each label once)
    under all the panels, outside them.

    Parameters
    ----------
    fig : Figure
    axes : sequence of Axes
        The panels whose labelled artists go into the legend, first label first.
    ncol : int
        At most this many columns.
    fontsize : float
        Points.
    """
    handles: dict[str, Artist] = {}
    for ax in axes:
        for h, label in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(label, h)
    if not handles:
        fig.tight_layout()
        return
    legend = fig.legend(
        list(handles.values()),
        list(handles),
        loc="lower center",
        bbox_to_anchor=(0.5, 0.005),
        ncol=min(ncol, len(handles)),
        fontsize=fontsize,
        frameon=False,
    )
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    height = legend.get_window_extent(renderer).height / fig.bbox.height
    fig.tight_layout(rect=(0.0, min(height + 0.01, 0.5), 1.0, 1.0))
