"""The tables the commands print: one function a table, the files' own numbers shown.

Each function prints what one command reports in ``--format table`` (the default), from the
content it wrote to its files or the library's result; :func:`print_json` is the
``--format json`` output. Cost: a few lines of formatting.
"""

from __future__ import annotations

import json
import math
from typing import TYPE_CHECKING, Any

import numpy as np

from needlesteer.io.simulation_file import WorldKind

if TYPE_CHECKING:
    from needlesteer.calibration import Calibration
    from needlesteer.closed_loop import ClosedLoopRun, Command
    from needlesteer.observations import Observations
    from needlesteer.planning import PlanResult
    from needlesteer.planning.entry_search import EntrySearch
    from needlesteer.reachability import Reachability
    from needlesteer.scenario import Scenario
    from needlesteer.se3 import FloatArray
    from needlesteer.simulate import TissueRun

__all__ = [
    "fmt",
    "print_calibration",
    "print_closed_loop",
    "print_command",
    "print_evaluation",
    "print_json",
    "print_plan",
    "print_reach",
    "print_simulation",
]

WHERE_EXECUTED: dict[WorldKind | None, str] = {
    None: "its own model",
    "planned": "the world the plan was planned in",
    "another scenario": "ANOTHER world than the plan was planned in",
    "file": "a --world overlay",
    "perturbed": "a perturbed world",
}
"""How the simulate table names the world (simulation.json's ``world.kind``)."""


def fmt(values: Any, digits: int = 2) -> str:
    """Numbers joined by commas with ``digits`` decimals.

    >>> fmt([1, 2.345], 1)
    '1.0, 2.3'
    """
    return ", ".join(f"{v:.{digits}f}" for v in np.asarray(values, dtype=float))


def print_json(content: dict[str, Any]) -> None:
    """``--format json``: the content, indented, never NaN."""
    print(json.dumps(content, indent=1, allow_nan=False))


def print_plan(
    scenario: Scenario,
    result: PlanResult,
    base_depths: FloatArray | None,
    written: list[str],
    search: EntrySearch | None = None,
) -> None:
    """The plan command's table (``search``: the entry region's, when it had one)."""
    print(f"scenario      {scenario.name}")
    print(f"planner       {result.planner}")
    if search is not None:
        statuses = [c.status for c in search.candidates]
        print(
            f"entry         [{fmt(np.asarray(search.chosen_start_mm))}] mm, chosen of "
            f"{len(statuses)} points of the region ({statuses.count('reached')} reached, "
            f"{statuses.count('unreachable')} unreachable, {statuses.count('blocked')} blocked)"
        )
    print(f"status        {result.status}" + (f": {result.reason}" if result.reason else ""))
    print(
        f"segments      {result.n_segments} (tried "
        f"{', '.join(map(str, result.segment_counts_tried))})"
    )
    print(f"rotations     [{fmt(np.degrees(result.rotations_rad))}] deg (relative turns)")
    print(f"bevel         [{fmt(np.degrees(result.bevel_rad))}] deg (absolute)")
    if result.duty_cycle is not None:
        print(f"duty cycle    [{fmt(result.duty_cycles)}] (spinning share of each segment)")
    if base_depths is None:
        print(f"depths        [{fmt(result.insertion_depths_mm)}] mm (cumulative)")
    else:
        print(
            f"depths        [{fmt(base_depths)}] mm of base travel (cumulative; tip arc "
            f"[{fmt(result.insertion_depths_mm)}] mm)"
        )
    print(f"tip           [{fmt(result.tip_final_mm, 3)}] mm")
    print(f"target error  {result.target_error_mm:.3f} mm (tolerance {scenario.tolerance_mm:g} mm)")
    clear = "  ".join(f"{k} {v:.2f}" for k, v in result.clearance_mm.items())
    what = "needle axis to marker centre" if scenario.obstacles else ""
    if scenario.structures:
        what = (what + "; " if what else "") + "to a structure's surface"
    print(f"clearance     {clear} mm ({what or 'no obstacles'})")
    print(f"wrote         {', '.join(written)}")


def print_evaluation(tip_mm: FloatArray, residual_mm: float, out: dict[str, Any]) -> None:
    """The evaluate command's table; ``out`` is its JSON content."""
    print(f"tip           [{fmt(tip_mm, 3)}] mm")
    print(f"target error  {residual_mm:.3f} mm")
    print(
        "clearance     " + "  ".join(f"{k} {v:.2f}" for k, v in out["clearance_mm"].items()) + " mm"
    )
    print(f"cost          {out['cost'] if out['cost'] is not None else 'collision'}")


