"""The dynamic plan checked by its full insertion, and re-aimed where that moves the target.

The rolling planner predicts the markers by a fit of two turns stepped coarsely, one
segment ahead (:mod:`~needlesteer.planning.rolling`). That is the planner's speed, and it is
close where the tissue answers the needle smoothly (a few hundredths of a mm on the paper's
phantom with point loads). It is not always: a target on the needle's line is pushed
ahead of the cutting tip, and with the needle's loads spread over its size
(``loads = "distributed"``, the 3D default) the coarse steps under-predict that push by
about a millimetre on a coarse phantom with the target at 80 mm. A plan must not report
what it does not do, so the chosen plan is inserted in full, at the step ``needlesteer
plan`` writes its timeline at (:class:`~needlesteer.planning.tissue_predictor.TissuePredictor`),
and what the result reports (final tip and target, the cost of eq. 17, the clearances'
bounds, the status) is that insertion's.

Where the full insertion leaves the target more than ``_REAIM_SHARE`` of the tolerance from
where the planner predicted it, the whole plan is re-aimed from the entry
(:func:`~needlesteer.planning.aiming.aimed_plans`: inverse kinematics at the target where
the plan's own full insertion moves it, the planned miss of ``aim = "cost"`` kept as an
offset, until the aim settles) and the re-aimed plan is kept if its full insertion ends
nearer the target without a collision. A plan whose full insertion meets an obstacle (one
the tissue moved onto its path) is ``collision``, with the obstacle in its reason; a plan
that still ends beyond the tolerance is ``infeasible``, with both numbers in its reason.

Cost: one full insertion of the plan (which the plan file's timeline needs anyway); where
it re-aims, at most four more (one per aiming round and one to score the result).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from needlesteer.duty_cycle import spin_shares
from needlesteer.inverse_kinematics import inverse_kinematics_many
from needlesteer.kinematics import forward_kinematics
from needlesteer.planning.aiming import Plan, last_arc_aimed
from needlesteer.planning.objective import Evaluation, evaluate_plan, plan_clearance
from needlesteer.planning.predictor import MarkerPredictor
from needlesteer.planning.problem import PlanningProblem
from needlesteer.planning.result import PlanResult
from needlesteer.planning.sizing import MIN_LAST_MM

__all__ = ["REAIM_SHARE", "verified_by_insertion"]

REAIM_SHARE = 0.1
"""Re-aim where the full insertion moves the target this share of the tolerance from the
planner's prediction."""
_REAIM_ROUNDS = 5  # full insertions the re-aim may take
_SETTLED_SHARE = 0.05  # it stops when the plan ends within this share of the tolerance


