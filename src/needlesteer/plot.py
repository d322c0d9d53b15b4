"""Figures. The only module that imports matplotlib; it reads results and never the reverse.

Figures are drawn on a bare :class:`matplotlib.figure.Figure` with the Agg canvas, so no
global pyplot state and no display are needed. Each ``draw_*`` function builds and returns
its figure; the function of the same name without ``draw_`` writes it to a file.

Marker names are placed one by one, most important first (the target, then the obstacles
nearest the needle): a name goes beside its point where it overlaps no name already placed
and stays inside its panel, else it is left out, and at most :data:`LABEL_LIMIT` names go
into one panel. Titles are wrapped between their clauses to the figure's width.
"""

from __future__ import annotations

import textwrap
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.artist import Artist
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import EllipseCollection
from matplotlib.figure import Figure
from matplotlib.font_manager import FontProperties
from matplotlib.patches import Rectangle
from matplotlib.text import Annotation
from matplotlib.transforms import Bbox

from needlesteer.kinematics import body_curve
from needlesteer.observations import Observations
from needlesteer.output import atomic_write
from needlesteer.planning.result import PlanResult
from needlesteer.scenario import Scenario
from needlesteer.se3 import FloatArray
from needlesteer.simulate import Timeline, TissueRun

if TYPE_CHECKING:
    from needlesteer.calibrate import Calibration, Prediction
    from needlesteer.closed_loop import ClosedLoopRun
    from needlesteer.tissue.model import TissueModel

__all__ = [
    "LABEL_LIMIT",
    "calibration_figure",
    "closed_loop_animation",
    "closed_loop_figure",
    "closed_loop_frames",
    "draw_calibration_figure",
    "draw_closed_loop_figure",
    "draw_field_figure",
    "draw_markers_figure",
    "draw_paths_figure",
    "draw_plan_figure",
    "field_figure",
    "markers_figure",
    "paths_figure",
    "plan_figure",
]

LABEL_LIMIT = 20
"""At most this many marker names in one panel; the rest of the markers go unnamed."""

_LEGEND_LINES = 8
"""The markers figure names at most this many markers (target first) in its legend."""

_TARGET = "#27ae60"
_OBSTACLE = "#c0392b"
_PATH = "#1f4e9c"


def _save(fig: Figure, path: Path) -> None:
    """Write a figure atomically (a temporary file renamed into place)."""
    atomic_write(path, fig.savefig)


