"""Figures of the tissue's motion: the markers over time, and the displacement field.

The markers figure draws each marker's x and y displacement over time (like the paper's
Figure 13), the base's pauses shaded; of many markers the legend names the target and the
few that move the most. The field figure draws the deformed mesh coloured by the
displacement magnitude, the needle tip's track and the markers, named nearest the needle
first where the names fit. Both draw arrays given to them: nothing about the tissue is
computed here. Cost: O(T K) lines for T times and K markers; one Gouraud-shaded
triangulation of the mesh.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from needlesteer.plot.canvas import new_figure, save_if_given
from needlesteer.plot.labels import LABEL_LIMIT, label_points, nearest_first
from needlesteer.simulate import TissueRun

__all__ = ["field_figure", "markers_figure"]

_LEGEND_LINES = 8
"""The markers figure names at most this many markers (target first) in its legend."""


def markers_figure(run: TissueRun, path: Path | None = None) -> Figure:
    """Displacement of every marker over time, x and y; written to ``path`` if given.

    Parameters
    ----------
    run : TissueRun
        The markers' positions over time (the target first) and when the base moved.
    path : Path, optional
        A file to write the figure to (PNG by its suffix), atomically.

    Returns
    -------
    Figure
        Two panels, x and y. The legend, outside the panels, names the target (the first
        marker) and, of more than a handful of markers, only those that move the most; the
        others are drawn thin and grey.
    """
    fig = new_figure(9.0, 6.0, 110)
    ax_x, ax_y = fig.subplots(2, 1, sharex=True)
    disp = run.markers_mm[:, :, :2] - run.markers_mm[:1, :, :2]
    n = len(run.marker_names)
    if n <= _LEGEND_LINES:
        named = list(range(n))
    else:
        peak = np.abs(disp[:, 1:]).max(axis=(0, 2))
        named = [0, *sorted(1 + np.argsort(-peak, kind="stable")[: _LEGEND_LINES - 1])]
    others = [k for k in range(n) if k not in named]
    for ax, a in ((ax_x, 0), (ax_y, 1)):
        if others:
            lines = ax.plot(run.t_s, disp[:, others, a], color="0.7", lw=0.5, zorder=1)
            lines[0].set_label(f"{len(others)} other markers")
        for k in named:
            name = run.marker_names[k] + (" (target)" if k == 0 else "")
            ax.plot(run.t_s, disp[:, k, a], lw=1.2, label=name, zorder=2)
        rest = ~run.moving
        ax.fill_between(
            run.t_s,
            0,
            1,
            where=rest,
            color="0.92",
            transform=ax.get_xaxis_transform(),
            step="mid",
            zorder=0,
        )
        ax.axhline(0.0, color="0.5", lw=0.6)
    ax_x.set_ylabel("x displacement (mm)")
    ax_y.set_ylabel("y displacement (mm)")
    ax_y.set_xlabel("time (s); shaded: base at rest (pauses, hold)")
    ax_x.legend(
        fontsize=7,
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
        title=None if not others else "moving the most",
        title_fontsize=7,
    )
    fig.suptitle(
        f"marker displacements; tip arc {run.tip_arc_mm[-1]:.2f} mm after "
        f"{run.base_mm.max():.2f} mm of base travel",
        fontsize=9,
    )
    fig.tight_layout()
    return save_if_given(fig, path)


def field_figure(
    points_xy: np.ndarray,
    triangles: np.ndarray,
    displacement_xy: np.ndarray,
    markers_mm: np.ndarray,
    names: tuple[str, ...],
    tip_mm: np.ndarray,
    path: Path | None = None,
    title: str | None = None,
) -> Figure:
    """The deformed mesh coloured by |u|, with the markers and the needle tip's track;
    written to ``path`` if given.

    Parameters
    ----------
    points_xy : ndarray, shape (V, 2)
        Mesh vertices at rest, mm.
    triangles : ndarray of int, shape (E, 3)
    displacement_xy : ndarray, shape (V, 2)
        Displacement of each vertex, mm.
    markers_mm : ndarray, shape (K, 2 or 3)
        Marker positions (the target first), mm.
    names : tuple of str, length K
    tip_mm : ndarray, shape (T, 2 or 3)
        The needle tip's track, mm.
    path : Path, optional
        A file to write the figure to (PNG by its suffix), atomically.
    title : str, optional
        The figure's title (default: the final field on the deformed mesh).

    Returns
    -------
    Figure
        Markers are named nearest the needle first, where the names fit.
    """
    from matplotlib.tri import Triangulation

    fig = new_figure(6.0, 8.0, 110)
    ax = fig.subplots()
    deformed = points_xy + displacement_xy
    tri = Triangulation(deformed[:, 0], deformed[:, 1], triangles)
    mag = np.linalg.norm(displacement_xy, axis=1)
    shade = ax.tripcolor(tri, mag, shading="gouraud", cmap="viridis")
    ax.triplot(tri, color="white", lw=0.1, alpha=0.4)
    ax.plot(tip_mm[:, 0], tip_mm[:, 1], color="red", lw=1.0, label="needle tip path")
    ax.plot(markers_mm[1:, 0], markers_mm[1:, 1], "o", mfc="none", mec="white", ms=5)
    ax.plot(*markers_mm[0, :2], "*", color="yellow", ms=10, label=f"target {names[0]}")
    fig.colorbar(shade, ax=ax, label="|u| (mm)")
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    title = title or "final displacement field (deformed mesh)"
    if len(names) > LABEL_LIMIT:
        title += f"\nnamed: at most {LABEL_LIMIT} of {len(names)} markers, nearest the needle first"
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    xy = np.asarray(markers_mm)[:, :2]
    order = [0, *(k for k in nearest_first(xy, np.asarray(tip_mm)[:, :2]) if k != 0)]
    label_points(
        ax,
        xy[order],
        [names[k] for k in order],
        "white",
        avoid_mm=np.asarray(tip_mm)[::4, :2],
        backdrop=None,
    )
    return save_if_given(fig, path)
