"""Figures. The only module that imports matplotlib; it reads results and never the reverse.

Figures are drawn on a bare :class:`matplotlib.figure.Figure` with the Agg canvas, so no
global pyplot state and no display are needed.
"""

from __future__ import annotations

import textwrap
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle

from needlesteer.kinematics import body_curve
from needlesteer.observations import Observations
from needlesteer.planning.result import PlanResult
from needlesteer.scenario import Scenario
from needlesteer.simulate import TissueRun

if TYPE_CHECKING:
    from needlesteer.calibrate import Calibration, Prediction
    from needlesteer.closed_loop import ClosedLoopRun
    from needlesteer.tissue.model import TissueModel

__all__ = [
    "calibration_figure",
    "closed_loop_animation",
    "closed_loop_figure",
    "field_figure",
    "markers_figure",
    "paths_figure",
    "plan_figure",
]


def _draw(ax: Axes, scenario: Scenario, result: PlanResult, zoom: bool) -> None:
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
        color="#1f4e9c",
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
        mec="#1f4e9c",
        zorder=4,
        label="turning points",
    )
    d0 = scenario.cost.d0_mm
    for o in scenario.obstacles:
        x, y = o.position_mm[0], o.position_mm[1]
        ax.add_patch(Circle((x, y), d0, fill=False, ls="--", ec="#c0392b", lw=0.6, zorder=2))
        ax.plot(x, y, "o", color="#c0392b", ms=5, zorder=5)
        if not zoom or abs(x - scenario.entry.start_mm[0]) < 6:
            clear = result.clearance_mm.get(o.name)
            label = f" {o.name}" + (f" ({clear:.2f} mm)" if zoom and clear is not None else "")
            ax.annotate(label, (x, y), fontsize=7, color="#c0392b", zorder=6)
    g = scenario.target.position_mm
    ax.plot(
        g[0], g[1], "*", color="#27ae60", ms=12, zorder=6, label=f"target {scenario.target.name}"
    )
    s0 = scenario.entry.start_mm
    ax.plot(s0[0], s0[1], "v", color="black", ms=7, zorder=6, label="entry")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    if zoom:
        xs = np.concatenate([body.points_mm[:, 0], [g[0]]])
        pad = max(2.5, d0 + 0.5)
        ax.set_xlim(xs.min() - pad, xs.max() + pad)
        ax.set_ylim(-3.0, g[1] + 8.0)
        ax.set_title("around the path (x stretched)", fontsize=9)
    else:
        ax.set_xlim(-2, size[0] + 2)
        ax.set_ylim(-4, size[1] + 2)
        ax.set_aspect("equal")
        ax.set_title(f"{scenario.name}: XOY plane", fontsize=9)


def plan_figure(scenario: Scenario, result: PlanResult, path: Path) -> None:
    """Draw the scenario, the candidate fan and the chosen path (paper Figures 9, 15) to PNG."""
    fig = Figure(figsize=(10.0, 6.5), dpi=120)
    FigureCanvasAgg(fig)
    ax_full, ax_zoom = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.0, 1.3]})
    _draw(ax_full, scenario, result, zoom=False)
    _draw(ax_zoom, scenario, result, zoom=True)
    ax_zoom.legend(loc="lower left", fontsize=7, framealpha=0.9)
    bevel = ", ".join(f"{b:.2f}" for b in np.degrees(result.bevel_rad))
    fig.suptitle(
        f"{result.planner} plan: {result.status}; bevel [{bevel}] deg; "
        f"target error {result.target_error_mm:.3f} mm; "
        + (
            f"min clearance {result.min_clearance_mm:.2f} mm"
            if result.clearance_mm
            else "no obstacles"
        ),
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path)


