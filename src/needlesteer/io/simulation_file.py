"""Files of a tissue simulation: markers.csv, simulation.json and field.vtu.

- ``markers.csv``: ``t_s, marker, x_mm, y_mm, z_mm`` for every marker and the tip (marker
  ``tip``) at every sample: 12 Hz while the base moves, every 0.5 s while it rests. The
  format is the one the calibration reads.
- ``simulation.json`` (``format_version`` 1): per marker ``initial_mm``, ``final_mm`` and
  ``max_displacement_mm`` (``x``, ``y``, ``resultant``); ``tip_final_mm``; base travel and
  tip arc length; ``executed``: the target error when the tip stops and the clearance to
  every obstacle; ``world``: how the world differs from the planner's model (when it
  does); the parameters used. No NaN or Infinity; numbers rounded to 1e-6.
- ``field.vtu``: the mesh with the final displacement at its vertices, for ParaView.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any, Literal

import numpy as np

from needlesteer import __version__
from needlesteer.analysis import executed_outcome, judged_outcome, simulation_warnings
from needlesteer.json_values import finite_or_none, rounded
from needlesteer.output import atomic_write, open_atomic, write_json_atomic
from needlesteer.scenario import Scenario, scenario_digest
from needlesteer.simulate import TissueRun

__all__ = [
    "SIMULATION_FORMAT_VERSION",
    "WorldKind",
    "simulation_to_dict",
    "write_markers_csv",
    "write_simulation",
    "write_vtu",
]

SIMULATION_FORMAT_VERSION = 1

WorldKind = Literal["planned", "another scenario", "file", "perturbed"]
"""simulation.json's ``world.kind``: the world a plan was executed in, when not the
scenario's own model: the one it was planned in (``--plan``), another scenario, a
``--world`` overlay file or a ``--perturb`` draw."""


def write_markers_csv(path: Path, run: TissueRun) -> None:
    """One row per sample and marker (the tip included, as ``tip``)."""
    with open_atomic(path, newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t_s", "marker", "x_mm", "y_mm", "z_mm"])
        for i, t in enumerate(run.t_s):
            w.writerow([f"{t:.6f}", "tip", *(f"{v:.6f}" for v in run.tip_mm[i])])
            for k, name in enumerate(run.marker_names):
                w.writerow([f"{t:.6f}", name, *(f"{v:.6f}" for v in run.markers_mm[i, k])])


def simulation_to_dict(
    scenario: Scenario,
    run: TissueRun,
    rotations_deg: list[float],
    n_dofs: int,
    world: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The content of simulation.json; ``world`` says how the world differs from a plan's."""
    disp = run.markers_mm[:, :, :2] - run.markers_mm[:1, :, :2]
    markers = {}
    for k, name in enumerate(run.marker_names):
        d = disp[:, k]
        markers[name] = {
            "initial_mm": rounded(run.markers_mm[0, k]),
            "final_mm": rounded(run.markers_mm[-1, k]),
            "max_displacement_mm": {
                "x": finite_or_none(np.abs(d[:, 0]).max()),
                "y": finite_or_none(np.abs(d[:, 1]).max()),
                "resultant": finite_or_none(np.linalg.norm(d, axis=1).max()),
            },
        }
    ip = scenario.interaction
    warnings = simulation_warnings(scenario, run)
    return {
        "format_version": SIMULATION_FORMAT_VERSION,
        "needlesteer_version": __version__,
        "scenario": scenario.name,
        "scenario_sha256": scenario_digest(scenario),
        "note": "executed in the needlesteer tissue model (2D, XOY plane); markers keep their z",
        "rotations_deg": [finite_or_none(v) for v in rotations_deg],
        "base_travel_mm": finite_or_none(run.base_mm.max()),
        "segment_base_travel_mm": rounded(
            np.diff(np.unique(np.concatenate([[0.0], run.base_mm[np.flatnonzero(~run.moving)]])))
        ),
        "tip_arc_mm": finite_or_none(run.tip_arc_mm[-1]),
        "segment_arc_lengths_mm": rounded(run.arc_lengths_mm),
        "tip_final_mm": rounded(run.tip_mm[-1]),
        "duration_s": finite_or_none(run.t_s[-1]),
        "samples": len(run.t_s),
        "markers": markers,
        "executed": judged_outcome(executed_outcome(run, scenario.anatomy), scenario),
        "world": world or {"kind": "the scenario's own model"},
        "warnings": warnings,
        "parameters": {
            "youngs_modulus_kpa": scenario.tissue.youngs_modulus_kpa,
            "poisson_ratio": scenario.tissue.poisson_ratio,
            "plane": scenario.tissue.plane,
            "curvature_per_mm": scenario.needle.curvature_per_mm,
            "speed_mm_s": scenario.insertion.speed_mm_s,
            "pause_after_rotation_s": scenario.insertion.pause_after_rotation_s,
            "hold_at_end_s": scenario.insertion.hold_at_end_s,
            "interaction": {k: getattr(ip, k) for k in ip.__dataclass_fields__},
            "mesh": {
                "element_size_mm": scenario.mesh.element_size_mm,
                "corridor_half_width_mm": scenario.mesh.corridor_half_width_mm,
                "corridor_element_size_mm": scenario.mesh.corridor_element_size_mm,
                "order": scenario.mesh.order,
                "fixed_edges": list(scenario.mesh.fixed_edges),
                "file": scenario.mesh.file,
                "dofs": n_dofs,
            },
        },
    }


def write_simulation(path: Path, content: dict[str, Any]) -> None:
    """Write simulation.json; refuses NaN and Infinity."""
    write_json_atomic(path, content)


def write_vtu(
    path: Path, points_xy: np.ndarray, triangles: np.ndarray, displacement_xy: np.ndarray
) -> None:
    """The mesh (vertices (V, d), triangles (E, 3) in 2D or tetrahedra (E, 4) in 3D) with
    the displacement (V, d) at its vertices, for ParaView (z = 0 in 2D)."""
    import meshio

    def padded(a: np.ndarray) -> np.ndarray:
        return np.column_stack([a, np.zeros((len(a), 3 - a.shape[1]))])

    kind = "triangle" if triangles.shape[1] == 3 else "tetra"
    mesh = meshio.Mesh(
        padded(points_xy),
        [(kind, triangles)],
        point_data={"displacement_mm": padded(displacement_xy)},
    )
    atomic_write(path, lambda tmp: meshio.write(str(tmp), mesh))
