"""The paths figure: planned and executed paths with the moved markers (paper Figure 15).

One panel around the needle, x stretched as in the paper: the planned body curve, the tip's
track executed in the planner's own model and in each perturbed world, and every marker at
rest (hollow) and where the tissue has moved it when the tip stops in the planner's model
(filled), the obstacles with their d0 circle (ellipses, x being stretched). Cost: one body
curve and one line per run.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from needlesteer.kinematics import body_curve
from needlesteer.planning.result import PlanResult
from needlesteer.plot.canvas import new_figure, save_if_given
from needlesteer.plot.labels import label_points, nearest_first
from needlesteer.plot.layout import layout_with_legend_below, wrap_clauses
from needlesteer.plot.marks import (
    OBSTACLE,
    PATH,
    TARGET,
    obstacle_circles,
    own_markers,
    safety_radii,
)
from needlesteer.scenario import Scenario
from needlesteer.se3 import FloatArray
from needlesteer.simulate import TissueRun

__all__ = ["paths_figure"]


def paths_figure(
    scenario: Scenario,
    result: PlanResult,
    own: TissueRun,
    worlds: list[TissueRun],
    path: Path | None = None,
) -> Figure:
    """Planned and executed paths with the moved obstacles and target; written to ``path``
    if given.

    Parameters
    ----------
    scenario : Scenario
    result : PlanResult
        The plan whose body curve is drawn.
    own : TissueRun
        The plan executed in the planner's own model: its tip track, and its markers at
        rest and when the tip stops.
    worlds : list of TissueRun
        The plan executed in perturbed worlds: their tip tracks.
    path : Path, optional
        A file to write the figure to (PNG by its suffix), atomically.

    Returns
    -------
    Figure
        One panel, x stretched; the legend under it.
    """
    fig = new_figure(6.5, 8.0, 110)
    ax = fig.subplots()
    T0 = scenario.entry.pose()
    body = body_curve(
        T0,
        result.rotations_rad,
        result.lengths_mm,
        result.curvatures(scenario.needle.curvature_per_mm),
        spacing_mm=0.5,
    ).points_mm
    for i, run in enumerate(worlds):
        ax.plot(
            run.tip_mm[:, 0],
            run.tip_mm[:, 1],
            color="#e8a33d",
            lw=0.8,
            alpha=0.7,
            label=f"executed, perturbed worlds ({len(worlds)})" if i == 0 else None,
        )
    ax.plot(body[:, 0], body[:, 1], color=PATH, lw=2.0, label="planned path")
    ax.plot(
        own.tip_mm[:, 0],
        own.tip_mm[:, 1],
        "--",
        color=TARGET,
        lw=1.2,
        label="executed, planner's model",
    )
    mine = own_markers(own.marker_names)
    at_rest, moved = _draw_markers(ax, own, safety_radii(scenario, len(mine) - 1), mine)
    _set_view(fig, ax, scenario, body, at_rest, moved)
    layout_with_legend_below(fig, [ax], ncol=2)
    order = [0, *(k for k in nearest_first(moved, body[:, :2]) if k != 0)]
    label_points(
        ax,
        moved[order],
        [own.marker_names[mine[k]] for k in order],
        [TARGET if k == 0 else OBSTACLE for k in order],
        avoid_mm=np.vstack([body[::2, :2], own.tip_mm[::4, :2], at_rest]),
    )
    return save_if_given(fig, path)


def _draw_markers(
    ax: Axes, own: TissueRun, d0_mm: float | FloatArray, mine: list[int]
) -> tuple[FloatArray, FloatArray]:
    """The markers ``mine`` at rest (hollow) and when the tip stops (filled), the
    obstacles with their d0 circle; returns both positions (K, 2), the target first."""
    stop = int(np.argmax(own.base_mm >= own.base_mm.max() - 1e-9))
    at_rest = own.markers_mm[0, mine, :2]
    moved = own.markers_mm[stop, mine, :2]
    ax.plot(*at_rest[0], "o", mfc="none", mec=TARGET, ms=6)
    ax.plot(*moved[0], "*", color=TARGET, ms=10)
    if len(moved) > 1:
        ax.plot(at_rest[1:, 0], at_rest[1:, 1], "o", ls="none", mfc="none", mec=OBSTACLE, ms=6)
        ax.plot(moved[1:, 0], moved[1:, 1], "o", ls="none", color=OBSTACLE, ms=5)
        obstacle_circles(ax, moved[1:], d0_mm)
    return at_rest, moved


def _set_view(
    fig: Figure,
    ax: Axes,
    scenario: Scenario,
    body: FloatArray,
    at_rest: FloatArray,
    moved: FloatArray,
) -> None:
    """Limits around the entry's x and the path (P, 3), axis labels and the wrapped title."""
    xs = np.concatenate([body[:, 0], at_rest[:, 0]])
    near = np.abs(xs - scenario.entry.start_mm[0]) < 6.0
    ax.set_xlim(float(xs[near].min()) - 1.0, float(xs[near].max()) + 1.0)
    ax.set_ylim(-2.0, max(float(body[:, 1].max()), float(moved[0, 1]), float(at_rest[0, 1])) + 5.0)
    ax.set_xlabel("x (mm, stretched)")
    ax.set_ylabel("y, insertion depth (mm)")
    clauses = [
        f"{scenario.name}: planned and executed paths",
        "markers at rest (hollow) and when the tip stops (filled)",
    ]
    ax.set_title(wrap_clauses(fig, clauses, 8), fontsize=8)