def markers_figure(run: TissueRun, path: Path) -> None:
    """Displacement of every marker over time, x and y (like the paper's Figure 13)."""
    fig = Figure(figsize=(9.0, 6.0), dpi=110)
    FigureCanvasAgg(fig)
    ax_x, ax_y = fig.subplots(2, 1, sharex=True)
    disp = run.markers_mm[:, :, :2] - run.markers_mm[:1, :, :2]
    for k, name in enumerate(run.marker_names):
        ax_x.plot(run.t_s, disp[:, k, 0], lw=1.2, label=name)
        ax_y.plot(run.t_s, disp[:, k, 1], lw=1.2, label=name)
    for ax in (ax_x, ax_y):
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
    ax_x.legend(fontsize=7, ncol=min(6, len(run.marker_names)), loc="upper left")
    fig.suptitle(
        f"marker displacements; tip arc {run.tip_arc_mm[-1]:.2f} mm after "
        f"{run.base_mm.max():.2f} mm of base travel",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path)


def field_figure(
    points_xy: np.ndarray,
    triangles: np.ndarray,
    displacement_xy: np.ndarray,
    markers_mm: np.ndarray,
    names: tuple[str, ...],
    tip_mm: np.ndarray,
    path: Path,
) -> None:
    """The deformed mesh coloured by the displacement magnitude, with markers and the needle."""
    from matplotlib.tri import Triangulation

    fig = Figure(figsize=(6.0, 8.0), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    deformed = points_xy + displacement_xy
    tri = Triangulation(deformed[:, 0], deformed[:, 1], triangles)
    mag = np.linalg.norm(displacement_xy, axis=1)
    shade = ax.tripcolor(tri, mag, shading="gouraud", cmap="viridis")
    ax.triplot(tri, color="white", lw=0.1, alpha=0.4)
    ax.plot(tip_mm[:, 0], tip_mm[:, 1], color="red", lw=1.0, label="needle tip path")
    ax.plot(markers_mm[:, 0], markers_mm[:, 1], "o", mfc="none", mec="white", ms=5)
    for name, m in zip(names, markers_mm, strict=True):
        ax.annotate(f" {name}", (m[0], m[1]), color="white", fontsize=7)
    fig.colorbar(shade, ax=ax, label="|u| (mm)")
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_title("final displacement field (deformed mesh)", fontsize=9)
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(path)


def calibration_figure(cal: Calibration, path: Path) -> None:
    """Observed against modelled marker motion, before and after the fit, to PNG.

    One panel per recording and measured marker: displacement in x and y over time for the
    starting parameters (dashed) and the fitted ones (solid); tracks as dots, a summary's
    final displacement as a diamond at the end and its maximal |dx|, |dy| as dotted levels.
    The tip's panel shows its final position in the plane.
    """
    panels = [
        (obs, before, after, name)
        for obs, before, after in zip(cal.recordings, cal.before, cal.after, strict=True)
        for name in obs.markers
    ]
    n_cols = min(len(panels), 3)
    n_rows = (len(panels) + 2) // 3
    fig = Figure(figsize=(4.0 * n_cols, 3.4 * n_rows), dpi=110)
    FigureCanvasAgg(fig)
    axes = fig.subplots(n_rows, n_cols, squeeze=False).ravel()
    many = len(cal.recordings) > 1
    for ax, (obs, before, after, name) in zip(axes, panels, strict=False):
        prefix = f"{obs.name}: " if many else ""
        if name == "tip":
            _tip_panel(ax, before, after, obs, prefix)
        else:
            _marker_panel(ax, before, after, obs, name, prefix)
    axes[0].legend(fontsize=6, loc="best")
    for ax in axes[len(panels) :]:
        ax.set_axis_off()
    fitted = ", ".join(
        f"{p.name} {v:.4g}" + (f" +- {e:.2g}" if np.isfinite(e) else "")
        for p, v, e in zip(cal.parameters, cal.values, cal.std_errors, strict=True)
    )
    names = " + ".join(o.name for o in cal.recordings)
    fig.suptitle(textwrap.fill(f"calibration on {names}: {fitted}", 140), fontsize=9)
    fig.tight_layout()
    fig.savefig(path)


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
        ax.plot(tip[-1, 0], tip[-1, 1], style, color="#1f4e9c", mfc="white", label=f"tip {label}")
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


def paths_figure(
    scenario: Scenario,
    result: PlanResult,
    own: TissueRun,
    worlds: list[TissueRun],
    path: Path,
) -> None:
    """Planned and executed paths with the moved obstacles and target (paper Figure 15).

    The planned body curve, the tip's track executed in the planner's own model and in the
    perturbed worlds, and every marker at rest (hollow) and where the tissue has moved it
    when the tip stops in the planner's model (filled). x is stretched, as in the paper.
    """
    fig = Figure(figsize=(6.5, 7.5), dpi=110)
    FigureCanvasAgg(fig)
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
            lw=0.5,
            alpha=0.5,
            label="executed, perturbed worlds" if i == 0 else None,
        )
    ax.plot(body[:, 0], body[:, 1], color="#1f4e9c", lw=2.0, label="planned path")
    ax.plot(
        own.tip_mm[:, 0],
        own.tip_mm[:, 1],
        "--",
        color="#27ae60",
        lw=1.2,
        label="executed, planner's model",
    )
    stop = int(np.argmax(own.base_mm >= own.base_mm.max() - 1e-9))
    for k, name in enumerate(own.marker_names):
        x0, y0 = own.markers_mm[0, k, :2]
        x1, y1 = own.markers_mm[stop, k, :2]
        colour = "#27ae60" if k == 0 else "#c0392b"
        ax.plot(x0, y0, "o", mfc="none", mec=colour, ms=6)
        ax.plot(x1, y1, "*" if k == 0 else "o", color=colour, ms=10 if k == 0 else 5)
        ax.annotate(f" {name}", (x1, y1), fontsize=7, color=colour)
    xs = np.concatenate([body[:, 0], own.markers_mm[0, :, 0]])
    near = np.abs(xs - scenario.entry.start_mm[0]) < 6.0
    ax.set_xlim(float(xs[near].min()) - 1.0, float(xs[near].max()) + 1.0)
    ax.set_ylim(-2.0, float(own.markers_mm[0, :, 1].max()) + 5.0)
    ax.set_xlabel("x (mm, stretched)")
    ax.set_ylabel("y, insertion depth (mm)")
    ax.set_title(
        f"{scenario.name}: planned and executed paths; markers at rest (hollow) and when the "
        "tip stops (filled)",
        fontsize=8,
    )
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(path)


