"""``needlesteer reach`` and ``needlesteer evaluate``: the geometry of a target, and the
score of a given plan, with the tissue held still.

``reach``: :func:`needlesteer.reachability.reachability` of the target (or ``--point``)
from the scenario's entry and :func:`needlesteer.entry_scan.scan_entry_face` over its
entry face (eq. 14). ``evaluate``: :func:`needlesteer.planning.evaluate_plan` and the
clearance lower bound :func:`needlesteer.planning.plan_clearance` of turns and lengths.
Cost: inverse-kinematics searches (one a scanned entry point); one plan evaluation.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from needlesteer.cli.common import EXIT_OK, EXIT_RESULT, InputError, load
from needlesteer.cli.report import print_evaluation, print_json, print_reach
from needlesteer.entry_scan import dead_zone_or_none, scan_entry_face
from needlesteer.kinematics import wrap_angle
from needlesteer.planning import PlanningProblem, StaticPredictor, evaluate_plan
from needlesteer.planning.objective import plan_clearance
from needlesteer.reachability import reachability
from needlesteer.scenario import MAX_SEGMENTS

__all__ = ["cmd_evaluate", "cmd_reach"]


def _evaluated_plan(args: argparse.Namespace, needle_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """The turns (rad) and lengths (mm) of --rotations-deg or --bevel-deg and --lengths-mm,
    checked."""
    lengths = np.asarray(args.lengths_mm, dtype=np.float64)
    if args.rotations_deg is not None:
        rotations = np.radians(args.rotations_deg)
        given = "--rotations-deg"
    else:
        bevel = np.radians(args.bevel_deg)
        rotations = np.diff(bevel, prepend=0.0)
        given = "--bevel-deg"
    if len(rotations) != len(lengths):
        raise InputError(
            f"{given} has {len(rotations)} values but --lengths-mm has "
            f"{len(lengths)}: give one angle per segment"
        )
    if np.any(lengths <= 0):
        raise InputError(
            f"--lengths-mm {args.lengths_mm} is not allowed: every length must be > 0 mm"
        )
    if len(lengths) > MAX_SEGMENTS:
        raise InputError(
            f"--lengths-mm has {len(lengths)} segments: at most {MAX_SEGMENTS} are allowed"
        )
    if lengths.sum() > needle_mm:
        raise InputError(
            f"--lengths-mm adds up to {lengths.sum():g} mm, more than the needle's {needle_mm:g} mm"
        )
    return rotations, lengths


def cmd_evaluate(args: argparse.Namespace) -> int:
    """Run ``needlesteer evaluate``; the exit code."""
    scenario = load(args.scenario)
    rotations, lengths = _evaluated_plan(args, scenario.needle.length_mm)
    problem = PlanningProblem.from_scenario(scenario)
    predictor = StaticPredictor(problem.target_mm, scenario.obstacle_positions_mm)
    ev = evaluate_plan(problem, predictor, rotations, lengths)
    clearance, method = plan_clearance(problem, predictor, rotations, lengths)  # a lower bound
    out = {
        "scenario": scenario.name,
        "rotations_deg": [round(float(v), 6) for v in np.degrees(rotations)],
        "bevel_deg": [round(float(v), 6) for v in np.degrees(wrap_angle(np.cumsum(rotations)))],
        "segment_lengths_mm": [round(float(v), 6) for v in lengths],
        "tip_final_mm": [round(float(v), 6) for v in ev.tip_mm],
        "target_error_mm": round(ev.residual_mm, 6),
        "clearance_mm": {
            n: round(float(c), 6) for n, c in zip(problem.obstacle_names, clearance, strict=True)
        },
        "clearance_method": method,
        "cost": round(ev.cost, 6) if math.isfinite(ev.cost) else None,
        "cost_status": "ok" if math.isfinite(ev.cost) else "collision",
    }
    if args.format == "json":
        print_json(out)
    else:
        print_evaluation(ev.tip_mm, ev.residual_mm, out)
    reached = ev.residual_mm <= scenario.tolerance_mm and math.isfinite(ev.cost)
    return EXIT_OK if reached else EXIT_RESULT


def cmd_reach(args: argparse.Namespace) -> int:
    """Run ``needlesteer reach``; the exit code."""
    scenario = load(args.scenario)
    if args.point is not None and len(args.point) != 3:
        raise InputError(f"--point {args.point} is not allowed: give x,y,z in mm")
    if not (math.isfinite(args.spacing_mm) and 0.01 <= args.spacing_mm <= 10.0):
        raise InputError(f"--spacing-mm {args.spacing_mm} is not allowed: must be 0.01..10 mm")
    point = np.asarray(args.point if args.point is not None else scenario.target.position_mm)
    if not scenario.tissue.contains(point):
        raise InputError(
            f"--point {point.tolist()} is outside the tissue "
            f"(0..{list(scenario.tissue.size_mm)} mm)"
        )
    kappa = scenario.needle.curvature_per_mm
    lengths = scenario.insertion.segment_lengths_mm
    r = reachability(
        scenario.entry.pose(),
        point,
        kappa,
        lengths,
        scenario.needle.length_mm,
        scenario.tolerance_mm,
    )
    scan = scan_entry_face(scenario, point, args.spacing_mm)
    dead_zone = dead_zone_or_none(kappa, lengths, r.axial_mm)
    out = {
        "scenario": scenario.name,
        "point_mm": [round(float(v), 6) for v in point],
        "reachable": r.reachable,
        "residual_mm": round(r.residual_mm, 6),
        "reason": r.reason,
        "axial_mm": round(r.axial_mm, 6),
        "radial_mm": round(r.radial_mm, 6),
        "dead_zone_offset_mm": None if dead_zone is None else round(dead_zone, 6),
        "entry_axis": "xyz"[scan.axis],
        "reachable_entry_intervals_mm": [[round(a, 6), round(b, 6)] for a, b in scan.intervals_mm],
    }
    if args.format == "json":
        print_json(out)
    else:
        print_reach(point, r, out, scan.intervals_mm, args.spacing_mm)
    return EXIT_OK if r.reachable else EXIT_RESULT
