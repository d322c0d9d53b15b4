"""Executing a plan in a tissue model: its base travel, the checks it must pass, its field.

A plan says turns and depths; executing it in a world (the scenario it was planned in, a
``--world`` overlay, a ``--perturb`` draw) needs the base travel of each segment
(:func:`segment_base_travel`: the dynamic planner's base depths, or the tip's arc for a
plan that knows no tissue), and the checks that refuse an insertion before it costs
anything: its path must stay in the tissue block (:func:`check_path_in_tissue`), its model
steps within :data:`MAX_SIMULATION_STEPS` (:func:`check_step_budget`), and a world overlay
must not move what the plan was planned around (:func:`relocations`). The insertion itself
is :func:`needlesteer.simulate.simulate_in_tissue`; :func:`vertex_field` is the final
displacement at the mesh vertices that ``field.vtu`` and the field figure show.

Cost: the path check samples the plan every 0.5 mm of arc (closed-form arcs); the step
budget counts the samples without simulating; the field is one sparse solve with the
factorised stiffness.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from needlesteer.errors import NeedlesteerInputError
from needlesteer.kinematics import positions_at_depths
from needlesteer.simulate import insertion_samples

if TYPE_CHECKING:
    from needlesteer.planning import PlanResult
    from needlesteer.scenario import Scenario
    from needlesteer.se3 import FloatArray
    from needlesteer.simulate import TissueRun
    from needlesteer.tissue.model import TissueModel

__all__ = [
    "MAX_SIMULATION_STEPS",
    "WHERE_THINGS_ARE",
    "ExecutionError",
    "check_path_in_tissue",
    "check_step_budget",
    "relocations",
    "segment_base_travel",
    "vertex_field",
]

MAX_SIMULATION_STEPS = 100_000
"""The most model steps one insertion may take (the paper phantom steps 323)."""

WHERE_THINGS_ARE = ("entry.", "target.", "obstacles", "tissue.size_mm", "regions", "mesh.")
"""The fields a world overlay may not change without saying so: where things are."""


class ExecutionError(NeedlesteerInputError):
    """A plan that cannot be executed as asked; ``problems`` holds one line per problem."""

    def __init__(self, problems: list[str]):
        self.problems = list(problems)
        super().__init__("\n".join(self.problems))


def segment_base_travel(result: PlanResult, base_depths_mm: FloatArray | None) -> list[float]:
    """The base travel (n,) of each of a plan's segments, mm.

    ``base_depths_mm`` (n,): the cumulative base travel that puts the tip at the plan's
    depths in the tissue model (a dynamic plan's); without it, the tip's arc depths.
    """
    base = result.insertion_depths_mm if base_depths_mm is None else base_depths_mm
    return np.diff(np.asarray(base), prepend=0.0).tolist()


def check_path_in_tissue(
    scenario: Scenario,
    rotations_rad: FloatArray,
    lengths_mm: FloatArray,
    duty_cycle: Sequence[float] | None = None,
) -> None:
    """The plan's path (at most its base travel of arc, its segments spun by
    ``duty_cycle``) must stay in the tissue block.

    Raises
    ------
    ExecutionError
        Naming the first depth (sampled every 0.5 mm) where the tip would leave the block.
    """
    total = float(lengths_mm.sum())
    depths = np.append(np.arange(0.0, total, 0.5), total)
    kappa = scenario.needle.curvature_per_mm
    bends = kappa * (1.0 - np.asarray(duty_cycle if duty_cycle is not None else 0.0))
    pts = positions_at_depths(scenario.entry.pose(), rotations_rad, lengths_mm, bends, depths)
    size = np.asarray(scenario.tissue.size_mm)
    out = np.flatnonzero(np.any((pts < -1e-9) | (pts > size + 1e-9), axis=1))
    if len(out):
        i = int(out[0])
        where = ", ".join(f"{v:.2f}" for v in np.asarray(pts[i], dtype=float))
        raise ExecutionError(
            [
                f"the plan leaves the tissue: after {depths[i]:.4g} mm the tip would "
                f"be at [{where}] mm, outside 0..{size.tolist()} mm"
            ]
        )


def check_step_budget(scenario: Scenario, lengths_mm: FloatArray, retract: bool) -> None:
    """The insertion must take at most :data:`MAX_SIMULATION_STEPS` model steps.

    Raises
    ------
    ExecutionError
        With the step count and the scenario fields that set it.
    """
    steps = len(insertion_samples(scenario, lengths_mm, retract)[0])
    if steps > MAX_SIMULATION_STEPS:
        ins = scenario.insertion
        raise ExecutionError(
            [
                f"the insertion would take {steps} model steps (insertion.speed_mm_s = "
                f"{ins.speed_mm_s:g}, camera_rate_hz = {ins.camera_rate_hz:g}, "
                f"pause_after_rotation_s = {ins.pause_after_rotation_s:g}), more than "
                f"{MAX_SIMULATION_STEPS}: insert faster, sample slower or pause shorter"
            ]
        )


def relocations(differences: list[str]) -> list[str]:
    """The differences (from :func:`needlesteer.scenario.scenario_differences`) that move
    what a plan was planned around (:data:`WHERE_THINGS_ARE`), not only its physics.

    >>> relocations(["needle.curvature_per_mm: 0.005 -> 0.006", "target.position_mm: ..."])
    ['target.position_mm: ...']
    """
    return [d for d in differences if d.startswith(WHERE_THINGS_ARE)]


def vertex_field(model: TissueModel, run: TissueRun) -> FloatArray:
    """The displacement (V, d) in mm at the mesh vertices under the run's final load."""
    u = model.field(run.load_dofs, run.load)
    return model.vertex_displacements(u)


def section_field(
    model: TissueModel, run: TissueRun, z_mm: float, spacing_mm: float
) -> tuple[FloatArray, np.ndarray, FloatArray]:
    """The 3D model's final field on the section z = ``z_mm`` (the needle's plane): a
    triangle grid of the section (vertices (V, 2), triangles (E, 3), ``spacing_mm``
    apart) and the in-plane displacement (V, 2) there, interpolated in the tetrahedra.
    One full solve, then O(V log E)."""
    from needlesteer.tissue.mesh import block_mesh

    lo, hi = model.mesh.p.min(axis=1), model.mesh.p.max(axis=1)
    grid = block_mesh(float(hi[0] - lo[0]), float(hi[1] - lo[1]), spacing_mm)
    xy = grid.p.T + lo[:2]
    u = model.field(run.load_dofs, run.load)
    pts = np.column_stack([xy, np.full(len(xy), min(max(z_mm, lo[2]), hi[2]))])
    return xy, grid.t.T, model.elastic.locate(pts).interpolate(u)[:, :2]
