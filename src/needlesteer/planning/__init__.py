"""Planners: a planning problem, a marker predictor, and a result with a status.

The concepts are kept apart as in OMPL: :class:`PlanningProblem` (what to reach and avoid),
:class:`MarkerPredictor` (where the markers will be; the seam for the tissue model),
:class:`PlanResult` (the plan, its status and reason). :func:`plan_static` is the
traditional planner (the tissue held still). :func:`plan_clearance` bounds a plan's
clearances from below, between the depth samples the planner scores at.
"""

from needlesteer.planning.fan import (
    Evaluation,
    PlanningProblem,
    evaluate_plan,
    plan_clearance,
    plan_fan,
    plan_static,
)
from needlesteer.planning.predictor import (
    MarkerKnots,
    MarkerPredictor,
    MarkerTrack,
    StaticPredictor,
)
from needlesteer.planning.result import Candidate, ClearanceMethod, PlanResult, Status

__all__ = [
    "Candidate",
    "ClearanceMethod",
    "Evaluation",
    "MarkerKnots",
    "MarkerPredictor",
    "MarkerTrack",
    "PlanResult",
    "PlanningProblem",
    "StaticPredictor",
    "Status",
    "evaluate_plan",
    "plan_clearance",
    "plan_fan",
    "plan_static",
]
