"""The figure every plot draws on, and how a figure is written to a file.

A figure is a bare :class:`matplotlib.figure.Figure` with its own Agg canvas: it is never
registered with :mod:`matplotlib.pyplot`, so no global state and no display are needed, and a
figure its caller drops is freed like any other object (nothing piles up in pyplot's
registry, however many figures a run saves). A file is written atomically: the figure goes
to a temporary file that is renamed into place, so a reader never sees half a PNG.
"""

from __future__ import annotations

from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from needlesteer.output import atomic_write

__all__ = ["new_figure", "save_if_given"]


def new_figure(width_in: float, height_in: float, dpi: float) -> Figure:
    """An empty figure on its own Agg canvas, outside pyplot.

    Parameters
    ----------
    width_in, height_in : float
        Size, inches.
    dpi : float
        Pixels per inch.

    Returns
    -------
    Figure

    Examples
    --------
    >>> fig = new_figure(4.0, 3.0, 100)
    >>> fig.canvas.get_width_height()
    (400, 300)
    """
    fig = Figure(figsize=(width_in, height_in), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def save_if_given(fig: Figure, path: Path | None) -> Figure:
    """Write the figure atomically to ``path`` (its suffix names the format) when one is
    given; return the figure either way.

    Parameters
    ----------
    fig : Figure
    path : Path or None
        The file to write; None writes nothing.

    Returns
    -------
    Figure
        ``fig`` itself.

    Examples
    --------
    >>> fig = new_figure(1.0, 1.0, 50)
    >>> save_if_given(fig, None) is fig
    True
    """
    if path is not None:
        atomic_write(path, fig.savefig)
    return fig