def closed_loop_figure(
    scenario: Scenario, run: ClosedLoopRun, open_loop: ClosedLoopRun | None, path: Path
) -> None:
    """The closed loop: tip and target (truth and estimate) in the plane, errors over time."""
    fig = Figure(figsize=(10.0, 5.0), dpi=110)
    FigureCanvasAgg(fig)
    ax, ax_err = fig.subplots(1, 2)
    est_tip = np.array([e["tip_mm"] for e in run.estimates])
    est_tgt = np.array(
        [e["target_mm"] if e["target_mm"] is not None else [np.nan] * 3 for e in run.estimates]
    )
    if open_loop is not None:
        ax.plot(
            open_loop.tip_mm[:, 0],
            open_loop.tip_mm[:, 1],
            color="0.6",
            lw=1.0,
            label="open loop, executed",
        )
    ax.plot(run.tip_mm[:, 0], run.tip_mm[:, 1], color="red", lw=1.2, label="closed loop tip")
    ax.plot(est_tip[:, 0], est_tip[:, 1], color="red", lw=0.6, ls=":", label="tip estimate")
    ax.plot(
        run.markers_mm[:, 0, 0],
        run.markers_mm[:, 0, 1],
        color="green",
        lw=1.0,
        label=f"target {run.marker_names[0]} (moving)",
    )
    ax.plot(est_tgt[:, 0], est_tgt[:, 1], color="green", lw=0.6, ls=":", label="target estimate")
    for k, name in enumerate(run.marker_names[1:], start=1):
        ax.plot(run.markers_mm[:, k, 0], run.markers_mm[:, k, 1], color="k", lw=0.8)
        ax.annotate(f" {name}", run.markers_mm[-1, k, :2], fontsize=7)
    for r in run.replans:
        ax.plot(*r.tip_estimate_mm[:2], "s", ms=4, mfc="none", mec="blue")
    x0 = float(scenario.entry.start_mm[0])
    ax.set_xlim(x0 - 4.0, x0 + 4.0)  # the bends are small: x is magnified
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm, insertion)")
    ax.set_title("plane view (squares: re-plans)", fontsize=9)
    ax.legend(fontsize=6, loc="upper left")
    err = np.linalg.norm(run.tip_mm - run.markers_mm[:, 0], axis=1)
    ax_err.plot(run.t_s, err, color="red", label="closed loop: tip to target (truth)")
    if open_loop is not None:
        ax_err.plot(
            open_loop.t_s,
            np.linalg.norm(open_loop.tip_mm - open_loop.markers_mm[:, 0], axis=1),
            color="0.6",
            label="open loop",
        )
    t_est = np.array([e["t_s"] for e in run.estimates])
    idx = np.searchsorted(run.t_s, t_est).clip(0, len(run.t_s) - 1)
    ax_err.plot(
        t_est,
        np.linalg.norm(est_tip - run.tip_mm[idx], axis=1),
        color="blue",
        lw=0.7,
        label="tip estimate error",
    )
    ax_err.set_yscale("log")
    ax_err.set_xlabel("t (s)")
    ax_err.set_ylabel("mm")
    ax_err.set_title(
        f"target error at stop: closed {run.target_error_mm:.2f} mm"
        + ("" if open_loop is None else f", open {open_loop.target_error_mm:.2f} mm"),
        fontsize=9,
    )
    ax_err.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)


