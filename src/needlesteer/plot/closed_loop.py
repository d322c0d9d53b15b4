"""Figures of a closed loop: the run in the plane with its errors, and its animation.

The figure has two panels: the plane view (x stretched around the entry) with the tip and
the target, truth and estimate, the obstacles along their tracks, when the tip stops
(filled, with their d0 circle) and at rest (faint), and the re-plans; and the distances
over time, tip to target (closed and open loop) and the tip estimate's error, on a log
scale. The animation draws one picture per tissue snapshot of the run: the deforming mesh
coloured by |u| on one colour scale for all pictures, the tip so far, and the markers,
whose names move with them. The tissue's fields are computed before, by
:func:`needlesteer.tissue.snapshots.snapshot_fields`; a picture only redraws: one
Gouraud-shaded triangulation of the mesh and O(K) artists moved, for K markers.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.artist import Artist
from matplotlib.axes import Axes
from matplotlib.collections import EllipseCollection
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.text import Annotation, Text

from needlesteer.plot.canvas import new_figure, save_if_given
from needlesteer.plot.labels import label_points, nearest_first
from needlesteer.plot.layout import layout_with_legend_below
from needlesteer.plot.marks import OBSTACLE, TARGET, obstacle_circles, own_markers, safety_radii
from needlesteer.scenario import Scenario
from needlesteer.se3 import FloatArray
from needlesteer.tissue.snapshots import SnapshotFields

if TYPE_CHECKING:
    from needlesteer.closed_loop import ClosedLoopRun

__all__ = ["closed_loop_animation", "closed_loop_figure", "closed_loop_frames"]


def closed_loop_figure(
    scenario: Scenario,
    run: ClosedLoopRun,
    open_loop: ClosedLoopRun | None = None,
    path: Path | None = None,
) -> Figure:
    """The closed loop: tip and target (truth and estimate) in the plane, errors over time;
    written to ``path`` if given.

    Parameters
    ----------
    scenario : Scenario
    run : ClosedLoopRun
    open_loop : ClosedLoopRun, optional
        The plan executed open loop in the same world, drawn for comparison.
    path : Path, optional
        A file to write the figure to (PNG by its suffix), atomically.

    Returns
    -------
    Figure
        The plane view (x stretched around the entry; the target and the obstacles along
        their tracks in the world, where they are when the tip stops (filled; the obstacles
        with their d0 circle) and at rest (faint)) and the distances over time.
    """
    fig = new_figure(11.0, 6.5, 110)
    ax, ax_err = fig.subplots(1, 2)
    est_tip = np.array([e.tip_mm for e in run.estimates])
    est_tgt = np.array(
        [e.target_mm if e.target_mm is not None else [np.nan] * 3 for e in run.estimates]
    )
    _draw_tip_and_target(ax, run, open_loop, est_tip, est_tgt)
    _draw_obstacles_and_replans(ax, scenario, run)
    _set_plane_view(ax, scenario, run)
    _draw_errors(ax_err, run, open_loop, est_tip)
    layout_with_legend_below(fig, (ax, ax_err), ncol=4)
    target = run.markers_mm[:, 0]
    own = own_markers(run.marker_names)[1:]
    obstacles = run.markers_mm[:, own]
    names = [run.marker_names[k] for k in own]
    order = sorted(range(len(names)), key=lambda k: run.clearance_mm.get(names[k], float("inf")))
    label_points(
        ax,
        obstacles[-1, order, :2],
        [names[k] for k in order],
        OBSTACLE,
        avoid_mm=np.vstack([run.tip_mm[::4, :2], target[[0, -1], :2], obstacles[0, :, :2]]),
    )
    return save_if_given(fig, path)


def _draw_tip_and_target(
    ax: Axes,
    run: ClosedLoopRun,
    open_loop: ClosedLoopRun | None,
    est_tip: FloatArray,
    est_tgt: FloatArray,
) -> None:
    """The plane view's tip tracks (closed loop, its estimate (E, 3), the open loop) and the
    target's track, estimate (E, 3), rest and final positions."""
    if open_loop is not None:
        ax.plot(
            open_loop.tip_mm[:, 0],
            open_loop.tip_mm[:, 1],
            color="0.6",
            lw=1.0,
            label="open loop, executed",
        )
    ax.plot(
        run.tip_mm[:, 0], run.tip_mm[:, 1], color="red", lw=1.2, zorder=3, label="closed loop tip"
    )
    ax.plot(est_tip[:, 0], est_tip[:, 1], color="red", lw=0.6, ls=":", label="tip estimate")
    target = run.markers_mm[:, 0]
    name = run.marker_names[0]
    ax.plot(target[:, 0], target[:, 1], color=TARGET, lw=1.0, label=f"target {name}'s track")
    ax.plot(
        *target[0, :2],
        "*",
        ms=11,
        mfc="none",
        mec=TARGET,
        alpha=0.45,
        label=f"target {name} at rest",
    )
    ax.plot(
        *target[-1, :2],
        "*",
        ms=12,
        color=TARGET,
        zorder=5,
        label=f"target {name} when the tip stops",
    )
    ax.plot(est_tgt[:, 0], est_tgt[:, 1], color=TARGET, lw=0.6, ls=":", label="target estimate")


