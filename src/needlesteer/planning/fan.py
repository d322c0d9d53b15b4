"""The candidate-fan rolling planner of the paper's section 3.4 (Figures 7-9, eqs. 17-20).

The planner facade, for a marker predictor P (the identity for the static planner):

1. Segment counts tried: n_0, then 2 j n_0 up to ``max_segments``, each with nominal
   lengths fitted to the target's depth (:mod:`needlesteer.planning.sizing`).
2. For one count n, the rolling loop (online rolling prediction, 3.4.1;
   :mod:`needlesteer.planning.rolling_loop`): at each step the fan of M candidates from
   the tip (:mod:`needlesteer.planning.candidate_fan`), each aimed by inverse kinematics
   at where its own insertion moves the target (:mod:`needlesteer.planning.aiming`),
   scored by eq. 17 against the markers P predicts for it
   (:mod:`needlesteer.planning.objective`); the cheapest that meets the end constraint
   gives the next turn, refined first with ``aim = "cost"``
   (:mod:`needlesteer.planning.refine`).
3. If at some step no candidate meets the end constraint, the next count is tried. When
   every count fails, the result is the closest plan found, with status ``infeasible``
   (or ``collision``) and the reason: the reachability analysis of
   :mod:`needlesteer.reachability` (dead zone, out of reach) when it applies. The chosen
   plan's clearance is bounded between the samples
   (:func:`~needlesteer.planning.objective.plan_clearance`).

Cost: a count of n segments runs n steps of M inverse-kinematics solves (tens of O(n)
evaluations each, up to 4 rounds as the aim follows the predicted target) and M cost
evaluations (O(S K) for S depth samples and K fixed obstacles; O(S^2 K) for moving ones,
pruned); with ``aim = "cost"``, ``_RING`` aimed and scored plans per step and a local
descent of batches of n - k + 2 scored plans. The M candidates of a step are solved
together and scored together (one batch of numpy calls each). The static plan of a
scenario of n_0 segments that reaches at the first count is n_0 fans of M solves.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from needlesteer.duty_cycle import spin_shares
from needlesteer.planning.objective import plan_clearance
from needlesteer.planning.predictor import MarkerPredictor, StaticPredictor
from needlesteer.planning.problem import PlanningProblem
from needlesteer.planning.result import Planner, PlanResult, Status
from needlesteer.planning.rolling_loop import Attempt, roll
from needlesteer.planning.sizing import nominal_lengths, segment_counts
from needlesteer.reachability import Reachability, dead_zone_offset_mm, reachability
from needlesteer.scenario import Scenario
from needlesteer.se3 import FloatArray

__all__ = ["plan_fan", "plan_static"]

_RANK: dict[Status, int] = {"reached": 0, "collision": 1, "infeasible": 2}


def plan_fan(
    problem: PlanningProblem,
    predictor: MarkerPredictor,
    *,
    planner: Planner,
    n_segments: int | None = None,
    length_target_mm: FloatArray | None = None,
) -> PlanResult:
    """Plan with the candidate fan and a marker predictor; see the module docstring.

    Parameters
    ----------
    problem : PlanningProblem
    predictor : MarkerPredictor
        Where the markers will be for a candidate plan.
    planner : Planner
        Name written into the result.
    n_segments : int, optional
        Start from this many equal segments instead of the scenario's nominal ones.
    length_target_mm : array_like, shape (3,), optional
        Where the nominal lengths are fitted to reach (default: the target). A dynamic
        planner passes where its model expects the target to end up (pushed deeper).

    Returns
    -------
    PlanResult
        Never raises for "no path": the status and reason say what happened.
    """
    base = problem.nominal_lengths_mm
    if n_segments is not None:
        base = np.full(n_segments, base.sum() / n_segments)
    counts = segment_counts(len(base), problem.max_segments)
    reach = reachability(
        problem.T_world_start,
        problem.target_mm,
        problem.kappa,
        base,
        problem.needle_length_mm,
        problem.tolerance_mm,
    )
    if not reach.more_segments_may_help:
        counts = counts[:1]  # out of reach whatever the count: plan once for the closest path
    goal = problem.target_mm if length_target_mm is None else length_target_mm
    best, tried = _best_attempt(
        problem, predictor, counts, base, np.asarray(goal, dtype=np.float64)
    )
    return _result(problem, predictor, planner, best, tried, reach)


def _best_attempt(
    problem: PlanningProblem,
    predictor: MarkerPredictor,
    counts: list[int],
    base: FloatArray,
    goal: FloatArray,
) -> tuple[Attempt, list[int]]:
    """The rolling loop for each segment count in turn, until one reaches: the best
    attempt (by status, then residual) and the counts tried (a shallow target may give
    two counts the same segments: tried once)."""
    tried: list[int] = []
    best: Attempt | None = None
    for n in counts:
        nominal = nominal_lengths(problem, n, base, goal)
        if tried and len(nominal) == tried[-1]:
            continue  # a shallow target: this count gives the same segments as the last
        tried.append(len(nominal))
        attempt = roll(problem, predictor, nominal)
        missed = attempt.status != "reached" or attempt.best.residual_mm > _SPIN_FROM_MM
        if problem.duty_cycling and problem.aim == "exact" and missed:
            attempt = _spun(problem, predictor, nominal, attempt)
        if best is None or (_RANK[attempt.status], attempt.best.residual_mm) < (
            _RANK[best.status],
            best.best.residual_mm,
        ):
            best = attempt
        if attempt.status == "reached":
            break
    assert best is not None
    return best, tried


_SPIN_FROM_MM = 1e-3  # an exact aim that misses by more is spun, if allowed
_SPIN_SHARE = 0.8  # the spun curvature's dead zone, as a share of the target's offset


def _spun(
    problem: PlanningProblem, predictor: MarkerPredictor, nominal: FloatArray, attempt: Attempt
) -> Attempt:
    """The fan again at a curvature low enough that the target is out of its dead zone,
    every segment spun to it (:mod:`needlesteer.duty_cycle`): the dead zone's offset
    scales with the curvature, so ``_SPIN_SHARE`` of the target's offset over the needle's
    dead zone (:func:`~needlesteer.reachability.dead_zone_offset_mm`) is the scale. The
    attempt as it was unless that plan ends nearer the target without a collision."""
    local = np.linalg.solve(problem.T_world_start, np.append(problem.target_mm, 1.0))[:3]
    offset, depth = float(np.hypot(local[0], local[1])), float(local[2])
    zone = dead_zone_offset_mm(problem.kappa, nominal, depth) if depth > 0.0 else 0.0
    if zone <= offset:
        return attempt
    scale = _SPIN_SHARE * offset / zone
    again = roll(replace(problem, kappa=problem.kappa * scale), predictor, nominal)
    if again.status != "reached" or again.best.residual_mm >= attempt.best.residual_mm:
        return attempt
    bends = np.full(len(again.best.lengths_mm), problem.kappa * scale)
    return replace(again, best=replace(again.best, curvatures=bends))


def _result(
    problem: PlanningProblem,
    predictor: MarkerPredictor,
    planner: Planner,
    best: Attempt,
    tried: list[int],
    reach: Reachability,
) -> PlanResult:
    """The plan result of the best attempt, with its reason and its clearance bounded."""
    reason = _reason(problem, best, tried, reach)
    ev = best.evaluation
    # the chosen plan's clearance, between the samples too (a rolling predictor is where
    # the last attempt left it: for a plan that reached, at its last step, whose
    # prediction its cost came from; another plan it simulates in full)
    bends = best.best.curvatures
    clearance, method = plan_clearance(
        problem, predictor, best.best.rotations_rad, best.best.lengths_mm, bends
    )
    return PlanResult(
        planner=planner,
        status=best.status,
        reason=reason,
        rotations_rad=best.best.rotations_rad,
        lengths_mm=best.best.lengths_mm,
        cost=best.best.cost,
        tip_final_mm=ev.tip_mm,
        target_final_mm=ev.target_mm,
        clearance_mm={
            name: float(c) for name, c in zip(problem.obstacle_names, clearance, strict=True)
        },
        segment_counts_tried=tuple(tried),
        fan=best.fan,
        replans=best.steps,
        clearance_method=method,
        tissue="model" if planner == "dynamic" else "still",
        duty_cycle=None if bends is None else spin_shares(bends, problem.kappa),
    )


def _reason(problem: PlanningProblem, best: Attempt, tried: list[int], reach: Reachability) -> str:
    """Why the status is what it is: empty when the first count reached."""
    counts = ", ".join(str(n) for n in tried)
    spun = best.best.curvatures is not None and best.status == "reached"
    if spun:
        duty = 1.0 - float(best.best.curvatures[-1]) / problem.kappa  # type: ignore[index]
        return (
            f"the target is in the dead zone of the needle's own curvature; every segment is "
            f"spun (duty cycle {duty:.3g}) to end on it (tried {counts} segments)"
        )
    if best.status == "reached":
        if len(tried) == 1:
            return ""
        return (
            f"{tried[0]} segments could not meet the end constraint; the segment count was "
            f"raised (tried {counts}) and {tried[-1]} segments reach the target"
        )
    searched = (
        f"the fan searched {problem.candidates} starts of the first turn (later turns from 0) "
        "at each segment count"
    )
    if best.status == "collision":
        worst = min(zip(best.evaluation.clearance_mm, problem.obstacle_names, strict=True))
        return (
            f"every candidate of the fan that reaches the target hits an obstacle (closest "
            f"plan passes {worst[0]:.3g} mm from {worst[1]!r}); {searched}: not a proof that "
            "no collision-free plan exists"
        )
    why = (
        reach.reason
        if not reach.reachable
        else (f"no candidate ended within {problem.tolerance_mm:g} mm of the target")
    )
    if not reach.more_segments_may_help:
        why += "; more segments cannot help (a bound of the needle's geometry: a proof)"
    elif reach.kind != "dead_zone":
        why += f"; {searched}: not a proof that the target is out of reach"
    return f"{why} (tried {counts} segments; best plan ends {best.best.residual_mm:.3g} mm away)"


def plan_static(
    scenario: Scenario,
    *,
    n_segments: int | None = None,
    candidates: int | None = None,
    duty_cycling: bool = False,
) -> PlanResult:
    """The traditional planner: the fan planner with the tissue held still (with
    ``duty_cycling``, its last segment spun where the needle's curvature cannot end on the
    target: :attr:`PlanningProblem.duty_cycling`).

    Examples
    --------
    >>> from needlesteer.scenario import load_scenario
    >>> result = plan_static(load_scenario("paper-phantom"))
    >>> result.status, result.target_error_mm <= 0.5
    ('reached', True)
    """
    problem = PlanningProblem.from_scenario(scenario, candidates)
    problem = replace(problem, duty_cycling=duty_cycling)
    predictor = StaticPredictor(problem.target_mm, scenario.obstacle_positions_mm)
    return plan_fan(problem, predictor, planner="static", n_segments=n_segments)