def closed_loop_animation(
    scenario: Scenario,
    run: ClosedLoopRun,
    model: TissueModel,
    path: Path,
    open_loop: ClosedLoopRun | None = None,
) -> int:
    """An animated GIF: the deforming mesh, the needle, the markers, planned vs executed.

    One picture per tissue snapshot of the run (about one a second); returns the count.
    """
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.tri import Triangulation

    fig = Figure(figsize=(5.0, 6.5), dpi=80)
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    pts = model.mesh.p.T
    tris = model.mesh.t.T
    x0 = float(scenario.entry.start_mm[0])
    ymax = float(max(run.tip_mm[:, 1].max(), run.markers_mm[:, 0, 1].max())) + 15.0

    def draw(i: int) -> None:
        ax.clear()
        index, dofs, load = run.snapshots[i]
        u = model.vertex_displacements(model.field(dofs, load))
        tri = Triangulation(pts[:, 0] + u[:, 0], pts[:, 1] + u[:, 1], tris)
        ax.tripcolor(
            tri, np.linalg.norm(u, axis=1), shading="gouraud", cmap="viridis", vmin=0.0, vmax=2.0
        )
        ax.triplot(tri, color="white", lw=0.15, alpha=0.5)
        if open_loop is not None:
            ax.plot(
                open_loop.tip_mm[:, 0],
                open_loop.tip_mm[:, 1],
                color="0.8",
                lw=0.8,
                ls="--",
                label="open loop",
            )
        ax.plot(
            run.tip_mm[: index + 1, 0],
            run.tip_mm[: index + 1, 1],
            color="red",
            lw=1.5,
            label="needle",
        )
        m = run.markers_mm[index]
        ax.plot(m[1:, 0], m[1:, 1], "o", mfc="none", mec="white", ms=6)
        ax.plot(m[0, 0], m[0, 1], "*", color="yellow", ms=9, label="target")
        ax.set_xlim(x0 - 12.0, x0 + 12.0)
        ax.set_ylim(-2.0, ymax)
        ax.set_aspect("equal")
        ax.set_title(f"t = {run.t_s[index]:.1f} s, base {run.base_mm[index]:.1f} mm", fontsize=9)
        ax.legend(fontsize=6, loc="lower left")

    anim = FuncAnimation(fig, draw, frames=len(run.snapshots))
    anim.save(str(path), writer=PillowWriter(fps=4))
    return len(run.snapshots)
