"""The anatomy figure: the structures of real shape, the fan and the chosen path in 3D, two
orthogonal views and each structure's distance along the needle.

Four panels, for a scenario with structures (:mod:`needlesteer.anatomy`):

- a 3D view (matplotlib's): the tissue block's edges, each tube as its centre line drawn
  with a width that grows with its radius, each label or surface as points on its boundary
  (at most a few thousand), the first step's fan, the chosen path, the target and the entry;
- the top (x, y) and side (z, y) views, the side view stretched in z about the path: each
  tube as the discs of its radius along its centre line, projected (circles, so ellipses
  where the view stretches), the other structures' boundary points projected;
- the distance from the needle's axis, at each depth of the chosen path, to each
  structure's surface, with the needle's radius (touching) and each structure's margin.

Cost: each tube's discs every half millimetre, a few thousand boundary points per structure,
one body curve per candidate and the path's distances at its samples.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.collections import PatchCollection
from matplotlib.figure import Figure
from matplotlib.patches import Circle
from mpl_toolkits.mplot3d.axes3d import Axes3D

from needlesteer.anatomy import LabelStructure, Structure, Tube
from needlesteer.kinematics import body_curve
from needlesteer.planning.result import PlanResult
from needlesteer.plot.canvas import new_figure, save_if_given
from needlesteer.plot.marks import OBSTACLE, PATH, TARGET
from needlesteer.scenario import Scenario
from needlesteer.se3 import FloatArray

__all__ = ["anatomy_figure", "boundary_points"]

_COLOURS = ("#c0392b", "#8e44ad", "#d35400", "#16a085", "#7f8c8d", "#2c3e50")
_MAX_POINTS = 2500


def boundary_points(structure: Structure, limit: int = _MAX_POINTS) -> FloatArray:
    """Points on a structure's boundary for drawing, (P, 3), at most ``limit`` (evenly
    thinned): a tube's centre line, a label's outermost voxels, a surface's vertices."""
    if isinstance(structure, Tube):
        return np.asarray(structure.points_mm)
    if isinstance(structure, LabelStructure):
        f = structure.field
        edge = (f.values <= 0.0) & (f.values >= -f.offset_mm - 1e-6)
        ijk = np.argwhere(edge).astype(np.float64)
        pts = ijk @ f.ijk_to_world[:3, :3].T + f.ijk_to_world[:3, 3]
    else:
        pts = np.asarray(structure.vertices_mm)
    step = max(1, -(-len(pts) // limit))
    return np.asarray(pts[::step], dtype=np.float64)


def _tube_discs(tube: Tube) -> tuple[FloatArray, FloatArray]:
    """Centres (P, 3) and radii (P,) along a tube's centre line, every half millimetre."""
    c, r = tube.points_mm, tube.radii_mm
    out_c, out_r = [], []
    for i in range(len(c) - 1):
        n = max(2, int(np.ceil(np.linalg.norm(c[i + 1] - c[i]) / 0.5)) + 1)
        t = np.linspace(0.0, 1.0, n)[:, None]
        out_c.append(c[i] + t * (c[i + 1] - c[i]))
        out_r.append(r[i] + t[:, 0] * (r[i + 1] - r[i]))
    return np.vstack(out_c), np.concatenate(out_r)


def _draw_projection(
    ax: Axes, scenario: Scenario, axes: tuple[int, int], paths: list[FloatArray], body: FloatArray
) -> None:
    """One orthogonal view: the structures, the fan, the path, the target and the entry."""
    a, b = axes
    for k, s in enumerate(scenario.anatomy):
        colour = _COLOURS[k % len(_COLOURS)]
        if isinstance(s, Tube):
            centres, radii = _tube_discs(s)
            discs = [Circle((p[a], p[b]), r) for p, r in zip(centres, radii, strict=True)]
            ax.add_collection(PatchCollection(discs, fc=colour, ec="none", alpha=0.35, zorder=2))
            ax.plot([], [], color=colour, lw=6, alpha=0.5, label=s.name)
        else:
            pts = boundary_points(s)
            ax.plot(
                pts[:, a], pts[:, b], ".", ms=1.0, color=colour, alpha=0.4, zorder=2, label=s.name
            )
    for p in paths:
        ax.plot(p[:, a], p[:, b], color="#9aa5b1", lw=0.5, zorder=1)
    ax.plot(body[:, a], body[:, b], color=PATH, lw=2.0, zorder=3)
    g = scenario.target.position_mm
    ax.plot(g[a], g[b], "*", ms=12, color=TARGET, mec="white", zorder=4)
    e = scenario.entry.start_mm
    ax.plot(e[a], e[b], "v", ms=8, color="black", zorder=4)
    ax.set_aspect("equal")
    ax.set_xlabel(f"{'xyz'[a]} (mm)")
    ax.set_ylabel(f"{'xyz'[b]} (mm)")
    ax.set_xlim(0.0, scenario.tissue.size_mm[a])
    ax.set_ylim(0.0, scenario.tissue.size_mm[b])


def _draw_3d(ax: Axes3D, scenario: Scenario, paths: list[FloatArray], body: FloatArray) -> None:
    size = np.asarray(scenario.tissue.size_mm)
    corners = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)]) * size
    for i in range(8):
        for j in range(i + 1, 8):
            if np.count_nonzero(corners[i] != corners[j]) == 1:
                ax.plot(*corners[[i, j]].T, color="#b8a88f", lw=0.6)
    for k, s in enumerate(scenario.anatomy):
        colour = _COLOURS[k % len(_COLOURS)]
        pts = boundary_points(s)
        if isinstance(s, Tube):
            ax.plot(*pts.T, color=colour, lw=2.0 + 2.0 * float(s.radii_mm.mean()), alpha=0.7)
        else:
            ax.scatter(*pts.T, s=0.5, color=colour, alpha=0.3, depthshade=False)
    for p in paths:
        ax.plot(*p.T, color="#9aa5b1", lw=0.4)
    ax.plot(*body.T, color=PATH, lw=2.0)
    ax.scatter(*np.asarray(scenario.target.position_mm), marker="*", s=120, color=TARGET)
    ax.scatter(*np.asarray(scenario.entry.start_mm), marker="v", s=40, color="black")
    ax.set_box_aspect(tuple(size))
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    ax.view_init(elev=22.0, azim=-58.0)


