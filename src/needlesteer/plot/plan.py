"""The plan figure: the scenario, the candidate fan and the chosen path (paper Figures 9, 15).

Two panels, the whole XOY plane and a view around the path with x stretched (its obstacle
names carry their clearance). Each draws the phantom, the first step's fan of candidate
paths (grey, infeasible ones pink), the chosen path's body curve and its turning points,
the obstacles with their d0 circle and the target. With the plan's timeline the obstacles
are drawn where the timeline ends, with their tracks and the target's, their rest positions
faint; the target is drawn where the plan aims. Cost: one body curve per candidate, a few
hundred points each, and the names placed as :mod:`needlesteer.plot.labels` says.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from needlesteer.kinematics import body_curve
from needlesteer.planning.result import PlanResult
from needlesteer.plot.canvas import new_figure, save_if_given
from needlesteer.plot.labels import LABEL_LIMIT, label_points
from needlesteer.plot.layout import layout_with_legend_below, wrap_clauses
from needlesteer.plot.marks import OBSTACLE, PATH, TARGET, obstacle_circles, safety_radii
from needlesteer.scenario import Scenario
from needlesteer.se3 import FloatArray
from needlesteer.simulate import Timeline

__all__ = ["plan_figure"]


def plan_figure(
    scenario: Scenario,
    result: PlanResult,
    path: Path | None = None,
    *,
    timeline: Timeline | None = None,
) -> Figure:
    """The scenario, the candidate fan and the chosen path; written to ``path`` if given.

    Parameters
    ----------
    scenario : Scenario
    result : PlanResult
    path : Path, optional
        A file to write the figure to (PNG by its suffix), atomically.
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

    Examples
    --------
    >>> from needlesteer.planning import plan_static
    >>> from needlesteer.scenario import load_scenario
    >>> s = load_scenario("paper-phantom")
    >>> len(plan_figure(s, plan_static(s)).axes)
    2
    """
    fig = new_figure(10.0, 7.0, 120)
    ax_full, ax_zoom = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.0, 1.3]})
    labels = [
        _plan_panel(ax, scenario, result, zoom=zoom, timeline=timeline)
        for ax, zoom in ((ax_full, False), (ax_zoom, True))
    ]
    fig.suptitle(wrap_clauses(fig, _title_clauses(scenario, result), 9), fontsize=9)
    layout_with_legend_below(fig, (ax_full, ax_zoom), ncol=3)
    for ax, (xy, names, avoid) in zip((ax_full, ax_zoom), labels, strict=True):
        label_points(ax, xy, names, OBSTACLE, avoid_mm=avoid)
    return save_if_given(fig, path)


def _title_clauses(scenario: Scenario, result: PlanResult) -> list[str]:
    """The plan figure's title: planner and status, bevel, target error, clearance."""
    bevel = ", ".join(f"{b:.2f}" for b in np.degrees(result.bevel_rad))
    moved = bool(
        np.linalg.norm(result.target_final_mm[:2] - scenario.target.position_mm[:2]) > 1e-6
    )
    return [
        f"{result.planner} plan: {result.status}",
        f"bevel [{bevel}] deg",
        f"target error {result.target_error_mm:.3f} mm"
        + (" (to the target where the tissue moves it)" if moved else ""),
        f"min clearance {result.min_clearance_mm:.2f} mm"
        if result.clearance_mm
        else "no obstacles",
    ]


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
    not cover, for :func:`~needlesteer.plot.labels.label_points`."""
    _draw_phantom_and_fan(ax, scenario, result)
    body = _draw_chosen_path(ax, scenario, result)
    g, obstacles, target_track, obstacle_tracks = _plan_positions(scenario, result, timeline)
    g0 = np.asarray(scenario.target.position_mm)
    _draw_obstacles(ax, scenario, obstacles, obstacle_tracks)
    _draw_target(ax, scenario, g, target_track)
    s0 = scenario.entry.start_mm
    ax.plot(s0[0], s0[1], "v", color="black", ms=7, zorder=6, label="entry")
    _set_view(ax, scenario, body, g, len(obstacles), zoom)
    avoid = np.vstack([body[::2, :2], np.array([g[:2], g0[:2], s0[:2]])])
    names = [o.name for o in scenario.obstacles]
    order = sorted(range(len(names)), key=lambda k: result.clearance_mm.get(names[k], float("inf")))
    if zoom:
        names = [
            f"{n} ({result.clearance_mm[n]:.2f} mm)" if n in result.clearance_mm else n
            for n in names
        ]
    return obstacles[order, :2], [names[k] for k in order], avoid


def _draw_phantom_and_fan(ax: Axes, scenario: Scenario, result: PlanResult) -> None:
    """The phantom's rectangle and the candidate fan of the plan's first step."""
    T0 = scenario.entry.pose()
    kappa = scenario.needle.curvature_per_mm
    size = scenario.tissue.size_mm
    ax.add_patch(
        Rectangle((0, 0), size[0], size[1], fill=True, fc="#f6efe6", ec="#8a7a66", lw=1.0, zorder=0)
    )
    for i, cand in enumerate(result.fan):
        bends = kappa if cand.curvatures is None else cand.curvatures  # a spun candidate's
        pts = body_curve(T0, cand.rotations_rad, cand.lengths_mm, bends, spacing_mm=1.0).points_mm
        ax.plot(
            pts[:, 0],
            pts[:, 1],
            color="#9aa5b1" if cand.feasible else "#e0a0a0",
            lw=0.6,
            zorder=1,
            label="candidate fan (first step)" if i == 0 else None,
        )


def _draw_chosen_path(ax: Axes, scenario: Scenario, result: PlanResult) -> FloatArray:
    """The chosen path's body curve and its turning points; returns the curve (P, 3)."""
    T0 = scenario.entry.pose()
    kappa = result.curvatures(scenario.needle.curvature_per_mm)  # duty-cycled: each segment's
    body = body_curve(T0, result.rotations_rad, result.lengths_mm, kappa, spacing_mm=0.5)
    ax.plot(
        body.points_mm[:, 0],
        body.points_mm[:, 1],
        color=PATH,
        lw=2.0,
        zorder=3,
        label=f"chosen path ({result.n_segments} segments"
        + (", spun: duty cycles in plan.json)" if result.duty_cycle is not None else ")"),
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
        mec=PATH,
        zorder=4,
        label="turning points",
    )
    return body.points_mm


