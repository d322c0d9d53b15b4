"""The insertion-point search of the paper's eq. 14 over an entry region, in 3D.

A scenario may give an entry region instead of one point (``[entry] region_mm``: offsets from
``start_mm`` along the entry face's two axes). The search lays a grid over it every
``region_spacing_mm`` (the nominal point included) and, for each grid point, with the
scenario's direction and bevel-0 direction:

0. a point with an obstacle or a structure on it is ``blocked``;
1. eq. 14's feasibility first: is the target reachable from it at all
   (:func:`needlesteer.reachability.reachability`: inverse kinematics from several starts,
   the analytic bounds giving the reason when not)? Unreachable points are reported with
   that reason and not planned;
2. the reachable ones are planned by the static planner (the fan, the tissue held still),
   and each plan's status, cost (eq. 17) and least clearance recorded.

The chosen entry is the reached plan of least cost (ties: the nearer to the nominal point);
when none is reached, the plan that ends nearest the target. The dynamic planner then plans
from it (:func:`search_entry` returns the scenario with the chosen ``start_mm``). The static
plan's cost ranks the entries because it is the same objective the planner minimises, and
it is cheap; the tissue's motion changes it little between neighbouring entries.

Cost: one reachability test a grid point, one static plan a reachable one (0.3 s on the
built-in ``synthetic-liver``); ``(1 + w / h)(1 + d / h)`` grid points for a region of
w x d mm at spacing h.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from needlesteer.planning.fan import plan_static
from needlesteer.planning.result import PlanResult
from needlesteer.reachability import reachability
from needlesteer.scenario import Scenario
from needlesteer.scenario.checks import entry_face_axes
from needlesteer.se3 import FloatArray

__all__ = ["EntryCandidate", "EntrySearch", "entry_grid", "search_entry"]


@dataclass(frozen=True)
class EntryCandidate:
    """One grid point of the region: where, and what the search found there.

    ``status`` is ``blocked`` (an obstacle or a structure on the point) or
    ``unreachable`` (with ``reason``), or the static plan's status;
    ``cost`` and ``min_clearance_mm`` are the plan's (inf when not planned).
    """

    start_mm: tuple[float, float, float]
    status: str
    reason: str
    cost: float
    target_error_mm: float
    min_clearance_mm: float


@dataclass(frozen=True)
class EntrySearch:
    """The search: every candidate in grid order, and the index of the chosen one."""

    candidates: tuple[EntryCandidate, ...]
    chosen: int

    @property
    def chosen_start_mm(self) -> tuple[float, float, float]:
        """The chosen entry point, mm."""
        return self.candidates[self.chosen].start_mm


def entry_grid(s: Scenario) -> FloatArray:
    """The region's grid points (P, 3), the nominal point first, then row by row."""
    assert s.entry.region_mm is not None
    _, (a, b) = entry_face_axes(s)
    h = s.entry.region_spacing_mm
    start = np.asarray(s.entry.start_mm, dtype=np.float64)

    def offsets(lo: float, hi: float) -> FloatArray:
        # through 0 (the nominal point), every h to both ends, the ends included
        below = -np.arange(0.0, -lo + 1e-9, h)[::-1]
        above = np.arange(h, hi + 1e-9, h)
        ends = [v for v in (lo, hi) if not np.isclose(v, 0.0)]
        values = np.concatenate([below, above, ends])
        return np.unique(np.round(values, 9))

    points = []
    for u in offsets(*s.entry.region_mm[0]):
        for v in offsets(*s.entry.region_mm[1]):
            p = start.copy()
            p[a] += u
            p[b] += v
            points.append(p)
    grid = np.array(points)
    first = int(np.argmin(np.linalg.norm(grid - start, axis=1)))
    return np.vstack([grid[first], np.delete(grid, first, axis=0)])


def _blocked(s: Scenario, start: FloatArray) -> str:
    """Why the needle cannot enter at ``start`` (an obstacle or a structure on it), or ""."""
    r = s.needle.radius_mm
    for o in s.obstacles:
        if float(np.linalg.norm(np.asarray(o.position_mm) - start)) <= r + o.radius_mm:
            return f"obstacle {o.name!r} lies on it"
    for built in s.anatomy:
        if float(built.point_distances(start[None])[0]) <= r:
            return f"structure {built.name!r} lies on it"
    return ""


def _judge(s: Scenario, start: FloatArray) -> tuple[EntryCandidate, PlanResult | None]:
    entry = replace(s.entry, start_mm=(float(start[0]), float(start[1]), float(start[2])))
    here = replace(s, entry=entry)
    inf = float("inf")
    blocked = _blocked(s, start)
    if blocked:
        return EntryCandidate(entry.start_mm, "blocked", blocked, inf, inf, inf), None
    r = reachability(
        entry.pose(),
        s.target.position_mm,
        s.needle.curvature_per_mm,
        s.insertion.segment_lengths_mm,
        s.needle.length_mm,
        s.tolerance_mm,
    )
    if not r.reachable:
        return EntryCandidate(entry.start_mm, "unreachable", r.reason, inf, inf, inf), None
    plan = plan_static(here)
    return (
        EntryCandidate(
            entry.start_mm,
            plan.status,
            plan.reason,
            plan.cost,
            plan.target_error_mm,
            plan.min_clearance_mm,
        ),
        plan,
    )


def search_entry(s: Scenario) -> tuple[Scenario, EntrySearch]:
    """Search the scenario's entry region (see the module): the scenario from the chosen
    entry point, and the search. A scenario without a region is returned as it is, its
    one point the only candidate."""
    if s.entry.region_mm is None:
        only = EntryCandidate(s.entry.start_mm, "not searched", "", np.inf, np.inf, np.inf)
        return s, EntrySearch((only,), 0)
    grid = entry_grid(s)
    judged = [_judge(s, p) for p in grid]
    candidates = tuple(c for c, _ in judged)
    nominal = np.asarray(s.entry.start_mm)
    reached = [i for i, c in enumerate(candidates) if c.status == "reached"]
    if reached:
        chosen = min(
            reached,
            key=lambda i: (candidates[i].cost, float(np.linalg.norm(grid[i] - nominal))),
        )
    else:
        chosen = min(range(len(candidates)), key=lambda i: candidates[i].target_error_mm)
    start = candidates[chosen].start_mm
    return replace(s, entry=replace(s.entry, start_mm=start)), EntrySearch(candidates, chosen)
