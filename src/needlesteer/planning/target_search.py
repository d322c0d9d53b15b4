"""The point of a target region the needle reaches most safely.

A scenario whose target is a region with ``choose = "safest"`` carries the points of it to
try, each with the tolerance its depth in the region allows (``target_alternatives``:
:mod:`needlesteer.scenario.target_region`). :func:`search_target` plans each with the static
planner (the fan, the tissue held still) and takes the reached plan of the largest least
clearance (the margin to the nearest obstacle or structure; ties: the lower cost of eq. 17).
When none is reached, the plan that ends nearest its point. The dynamic planner then plans
to it: the scenario is returned with that point as its target and its tolerance.

Cost: one static plan a point (0.3 s on the built-in ``synthetic-liver``), at most 28 points
(the centroid and 27 grid nodes; 27 distinct points on ``synthetic-liver``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from needlesteer.planning.fan import plan_static
from needlesteer.scenario import Scenario

__all__ = ["TargetCandidate", "TargetSearch", "search_target"]


@dataclass(frozen=True)
class TargetCandidate:
    """One point of the region and its static plan's status, cost and least clearance
    (to the surfaces: a sphere's radius taken off)."""

    position_mm: tuple[float, float, float]
    tolerance_mm: float
    status: str
    cost: float
    target_error_mm: float
    min_clearance_mm: float


@dataclass(frozen=True)
class TargetSearch:
    """Every point tried, in order (the centroid first), and the index of the chosen one."""

    candidates: tuple[TargetCandidate, ...]
    chosen: int


def search_target(s: Scenario) -> tuple[Scenario, TargetSearch]:
    """Search the target region's points (see the module): the scenario aiming at the
    chosen one, and the search."""
    radius = {o.name: o.radius_mm for o in s.obstacles}  # a structure's clearance: to its surface
    candidates = []
    for position, tolerance in s.target_alternatives:
        here = replace(s, target=replace(s.target, position_mm=position), tolerance_mm=tolerance)
        plan = plan_static(here)
        margin = min(
            (c - radius.get(n, 0.0) for n, c in plan.clearance_mm.items()), default=float("inf")
        )
        candidates.append(
            TargetCandidate(
                position, tolerance, plan.status, plan.cost, plan.target_error_mm, margin
            )
        )
    reached = [i for i, c in enumerate(candidates) if c.status == "reached"]
    if reached:
        chosen = max(reached, key=lambda i: (candidates[i].min_clearance_mm, -candidates[i].cost))
    else:
        chosen = min(range(len(candidates)), key=lambda i: candidates[i].target_error_mm)
    c = candidates[chosen]
    aimed = replace(
        s, target=replace(s.target, position_mm=c.position_mm), tolerance_mm=c.tolerance_mm
    )
    return aimed, TargetSearch(tuple(candidates), chosen)
