"""The sampling planners in deforming tissue: search again where the model moves the markers.

RRT and AO-RRT (:mod:`~needlesteer.planning.sampling`) search with the markers at given
positions: each step of their tree is checked in closed form, thousands of times a plan,
which a tissue-model insertion per step could not afford. The tissue moves the markers
while the needle goes in, by how the needle goes in. :func:`plan_in_tissue` closes that
loop by a fixed point over whole plans:

1. the plan, searched with the tissue held still, is inserted in full in the model
   (:class:`~needlesteer.planning.tissue_predictor.TissuePredictor`: the markers at
   every step);
2. where that insertion leaves the target more than :data:`AGREED_SHARE` of the
   tolerance from the plan's end, or brings an obstacle within its need, the search runs
   again in the world that insertion recorded
   (:class:`~needlesteer.planning.predictor.RecordedPredictor`; each sample of the tree's
   arcs is checked against the point obstacles where the model had them when the tip was
   at its depth, :class:`~needlesteer.planning.ompl_needle.ObstacleTrack`, and the goal is
   the target where the insertion left it), and the new plan is inserted in turn. A
   search that found no plan with the tissue held still goes on the same way from its
   closest plan: the tissue may move the target where a plan reaches it (pushed ahead of
   the tip into the needle's cone);
3. after at most :data:`WORLD_ROUNDS` searches, the plan whose own insertion ends nearest
   the target with every obstacle clear is kept (one that reached its search's target
   first), and checked and re-aimed by that
   insertion (:func:`~needlesteer.planning.verify.verified_by_insertion`), which reports
   what it does: cost, clearances, status.

A plan is right when its own insertion agrees with the world it was planned in; the world
a search sees is the previous plan's, which is why each new plan is inserted again before
it is trusted. The search moves the point obstacles only: structures of real shape (a
vessel, a surface, a label) stay where they are in it, and the check by the kept plan's
insertion (3.) meets them where the tissue moves them.

Cost: per round, one search (milliseconds to a second) and one full insertion of the plan
(one tissue-model step per 0.42 mm of base travel); at most :data:`WORLD_ROUNDS` of each,
then the re-aim's (:mod:`~needlesteer.planning.verify`).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from needlesteer.planning.objective import evaluate_plan
from needlesteer.planning.predictor import RecordedPredictor
from needlesteer.planning.problem import PlanningProblem
from needlesteer.planning.result import PlanResult
from needlesteer.planning.sampling import SamplingSettings, plan_sampling
from needlesteer.planning.tissue_predictor import TissuePredictor
from needlesteer.planning.verify import verified_by_insertion

if TYPE_CHECKING:
    from needlesteer.scenario import Scenario
    from needlesteer.tissue.model import TissueModel

__all__ = ["AGREED_SHARE", "WORLD_ROUNDS", "plan_in_tissue", "plan_rrt"]

WORLD_ROUNDS = 3
"""Searches in all: in the tissue held still, then in the worlds recorded by insertions."""
AGREED_SHARE = 0.05
"""A plan agrees with its insertion when that ends within this share of the tolerance of
the target (half of the re-aim's threshold, :data:`~needlesteer.planning.verify.REAIM_SHARE`)."""


def plan_rrt(
    scenario: Scenario,
    settings: SamplingSettings | None = None,
    *,
    model: TissueModel | None = None,
) -> PlanResult:
    """A scenario planned by RRT or AO-RRT (``settings``) with the tissue held still; with
    a tissue ``model`` of the scenario, then in the tissue as it moves
    (:func:`plan_in_tissue`), as ``needlesteer plan --planner rrt`` does.

    Examples
    --------
    >>> from needlesteer.scenario import load_scenario
    >>> result = plan_rrt(load_scenario("paper-phantom"))
    >>> result.planner, result.status, result.target_error_mm < 1e-6
    ('rrt', 'reached', True)
    """
    problem = PlanningProblem.from_scenario(scenario)
    if model is None:
        return plan_sampling(problem, scenario.obstacle_positions_mm, settings)
    return plan_in_tissue(scenario, model, problem, settings)[0]


def plan_in_tissue(
    scenario: Scenario,
    model: TissueModel,
    problem: PlanningProblem,
    settings: SamplingSettings | None = None,
) -> tuple[PlanResult, TissuePredictor]:
    """The sampling plan of ``problem`` in the tissue ``model`` as it moves (module
    docstring), and the predictor of its full insertion (the plan file's timeline reads it)."""
    still = scenario.obstacle_positions_mm
    result = plan_sampling(problem, still, settings)
    tried: list[tuple[float, int, PlanResult, TissuePredictor]] = []
    for round_ in range(WORLD_ROUNDS):
        full, world, miss = _inserted(scenario, model, problem, result)
        tried.append((miss, round_, result, full))
        # a search that found no plan in the tissue held still goes on too: where the
        # insertion of its closest plan moves the target, a plan may reach it
        if miss <= 0.0 or round_ == WORLD_ROUNDS - 1:
            break
        moved = replace(problem, target_mm=world.final_target_mm)
        again = plan_sampling(moved, still, settings, world)
        if again.status != "reached":
            break
        result = replace(again, reason=_replanned(again.reason, round_ + 1))
    _, _, result, full = min(tried, key=lambda t: (t[2].status != "reached", t[0], t[1]))
    # a recorded world's clearance is not this plan's: its own insertion's alone counts
    result = replace(result, clearance_mm={n: math.inf for n in result.clearance_mm})
    return verified_by_insertion(result, problem, full), full


def _inserted(
    scenario: Scenario, model: TissueModel, problem: PlanningProblem, result: PlanResult
) -> tuple[TissuePredictor, RecordedPredictor, float]:
    """A plan's full insertion: its predictor, the world it records, and how far beyond
    :data:`AGREED_SHARE` of the tolerance it misses (mm; infinite where an obstacle comes
    within its need, 0 or less where the plan agrees with its insertion)."""
    full = TissuePredictor(scenario, model, duty_cycle=result.duty_cycle)
    rot, lens, bends = result.rotations_rad, result.lengths_mm, result.curvatures(problem.kappa)
    world = full.recorded(rot, lens)
    ev = evaluate_plan(problem, full, rot, lens, bends)
    if not np.isfinite(ev.cost):
        return full, world, math.inf
    off = float(np.linalg.norm(ev.tip_mm - ev.target_mm))
    return full, world, off - AGREED_SHARE * problem.tolerance_mm


def _replanned(reason: str, rounds: int) -> str:
    """The reason of a plan searched again in a recorded world."""
    said = (
        "searched again where the tissue model's insertion of the last plan moved the "
        f"markers ({rounds} time(s))"
    )
    return f"{reason}; {said}" if reason else said