def _new_figure(width_in: float, height_in: float, dpi: float) -> Figure:
    fig = Figure(figsize=(width_in, height_in), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def _inside(inner: Bbox, outer: Bbox, slack_px: float = 0.5) -> bool:
    return bool(
        inner.x0 >= outer.x0 - slack_px
        and inner.y0 >= outer.y0 - slack_px
        and inner.x1 <= outer.x1 + slack_px
        and inner.y1 <= outer.y1 + slack_px
    )


def _label_points(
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
    """Name the points (N, 2) that have room, in the order given (most important first).

    A name goes to the right of its point, else to its left, where it overlaps no name
    already placed, the panel's legend, nor any point (of ``xy_mm`` and ``avoid_mm``
    (M, 2)) other than its own, and stays inside the panel; else it is left out. At most
    ``limit`` names. Call this once the figure's layout is final (after ``tight_layout``):
    the placement is measured in pixels. ``backdrop``: a translucent box of this colour
    behind each name. Returns the names placed, by the index of their point.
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
                (near[:, 0] > box.x0 - 2.0)
                & (near[:, 0] < box.x1 + 2.0)
                & (near[:, 1] > box.y0 - 2.0)
                & (near[:, 1] < box.y1 + 2.0)
            )
            if _inside(box, panel) and not hit.any() and not any(box.overlaps(b) for b in taken):
                taken.append(box)
                placed[k] = text
                break
            text.remove()
    return placed


def _text_width_px(fig: Figure, text: str, fontsize: float) -> float:
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    w, _, _ = renderer.get_text_width_height_descent(text, FontProperties(size=fontsize), False)
    return float(w)


def _wrap_clauses(
    fig: Figure, clauses: Sequence[str], fontsize: float, width: float = 0.94, sep: str = "; "
) -> str:
    """The clauses joined by ``sep``, broken into lines between clauses to fit ``width``
    (a fraction of the figure's width); a clause too long for one line is broken at its
    spaces."""
    limit = fig.bbox.width * width
    lines: list[str] = []
    line = ""
    for clause in clauses:
        trial = clause if not line else line + sep + clause
        if not line or _text_width_px(fig, trial, fontsize) <= limit:
            line = trial
            continue
        lines.append(line + sep.rstrip())
        line = clause
    lines.append(line)
    out: list[str] = []
    for ln in lines:
        if _text_width_px(fig, ln, fontsize) <= limit:
            out.append(ln)
            continue
        per_char = _text_width_px(fig, ln, fontsize) / max(len(ln), 1)
        out += textwrap.wrap(ln, max(int(limit / per_char), 10), break_on_hyphens=False)
    return "\n".join(out)


def _layout_with_legend_below(
    fig: Figure, axes: Sequence[Axes], ncol: int, fontsize: float = 7.0
) -> None:
    """``tight_layout`` with one legend of the axes' labelled artists (each label once)
    under all the panels, outside them."""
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


def _nearest_first(points_mm: FloatArray, path_mm: FloatArray) -> np.ndarray:
    """Indices of the points (K, 2) ordered by their distance to a polyline's points (P, 2)."""
    if len(points_mm) == 0:
        return np.zeros(0, dtype=int)
    d = np.linalg.norm(points_mm[:, None, :] - path_mm[None, :, :2], axis=2).min(axis=1)
    return np.argsort(d, kind="stable")


def _obstacle_circles(ax: Axes, xy_mm: FloatArray, d0_mm: float) -> EllipseCollection:
    """A dashed circle of radius d0 around each obstacle (K, 2), in data units (an ellipse
    where x is stretched), as one collection, with a stand-in for the legend. Move them
    with ``set_offsets``."""
    xy = np.asarray(xy_mm, dtype=float).reshape(-1, 2)
    circles = EllipseCollection(
        np.full(len(xy), 2.0 * d0_mm),
        np.full(len(xy), 2.0 * d0_mm),
        np.zeros(len(xy)),
        units="xy",
        offsets=xy,
        offset_transform=ax.transData,
        facecolors="none",
        edgecolors=_OBSTACLE,
        linestyles="--",
        linewidths=0.6,
        zorder=2,
    )
    ax.add_collection(circles, autolim=False)
    if len(xy):
        ax.plot(
            [],
            [],
            "o",
            ms=9,
            mfc="none",
            mec=_OBSTACLE,
            mew=0.6,
            label=f"d0 = {d0_mm:g} mm around each obstacle",
        )
    return circles


def _plan_positions(
    scenario: Scenario, result: PlanResult, timeline: Timeline | None
) -> tuple[FloatArray, FloatArray, FloatArray | None, FloatArray | None]:
    """Where the plan's figure draws the target and the obstacles: the target where the
    plan aims (3,), the obstacles (K, 3) at the timeline's end (at rest without one), and
    the tracks of the target (T, 3) and obstacles (T, K, 3) over the insertion, if known."""
    rest = np.asarray(scenario.obstacle_positions_mm, dtype=np.float64).reshape(-1, 3)
    if timeline is None or timeline.obstacles_mm.shape[1:] != rest.shape:
        return np.asarray(result.target_final_mm), rest, None, None
    return (
        np.asarray(result.target_final_mm),
        np.asarray(timeline.obstacles_mm[-1]),
        np.asarray(timeline.target_mm),
        np.asarray(timeline.obstacles_mm),
    )


def _plan_panel(
    ax: Axes,
    scenario: Scenario,
    result: PlanResult,
    zoom: bool,
    timeline: Timeline | None = None,
) -> tuple[FloatArray, list[str], FloatArray]:
    """One panel of the plan figure; returns the obstacles' drawn positions (K, 2) and
    their names, nearest the needle first, and the other points (M, 2) their names must
    not cover, for :func:`_label_points`."""
    T0 = scenario.entry.pose()
    kappa = scenario.needle.curvature_per_mm
    size = scenario.tissue.size_mm
    ax.add_patch(
        Rectangle((0, 0), size[0], size[1], fill=True, fc="#f6efe6", ec="#8a7a66", lw=1.0, zorder=0)
    )
    for i, cand in enumerate(result.fan):
        pts = body_curve(T0, cand.rotations_rad, cand.lengths_mm, kappa, spacing_mm=1.0).points_mm
        ax.plot(
            pts[:, 0],
            pts[:, 1],
            color="#9aa5b1" if cand.feasible else "#e0a0a0",
            lw=0.6,
            zorder=1,
            label="candidate fan (first step)" if i == 0 else None,
        )
    body = body_curve(T0, result.rotations_rad, result.lengths_mm, kappa, spacing_mm=0.5)
    ax.plot(
        body.points_mm[:, 0],
        body.points_mm[:, 1],
        color=_PATH,
        lw=2.0,
        zorder=3,
        label=f"chosen path ({result.n_segments} segments)",
    )
    turns = body_curve(
        T0,
        result.rotations_rad,
        result.lengths_mm,
        kappa,
        spacing_mm=float(result.lengths_mm.max()) + 1.0,
    ).points_mm
    ax.plot(
        turns[1:-1, 0],
        turns[1:-1, 1],
        "o",
        ms=4,
        mfc="white",
        mec=_PATH,
        zorder=4,
        label="turning points",
    )
    d0 = scenario.cost.d0_mm
    g, obstacles, target_track, obstacle_tracks = _plan_positions(scenario, result, timeline)
    g0 = np.asarray(scenario.target.position_mm)
    rest = np.asarray(scenario.obstacle_positions_mm, dtype=np.float64).reshape(-1, 3)
    target_moved = bool(np.linalg.norm(g[:2] - g0[:2]) > 1e-6)
    obstacles_moved = obstacle_tracks is not None and bool(
        np.any(np.linalg.norm(obstacles[:, :2] - rest[:, :2], axis=1) > 1e-6)
    )
    if obstacles_moved:
        assert obstacle_tracks is not None
        ax.plot(
            rest[:, 0],
            rest[:, 1],
            "o",
            ms=4,
            mfc="none",
            mec=_OBSTACLE,
            label="obstacles at rest",
            alpha=0.45,
            zorder=4,
        )
        for k in range(len(rest)):
            ax.plot(
                obstacle_tracks[:, k, 0],
                obstacle_tracks[:, k, 1],
                color=_OBSTACLE,
                lw=0.7,
                zorder=4,
                label="obstacles' tracks during the insertion" if k == 0 else None,
            )
    where = "when the tip stops (predicted)" if obstacles_moved else "at rest"
    _obstacle_circles(ax, obstacles[:, :2], d0)
    if len(obstacles):
        ax.plot(
            obstacles[:, 0],
            obstacles[:, 1],
            "o",
            color=_OBSTACLE,
            ms=5 if len(obstacles) <= LABEL_LIMIT else 3.5,
            zorder=5,
            label=f"obstacles {where}",
        )
    name = scenario.target.name
    if target_moved:
        ax.plot(
            g0[0],
            g0[1],
            "*",
            ms=11,
            mfc="none",
            mec=_TARGET,
            label=f"target {name} at rest",
            alpha=0.45,
            zorder=4,
        )
        if target_track is not None:
            ax.plot(
                target_track[:, 0],
                target_track[:, 1],
                color=_TARGET,
                lw=1.0,
                zorder=5,
                label=f"target {name}'s track during the insertion",
            )
    ax.plot(
        g[0],
        g[1],
        "*",
        color=_TARGET,
        ms=12,
        zorder=6,
        label=f"target {name} where the plan aims (predicted)"
        if target_moved
        else f"target {name}",
    )
    s0 = scenario.entry.start_mm
    ax.plot(s0[0], s0[1], "v", color="black", ms=7, zorder=6, label="entry")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    if zoom:
        xs = np.concatenate([body.points_mm[:, 0], [g[0], g0[0]]])
        pad = max(2.5, d0 + 0.5)
        ax.set_xlim(xs.min() - pad, xs.max() + pad)
        ax.set_ylim(-3.0, max(g[1], g0[1], float(body.points_mm[:, 1].max())) + 8.0)
        ax.set_title("around the path (x stretched); in brackets: clearance", fontsize=9)
    else:
        ax.set_xlim(-2, size[0] + 2)
        ax.set_ylim(-4, size[1] + 2)
        ax.set_aspect("equal")
        title = f"{scenario.name}: XOY plane"
        if len(obstacles) > LABEL_LIMIT:
            title += f"\nnamed: at most {LABEL_LIMIT} of {len(obstacles)} obstacles, nearest first"
        ax.set_title(title, fontsize=9)
    avoid = np.vstack([body.points_mm[::2, :2], np.array([g[:2], g0[:2], s0[:2]])])
    names = [o.name for o in scenario.obstacles]
    order = sorted(range(len(names)), key=lambda k: result.clearance_mm.get(names[k], float("inf")))
    if zoom:
        names = [
            f"{n} ({result.clearance_mm[n]:.2f} mm)" if n in result.clearance_mm else n
            for n in names
        ]
    return obstacles[order, :2], [names[k] for k in order], avoid


def draw_plan_figure(
    scenario: Scenario, result: PlanResult, *, timeline: Timeline | None = None
) -> Figure:
    """The scenario, the candidate fan and the chosen path (paper Figures 9, 15).

    Parameters
    ----------
    scenario : Scenario
    result : PlanResult
    timeline : Timeline, optional
        The plan's timeline (:func:`needlesteer.simulate.timeline` with the planner's own
        predictor): the obstacles are drawn where it ends, with their tracks and the
        target's. The target is always drawn where the plan aims (``target_final_mm``);
        where that is not its position at rest, the rest positions are drawn faint. Without
        a timeline (or with one of other obstacles) the obstacles are drawn at rest.

    Returns
    -------
    Figure
        Two panels: the whole plane, and around the path with x stretched.
    """
    fig = _new_figure(10.0, 7.0, 120)
    ax_full, ax_zoom = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.0, 1.3]})
    labels = [
        _plan_panel(ax, scenario, result, zoom=zoom, timeline=timeline)
        for ax, zoom in ((ax_full, False), (ax_zoom, True))
    ]
    bevel = ", ".join(f"{b:.2f}" for b in np.degrees(result.bevel_rad))
    moved = bool(
        np.linalg.norm(result.target_final_mm[:2] - scenario.target.position_mm[:2]) > 1e-6
    )
    clauses = [
        f"{result.planner} plan: {result.status}",
        f"bevel [{bevel}] deg",
        f"target error {result.target_error_mm:.3f} mm"
        + (" (to the target where the tissue moves it)" if moved else ""),
        f"min clearance {result.min_clearance_mm:.2f} mm"
        if result.clearance_mm
        else "no obstacles",
    ]
    fig.suptitle(_wrap_clauses(fig, clauses, 9), fontsize=9)
    _layout_with_legend_below(fig, (ax_full, ax_zoom), ncol=3)
    for ax, (xy, names, avoid) in zip((ax_full, ax_zoom), labels, strict=True):
        _label_points(ax, xy, names, _OBSTACLE, avoid_mm=avoid)
    return fig