def print_reach(
    point: FloatArray,
    r: Reachability,
    out: dict[str, Any],
    runs: list[tuple[float, float]],
    spacing_mm: float,
) -> None:
    """The reach command's table; ``out`` is its JSON content, ``runs`` the reachable
    entry intervals."""
    verdict = "reachable" if r.reachable else f"not reachable: {r.reason}"
    print(f"point         [{fmt(point, 2)}] mm, {verdict}")
    print(
        f"from entry    {r.axial_mm:.2f} mm deep, {r.radial_mm:.3f} mm off the axis; "
        + (
            f"dead zone below {out['dead_zone_offset_mm']:.3f} mm"
            if out["dead_zone_offset_mm"] is not None
            else "dead zone not estimated (its first-order estimate needs a path that "
            "turns less than 0.5 rad)"
        )
    )
    spans = ", ".join(f"{a:.2f}..{b:.2f}" for a, b in runs) or "none"
    print(f"entry points  {out['entry_axis']} in {spans} mm (spacing {spacing_mm:g} mm)")


def print_simulation(
    scenario: Scenario,
    run: TissueRun,
    content: dict[str, Any],
    n_dofs: int,
    world_info: dict[str, Any] | None,
    written: list[str],
) -> None:
    """The simulate table (also ``plan --execute``'s); ``content`` is simulation.json's."""
    kind = None if world_info is None else world_info["kind"]
    where = WHERE_EXECUTED[kind]
    print(f"executed in   {scenario.name}, {where} (tissue model, {n_dofs} dofs)")
    if world_info is not None and "factors" in world_info:
        factors = ", ".join(f"{k} x{v:.3f}" for k, v in world_info["factors"].items())
        print(f"world         {factors} (seed {world_info['seed']})")
    print(
        f"base travel   {content['base_travel_mm']:.2f} mm; tip arc {content['tip_arc_mm']:.2f} mm"
    )
    print(f"tip           [{fmt(run.tip_mm[-1], 3)}] mm")
    for name, m in content["markers"].items():
        md = m["max_displacement_mm"]
        print(
            f"{name:13s} final [{fmt(m['final_mm'][:2])}] mm, max |dx| {md['x']:.2f} "
            f"|dy| {md['y']:.2f} mm"
        )
    ex = content["executed"]
    clear = "  ".join(f"{k} {v:.2f}" for k, v in ex["clearance_mm"].items())
    print(f"when the tip stops: target error {ex['target_error_mm']:.3f} mm; clearance {clear} mm")
    print(f"wrote         {', '.join(written)}")


def print_calibration(
    scenario: Scenario,
    recordings: list[Observations],
    cal: Calibration,
    content: dict[str, Any],
    written: list[str],
) -> None:
    """The calibrate command's table; ``content`` is calibration.json's."""
    n_values = sum(obs.n_values for obs in recordings)
    names = " + ".join(o.name for o in recordings)
    print(f"scenario      {scenario.name}; observations {names} ({n_values} values)")
    for name, par in content["parameters"].items():
        err = "undetermined" if par["std_error"] is None else f"+- {par['std_error']:.3g}"
        print(f"{name:13s} {par['start']:.6g} -> {par['value']:.6g} {err} {par['unit']}")
    print(
        f"misfit        chi2 {cal.chi2:.4g} on {cal.dof} degrees of freedom "
        f"({'stated' if cal.sigma_known else 'no stated'} uncertainty); "
        f"{cal.evaluations * len(recordings)} simulations"
    )
    for obs, b, a in zip(recordings, cal.before, cal.after, strict=True):
        before, after = b.rms_by_marker(), a.rms_by_marker()
        for name in before:
            label = f"{obs.name}: {name}" if len(recordings) > 1 else name
            print(f"{label:13s} rms residual {before[name]:.3f} -> {after[name]:.3f} mm")
    print(f"identifiable  {'yes' if cal.identifiable else 'no (see the warnings)'}")
    print(f"wrote         {', '.join(written)}")


def print_command(cmd: Command) -> None:
    """One closed-loop command, as it is decided."""
    if cmd.kind == "stop":
        print(f"t={cmd.t_s:7.2f} s  stop at base travel {cmd.at_base_mm:.2f} mm", flush=True)
    else:
        print(
            f"t={cmd.t_s:7.2f} s  rotate {math.degrees(cmd.rotate_rad):+8.2f} deg, "
            f"insert {cmd.insert_mm:.2f} mm"
            + (f", spinning {cmd.spin:.2f} of it" if cmd.spin else "")
            + (f"  (decided in {1e3 * cmd.replan_s:.0f} ms)" if cmd.replan_s else ""),
            flush=True,
        )


def print_closed_loop(
    run: ClosedLoopRun, open_loop: ClosedLoopRun, content: dict[str, Any], written: list[str]
) -> None:
    """The closed-loop command's last lines; ``content`` is closed_loop.json's."""
    print(
        f"target error  {run.target_error_mm:.3f} mm closed loop, "
        f"{open_loop.target_error_mm:.3f} mm open loop (same world); "
        f"{len(run.replans)} re-plans, worst frame {content['frame_time_ms']['worst']:.1f} ms"
    )
    reason = f": {content['reason']}" if content["reason"] else ""
    print(f"status        {content['status']}{reason}")
    print(f"wrote         {', '.join(written)}")
