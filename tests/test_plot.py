"""Figures that do not mislead: properties of the drawn artists, not pixels.

No tissue model is built: the plans come from the static planner, the runs and timelines are
made up here, and the animation's tissue fields come from a stand-in with a small mesh.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest
from matplotlib.axes import Axes
from matplotlib.collections import EllipseCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.text import Annotation, Text
from matplotlib.transforms import Bbox
from matplotlib.tri import Triangulation

from needlesteer import plot
from needlesteer.calibration import PARAMETERS, Calibration, Prediction
from needlesteer.closed_loop import ClosedLoopRun, FrameEstimate, NeedleEstimate
from needlesteer.observations import load_observations
from needlesteer.planning import plan_static
from needlesteer.planning.result import PlanResult
from needlesteer.scenario import Marker, Scenario, load_scenario
from needlesteer.simulate import Timeline, TissueRun
from needlesteer.tissue.snapshots import SnapshotFields, snapshot_fields

# --- made-up inputs ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return load_scenario("paper-phantom")


@pytest.fixture(scope="module")
def result(scenario: Scenario) -> PlanResult:
    return plan_static(scenario)


def crowded(scenario: Scenario, n: int = 300, seed: int = 0) -> Scenario:
    """The scenario with n more obstacles strewn over the phantom, off the needle's way."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform([3.0, 5.0], [77.0, 140.0], size=(4 * n, 2))
    xy = xy[(np.abs(xy[:, 0] - 53.0) > 4.0) & (np.hypot(*(xy - [52.7, 97.6]).T) > 4.0)][:n]
    extra = tuple(Marker(f"X{k:03d}", (float(x), float(y), 5.0)) for k, (x, y) in enumerate(xy))
    return replace(scenario, obstacles=scenario.obstacles + extra)


def moved_plan(scenario: Scenario, result: PlanResult) -> tuple[PlanResult, Timeline]:
    """The plan as a dynamic planner would return it: the target 1.5 mm deeper where it
    aims, and a timeline along which the target and obstacles move there."""
    g0 = np.asarray(scenario.target.position_mm)
    g1 = g0 + np.array([0.03, 1.5, 0.0])
    rest = scenario.obstacle_positions_mm
    shift = np.array([0.05, 1.2, 0.0])
    s = np.linspace(0.0, 1.0, 30)
    timeline = Timeline(
        t_s=s * 50.0,
        depth_mm=s * 99.0,
        moving=np.ones(len(s), dtype=bool),
        tip_mm=np.zeros((len(s), 3)),
        target_mm=g0 + s[:, None] * (g1 - g0),
        obstacles_mm=rest[None] + s[:, None, None] * shift,
        epsilon=np.zeros(len(s)),
    )
    return replace(result, planner="dynamic", target_final_mm=g1), timeline


def tissue_run(scenario: Scenario, t_n: int = 80) -> TissueRun:
    """A run whose markers drift deeper as the tip advances straight to the target."""
    names = (scenario.target.name, *(o.name for o in scenario.obstacles))
    rest = np.vstack([scenario.target.position_mm, scenario.obstacle_positions_mm])
    t = np.linspace(0.0, 60.0, t_n)
    base = np.clip((t - 10.0) * 2.0, 0.0, 100.0)
    tip = np.asarray(scenario.entry.start_mm) + base[:, None] * [-0.003, 0.978, 0.0]
    drift = np.outer(base / 100.0, [0.0, 1.0, 0.0])
    scale = 1.0 + np.arange(len(names)) / len(names)
    markers = rest[None] + drift[:, None, :] * scale[None, :, None]
    return TissueRun(
        t_s=t,
        base_mm=base,
        tip_arc_mm=base * 0.978,
        moving=np.diff(base, prepend=-1.0) > 0,
        tip_mm=tip,
        markers_mm=markers,
        marker_names=names,
        base_lengths_mm=np.array([100.0]),
        arc_lengths_mm=np.array([97.8]),
        load_dofs=np.zeros(0, dtype=int),
        load=np.zeros(0),
    )


