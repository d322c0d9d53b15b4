"""The plan file (``plan.json``): a plan, its scores and its 12 Hz timeline, in file units.

Versioned by ``format_version``. Degrees and mm; no NaN or Infinity anywhere: an infinite
cost is written as ``null`` next to ``cost_status = "collision"``. Numbers are rounded to
1e-6 (mm, deg) so that the same input gives the same file on any machine. The fields are
documented in the docs (`docs/reference/plan-file.md`).

A plan carries its world: ``scenario_content`` is the whole scenario it was planned in (the
parsed table, as :func:`needlesteer.scenario.scenario_to_dict` writes it) and
``scenario_sha256`` its digest (:func:`needlesteer.scenario.scenario_digest`, the mesh
file's bytes included). :func:`read_plan` reads a plan file as a contract: the format
version, the embedded scenario and its digest, and the agreement of the plan's redundant
numbers (bevel angles and turns, depths and segment lengths) are all checked, and every
problem is named with its field.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, get_args

import numpy as np

from needlesteer import __version__
from needlesteer.duty_cycle import robot_schedule, spin_error_mm
from needlesteer.errors import NeedlesteerInputError
from needlesteer.json_values import finite_or_none, rounded
from needlesteer.kinematics import wrap_angle
from needlesteer.output import write_json_atomic
from needlesteer.planning.entry_search import EntrySearch
from needlesteer.planning.result import PlanResult, Status
from needlesteer.planning.target_search import TargetSearch
from needlesteer.scenario import (
    Scenario,
    ScenarioError,
    scenario_digest,
    scenario_from_dict,
    scenario_to_dict,
)
from needlesteer.se3 import FloatArray
from needlesteer.simulate import Timeline

__all__ = [
    "PLAN_FORMAT_VERSION",
    "PlanFile",
    "PlanFileError",
    "plan_to_dict",
    "read_plan",
    "write_plan",
]

# 2: the plan carries its scenario (scenario_content, scenario_sha256)
PLAN_FORMAT_VERSION = 2
# what each clearance method means, written next to the clearances
CLEARANCE_NOTES = {
    "interval-bound": "a lower bound of the minimum over the insertion, in time and along the "
    "needle: exact between the model's states (the obstacles moving linearly from one to "
    "the next), less the arcs' departure from their chords",
    "interval-linear-assumed": "the minimum over the insertion with the obstacles taken as "
    "moving linearly between the depth samples: a lower bound only if they do",
    "samples": "the minimum at the depth samples: the obstacles may come closer between them",
}
# how far the plan's redundant numbers may disagree (each is rounded to 1e-6 in the file)
_AGREE_DEG = 1e-4
_AGREE_MM = 1e-4


def entry_search_table(search: EntrySearch) -> dict[str, Any]:
    """The plan file's ``entry_search``: every grid point of the entry region with what
    the search found there, and the chosen one (:mod:`needlesteer.planning.entry_search`)."""
    return {
        "chosen_start_mm": rounded(np.asarray(search.chosen_start_mm)),
        "candidates": [
            {
                "start_mm": rounded(np.asarray(c.start_mm)),
                "status": c.status,
                "reason": c.reason,
                "cost": finite_or_none(c.cost),
                "target_error_mm": finite_or_none(c.target_error_mm),
                "min_clearance_mm": finite_or_none(c.min_clearance_mm),
            }
            for c in search.candidates
        ],
    }


def target_search_table(search: TargetSearch) -> dict[str, Any]:
    """The plan file's ``target_search``: every point of the target region tried, its
    tolerance and static plan, and the chosen one (:mod:`needlesteer.planning.target_search`)."""
    return {
        "chosen_position_mm": rounded(np.asarray(search.candidates[search.chosen].position_mm)),
        "candidates": [
            {
                "position_mm": rounded(np.asarray(c.position_mm)),
                "tolerance_mm": finite_or_none(c.tolerance_mm),
                "status": c.status,
                "cost": finite_or_none(c.cost),
                "target_error_mm": finite_or_none(c.target_error_mm),
                "min_clearance_mm": finite_or_none(c.min_clearance_mm),
            }
            for c in search.candidates
        ],
    }


def _structures(scenario: Scenario, result: PlanResult) -> dict[str, Any]:
    """What each structure of real shape is and how exact its clearance is."""
    out = {}
    for spec, built, margin in zip(
        scenario.structures, scenario.anatomy, scenario.structure_margins_mm, strict=True
    ):
        out[spec.name] = {
            "kind": spec.kind,
            "source": spec.file or "scenario",
            **({"label": spec.label} if spec.kind == "label" else {}),
            "margin_mm": float(margin),
            "clearance": (
                "from the needle's axis to the structure's surface"
                + (
                    ", the structure held still"
                    if result.tissue == "still"
                    else ", the structure where the tissue model moves it"
                )
            ),
            "bound_mm": finite_or_none(round(built.bound_mm, 6)),
        }
    return out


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
        "scenario_sha256": scenario_digest(scenario),
        "scenario_content": scenario_to_dict(scenario),
        "planner": result.planner,
        "status": result.status,
        "reason": result.reason,
        "note": (
            f"{result.planner} plan: target and obstacles held at their pre-operative "
            "positions; numbers are the plan's own, not a measurement"
            if result.tissue == "still"
            else f"{result.planner} plan: target and obstacles where the tissue model moves "
            "them; numbers are the model's own (executed in its own model a plan only shows "
            "consistency), not a measurement"
        ),
        "n_segments": result.n_segments,
        "segment_counts_tried": list(result.segment_counts_tried),
        "rotations_deg": rounded(np.degrees(result.rotations_rad)),
        "bevel_deg": rounded(np.degrees(result.bevel_rad)),
        "segment_lengths_mm": rounded(result.lengths_mm),
        **(_spin(scenario, result) if result.duty_cycle is not None else {}),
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
        "clearance_method": result.clearance_method,
        "clearance_note": CLEARANCE_NOTES[result.clearance_method],
        **({"structures": _structures(scenario, result)} if scenario.structures else {}),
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
    write_json_atomic(path, content)


class PlanFileError(NeedlesteerInputError):
    """A plan file that cannot be executed; ``problems`` holds one line per problem."""

    def __init__(self, problems: list[str]):
        self.problems = list(problems)
        super().__init__("\n".join(self.problems))


def _spin(scenario: Scenario, result: PlanResult) -> dict[str, Any]:
    """A duty-cycled plan's spinning share per segment and the robot's commands for it."""
    v, kappa = scenario.insertion.speed_mm_s, scenario.needle.curvature_per_mm
    pairs = [
        (float(a), float(b)) for a, b in zip(result.lengths_mm, result.duty_cycles, strict=True)
    ]
    rows = [robot_schedule(length, duty, v) for length, duty in pairs]
    errors = [
        spin_error_mm(length, kappa, duty, r.cycle_mm)
        for (length, duty), r in zip(pairs, rows, strict=True)
    ]
    return {
        "duty_cycle": rounded(result.duty_cycles),
        "spin": {
            "note": "each segment is inserted in cycles of cycle_mm, at its "
            "insertion_speed_mm_s throughout: a full turn forward while inserting spin_mm, "
            "still_mm with the bevel at the segment's angle, a full turn back while inserting "
            "spin_mm, turning at spin_rate_deg_s (at most 1800 deg/s: a small share takes "
            "longer cycles, and a segment shorter than one such cycle is inserted more slowly; "
            "the timeline and the tissue model insert every segment at the scenario's speed); "
            "its curvature is the needle's times 1 - duty_cycle (needlesteer.duty_cycle)",
            "insertion_speed_mm_s": rounded(np.array([r.speed_mm_s for r in rows])),
            "cycles": [r.cycles for r in rows],
            "cycle_mm": rounded(np.array([r.cycle_mm for r in rows])),
            "spin_mm": rounded(np.array([r.spin_mm for r in rows])),
            "still_mm": rounded(np.array([r.still_mm for r in rows])),
            "spin_rate_deg_s": rounded(np.degrees([r.spin_rate_rad_s for r in rows])),
            "arc_error_mm": rounded(np.array(errors)),
            "arc_error_note": "how far each segment inserted with these turns ends from the "
            "arc the plan assumes (the turns multiplied out, needlesteer.duty_cycle)",
        },
    }


@dataclass(frozen=True)
class PlanFile:
    """A plan read from ``plan.json``: what executing it needs, checked.

    ``rotations_deg`` (n,) relative base turns; ``base_lengths_mm`` (n,) base travel of each
    segment; ``duty_cycle`` (n,) each segment's spinning share, or None (no spinning);
    ``scenario`` the scenario it was planned in, rebuilt from the file.
    """

    scenario: Scenario
    scenario_sha256: str
    planner: str
    status: str
    reason: str
    rotations_deg: tuple[float, ...]
    base_lengths_mm: tuple[float, ...]
    duty_cycle: tuple[float, ...] | None = None


def _numbers(data: dict[str, Any], key: str, where: str, problems: list[str]) -> list[float]:
    value = data.get(key)
    ok = isinstance(value, list) and all(
        isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in value
    )
    if value is None:
        problems.append(f"{where}: {key} is missing")
    elif not ok or not value:
        problems.append(f"{where}: {key} = {value!r} is not a list of finite numbers")
    return [float(v) for v in value] if ok and value else []


def _plan_json(path: Path) -> dict[str, Any]:
    """The plan file's JSON object, of the format version this needlesteer reads."""
    where = str(path)
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise PlanFileError([f"{where}: cannot read the file ({exc})"]) from None
    except json.JSONDecodeError as exc:
        raise PlanFileError([f"{where} is not JSON: {exc}"]) from None
    if not isinstance(data, dict):
        raise PlanFileError([f"{where} is not a plan file (a JSON object)"])
    version = data.get("format_version")
    if version != PLAN_FORMAT_VERSION:
        said = "is missing" if version is None else f"= {version!r} is not known"
        raise PlanFileError(
            [
                f"{where}: format_version {said}: this needlesteer reads plan files of "
                f"format_version {PLAN_FORMAT_VERSION} (plan again with 'needlesteer plan')"
            ]
        )
    return data