def _draw_obstacles_and_replans(ax: Axes, scenario: Scenario, run: ClosedLoopRun) -> None:
    """The obstacles' tracks, rest (faint) and final positions with their d0 circles, and
    a square where each re-plan estimated the tip."""
    obstacles = run.markers_mm[:, own_markers(run.marker_names)[1:]]
    if obstacles.shape[1]:
        for k in range(obstacles.shape[1]):
            ax.plot(obstacles[:, k, 0], obstacles[:, k, 1], color=OBSTACLE, lw=0.7)
        ax.plot(
            obstacles[0, :, 0],
            obstacles[0, :, 1],
            "o",
            ms=4,
            mfc="none",
            mec=OBSTACLE,
            alpha=0.45,
            label="obstacles at rest",
        )
        ax.plot(
            obstacles[-1, :, 0],
            obstacles[-1, :, 1],
            "o",
            ms=5,
            color=OBSTACLE,
            zorder=4,
            label="obstacles when the tip stops",
        )
        obstacle_circles(ax, obstacles[-1, :, :2], safety_radii(scenario, obstacles.shape[1]))
    for i, r in enumerate(run.replans):
        ax.plot(
            *r.tip_estimate_mm[:2],
            "s",
            ms=4,
            mfc="none",
            mec="blue",
            zorder=5,
            label="re-plans (at the estimated tip)" if i == 0 else None,
        )


def _set_plane_view(ax: Axes, scenario: Scenario, run: ClosedLoopRun) -> None:
    """The plane view's limits (x magnified around the entry) and labels."""
    target = run.markers_mm[:, 0]
    x0 = float(scenario.entry.start_mm[0])
    xs = np.concatenate([run.tip_mm[:, 0], target[:, 0], [x0 - 4.0, x0 + 4.0]])
    ax.set_xlim(float(xs.min()) - 1.0, float(xs.max()) + 1.0)  # the bends are small: x magnified
    ax.set_ylim(-3.0, float(max(run.tip_mm[:, 1].max(), target[:, 1].max())) + 6.0)
    ax.set_xlabel("x (mm, stretched)")
    ax.set_ylabel("y (mm, insertion)")
    ax.set_title("plane view", fontsize=9)


def _draw_errors(
    ax_err: Axes, run: ClosedLoopRun, open_loop: ClosedLoopRun | None, est_tip: FloatArray
) -> None:
    """Tip to target over time (closed and open loop, the truth) and the tip estimate's
    (E, 3) error, on a log scale."""
    if open_loop is not None:
        ax_err.plot(
            open_loop.t_s,
            np.linalg.norm(open_loop.tip_mm - open_loop.markers_mm[:, 0], axis=1),
            color="0.5",
            ls="--",
            label="open loop: tip to target (truth)",
        )
    err = np.linalg.norm(run.tip_mm - run.markers_mm[:, 0], axis=1)
    ax_err.plot(
        run.t_s, err, color="red", lw=1.0, zorder=3, label="closed loop: tip to target (truth)"
    )
    t_est = np.array([e.t_s for e in run.estimates])
    idx = np.searchsorted(run.t_s, t_est).clip(0, len(run.t_s) - 1)
    ax_err.plot(
        t_est,
        np.linalg.norm(est_tip - run.tip_mm[idx], axis=1),
        color="blue",
        lw=0.7,
        label="closed loop: tip estimate error",
    )
    ax_err.set_yscale("log")
    ax_err.set_xlabel("t (s)")
    ax_err.set_ylabel("distance (mm)")
    ax_err.set_title(
        f"target error at stop: closed {run.target_error_mm:.2f} mm"
        + ("" if open_loop is None else f", open {open_loop.target_error_mm:.2f} mm"),
        fontsize=9,
    )