def verified_by_insertion(
    result: PlanResult, problem: PlanningProblem, full: MarkerPredictor
) -> PlanResult:
    """``result`` as its full insertion in ``full`` does it, re-aimed where needed (see the
    module); each clearance is the smaller of the planner's bound and the full insertion's
    (the full insertion's alone for a re-aimed plan)."""
    rot, lens = result.rotations_rad, result.lengths_mm
    bends = result.curvatures(problem.kappa)
    ev = evaluate_plan(problem, full, rot, lens, bends)
    moved = float(np.linalg.norm(ev.target_mm - result.target_final_mm))
    notes = [result.reason] if result.reason else []
    planner_clearance = result.clearance_mm
    if result.status == "reached" and moved > REAIM_SHARE * problem.tolerance_mm:
        # the miss the cost aim chose is kept; the exact aim's is a residual, not a choice
        miss = result.tip_final_mm - result.target_final_mm
        miss = miss if problem.aim == "cost" else np.zeros(3)
        new_rot, new_lens, new_bends = _reaimed(
            problem, full, (rot, lens, bends), ev.target_mm, miss, result.duty_cycle is not None
        )
        new = evaluate_plan(problem, full, new_rot, new_lens, new_bends)
        better = np.isfinite(new.cost) and _off(new, miss) < _off(ev, miss)
        notes.append(
            f"the full insertion moved the target {moved:.3g} mm from the planner's "
            f"prediction; "
            + (
                f"re-aimed there, the plan ends {new.residual_mm:.3g} mm from it"
                if better
                else f"re-aiming did not help (it ended {new.residual_mm:.3g} mm away)"
            )
        )
        if better:
            rot, lens, bends, ev = new_rot, new_lens, new_bends, new
            planner_clearance = {name: float("inf") for name in result.clearance_mm}
    status = result.status
    if status == "reached" and ev.residual_mm > problem.tolerance_mm:
        status = "infeasible"
        notes.append(
            f"inserted in full, the plan ends {ev.residual_mm:.3g} mm from the target, beyond "
            f"its {problem.tolerance_mm:g} mm tolerance"
        )
    elif status == "reached" and not np.isfinite(ev.cost):  # an obstacle moved onto it
        status = "collision"
        needs = problem.obstacle_radii_mm + problem.needle_radius_mm
        i = int(np.argmin(ev.clearance_mm - needs))
        notes.append(
            f"inserted in full, the plan passes {ev.clearance_mm[i]:.3g} mm from "
            f"{problem.obstacle_names[i]!r}, within the {needs[i]:.3g} mm it needs, where the "
            "tissue moves it"
        )
    inserted, _ = plan_clearance(problem, full, rot, lens, bends)
    spun = result.duty_cycle is not None and problem.kappa > 0.0
    return replace(
        result,
        duty_cycle=spin_shares(bends, problem.kappa) if spun else result.duty_cycle,
        tissue="model",
        status=status,
        reason="; ".join(notes),
        rotations_rad=rot,
        lengths_mm=lens,
        cost=ev.cost if result.status == "reached" else result.cost,
        tip_final_mm=ev.tip_mm,
        target_final_mm=ev.target_mm,
        clearance_mm={
            name: min(c, float(d))
            for (name, c), d in zip(planner_clearance.items(), inserted, strict=True)
        },
    )


def _off(ev: Evaluation, miss: np.ndarray) -> float:
    """How far a plan's end is from where it meant to end (the target, plus the planned miss)."""
    return float(np.linalg.norm(ev.tip_mm - ev.target_mm - miss))


def _reaimed(
    problem: PlanningProblem,
    full: MarkerPredictor,
    plan: Plan,
    moved_to: np.ndarray,
    miss: np.ndarray,
    spun: bool,
) -> Plan:
    """The whole plan re-aimed from the entry, its turns and last arc free within the
    needle, at where the full insertion leaves the target (plus ``miss``), round after
    round as the re-aimed plan's own insertion moves it; the plan that ends nearest to
    where it means to is returned. A plan of duty-cycled segments (``spun``) re-aims its
    last segment alone, in closed form (:func:`~needlesteer.planning.aiming.last_arc_aimed`).
    (The aim's response is not smooth where inverse kinematics has many turns to choose
    from: a quasi-Newton update of the aim, tried, diverged on the plans of 10 and 15
    segments the tests use.)"""
    rot, lens, bends = plan
    aim = moved_to
    best: tuple[float, Plan] | None = None
    for _ in range(_REAIM_ROUNDS):
        rot, lens, bends = (last_arc_aimed if spun else _ik_aimed)(
            problem, (rot, lens, bends), aim + miss
        )
        aim = full.predict(rot, lens, np.array([lens.sum()])).final_target_mm
        tip = forward_kinematics(problem.T_world_start, rot, lens, bends)[-1][:3, 3]
        off = float(np.linalg.norm(tip - aim - miss))
        if best is None or off < best[0]:
            best = (off, (rot, lens, bends))
        if off <= _SETTLED_SHARE * problem.tolerance_mm:
            break
    return (rot, lens, bends) if best is None else best[1]


def _ik_aimed(problem: PlanningProblem, plan: Plan, aim: np.ndarray) -> Plan:
    """The plan's turns and last arc solved to end at ``aim`` (the needle's curvature)."""
    rot, lens, bends = plan
    room = problem.needle_length_mm - float(lens[:-1].sum())
    sol = inverse_kinematics_many(
        problem.T_world_start, aim, lens, problem.kappa, rot[None, :],
        last_length_bounds_mm=(MIN_LAST_MM, room), tol_mm=problem.tolerance_mm,
    )[0]  # fmt: skip
    return sol.rotations_rad, sol.lengths_mm, bends