def plan_figure(
    scenario: Scenario, result: PlanResult, path: Path, *, timeline: Timeline | None = None
) -> None:
    """Write :func:`draw_plan_figure` to a PNG file."""
    _save(draw_plan_figure(scenario, result, timeline=timeline), path)


def draw_markers_figure(run: TissueRun) -> Figure:
    """Displacement of every marker over time, x and y (like the paper's Figure 13).

    The legend, outside the panels, names the target (the first marker) and, of more than
    a handful of markers, only those that move the most; the others are drawn thin and grey.
    """
    fig = _new_figure(9.0, 6.0, 110)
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
    return fig


def markers_figure(run: TissueRun, path: Path) -> None:
    """Write :func:`draw_markers_figure` to a PNG file."""
    _save(draw_markers_figure(run), path)


def draw_field_figure(
    points_xy: np.ndarray,
    triangles: np.ndarray,
    displacement_xy: np.ndarray,
    markers_mm: np.ndarray,
    names: tuple[str, ...],
    tip_mm: np.ndarray,
) -> Figure:
    """The deformed mesh coloured by the displacement magnitude, with markers and the needle.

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

    Returns
    -------
    Figure
        Markers are named nearest the needle first, where the names fit.
    """
    from matplotlib.tri import Triangulation

    fig = _new_figure(6.0, 8.0, 110)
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
    title = "final displacement field (deformed mesh)"
    if len(names) > LABEL_LIMIT:
        title += f"\nnamed: at most {LABEL_LIMIT} of {len(names)} markers, nearest the needle first"
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    xy = np.asarray(markers_mm)[:, :2]
    order = [0, *(k for k in _nearest_first(xy, np.asarray(tip_mm)[:, :2]) if k != 0)]
    _label_points(
        ax,
        xy[order],
        [names[k] for k in order],
        "white",
        avoid_mm=np.asarray(tip_mm)[::4, :2],
        backdrop=None,
    )
    return fig