@dataclass
class _Picture:
    """The artists of the animation's figure that each picture moves or redraws."""

    ax: Axes
    norm: Normalize
    needle: Line2D
    needle_near: Line2D
    marks: Line2D
    star: Line2D
    star_near: Line2D
    track_near: Line2D
    obstacles_near: Line2D
    circles: EllipseCollection
    title: Text
    labels: list[dict[int, Annotation]]
    """The names placed in each panel, by their index into ``order``."""
    order: list[int]
    """The markers named, by their index in the run, most important first."""
    shading: list[Artist] = field(default_factory=list)
    """The current picture's mesh, removed before the next is drawn."""


def closed_loop_frames(
    scenario: Scenario,
    run: ClosedLoopRun,
    fields: SnapshotFields,
    open_loop: ClosedLoopRun | None = None,
) -> tuple[Figure, Callable[[int], None]]:
    """The figure of :func:`closed_loop_animation` and the function that draws picture i.

    Parameters
    ----------
    scenario : Scenario
    run : ClosedLoopRun
    fields : SnapshotFields
        The tissue at each of ``run.snapshots``
        (:func:`needlesteer.tissue.snapshots.snapshot_fields`).
    open_loop : ClosedLoopRun, optional
        The plan executed open loop in the same world, drawn for comparison.

    Returns
    -------
    Figure
        Left, the whole phantom: the deforming mesh coloured by |u| (one colour scale for
        all pictures, with its bar), the needle's tip track, the markers (named where the
        names fit). Right, around the needle with x stretched: the tip so far, the open
        loop's, the target's and obstacles' tracks so far, the obstacles with their d0
        circle. Picture 0 is drawn.
    callable
        ``draw(i)`` redraws the figure as picture i, the i-th snapshot.
    """
    from matplotlib.cm import ScalarMappable

    if len(fields) != len(run.snapshots):
        raise ValueError(f"{len(fields)} tissue fields for {len(run.snapshots)} snapshots")
    peak = fields.peak_mm
    norm = Normalize(vmin=0.0, vmax=peak if peak > 0.0 else 1.0)
    fig = new_figure(9.6, 6.6, 90)
    ax, ax_near = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.0, 0.8]})
    fig.colorbar(ScalarMappable(norm=norm, cmap="viridis"), ax=ax, label="|u| (mm)", shrink=0.9)
    _frame_axes(scenario, run, ax, ax_near, open_loop)
    picture = _frame_artists(fig, scenario, run, ax, ax_near, norm)

    def draw(i: int) -> None:
        _draw_picture(picture, run, fields, i)

    if run.snapshots:
        draw(0)
    return fig, draw


def _frame_axes(
    scenario: Scenario,
    run: ClosedLoopRun,
    ax: Axes,
    ax_near: Axes,
    open_loop: ClosedLoopRun | None,
) -> None:
    """The animation's two panels: the open loop's tip track, limits, labels, titles."""
    size = scenario.tissue.size_mm
    x0 = float(scenario.entry.start_mm[0])
    ymax = min(
        float(max(run.tip_mm[:, 1].max(), run.markers_mm[:, 0, 1].max())) + 15.0,
        float(size[1]) + 3.0,
    )
    for a in (ax, ax_near):
        if open_loop is not None:
            a.plot(
                open_loop.tip_mm[:, 0],
                open_loop.tip_mm[:, 1],
                color="0.75" if a is ax else "0.5",
                lw=0.8,
                ls="--",
                label="open loop, executed",
            )
        a.set_ylim(-3.0, ymax)
        a.set_ylabel("y (mm, insertion)")
    ax.set_xlim(-2.0, float(size[0]) + 2.0)
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_title("the phantom", fontsize=9)
    ax_near.set_xlim(x0 - 4.0, x0 + 4.0)
    ax_near.set_xlabel("x (mm, stretched)")
    ax_near.set_title("around the needle", fontsize=9)