def closed_loop_run(scenario: Scenario) -> ClosedLoopRun:
    run = tissue_run(scenario, t_n=40)
    snapshots = tuple((i, np.array([i]), np.zeros(1)) for i in (0, 20, 39))
    return ClosedLoopRun(
        t_s=run.t_s,
        base_mm=run.base_mm,
        tip_mm=run.tip_mm,
        markers_mm=run.markers_mm,
        marker_names=run.marker_names,
        commands=(),
        replans=(),
        estimates=tuple(
            FrameEstimate(
                t, b, tip + 0.01, m[0], NeedleEstimate(0.0005, 0.0, 0.0, 0.01, 1.0), 1.0, 0.0
            )
            for t, b, tip, m in zip(run.t_s, run.base_mm, run.tip_mm, run.markers_mm, strict=True)
        ),
        frame_seconds=np.zeros(len(run.t_s)),
        target_error_mm=float(np.linalg.norm(run.tip_mm[-1] - run.markers_mm[-1, 0])),
        clearance_mm={n: 1.0 + k for k, n in enumerate(run.marker_names[1:])},
        snapshots=snapshots,
    )


def mesh(size: tuple[float, float] = (80.0, 150.0)) -> tuple[np.ndarray, np.ndarray]:
    x, y = np.meshgrid(np.linspace(0, size[0], 9), np.linspace(0, size[1], 16))
    points = np.column_stack([x.ravel(), y.ravel()])
    return points, Triangulation(points[:, 0], points[:, 1]).triangles


@dataclass
class StandInTissue:
    """What :func:`snapshot_fields` asks of a TissueModel: a mesh and a field per load."""

    points: np.ndarray
    triangles: np.ndarray

    @property
    def mesh(self) -> Any:
        @dataclass
        class Mesh:
            p: np.ndarray
            t: np.ndarray

        return Mesh(self.points.T, self.triangles.T)

    def field(self, load_dofs: np.ndarray, load: np.ndarray) -> np.ndarray:
        return load_dofs.astype(float)  # the snapshot's index stands for its field

    def vertex_displacements(self, u: np.ndarray) -> np.ndarray:
        return np.column_stack([0.0 * self.points[:, 0], 0.01 * u[0] * self.points[:, 1] / 150])


def stand_in_fields(run: ClosedLoopRun) -> SnapshotFields:
    """The stand-in tissue's fields at the run's snapshots, as the CLI computes them."""
    return snapshot_fields(StandInTissue(*mesh()), run.snapshots)  # type: ignore[arg-type]


def calibration(scenario: Scenario) -> Calibration:
    """The fit of the README's example, with its numbers (the title once wrapped inside one)."""
    obs = load_observations("paper-3rotation")
    run = tissue_run(scenario)
    labels = [(name, "final", axis) for name in obs.markers for axis in ("x", "y")]
    values = np.linspace(0.01, 0.1, len(labels))
    pred = Prediction(values, np.zeros(len(labels)), np.ones(len(labels)), labels, run)
    names = ("curvature", "friction", "cutting", "axial-loss", "relaxation")
    fitted = np.array([0.0006136, 0.02376, 0.45, 0.01113, 0.2926])
    n = len(names)
    return Calibration(
        parameters=tuple(PARAMETERS[p] for p in names),
        start=fitted * 0.9,
        values=fitted,
        std_errors=np.array([0.00014, 0.0073, 0.13, 0.0022, 0.13]),
        correlation=np.eye(n),
        singular_values=np.ones(n),
        weak_directions=[],
        sigma_known=True,
        chi2=1.0,
        recordings=(obs,),
        before=(pred,),
        after=(replace(pred, values=values / 2),),
        evaluations=1,
        jacobians=1,
        status="ok",
        at_bounds=[],
        calibrated=scenario,
    )


# --- what the tests look at --------------------------------------------------------------


