"""Naming markers in a panel without clutter.

Marker names are placed one by one, most important first (the target, then the obstacles
nearest the needle): a name goes beside its point, to the right else to the left, where it
overlaps no name already placed, the panel's legend nor any other point, and stays inside
its panel; else it is left out. At most :data:`LABEL_LIMIT` names go into one panel. The
placement is measured in pixels, so it runs once the figure's layout is final. Cost: for N
points and M points to avoid, O(N (N + M)) box tests, each name drawn once or twice.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from matplotlib.axes import Axes
from matplotlib.text import Annotation
from matplotlib.transforms import Bbox

from needlesteer.se3 import FloatArray

__all__ = ["LABEL_LIMIT", "label_points", "nearest_first"]

LABEL_LIMIT = 20
"""At most this many marker names in one panel; the rest of the markers go unnamed."""


def _inside(inner: Bbox, outer: Bbox, slack_px: float = 0.5) -> bool:
    return bool(
        inner.x0 >= outer.x0 - slack_px
        and inner.y0 >= outer.y0 - slack_px
        and inner.x1 <= outer.x1 + slack_px
        and inner.y1 <= outer.y1 + slack_px
    )


def label_points(
    ax: Axes,
    xy_mm: FloatArray,
    names: Sequence[str],
    colours: Sequence[str] | str,
    *,
    limit: int = LABEL_LIMIT,
    fontsize: float = 7.0,
    avoid_mm: FloatArray | None = None,
    backdrop: str | None = "white",
) -> dict[int, Annotation]:
    """Name the points that have room, in the order given (most important first).

    Parameters
    ----------
    ax : Axes
        The panel, its layout final (after ``tight_layout``).
    xy_mm : ndarray, shape (N, 2)
        The points, mm.
    names : sequence of str, length N
    colours : str or sequence of str, length N
        One colour for all names, or one per point.
    limit : int
        At most this many names.
    fontsize : float
        Points.
    avoid_mm : ndarray, shape (M, 2), optional
        More points no name may cover, mm.
    backdrop : str or None
        A translucent box of this colour behind each name; None, no box.

    Returns
    -------
    dict of int to Annotation
        The names placed, by the index of their point.

    Examples
    --------
    >>> from needlesteer.plot.canvas import new_figure
    >>> ax = new_figure(3.0, 3.0, 100).subplots()
    >>> _ = ax.set_xlim(0, 10), ax.set_ylim(0, 10)
    >>> sorted(label_points(ax, np.array([[2.0, 5.0], [50.0, 5.0]]), ["A", "B"], "k"))
    [0]
    """
    renderer = ax.figure.canvas.get_renderer()  # type: ignore[attr-defined]
    ax.apply_aspect()
    panel = ax.get_window_extent(renderer)
    points = np.asarray(xy_mm, dtype=float).reshape(-1, 2)
    others = points if avoid_mm is None else np.vstack([points, np.reshape(avoid_mm, (-1, 2))])
    others_px = ax.transData.transform(others[np.all(np.isfinite(others), axis=1)])
    legend = ax.get_legend()
    taken: list[Bbox] = [] if legend is None else [legend.get_window_extent(renderer)]
    placed: dict[int, Annotation] = {}
    for k, (point, name) in enumerate(zip(points, names, strict=True)):
        if len(placed) >= limit:
            break
        own = ax.transData.transform(point) if np.all(np.isfinite(point)) else None
        if own is None or not panel.contains(*own):
            continue
        near = others_px[np.linalg.norm(others_px - own, axis=1) > 0.5]
        colour = colours if isinstance(colours, str) else colours[k]
        text = _place_beside(
            ax, point, name, colour, near, panel, taken, fontsize=fontsize, backdrop=backdrop
        )
        if text is not None:
            placed[k] = text
    return placed


def _place_beside(
    ax: Axes,
    point: FloatArray,
    name: str,
    colour: str,
    near_px: FloatArray,
    panel: Bbox,
    taken: list[Bbox],
    *,
    fontsize: float,
    backdrop: str | None,
) -> Annotation | None:
    """The name put to the right of its point (2,), else to its left, where it stays inside
    the panel and covers none of the other points (P, 2, pixels) nor the boxes taken (its
    box then joins them); None where neither side has room."""
    renderer = ax.figure.canvas.get_renderer()  # type: ignore[attr-defined]
    for dx, ha in ((4.0, "left"), (-4.0, "right")):
        text = ax.annotate(
            name,
            (float(point[0]), float(point[1])),
            xytext=(dx, 1.5),
            textcoords="offset points",
            ha=ha,
            va="bottom",
            fontsize=fontsize,
            color=colour,
            zorder=7,
            bbox=None
            if backdrop is None
            else {"boxstyle": "square,pad=0.1", "fc": backdrop, "ec": "none", "alpha": 0.6},
        )
        box = text.get_window_extent(renderer)
        hit = (
            (near_px[:, 0] > box.x0 - 2.0)
            & (near_px[:, 0] < box.x1 + 2.0)
            & (near_px[:, 1] > box.y0 - 2.0)
            & (near_px[:, 1] < box.y1 + 2.0)
        )
        if _inside(box, panel) and not hit.any() and not any(box.overlaps(b) for b in taken):
            taken.append(box)
            return text
        text.remove()
    return None


def nearest_first(points_mm: FloatArray, path_mm: FloatArray) -> np.ndarray:
    """Indices of the points ordered by their distance to a polyline's points.

    Parameters
    ----------
    points_mm : ndarray, shape (K, 2)
    path_mm : ndarray, shape (P, 2 or 3)
        The polyline's points (only x, y are used), mm.

    Returns
    -------
    ndarray of int, shape (K,)
        Nearest first; ties keep their order.

    Examples
    --------
    >>> nearest_first(np.array([[5.0, 0.0], [1.0, 0.0], [3.0, 0.0]]), np.zeros((1, 2))).tolist()
    [1, 2, 0]
    """
    if len(points_mm) == 0:
        return np.zeros(0, dtype=int)
    d = np.linalg.norm(points_mm[:, None, :] - path_mm[None, :, :2], axis=2).min(axis=1)
    return np.argsort(d, kind="stable")
