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
from typing import Any

import numpy as np

from needlesteer import __version__
from needlesteer.output import atomic_write, open_atomic, write_json_atomic
from needlesteer.plan_file import finite_or_none, rounded
from needlesteer.scenario import Scenario, scenario_digest
from needlesteer.simulate import TissueRun

__all__ = [
    "SIMULATION_FORMAT_VERSION",
    "executed_outcome",
    "simulation_to_dict",
    "simulation_warnings",
    "write_markers_csv",
    "write_simulation",
    "write_vtu",
]

SIMULATION_FORMAT_VERSION = 1


def write_markers_csv(path: Path, run: TissueRun) -> None:
    """One row per sample and marker (the tip included, as ``tip``)."""
    with open_atomic(path, newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t_s", "marker", "x_mm", "y_mm", "z_mm"])
        for i, t in enumerate(run.t_s):
            w.writerow([f"{t:.6f}", "tip", *(f"{v:.6f}" for v in run.tip_mm[i])])
            for k, name in enumerate(run.marker_names):
                w.writerow([f"{t:.6f}", name, *(f"{v:.6f}" for v in run.markers_mm[i, k])])


def executed_outcome(run: TissueRun) -> dict[str, Any]:
    """Target error when the tip stops, and the clearance to every obstacle over the insertion.

    The clearance is the distance from each obstacle's centre, where the tissue moves it, to
    the needle axis inserted so far (the tip's track: the needle follows its tip), minimised
    over the insertion up to the stop: exactly between the samples too, the tip and the
    markers moving linearly from one sample to the next
    (:func:`needlesteer.cost.interval_clearance`).
    """
    from needlesteer.cost import interval_clearance

    stop = int(np.argmax(run.base_mm >= run.base_mm.max() - 1e-9))
    tip, target = run.tip_mm[stop], run.markers_mm[stop, 0]
    d_on = interval_clearance(run.tip_mm[: stop + 1], run.markers_mm[: stop + 1, 1:])[None, :]
    return {
        "t_stop_s": finite_or_none(run.t_s[stop]),
        "tip_at_stop_mm": rounded(tip),
        "target_at_stop_mm": rounded(target),
        "target_error_mm": finite_or_none(float(np.linalg.norm(tip - target))),
        "clearance_mm": {
            name: finite_or_none(d_on[:, k].min()) for k, name in enumerate(run.marker_names[1:])
        },
    }


def _judged(outcome: dict[str, Any], scenario: Scenario) -> dict[str, Any]:
    """The outcome with ``reached``: the tip stopped within the target's tolerance and the
    needle touched no obstacle (clearance above needle radius + obstacle radius)."""
    error = outcome["target_error_mm"]
    touched = [
        o.name
        for o in scenario.obstacles
        if (c := outcome["clearance_mm"].get(o.name)) is not None
        and c <= o.radius_mm + scenario.needle.radius_mm
    ]
    reached = error is not None and error <= scenario.tolerance_mm and not touched
    return {**outcome, "reached": reached, "touched": touched}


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
        "executed": _judged(executed_outcome(run), scenario),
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


def simulation_warnings(scenario: Scenario, run: TissueRun) -> list[str]:
    """What in a run lies outside the small strains the linear model stands for."""
    out = []
    disp = np.linalg.norm(run.markers_mm[:, :, :2] - run.markers_mm[:1, :, :2], axis=2)
    size = np.asarray(scenario.tissue.size_mm[:2])
    for k, name in enumerate(run.marker_names):
        final = run.markers_mm[-1, k, :2]
        if disp[:, k].max() > 10.0 or np.any(final < 0) or np.any(final > size):
            out.append(
                f"marker {name} moved {disp[:, k].max():.3g} mm: far beyond the small "
                "strains of this linear model; check the interaction forces"
            )
    base = float(run.base_mm.max())
    deepest = float(run.tip_arc_mm.max())  # a retracted needle ends at arc 0
    lost = base - deepest
    if base > 0 and lost > 0.2 * base:
        out.append(
            f"the tip advanced {deepest:.3g} mm for {base:.3g} mm of base "
            f"travel: {lost:.3g} mm lost to the puncture and the axial loss; check "
            "puncture_force_n and axial_loss"
        )
    return out


def write_simulation(path: Path, content: dict[str, Any]) -> None:
    """Write simulation.json; refuses NaN and Infinity."""
    write_json_atomic(path, content)


def write_vtu(
    path: Path, points_xy: np.ndarray, triangles: np.ndarray, displacement_xy: np.ndarray
) -> None:
    """The mesh (vertices (V, 2), triangles (E, 3)) with the displacement at its vertices."""
    import meshio

    pts = np.column_stack([points_xy, np.zeros(len(points_xy))])
    disp = np.column_stack([displacement_xy, np.zeros(len(displacement_xy))])
    mesh = meshio.Mesh(pts, [("triangle", triangles)], point_data={"displacement_mm": disp})
    atomic_write(path, lambda tmp: meshio.write(str(tmp), mesh))