@pytest.fixture
def saved(monkeypatch: pytest.MonkeyPatch) -> list[Figure]:
    """Every figure saved while the test runs (the writers keep their own figures)."""
    figures: list[Figure] = []
    save = Figure.savefig

    def record(self: Figure, *args: Any, **kwargs: Any) -> None:
        if self not in figures:
            figures.append(self)
        save(self, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", record)
    return figures


def markers_at(fig: Figure, xy: np.ndarray, tol: float = 1e-6) -> list[Line2D]:
    """The lines of the figure that put a marker symbol at the point (2,)."""
    found = []
    for ax in fig.axes:
        for line in ax.get_lines():
            if line.get_marker() in ("None", None, "", " "):
                continue
            data = np.asarray(line.get_xydata(), dtype=float).reshape(-1, 2)
            if np.any(np.linalg.norm(data - xy[:2], axis=1) < tol):
                found.append(line)
    return found


def circles(ax: Axes) -> tuple[np.ndarray, np.ndarray]:
    """Centres (N, 2) and radii (N,) of the panel's safety circles."""
    found = [c for c in ax.collections if isinstance(c, EllipseCollection)]
    if not found:
        return np.zeros((0, 2)), np.zeros(0)
    centres = np.vstack([c.get_offsets() for c in found])
    radii = np.concatenate([c.get_widths() / 2 for c in found])
    return centres, radii


def around(centres: np.ndarray, xy: np.ndarray) -> bool:
    return bool(np.any(np.linalg.norm(centres - xy[:2], axis=1) < 1e-9))


def opaque(line: Line2D) -> bool:
    alpha = line.get_alpha()
    return alpha is None or alpha >= 0.99


def assert_texts_inside(fig: Figure) -> None:
    """Nothing drawn, and no title, label or name, reaches past the figure's edge."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    tight = fig.get_tightbbox(renderer)
    w, h = fig.get_size_inches()
    assert tight.x0 >= -0.01 and tight.y0 >= -0.01, tight
    assert tight.x1 <= w + 0.01 and tight.y1 <= h + 0.01, (tight, w, h)
    texts = list(fig.texts)
    for ax in fig.axes:
        texts += [*ax.texts, ax.title, ax._left_title, ax._right_title]  # type: ignore[attr-defined]
        texts += [ax.xaxis.label, ax.yaxis.label]
    for text in texts:
        if text.get_visible() and text.get_text().strip():
            box = text.get_window_extent(renderer)
            assert fig.bbox.x0 - 1 <= box.x0 and box.x1 <= fig.bbox.x1 + 1, text.get_text()
            assert fig.bbox.y0 - 1 <= box.y0 and box.y1 <= fig.bbox.y1 + 1, text.get_text()


def names_in(fig: Figure) -> dict[int, list[Bbox]]:
    """The window extents of the marker names (annotations) of each panel, by panel."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    return {
        i: [t.get_window_extent(renderer) for t in ax.texts if isinstance(t, Annotation)]
        for i, ax in enumerate(fig.axes)
    }


def assert_names_thinned(fig: Figure) -> None:
    for boxes in names_in(fig).values():
        assert len(boxes) <= plot.LABEL_LIMIT
        for a, b in itertools.combinations(boxes, 2):
            assert not a.overlaps(b)


def legend_boxes(fig: Figure) -> list[Bbox]:
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    legends = list(fig.legends) + [ax.get_legend() for ax in fig.axes if ax.get_legend()]
    return [lg.get_window_extent(renderer) for lg in legends]


# --- the plan figure ---------------------------------------------------------------------


def test_plan_figure_draws_the_target_where_the_plan_aims(
    scenario: Scenario, result: PlanResult, saved: list[Figure], tmp_path: Path
) -> None:
    plan, _ = moved_plan(scenario, result)
    plot.plan_figure(scenario, plan, tmp_path / "plan.png")  # the call the CLI makes today
    (fig,) = saved
    aimed = markers_at(fig, plan.target_final_mm)
    assert len(aimed) == 2 and all(opaque(line) for line in aimed)  # both panels
    at_rest = markers_at(fig, np.asarray(scenario.target.position_mm))
    assert at_rest and not any(opaque(line) for line in at_rest)  # drawn faint