def _embedded_scenario(data: dict[str, Any], where: str, problems: list[str]) -> Scenario | None:
    """The scenario the plan carries, rebuilt and checked against its digest."""
    content = data.get("scenario_content")
    scenario = None
    if content is None:
        problems.append(f"{where}: scenario_content is missing: the plan does not say its world")
    elif not isinstance(content, dict):
        problems.append(f"{where}: scenario_content is not a table (a JSON object)")
    elif not isinstance(data.get("scenario_sha256"), str):
        problems.append(f"{where}: scenario_sha256 is missing: the plan's world cannot be checked")
    else:
        try:
            scenario = scenario_from_dict(content, f"{where}: scenario_content")
            digest = scenario_digest(scenario)
        except ScenarioError as exc:
            problems += exc.problems
            scenario = None
        else:
            if data.get("scenario_sha256") != digest:
                problems.append(
                    f"{where}: scenario_sha256 = {data.get('scenario_sha256')!r} does not match "
                    f"scenario_content (sha256 {digest[:12]}...): the plan's world was edited"
                    + (" or its mesh file changed" if scenario.mesh.file else "")
                )
    return scenario


def _check_agreement(lists: dict[str, list[float]], where: str, problems: list[str]) -> None:
    """The plan's redundant numbers must agree: the bevel angles are the running sum of
    the turns, the tip's arc depths that of the segment lengths, and the base depths
    increase and are no shorter than the tip's arc."""
    rot, bevel, seg = lists["rotations_deg"], lists["bevel_deg"], lists["segment_lengths_mm"]
    base, arc = lists["insertion_depths_mm"], lists["tip_arc_depths_mm"]
    if all(lists.values()) and len({len(v) for v in lists.values()}) > 1:
        counts = ", ".join(f"{k} {len(v)}" for k, v in lists.items())
        problems.append(f"{where}: the plan's lists differ in length ({counts})")
    elif all(lists.values()):
        running = np.degrees(wrap_angle(np.cumsum(np.radians(rot))))
        off = np.abs(np.degrees(wrap_angle(np.radians(np.asarray(bevel) - running))))
        if off.max() > _AGREE_DEG:
            i = int(np.argmax(off))
            problems.append(
                f"{where}: bevel_deg[{i}] = {bevel[i]:g} is not the running sum of "
                f"rotations_deg ({running[i]:.6f}): the plan was edited"
            )
        sums = np.cumsum(seg)
        if np.abs(sums - arc).max() > _AGREE_MM:
            i = int(np.argmax(np.abs(sums - arc)))
            problems.append(
                f"{where}: tip_arc_depths_mm[{i}] = {arc[i]:g} is not the running sum of "
                f"segment_lengths_mm ({sums[i]:.6f}): the plan was edited"
            )
        steps = np.diff(base, prepend=0.0)
        if np.any(steps <= 0):
            i = int(np.flatnonzero(steps <= 0)[0])
            problems.append(
                f"{where}: insertion_depths_mm[{i}] = {base[i]:g} does not increase: every "
                "segment must advance"
            )
        elif np.any(np.asarray(base) < np.asarray(arc) - _AGREE_MM):
            i = int(np.flatnonzero(np.asarray(base) < np.asarray(arc) - _AGREE_MM)[0])
            problems.append(
                f"{where}: insertion_depths_mm[{i}] = {base[i]:g} is less than the tip's arc "
                f"tip_arc_depths_mm[{i}] = {arc[i]:g}: the base cannot travel less than the "
                "tip"
            )