def field_figure(
    points_xy: np.ndarray,
    triangles: np.ndarray,
    displacement_xy: np.ndarray,
    markers_mm: np.ndarray,
    names: tuple[str, ...],
    tip_mm: np.ndarray,
    path: Path,
) -> None:
    """Write :func:`draw_field_figure` to a PNG file."""
    fig = draw_field_figure(points_xy, triangles, displacement_xy, markers_mm, names, tip_mm)
    _save(fig, path)


def draw_calibration_figure(cal: Calibration) -> Figure:
    """Observed against modelled marker motion, before and after the fit.

    One panel per recording and measured marker: displacement in x and y over time for the
    starting parameters (dashed) and the fitted ones (solid); tracks as dots, a summary's
    final displacement as a diamond at the end and its maximal |dx|, |dy| as dotted levels.
    The tip's panel shows its final position in the plane. The marker panels' legend goes
    into a spare panel, or under the panels when there is none.
    """
    panels = [
        (obs, before, after, name)
        for obs, before, after in zip(cal.recordings, cal.before, cal.after, strict=True)
        for name in obs.markers
    ]
    n_cols = min(len(panels), 3)
    n_rows = (len(panels) + 2) // 3
    fig = _new_figure(4.0 * n_cols, 3.4 * n_rows, 110)
    axes = fig.subplots(n_rows, n_cols, squeeze=False).ravel()
    many = len(cal.recordings) > 1
    for ax, (obs, before, after, name) in zip(axes, panels, strict=False):
        prefix = f"{obs.name}: " if many else ""
        if name == "tip":
            _tip_panel(ax, before, after, obs, prefix)
        else:
            _marker_panel(ax, before, after, obs, name, prefix)
        clauses = ax.get_title().split(": ")
        ax.set_title(_wrap_clauses(fig, clauses, 8, width=0.9 / n_cols, sep=": "), fontsize=8)
    spare = axes[len(panels) :]
    for ax in spare:
        ax.set_axis_off()
    fitted = [
        f"{p.name} {v:.4g}" + (f" +- {e:.2g}" if np.isfinite(e) else "") + f" {p.unit}".rstrip()
        for p, v, e in zip(cal.parameters, cal.values, cal.std_errors, strict=True)
    ]
    names = " + ".join(o.name for o in cal.recordings)
    clauses = [f"calibration on {names}: {fitted[0]}", *fitted[1:]] if fitted else [names]
    fig.suptitle(_wrap_clauses(fig, clauses, 9, sep=", "), fontsize=9)
    markers = [ax for ax, p in zip(axes, panels, strict=False) if p[3] != "tip"]
    if not markers:
        fig.tight_layout()
    elif len(spare):
        handles, labels = markers[0].get_legend_handles_labels()
        spare[0].legend(handles, labels, loc="center", fontsize=8, frameon=False)
        fig.tight_layout()
    else:
        _layout_with_legend_below(fig, markers[:1], ncol=4)
    return fig