def test_plan_figure_with_a_timeline_draws_the_moved_obstacles_and_tracks(
    scenario: Scenario, result: PlanResult
) -> None:
    plan, timeline = moved_plan(scenario, result)
    fig = plot.plan_figure(scenario, plan, timeline=timeline)
    for end, rest in zip(timeline.obstacles_mm[-1], scenario.obstacle_positions_mm, strict=True):
        assert any(opaque(line) for line in markers_at(fig, end))
        assert not any(opaque(line) for line in markers_at(fig, rest))
    tracks = [
        line
        for ax in fig.axes
        for line in ax.get_lines()
        if len(line.get_xydata()) == len(timeline.t_s)  # type: ignore[arg-type]
    ]
    wanted = [timeline.target_mm, *timeline.obstacles_mm.transpose(1, 0, 2)]
    for track in wanted:
        assert any(np.allclose(np.asarray(line.get_xydata()), track[:, :2]) for line in tracks)
    # the d0 circles are around where the obstacles are expected, not where they rest
    for ax in fig.axes:
        centres, radii = circles(ax)
        assert np.all(radii == scenario.cost.d0_mm)
        for end, rest in zip(
            timeline.obstacles_mm[-1], scenario.obstacle_positions_mm, strict=True
        ):
            assert around(centres, end) and not around(centres, rest)


def test_plan_figure_of_a_static_plan_draws_no_moved_positions(
    scenario: Scenario, result: PlanResult, saved: list[Figure], tmp_path: Path
) -> None:
    plot.plan_figure(scenario, result, tmp_path / "plan.png")
    (fig,) = saved
    lines = markers_at(fig, np.asarray(scenario.target.position_mm))
    assert lines and all(opaque(line) for line in lines)
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert f"target {scenario.target.name}" in labels
    assert not any(label.startswith(f"target {scenario.target.name} ") for label in labels)
    assert "obstacles at rest" in labels


def test_plan_figure_text_stays_inside_for_a_long_plan(
    scenario: Scenario, result: PlanResult, saved: list[Figure], tmp_path: Path
) -> None:
    n = 20
    long = replace(
        result,
        rotations_rad=np.full(n, 0.4),
        lengths_mm=np.full(n, 5.0),
        fan=(),
    )
    plot.plan_figure(scenario, long, tmp_path / "plan.png")
    (fig,) = saved
    assert_texts_inside(fig)
    assert len(fig.get_suptitle().splitlines()) >= 2


def test_plan_figure_thins_the_names_of_300_obstacles(
    scenario: Scenario, saved: list[Figure], tmp_path: Path
) -> None:
    many = crowded(scenario)
    plot.plan_figure(many, plan_static(many), tmp_path / "plan.png")
    (fig,) = saved
    assert_names_thinned(fig)
    assert_texts_inside(fig)
    names = [t.get_text() for ax in fig.axes for t in ax.texts]
    assert any(n.startswith("O5") for n in names)  # the nearest ones are named


def test_plan_figure_legend_covers_no_panel(
    scenario: Scenario, result: PlanResult, saved: list[Figure], tmp_path: Path
) -> None:
    plot.plan_figure(scenario, result, tmp_path / "plan.png")
    (fig,) = saved
    (legend,) = legend_boxes(fig)
    assert not any(legend.overlaps(ax.get_window_extent()) for ax in fig.axes)


# --- markers, field, paths ---------------------------------------------------------------