def _draw_obstacles(
    ax: Axes, scenario: Scenario, obstacles: FloatArray, obstacle_tracks: FloatArray | None
) -> None:
    """The obstacles (K, 3) with their d0 circles; where they have moved from rest (along
    their tracks (T, K, 3)), their rest positions faint and the tracks."""
    rest = np.asarray(scenario.obstacle_positions_mm, dtype=np.float64).reshape(-1, 3)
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
            mec=OBSTACLE,
            label="obstacles at rest",
            alpha=0.45,
            zorder=4,
        )
        for k in range(len(rest)):
            ax.plot(
                obstacle_tracks[:, k, 0],
                obstacle_tracks[:, k, 1],
                color=OBSTACLE,
                lw=0.7,
                zorder=4,
                label="obstacles' tracks during the insertion" if k == 0 else None,
            )
    where = "when the tip stops (predicted)" if obstacles_moved else "at rest"
    obstacle_circles(ax, obstacles[:, :2], safety_radii(scenario, len(obstacles)))
    if len(obstacles):
        ax.plot(
            obstacles[:, 0],
            obstacles[:, 1],
            "o",
            color=OBSTACLE,
            ms=5 if len(obstacles) <= LABEL_LIMIT else 3.5,
            zorder=5,
            label=f"obstacles {where}",
        )


def _draw_target(ax: Axes, scenario: Scenario, g: FloatArray, track: FloatArray | None) -> None:
    """The target where the plan aims (3,); where that is not where it rests, its rest
    position faint and its track (T, 3) if known."""
    g0 = np.asarray(scenario.target.position_mm)
    target_moved = bool(np.linalg.norm(g[:2] - g0[:2]) > 1e-6)
    name = scenario.target.name
    if target_moved:
        ax.plot(
            g0[0],
            g0[1],
            "*",
            ms=11,
            mfc="none",
            mec=TARGET,
            label=f"target {name} at rest",
            alpha=0.45,
            zorder=4,
        )
        if track is not None:
            ax.plot(
                track[:, 0],
                track[:, 1],
                color=TARGET,
                lw=1.0,
                zorder=5,
                label=f"target {name}'s track during the insertion",
            )
    ax.plot(
        g[0],
        g[1],
        "*",
        color=TARGET,
        ms=12,
        zorder=6,
        label=f"target {name} where the plan aims (predicted)"
        if target_moved
        else f"target {name}",
    )


def _set_view(
    ax: Axes, scenario: Scenario, body: FloatArray, g: FloatArray, n_obstacles: int, zoom: bool
) -> None:
    """Axis labels, limits and title: around the path (P, 3) and the target (3,) with x
    stretched, or the whole plane at equal scale."""
    g0 = np.asarray(scenario.target.position_mm)
    size = scenario.tissue.size_mm
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    if zoom:
        xs = np.concatenate([body[:, 0], [g[0], g0[0]]])
        pad = max(2.5, scenario.cost.d0_mm + 0.5)
        ax.set_xlim(xs.min() - pad, xs.max() + pad)
        ax.set_ylim(-3.0, max(g[1], g0[1], float(body[:, 1].max())) + 8.0)
        ax.set_title("around the path (x stretched); in brackets: clearance", fontsize=9)
    else:
        ax.set_xlim(-2, size[0] + 2)
        ax.set_ylim(-4, size[1] + 2)
        ax.set_aspect("equal")
        title = f"{scenario.name}: XOY plane"
        if n_obstacles > LABEL_LIMIT:
            title += f"\nnamed: at most {LABEL_LIMIT} of {n_obstacles} obstacles, nearest first"
        ax.set_title(title, fontsize=9)