def calibration_figure(cal: Calibration, path: Path) -> None:
    """Write :func:`draw_calibration_figure` to a PNG file."""
    _save(draw_calibration_figure(cal), path)


def _marker_panel(
    ax: Axes, before: Prediction, after: Prediction, obs: Observations, name: str, prefix: str
) -> None:
    colours = {"x": "#c0392b", "y": "#1f4e9c"}
    for label, run in (("start", before.run), ("fitted", after.run)):
        k = run.marker_names.index(name)
        d = run.markers_mm[:, k, :2] - run.markers_mm[0, k, :2]
        for axis, a in (("x", 0), ("y", 1)):
            ax.plot(
                run.t_s,
                d[:, a],
                color=colours[axis],
                lw=1.4 if label == "fitted" else 0.8,
                ls="-" if label == "fitted" else "--",
                label=f"{axis} {label}",
            )
    run = after.run
    k = run.marker_names.index(name)
    x0 = run.markers_mm[0, k, :2]
    rows = [i for i, m in enumerate(obs.track_marker) if m == name]
    entry = obs.summary.get(name)
    for axis, a in (("x", 0), ("y", 1)):
        if rows:
            ax.plot(
                obs.track_t_s[rows],
                obs.track_xy_mm[rows, a] - x0[a],
                ".",
                ms=2.5,
                color=colours[axis],
                alpha=0.6,
                label=f"{axis} observed",
            )
        if entry is not None and entry.final_mm is not None:
            ax.plot(
                run.t_s[-1],
                entry.final_mm[a] - x0[a],
                "D",
                color=colours[axis],
                ms=6,
                mfc="white",
                label=f"{axis} observed final",
            )
        if entry is not None and entry.max_displacement_mm is not None:
            # the level on the side the fitted motion goes to
            d_fit = run.markers_mm[:, k, a] - x0[a]
            side = float(np.sign(d_fit[np.argmax(np.abs(d_fit))])) or 1.0
            ax.axhline(
                side * entry.max_displacement_mm[a],
                color=colours[axis],
                ls=":",
                lw=1.0,
                label=f"{axis} observed max",
            )
    ax.axhline(0.0, color="0.6", lw=0.5)
    rms = before.rms_by_marker()[name], after.rms_by_marker()[name]
    ax.set_title(f"{prefix}{name}: rms residual {rms[0]:.3f} -> {rms[1]:.3f} mm", fontsize=8)
    ax.set_xlabel("time (s)", fontsize=8)
    ax.set_ylabel("displacement (mm)", fontsize=8)
    ax.tick_params(labelsize=7)