def test_markers_figure_names_a_few_of_many_markers_outside_the_panels(
    scenario: Scenario, saved: list[Figure], tmp_path: Path
) -> None:
    run = tissue_run(crowded(scenario))
    plot.markers_figure(run, tmp_path / "markers.png")
    (fig,) = saved
    fig.canvas.draw()
    (legend,) = legend_boxes(fig)
    assert not any(legend.overlaps(ax.get_window_extent()) for ax in fig.axes)
    entries = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert len(entries) <= 10 and entries[1].startswith(run.marker_names[0])
    assert_texts_inside(fig)


def test_field_figure_thins_the_names_of_300_markers(
    scenario: Scenario, saved: list[Figure], tmp_path: Path
) -> None:
    run = tissue_run(crowded(scenario))
    points, triangles = mesh()
    u = np.column_stack([0.0 * points[:, 0], 0.01 * points[:, 1]])
    plot.field_figure(
        points, triangles, u, run.markers_mm[-1], run.marker_names, run.tip_mm, tmp_path / "f.png"
    )
    (fig,) = saved
    assert_names_thinned(fig)
    assert_texts_inside(fig)
    names = [t.get_text() for t in fig.axes[0].texts]
    assert names[0] == run.marker_names[0]  # the target first


def test_paths_figure_draws_safety_circles_and_keeps_its_legend_off_the_panel(
    scenario: Scenario, result: PlanResult, saved: list[Figure], tmp_path: Path
) -> None:
    run = tissue_run(scenario)
    named = replace(scenario, name="a-scenario-with-a-name-longer-than-the-paper-ones")
    plot.paths_figure(named, result, run, [run, run], tmp_path / "paths.png")
    (fig,) = saved
    assert_texts_inside(fig)
    (legend,) = legend_boxes(fig)
    assert not legend.overlaps(fig.axes[0].get_window_extent())
    centres, radii = circles(fig.axes[0])
    assert np.all(radii == scenario.cost.d0_mm)
    for o in run.markers_mm[-1, 1:]:
        assert around(centres, o)


# --- calibration -------------------------------------------------------------------------


def test_calibration_title_breaks_between_parameters_and_legend_covers_no_curve(
    scenario: Scenario, saved: list[Figure], tmp_path: Path
) -> None:
    cal = calibration(scenario)
    plot.calibration_figure(cal, tmp_path / "calibration.png")
    (fig,) = saved
    assert_texts_inside(fig)
    lines = fig.get_suptitle().splitlines()
    for p, v in zip(cal.parameters, cal.values, strict=True):
        assert any(f"{p.name} {v:.4g}" in line and "+-" in line for line in lines), lines
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    legends = [*fig.legends, *(ax.get_legend() for ax in fig.axes if ax.get_legend())]
    (marker_legend,) = [lg for lg in legends if "x start" in [t.get_text() for t in lg.get_texts()]]
    box = marker_legend.get_window_extent(renderer)
    panels = [ax for ax in fig.axes if ax.get_xlabel() == "time (s)"]
    assert len(panels) == 3
    assert not any(box.overlaps(ax.get_window_extent(renderer)) for ax in panels)


# --- the closed loop ---------------------------------------------------------------------


def test_closed_loop_figure_draws_obstacles_with_their_circles(
    scenario: Scenario, saved: list[Figure], tmp_path: Path
) -> None:
    run = closed_loop_run(crowded(scenario, n=40))
    plot.closed_loop_figure(scenario, run, run, tmp_path / "closed_loop.png")
    (fig,) = saved
    centres, radii = circles(fig.axes[0])
    assert len(centres) == len(run.marker_names) - 1
    assert np.all(radii == scenario.cost.d0_mm)
    for o in run.markers_mm[-1, 1:]:
        assert around(centres, o)
        assert any(opaque(line) for line in markers_at(fig, o))
    assert any(opaque(line) for line in markers_at(fig, run.markers_mm[-1, 0]))
    (legend,) = legend_boxes(fig)
    assert not any(legend.overlaps(ax.get_window_extent()) for ax in fig.axes)
    assert_names_thinned(fig)
    assert_texts_inside(fig)


