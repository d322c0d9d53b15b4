"""The plan file (``plan.json``): a plan, its scores and its 12 Hz timeline, in file units.

Versioned by ``format_version``. Degrees and mm; no NaN or Infinity anywhere: an infinite
cost is written as ``null`` next to ``cost_status = "collision"``. Numbers are rounded to
1e-6 (mm, deg) so that the same input gives the same file on any machine. The fields are
documented in the README ("The plan file").
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from needlesteer import __version__
from needlesteer.planning.result import PlanResult
from needlesteer.scenario import Scenario
from needlesteer.se3 import FloatArray
from needlesteer.simulate import Timeline

__all__ = [
    "PLAN_FORMAT_VERSION",
    "finite_or_none",
    "plan_to_dict",
    "rounded",
    "write_plan",
]

PLAN_FORMAT_VERSION = 1
_DIGITS = 6


def finite_or_none(x: float) -> float | None:
    """A finite number rounded for the file, or None for inf/NaN."""
    x = float(x)
    return round(x, _DIGITS) if math.isfinite(x) else None


def rounded(a: Any) -> Any:
    """Nested lists of rounded numbers (None for non-finite values)."""
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim == 0:
        return finite_or_none(float(arr))
    return [rounded(v) for v in arr]


def plan_to_dict(
    scenario: Scenario,
    result: PlanResult,
    tl: Timeline,
    base_depths_mm: FloatArray | None = None,
) -> dict[str, Any]:
    """The plan file's content for a planner result and its timeline.

    ``base_depths_mm`` (n,): the cumulative base travel that puts the tip at the plan's
    depths in the tissue model (puncture and axial loss); a dynamic plan's
    ``insertion_depths_mm``, with the tip's arc lengths as ``tip_arc_depths_mm``. Without
    it (a static plan, no tissue) the two are the same.
    """
    names = [o.name for o in scenario.obstacles]
    cost_finite = math.isfinite(result.cost)
    eps = np.asarray(tl.epsilon)
    return {
        "format_version": PLAN_FORMAT_VERSION,
        "needlesteer_version": __version__,
        "scenario": scenario.name,
        "planner": result.planner,
        "status": result.status,
        "reason": result.reason,
        "note": (
            "static plan: target and obstacles held at their pre-operative positions; "
            "numbers are the plan's own, not a measurement"
            if result.planner == "static"
            else "dynamic plan: target and obstacles where the tissue model moves them; "
            "numbers are the model's own (executed in its own model a plan only shows "
            "consistency), not a measurement"
        ),
        "n_segments": result.n_segments,
        "segment_counts_tried": list(result.segment_counts_tried),
        "rotations_deg": rounded(np.degrees(result.rotations_rad)),
        "bevel_deg": rounded(np.degrees(result.bevel_rad)),
        "segment_lengths_mm": rounded(result.lengths_mm),
        "insertion_depths_mm": rounded(
            result.insertion_depths_mm if base_depths_mm is None else base_depths_mm
        ),
        "tip_arc_depths_mm": rounded(result.insertion_depths_mm),
        "start_pose": rounded(scenario.entry.pose()),
        "tip_final_mm": rounded(result.tip_final_mm),
        "target_final_mm": rounded(result.target_final_mm),
        "target_error_mm": finite_or_none(result.target_error_mm),
        "clearance_mm": {k: finite_or_none(v) for k, v in result.clearance_mm.items()},
        "min_clearance_mm": finite_or_none(result.min_clearance_mm),
        "cost": finite_or_none(result.cost),
        "cost_status": "ok" if cost_finite else "collision",
        "timeline": {
            "t_s": rounded(tl.t_s),
            "depth_mm": rounded(tl.depth_mm),
            "moving": [bool(m) for m in tl.moving],
            "tip_mm": rounded(tl.tip_mm),
            "target_mm": rounded(tl.target_mm),
            "obstacles_mm": {n: rounded(tl.obstacles_mm[:, i]) for i, n in enumerate(names)},
            "epsilon": rounded(eps),
            "epsilon_status": ["ok" if math.isfinite(e) else "collision" for e in eps],
        },
        "parameters": {
            "kappa_g": scenario.cost.kappa_g,
            "kappa_o": scenario.cost.kappa_o,
            "d0_mm": scenario.cost.d0_mm,
            "sample_spacing_mm": scenario.cost.sample_spacing_mm,
            "candidates": len(result.fan) if result.fan else scenario.planner.candidates,
            "max_segments": scenario.planner.max_segments,
            "curvature_per_mm": scenario.needle.curvature_per_mm,
            "tolerance_mm": scenario.tolerance_mm,
            "speed_mm_s": scenario.insertion.speed_mm_s,
            "pause_after_rotation_s": scenario.insertion.pause_after_rotation_s,
            "camera_rate_hz": scenario.insertion.camera_rate_hz,
        },
    }


def write_plan(path: Path, content: dict[str, Any]) -> None:
    """Write the plan file; refuses NaN and Infinity (``allow_nan=False``)."""
    path.write_text(json.dumps(content, indent=1, allow_nan=False) + "\n", encoding="utf-8")