def _frame_artists(
    fig: Figure, scenario: Scenario, run: ClosedLoopRun, ax: Axes, ax_near: Axes, norm: Normalize
) -> _Picture:
    """The artists each picture moves, drawn at the markers' rest positions; the layout
    with the legend below, and the markers' names placed where they fit."""
    m0 = run.markers_mm[0]
    d0 = safety_radii(scenario, len(m0) - 1)
    needle = ax.plot([], [], color="red", lw=1.5, label="closed loop tip")[0]
    needle_near = ax_near.plot([], [], color="red", lw=1.5)[0]
    marks = ax.plot(m0[1:, 0], m0[1:, 1], "o", mfc="none", mec="white", ms=5, zorder=5)[0]
    star = ax.plot(*m0[0, :2], "*", color="yellow", ms=10, zorder=6, label="target")[0]
    star_near = ax_near.plot(*m0[0, :2], "*", color=TARGET, ms=10, zorder=6)[0]
    track_near = ax_near.plot([], [], color=TARGET, lw=1.0)[0]
    obstacles_near = ax_near.plot(
        m0[1:, 0], m0[1:, 1], "o", color=OBSTACLE, ms=4, zorder=5, label="obstacles"
    )[0]
    circles = obstacle_circles(ax_near, m0[1:, :2], d0)
    title = fig.suptitle(" ", fontsize=10)
    layout_with_legend_below(fig, (ax, ax_near), ncol=5)
    names = list(run.marker_names)
    order = [0, *(1 + nearest_first(m0[1:, :2], run.tip_mm[:, :2]))]
    labels = [
        label_points(
            a,
            m0[order, :2],
            [names[k] for k in order],
            colour,
            avoid_mm=np.vstack([run.tip_mm[::4, :2], m0[:, :2]]),
            backdrop=None if a is ax else "white",
        )
        for a, colour in (
            (ax, "white"),
            (ax_near, [TARGET if k == 0 else OBSTACLE for k in order]),
        )
    ]
    return _Picture(
        ax,
        norm,
        needle,
        needle_near,
        marks,
        star,
        star_near,
        track_near,
        obstacles_near,
        circles,
        title,
        labels,
        order,
    )


def _draw_picture(p: _Picture, run: ClosedLoopRun, fields: SnapshotFields, i: int) -> None:
    """Redraw the animation's figure as picture i: the mesh deformed by snapshot i's field,
    the tracks up to its frame, the markers and their names where they are then."""
    from matplotlib.tri import Triangulation

    for artist in p.shading:
        artist.remove()
    p.shading.clear()
    index, _, _ = run.snapshots[i]
    pts = fields.points_mm
    u = fields.displacements_mm[i]
    tri = Triangulation(pts[:, 0] + u[:, 0], pts[:, 1] + u[:, 1], fields.triangles)
    p.shading.append(
        p.ax.tripcolor(
            tri,
            np.linalg.norm(u, axis=1),
            shading="gouraud",
            cmap="viridis",
            norm=p.norm,
            zorder=0,
        )
    )
    p.shading.extend(p.ax.triplot(tri, color="white", lw=0.15, alpha=0.4, zorder=1))
    tip = run.tip_mm[: index + 1]
    p.needle.set_data(tip[:, 0], tip[:, 1])
    p.needle_near.set_data(tip[:, 0], tip[:, 1])
    m = run.markers_mm[index]
    p.marks.set_data(m[1:, 0], m[1:, 1])
    p.star.set_data([m[0, 0]], [m[0, 1]])
    p.star_near.set_data([m[0, 0]], [m[0, 1]])
    track = run.markers_mm[: index + 1, 0]
    p.track_near.set_data(track[:, 0], track[:, 1])
    p.obstacles_near.set_data(m[1:, 0], m[1:, 1])
    p.circles.set_offsets(m[1:, :2])
    for placed in p.labels:
        for j, text in placed.items():
            text.xy = (float(m[p.order[j], 0]), float(m[p.order[j], 1]))
    p.title.set_text(f"t = {run.t_s[index]:.1f} s, base travel {run.base_mm[index]:.1f} mm")


def closed_loop_animation(
    scenario: Scenario,
    run: ClosedLoopRun,
    fields: SnapshotFields,
    path: Path,
    open_loop: ClosedLoopRun | None = None,
) -> int:
    """An animated GIF of :func:`closed_loop_frames`: the deforming tissue, the needle, the
    markers, the closed loop against the open loop.

    Parameters
    ----------
    scenario : Scenario
    run : ClosedLoopRun
    fields : SnapshotFields
        The tissue at each of ``run.snapshots``, computed by the library
        (:func:`needlesteer.tissue.snapshots.snapshot_fields`): drawing solves nothing.
    path : Path
        The GIF to write, atomically.
    open_loop : ClosedLoopRun, optional
        The plan executed open loop in the same world, drawn for comparison.

    Returns
    -------
    int
        The number of pictures: one per tissue snapshot of the run (about one a second).
    """
    from matplotlib.animation import FuncAnimation, PillowWriter

    from needlesteer.output import atomic_write

    fig, draw = closed_loop_frames(scenario, run, fields, open_loop)
    anim = FuncAnimation(fig, draw, frames=len(run.snapshots))
    atomic_write(path, lambda tmp: anim.save(str(tmp), writer=PillowWriter(fps=4)))
    return len(run.snapshots)