def test_closed_loop_animation_is_no_strip_and_has_axes_a_colour_bar_and_names(
    scenario: Scenario, saved: list[Figure], tmp_path: Path
) -> None:
    from PIL import Image

    run = closed_loop_run(scenario)
    n = plot.closed_loop_animation(scenario, run, stand_in_fields(run), tmp_path / "a.gif", run)
    assert n == len(run.snapshots)
    with Image.open(tmp_path / "a.gif") as gif:
        assert gif.n_frames == n
        width, height = gif.size
    assert width / height > 1.0  # two panels side by side, not a narrow strip
    (fig,) = saved
    labelled = [ax for ax in fig.axes if ax.get_xlabel() and ax.get_ylabel()]
    assert len(labelled) >= 2
    assert any(ax.get_ylabel() == "|u| (mm)" for ax in fig.axes)  # the colour bar
    names = {t.get_text() for ax in fig.axes for t in ax.texts}
    assert set(run.marker_names) <= names
    assert_texts_inside(fig)


def test_closed_loop_frames_move_the_names_with_the_markers(scenario: Scenario) -> None:
    run = closed_loop_run(scenario)
    fig, draw = plot.closed_loop_frames(scenario, run, stand_in_fields(run), None)
    index = run.snapshots[-1][0]
    draw(len(run.snapshots) - 1)
    where = dict(zip(run.marker_names, run.markers_mm[index, :, :2], strict=True))
    texts: list[Text] = [t for ax in fig.axes for t in ax.texts]
    assert texts
    for t in texts:
        assert isinstance(t, Annotation)
        assert np.allclose(t.xy, where[t.get_text()])
    assert f"t = {run.t_s[index]:.1f} s" in fig.get_suptitle()


def test_closed_loop_frames_shade_the_mesh_deformed_by_each_snapshots_field(
    scenario: Scenario,
) -> None:
    run = closed_loop_run(scenario)
    fields = stand_in_fields(run)
    fig, draw = plot.closed_loop_frames(scenario, run, fields, None)
    for i in range(len(run.snapshots)):
        draw(i)
        (shading,) = [c for c in fig.axes[0].collections if c.get_array() is not None]
        magnitude = np.linalg.norm(fields.displacements_mm[i], axis=1)
        assert np.allclose(np.asarray(shading.get_array()), magnitude)
        assert shading.norm.vmax == pytest.approx(fields.peak_mm)


def test_closed_loop_frames_want_one_field_per_snapshot(scenario: Scenario) -> None:
    run = closed_loop_run(scenario)
    fields = stand_in_fields(replace(run, snapshots=run.snapshots[:-1]))
    with pytest.raises(ValueError, match="2 tissue fields for 3 snapshots"):
        plot.closed_loop_frames(scenario, run, fields)


# --- one function per figure: the figure returned, written only when asked -----------------


def test_a_figure_is_returned_and_written_only_to_a_path_given(
    scenario: Scenario, result: PlanResult, saved: list[Figure], tmp_path: Path
) -> None:
    fig = plot.plan_figure(scenario, result)
    assert isinstance(fig, Figure) and not saved and not list(tmp_path.iterdir())
    run = tissue_run(scenario)
    written = plot.markers_figure(run, tmp_path / "markers.png")
    assert saved == [written] and (tmp_path / "markers.png").stat().st_size > 0
    assert [p.name for p in tmp_path.iterdir()] == ["markers.png"]  # no temporary left


def test_figures_the_caller_ignores_do_not_pile_up(
    scenario: Scenario, result: PlanResult, tmp_path: Path
) -> None:
    """Nothing (pyplot's registry above all) keeps a figure that was saved and dropped."""
    import gc
    import weakref

    import matplotlib.pyplot as plt

    before = plt.get_fignums()
    ref = weakref.ref(plot.plan_figure(scenario, result, tmp_path / "plan.png"))
    gc.collect()
    assert ref() is None
    assert plt.get_fignums() == before
