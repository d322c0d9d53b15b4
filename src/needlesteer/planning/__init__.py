"""Planners: a planning problem, a marker predictor, and a result with a status.

The concepts are kept apart as in OMPL: :class:`PlanningProblem` (what to reach and avoid,
:mod:`~needlesteer.planning.problem`), :class:`MarkerPredictor` (where the markers will
be; the seam for the tissue model, with its optional hooks :class:`KnotPredictor` and
:class:`SteppingPredictor`, :mod:`~needlesteer.planning.predictor`), the objective
(eq. 17, :mod:`~needlesteer.planning.objective`), and :class:`PlanResult` (the plan, its
status and reason, :mod:`~needlesteer.planning.result`). :func:`plan_fan` is the
candidate-fan rolling planner (:mod:`~needlesteer.planning.fan`) and :func:`plan_static`
the traditional one (the tissue held still); the dynamic planner is
:func:`needlesteer.planning.rolling.plan_dynamic` (it needs the tissue model, imported
only there). :func:`needlesteer.planning.sampling.plan_sampling` is RRT and AO-RRT on OMPL
(imported only there). :func:`plan_clearance` bounds a plan's clearances from below, between
the depth samples the planner scores at.
"""

from needlesteer.planning.fan import plan_fan, plan_static
from needlesteer.planning.objective import Evaluation, evaluate_plan, plan_clearance
from needlesteer.planning.predictor import (
    KnotPredictor,
    MarkerKnots,
    MarkerPredictor,
    MarkerTrack,
    StaticPredictor,
    SteppingPredictor,
)
from needlesteer.planning.problem import Aim, PlanningProblem
from needlesteer.planning.result import Candidate, ClearanceMethod, Planner, PlanResult, Status

__all__ = [
    "Aim",
    "Candidate",
    "ClearanceMethod",
    "Evaluation",
    "KnotPredictor",
    "MarkerKnots",
    "MarkerPredictor",
    "MarkerTrack",
    "PlanResult",
    "Planner",
    "PlanningProblem",
    "StaticPredictor",
    "Status",
    "SteppingPredictor",
    "evaluate_plan",
    "plan_clearance",
    "plan_fan",
    "plan_static",
]