def read_plan(path: Path) -> PlanFile:
    """Read and check a plan file written by :func:`write_plan`.

    Raises
    ------
    PlanFileError
        One line per problem, each naming the field: unreadable or not JSON, a missing or
        unknown ``format_version``, a missing or edited scenario (its digest differs), or
        numbers that no longer agree (``bevel_deg`` is not the running sum of
        ``rotations_deg``; ``tip_arc_depths_mm`` is not the running sum of
        ``segment_lengths_mm``; ``insertion_depths_mm`` does not increase or is shorter
        than the tip's arc).
    """
    where = str(path)
    data = _plan_json(path)
    problems: list[str] = []
    scenario = _embedded_scenario(data, where, problems)
    rot = _numbers(data, "rotations_deg", where, problems)
    bevel = _numbers(data, "bevel_deg", where, problems)
    seg = _numbers(data, "segment_lengths_mm", where, problems)
    base = _numbers(data, "insertion_depths_mm", where, problems)
    arc = _numbers(data, "tip_arc_depths_mm", where, problems)
    lists = {"rotations_deg": rot, "bevel_deg": bevel, "segment_lengths_mm": seg}
    lists |= {"insertion_depths_mm": base, "tip_arc_depths_mm": arc}
    _check_agreement(lists, where, problems)
    duty = None
    if "duty_cycle" in data:
        duty = _numbers(data, "duty_cycle", where, problems)
        if duty and (len(duty) != len(rot) or not all(0.0 <= d <= 1.0 for d in duty)):
            problems.append(
                f"{where}: duty_cycle = {duty!r} is not one share within 0..1 per segment "
                f"({len(rot)} segments)"
            )
    status = data.get("status")
    if status not in get_args(Status):
        problems.append(
            f"{where}: status = {status!r} is not a plan status ({', '.join(get_args(Status))})"
        )
    if problems:
        raise PlanFileError(problems)
    assert scenario is not None
    return PlanFile(
        scenario=scenario,
        scenario_sha256=str(data["scenario_sha256"]),
        planner=str(data.get("planner", "")),
        status=str(status),
        reason=str(data.get("reason") or ""),
        rotations_deg=tuple(rot),
        base_lengths_mm=tuple(np.diff(np.asarray(base), prepend=0.0).tolist()),
        duty_cycle=None if duty is None else tuple(duty),
    )
