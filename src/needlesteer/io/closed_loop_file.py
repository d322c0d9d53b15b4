"""What ``needlesteer closed-loop`` writes: trajectory, estimates, re-plans, summary.

- ``trajectory.csv``: ``t_s, base_mm, marker, x_mm, y_mm, z_mm`` of the true tip and
  markers in every frame (the world's truth, not what the camera saw);
- ``estimates.csv``: per frame the estimated tip and target, the fitted needle parameters,
  the marker scale alpha and the controller's time for the frame;
- ``closed_loop.json`` of a replay (``--observations``): the commands the controller
  would give, the frames it received and its last estimates (:func:`replay_summary`);
- ``closed_loop.json``: the commands, every re-plan, the outcome (target error when the
  tip stops, clearances), the open-loop baseline in the same world, timing.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import numpy as np

from needlesteer import __version__
from needlesteer.analysis import closed_loop_outcome
from needlesteer.closed_loop import ClosedLoop, ClosedLoopRun, NeedleFit
from needlesteer.json_values import finite_or_none, rounded
from needlesteer.output import open_atomic, write_json_atomic
from needlesteer.scenario import Scenario

__all__ = [
    "closed_loop_summary",
    "replay_summary",
    "write_estimates_csv",
    "write_summary",
    "write_trajectory_csv",
]


def write_trajectory_csv(path: Path, run: ClosedLoopRun) -> None:
    """The world's true tip and markers, frame by frame."""
    with open_atomic(path, newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t_s", "base_mm", "marker", "x_mm", "y_mm", "z_mm"])
        for i, t in enumerate(run.t_s):
            head = [f"{t:.6f}", f"{run.base_mm[i]:.6f}"]
            w.writerow([*head, "tip", *(f"{v:.6f}" for v in run.tip_mm[i])])
            for k, name in enumerate(run.marker_names):
                w.writerow([*head, name, *(f"{v:.6f}" for v in run.markers_mm[i, k])])


def write_estimates_csv(path: Path, run: ClosedLoopRun) -> None:
    """The controller's estimates, one row per frame it received."""
    with open_atomic(path, newline="") as fh:
        w = csv.writer(fh)
        w.writerow(
            [
                "t_s",
                "base_mm",
                "tip_x_mm",
                "tip_y_mm",
                "tip_z_mm",
                "target_x_mm",
                "target_y_mm",
                "target_z_mm",
                *NeedleFit.NAMES,
                "alpha",
                "frame_ms",
            ]
        )
        for e in run.estimates:
            target = e.target_mm if e.target_mm is not None else [np.nan] * 3
            values = [*e.tip_mm, *target, *e.needle.to_vector(), e.alpha]
            w.writerow(
                [
                    f"{e.t_s:.6f}",
                    f"{e.base_mm:.6f}",
                    *("" if not np.isfinite(v) else f"{v:.6g}" for v in values),
                    f"{1e3 * e.seconds:.3f}",
                ]
            )


def _commands(run: ClosedLoopRun) -> list[dict[str, Any]]:
    """The commands of closed_loop.json; a duty-cycled run's with each segment's spin."""
    spun = any(c.spin for c in run.commands)
    return [
        {
            "kind": c.kind,
            "t_s": finite_or_none(c.t_s),
            "rotate_deg": finite_or_none(float(np.degrees(c.rotate_rad))),
            "insert_mm": finite_or_none(c.insert_mm),
            "at_base_mm": finite_or_none(c.at_base_mm),
            **({"spin": finite_or_none(c.spin)} if spun else {}),
        }
        for c in run.commands
    ]


def closed_loop_summary(
    run: ClosedLoopRun,
    open_loop: ClosedLoopRun | None,
    settings: dict[str, Any],
    world: dict[str, Any] | None,
    scenario: Scenario | None = None,
) -> dict[str, Any]:
    """The content of closed_loop.json.

    With the ``scenario``, ``status`` says the outcome: ``reached`` (the tip stopped within
    the target's tolerance, no obstacle hit), ``missed``, ``collision`` or ``no frames``
    (the controller never saw the needle), with a ``reason``.
    """
    times = run.frame_seconds
    replan_s = [r.seconds for r in run.replans]
    status, reason = closed_loop_outcome(run, scenario) if scenario is not None else (None, None)
    out: dict[str, Any] = {
        "needlesteer_version": __version__,
        "status": status,
        "reason": reason,
        "note": "simulated: the world is a tissue model with the world's parameters; "
        "errors are measured against its truth when the tip stops",
        "settings": settings,
        "world": world,
        "target_error_mm": finite_or_none(run.target_error_mm),
        "clearance_mm": {k: finite_or_none(v) for k, v in run.clearance_mm.items()},
        "tip_at_stop_mm": rounded(run.tip_mm[-1]),
        "target_at_stop_mm": rounded(run.markers_mm[-1, 0]),
        "commands": _commands(run),
        "replans": [
            {
                "t_s": finite_or_none(r.t_s),
                "base_mm": finite_or_none(r.base_mm),
                "segment": r.segment + 1,
                "tip_estimate_mm": rounded(r.tip_estimate_mm),
                "target_estimate_mm": rounded(r.target_estimate_mm),
                "commanded_turn_deg": finite_or_none(float(np.degrees(r.commanded_turn_rad))),
                "planned_turns_deg": rounded(np.degrees(r.planned_rotations_rad)),
                "planned_arcs_mm": rounded(r.planned_arcs_mm),
                "predicted_error_mm": finite_or_none(r.predicted_error_mm),
                "seconds": finite_or_none(r.seconds),
            }
            for r in run.replans
        ],
        "n_replans": len(run.replans),
        "frames": len(times),
        "frame_time_ms": {
            "median": finite_or_none(1e3 * float(np.median(times))) if len(times) else None,
            "worst": finite_or_none(1e3 * float(times.max())) if len(times) else None,
        },
        "worst_replan_ms": finite_or_none(1e3 * max(replan_s)) if replan_s else None,
        "final_estimates": (
            dict(
                zip(
                    NeedleFit.NAMES,
                    (finite_or_none(float(v)) for v in run.estimates[-1].needle.to_vector()),
                    strict=True,
                )
            )
            | {"marker_scale_alpha": finite_or_none(run.estimates[-1].alpha)}
            if run.estimates
            else None
        ),
    }
    if open_loop is not None:
        out["open_loop"] = {
            "target_error_mm": finite_or_none(open_loop.target_error_mm),
            "clearance_mm": {k: finite_or_none(v) for k, v in open_loop.clearance_mm.items()},
        }
    return out


def replay_summary(loop: ClosedLoop, source: str) -> dict[str, Any]:
    """The content of closed_loop.json for a recording replayed through ``loop``.

    ``source``: the recording's name or path, as the user gave it.
    """
    return {
        "note": f"replay of {source}: the commands the controller would give",
        "commands": [
            {
                "kind": c.kind,
                "t_s": c.t_s,
                "rotate_deg": math.degrees(c.rotate_rad),
                "insert_mm": c.insert_mm,
                "at_base_mm": c.at_base_mm,
            }
            for c in loop.commands
        ],
        "frames": len(loop.estimates),
        "final_estimates": {
            "tip_mm": loop.estimates[-1].tip_mm.round(4).tolist() if loop.estimates else None,
            "params": loop.estimates[-1].needle.to_vector().tolist() if loop.estimates else None,
        },
    }


def write_summary(path: Path, content: dict[str, Any]) -> None:
    """closed_loop.json (no NaN: missing values are null)."""
    write_json_atomic(path, content)