def _draw_distances(ax: Axes, scenario: Scenario, result: PlanResult) -> None:
    """Each structure's distance from the needle's axis at each depth of the chosen path."""
    T0, kappa = scenario.entry.pose(), result.curvatures(scenario.needle.curvature_per_mm)
    body = body_curve(T0, result.rotations_rad, result.lengths_mm, kappa, spacing_mm=0.25)
    depth = np.linspace(0.0, float(result.lengths_mm.sum()), len(body.points_mm))
    margins = scenario.structure_margins_mm
    for k, s in enumerate(scenario.anatomy):
        colour = _COLOURS[k % len(_COLOURS)]
        d = s.point_distances(body.points_mm)
        ax.plot(depth, d, color=colour, lw=1.5, label=s.name)
        ax.axhline(float(margins[k]), color=colour, lw=0.8, ls=":")
    ax.axhline(
        scenario.needle.radius_mm,
        color=OBSTACLE,
        lw=1.0,
        ls="--",
        label=f"needle radius {scenario.needle.radius_mm:g} mm (touching)",
    )
    ax.set_ylim(0.0, max(10.0, 2.0 * float(margins.max(initial=0.0))))
    ax.set_xlabel("insertion depth along the path (mm)")
    ax.set_ylabel("distance to the surface (mm)")
    ax.set_title("distance along the chosen path (dotted: each margin)", fontsize=9)
    ax.legend(fontsize=7, loc="upper right")


def anatomy_figure(scenario: Scenario, result: PlanResult, path: Path | None = None) -> Figure:
    """The anatomy, the fan and the chosen path (see the module); written to ``path`` if
    given."""
    T0, kappa = scenario.entry.pose(), scenario.needle.curvature_per_mm
    paths = [
        body_curve(
            T0,
            c.rotations_rad,
            c.lengths_mm,
            kappa if c.curvatures is None else c.curvatures,
            spacing_mm=1.0,
        ).points_mm
        for c in result.fan
    ]
    bends = result.curvatures(kappa)
    body = body_curve(T0, result.rotations_rad, result.lengths_mm, bends, spacing_mm=0.5).points_mm
    fig = new_figure(12.0, 10.0, 100)
    grid = fig.add_gridspec(2, 2, height_ratios=(1.1, 1.0))
    view = fig.add_subplot(grid[0, 0], projection="3d")
    assert isinstance(view, Axes3D)
    _draw_3d(view, scenario, paths, body)
    top = fig.add_subplot(grid[0, 1])
    _draw_projection(top, scenario, (0, 1), paths, body)
    top.set_title("top view (x, y)", fontsize=9)
    top.legend(fontsize=7, loc="upper left", markerscale=6)
    side = fig.add_subplot(grid[1, 0])
    _draw_projection(side, scenario, (2, 1), paths, body)
    lo, hi = float(body[:, 2].min()) - 12.0, float(body[:, 2].max()) + 12.0
    side.set_xlim(max(lo, 0.0), min(hi, scenario.tissue.size_mm[2]))
    side.set_aspect("auto")
    side.set_title("side view (z, y), z stretched about the path", fontsize=9)
    _draw_distances(fig.add_subplot(grid[1, 1]), scenario, result)
    clear = ", ".join(
        f"{n} {result.clearance_mm[n]:.2f}"
        for n in (t.name for t in scenario.structures)
        if n in result.clearance_mm
    )
    fig.suptitle(
        f"{scenario.name}: {result.planner} plan, {result.status}; clearance to the "
        f"surfaces (mm): {clear}",
        fontsize=10,
    )
    fig.tight_layout()
    return save_if_given(fig, path)