def _tip_panel(
    ax: Axes, before: Prediction, after: Prediction, obs: Observations, prefix: str
) -> None:
    for label, pred, style in (("start", before, "s"), ("fitted", after, "o")):
        tip = pred.run.tip_mm
        ax.plot(
            tip[:, 0],
            tip[:, 1],
            color="0.4",
            lw=0.8 if label == "start" else 1.4,
            ls="--" if label == "start" else "-",
        )
        ax.plot(
            tip[-1, 0], tip[-1, 1], style, color=_PATH, mfc="none", zorder=4, label=f"tip {label}"
        )
    rows = [i for i, m in enumerate(obs.track_marker) if m == "tip"]
    if rows:
        ax.plot(
            obs.track_xy_mm[rows, 0],
            obs.track_xy_mm[rows, 1],
            ".",
            ms=2.5,
            color="#c0392b",
            label="tip observed",
        )
    entry = obs.summary.get("tip")
    if entry is not None and entry.final_mm is not None:
        ax.plot(
            entry.final_mm[0],
            entry.final_mm[1],
            "*",
            ms=11,
            color="#c0392b",
            label="tip observed final",
        )
    end = after.run.tip_mm[-1]
    ax.set_xlim(end[0] - 1.5, end[0] + 1.5)
    ax.set_ylim(end[1] - 1.5, end[1] + 1.5)
    ax.set_aspect("equal")
    rms = before.rms_by_marker()["tip"], after.rms_by_marker()["tip"]
    ax.set_title(f"{prefix}tip: rms residual {rms[0]:.3f} -> {rms[1]:.3f} mm", fontsize=8)
    ax.set_xlabel("x (mm)", fontsize=8)
    ax.set_ylabel("y (mm)", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.legend(fontsize=6, loc="best")


def draw_paths_figure(
    scenario: Scenario,
    result: PlanResult,
    own: TissueRun,
    worlds: list[TissueRun],
) -> Figure:
    """Planned and executed paths with the moved obstacles and target (paper Figure 15).

    The planned body curve, the tip's track executed in the planner's own model and in the
    perturbed worlds, and every marker at rest (hollow) and where the tissue has moved it
    when the tip stops in the planner's model (filled), the obstacles with their d0 circle
    (ellipses: x is stretched, as in the paper).
    """
    fig = _new_figure(6.5, 8.0, 110)
    ax = fig.subplots()
    T0 = scenario.entry.pose()
    body = body_curve(
        T0,
        result.rotations_rad,
        result.lengths_mm,
        scenario.needle.curvature_per_mm,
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
    ax.plot(body[:, 0], body[:, 1], color=_PATH, lw=2.0, label="planned path")
    ax.plot(
        own.tip_mm[:, 0],
        own.tip_mm[:, 1],
        "--",
        color=_TARGET,
        lw=1.2,
        label="executed, planner's model",
    )
    stop = int(np.argmax(own.base_mm >= own.base_mm.max() - 1e-9))
    at_rest = own.markers_mm[0, :, :2]
    moved = own.markers_mm[stop, :, :2]
    d0 = scenario.cost.d0_mm
    ax.plot(*at_rest[0], "o", mfc="none", mec=_TARGET, ms=6)
    ax.plot(*moved[0], "*", color=_TARGET, ms=10)
    if len(moved) > 1:
        ax.plot(at_rest[1:, 0], at_rest[1:, 1], "o", ls="none", mfc="none", mec=_OBSTACLE, ms=6)
        ax.plot(moved[1:, 0], moved[1:, 1], "o", ls="none", color=_OBSTACLE, ms=5)
        _obstacle_circles(ax, moved[1:], d0)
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
    ax.set_title(_wrap_clauses(fig, clauses, 8), fontsize=8)
    _layout_with_legend_below(fig, [ax], ncol=2)
    order = [0, *(k for k in _nearest_first(moved, body[:, :2]) if k != 0)]
    _label_points(
        ax,
        moved[order],
        [own.marker_names[k] for k in order],
        [_TARGET if k == 0 else _OBSTACLE for k in order],
        avoid_mm=np.vstack([body[::2, :2], own.tip_mm[::4, :2], at_rest]),
    )
    return fig


def paths_figure(
    scenario: Scenario,
    result: PlanResult,
    own: TissueRun,
    worlds: list[TissueRun],
    path: Path,
) -> None:
    """Write :func:`draw_paths_figure` to a PNG file."""
    _save(draw_paths_figure(scenario, result, own, worlds), path)


def draw_closed_loop_figure(
    scenario: Scenario, run: ClosedLoopRun, open_loop: ClosedLoopRun | None = None
) -> Figure:
    """The closed loop: tip and target (truth and estimate) in the plane, errors over time.

    The plane view stretches x around the entry. The target and the obstacles are drawn
    along their tracks in the world, where they are when the tip stops (filled; the
    obstacles with their d0 circle) and at rest (faint).
    """
    fig = _new_figure(11.0, 6.5, 110)
    ax, ax_err = fig.subplots(1, 2)
    est_tip = np.array([e.tip_mm for e in run.estimates])
    est_tgt = np.array(
        [e.target_mm if e.target_mm is not None else [np.nan] * 3 for e in run.estimates]
    )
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
    ax.plot(target[:, 0], target[:, 1], color=_TARGET, lw=1.0, label=f"target {name}'s track")
    ax.plot(
        *target[0, :2],
        "*",
        ms=11,
        mfc="none",
        mec=_TARGET,
        alpha=0.45,
        label=f"target {name} at rest",
    )
    ax.plot(
        *target[-1, :2],
        "*",
        ms=12,
        color=_TARGET,
        zorder=5,
        label=f"target {name} when the tip stops",
    )
    ax.plot(est_tgt[:, 0], est_tgt[:, 1], color=_TARGET, lw=0.6, ls=":", label="target estimate")
    obstacles = run.markers_mm[:, 1:]
    if obstacles.shape[1]:
        for k in range(obstacles.shape[1]):
            ax.plot(obstacles[:, k, 0], obstacles[:, k, 1], color=_OBSTACLE, lw=0.7)
        ax.plot(
            obstacles[0, :, 0],
            obstacles[0, :, 1],
            "o",
            ms=4,
            mfc="none",
            mec=_OBSTACLE,
            alpha=0.45,
            label="obstacles at rest",
        )
        ax.plot(
            obstacles[-1, :, 0],
            obstacles[-1, :, 1],
            "o",
            ms=5,
            color=_OBSTACLE,
            zorder=4,
            label="obstacles when the tip stops",
        )
        _obstacle_circles(ax, obstacles[-1, :, :2], scenario.cost.d0_mm)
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
    x0 = float(scenario.entry.start_mm[0])
    ax.set_xlim(x0 - 4.0, x0 + 4.0)  # the bends are small: x is magnified
    ax.set_ylim(-3.0, float(max(run.tip_mm[:, 1].max(), target[:, 1].max())) + 6.0)
    ax.set_xlabel("x (mm, stretched)")
    ax.set_ylabel("y (mm, insertion)")
    ax.set_title("plane view", fontsize=9)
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
    _layout_with_legend_below(fig, (ax, ax_err), ncol=4)
    names = list(run.marker_names[1:])
    order = sorted(range(len(names)), key=lambda k: run.clearance_mm.get(names[k], float("inf")))
    _label_points(
        ax,
        obstacles[-1, order, :2],
        [names[k] for k in order],
        _OBSTACLE,
        avoid_mm=np.vstack([run.tip_mm[::4, :2], target[[0, -1], :2], obstacles[0, :, :2]]),
    )
    return fig


def closed_loop_figure(
    scenario: Scenario, run: ClosedLoopRun, open_loop: ClosedLoopRun | None, path: Path
) -> None:
    """Write :func:`draw_closed_loop_figure` to a PNG file."""
    _save(draw_closed_loop_figure(scenario, run, open_loop), path)


def closed_loop_frames(
    scenario: Scenario,
    run: ClosedLoopRun,
    model: TissueModel,
    open_loop: ClosedLoopRun | None = None,
) -> tuple[Figure, Callable[[int], None]]:
    """The figure of :func:`closed_loop_animation` and the function that draws picture i.

    Left, the whole phantom: the deforming mesh coloured by |u| (one colour scale for all
    pictures, with its bar), the needle's tip track, the markers (named where the names
    fit). Right, around the needle with x stretched: the tip so far, the open loop's, the
    target's and obstacles' tracks so far, the obstacles with their d0 circle.
    """
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize
    from matplotlib.tri import Triangulation

    pts = np.asarray(model.mesh.p.T)
    tris = np.asarray(model.mesh.t.T)
    fields = [
        model.vertex_displacements(model.field(dofs, load)) for _, dofs, load in run.snapshots
    ]
    peak = max((float(np.linalg.norm(u, axis=1).max()) for u in fields), default=0.0)
    norm = Normalize(vmin=0.0, vmax=peak if peak > 0.0 else 1.0)
    size = scenario.tissue.size_mm
    x0 = float(scenario.entry.start_mm[0])
    ymax = min(
        float(max(run.tip_mm[:, 1].max(), run.markers_mm[:, 0, 1].max())) + 15.0,
        float(size[1]) + 3.0,
    )
    fig = _new_figure(9.6, 6.6, 90)
    ax, ax_near = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.0, 0.8]})
    fig.colorbar(ScalarMappable(norm=norm, cmap="viridis"), ax=ax, label="|u| (mm)", shrink=0.9)
    d0 = scenario.cost.d0_mm
    m0 = run.markers_mm[0]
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
    needle = ax.plot([], [], color="red", lw=1.5, label="closed loop tip")[0]
    needle_near = ax_near.plot([], [], color="red", lw=1.5)[0]
    marks = ax.plot(m0[1:, 0], m0[1:, 1], "o", mfc="none", mec="white", ms=5, zorder=5)[0]
    star = ax.plot(*m0[0, :2], "*", color="yellow", ms=10, zorder=6, label="target")[0]
    star_near = ax_near.plot(*m0[0, :2], "*", color=_TARGET, ms=10, zorder=6)[0]
    track_near = ax_near.plot([], [], color=_TARGET, lw=1.0)[0]
    obstacles_near = ax_near.plot(
        m0[1:, 0], m0[1:, 1], "o", color=_OBSTACLE, ms=4, zorder=5, label="obstacles"
    )[0]
    circles = _obstacle_circles(ax_near, m0[1:, :2], d0)
    title = fig.suptitle(" ", fontsize=10)
    _layout_with_legend_below(fig, (ax, ax_near), ncol=5)
    names = list(run.marker_names)
    order = [0, *(1 + _nearest_first(m0[1:, :2], run.tip_mm[:, :2]))]
    labels = [
        _label_points(
            a,
            m0[order, :2],
            [names[k] for k in order],
            colour,
            avoid_mm=np.vstack([run.tip_mm[::4, :2], m0[:, :2]]),
            backdrop=None if a is ax else "white",
        )
        for a, colour in (
            (ax, "white"),
            (ax_near, [_TARGET if k == 0 else _OBSTACLE for k in order]),
        )
    ]
    shading: list[Artist] = []

    def draw(i: int) -> None:
        for artist in shading:
            artist.remove()
        shading.clear()
        index, _, _ = run.snapshots[i]
        u = fields[i]
        tri = Triangulation(pts[:, 0] + u[:, 0], pts[:, 1] + u[:, 1], tris)
        shading.append(
            ax.tripcolor(
                tri,
                np.linalg.norm(u, axis=1),
                shading="gouraud",
                cmap="viridis",
                norm=norm,
                zorder=0,
            )
        )
        shading.extend(ax.triplot(tri, color="white", lw=0.15, alpha=0.4, zorder=1))
        tip = run.tip_mm[: index + 1]
        needle.set_data(tip[:, 0], tip[:, 1])
        needle_near.set_data(tip[:, 0], tip[:, 1])
        m = run.markers_mm[index]
        marks.set_data(m[1:, 0], m[1:, 1])
        star.set_data([m[0, 0]], [m[0, 1]])
        star_near.set_data([m[0, 0]], [m[0, 1]])
        track = run.markers_mm[: index + 1, 0]
        track_near.set_data(track[:, 0], track[:, 1])
        obstacles_near.set_data(m[1:, 0], m[1:, 1])
        circles.set_offsets(m[1:, :2])
        for placed in labels:
            for j, text in placed.items():
                text.xy = (float(m[order[j], 0]), float(m[order[j], 1]))
        title.set_text(f"t = {run.t_s[index]:.1f} s, base travel {run.base_mm[index]:.1f} mm")

    if run.snapshots:
        draw(0)
    return fig, draw


def closed_loop_animation(
    scenario: Scenario,
    run: ClosedLoopRun,
    model: TissueModel,
    path: Path,
    open_loop: ClosedLoopRun | None = None,
) -> int:
    """An animated GIF of :func:`closed_loop_frames`: the deforming tissue, the needle, the
    markers, the closed loop against the open loop.

    One picture per tissue snapshot of the run (about one a second); returns the count.
    """
    from matplotlib.animation import FuncAnimation, PillowWriter

    fig, draw = closed_loop_frames(scenario, run, model, open_loop)
    anim = FuncAnimation(fig, draw, frames=len(run.snapshots))
    atomic_write(path, lambda tmp: anim.save(str(tmp), writer=PillowWriter(fps=4)))
    return len(run.snapshots)
