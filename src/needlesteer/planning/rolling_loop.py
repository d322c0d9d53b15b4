"""The rolling loop of the fan planner for one segment count (paper 3.4.1, Figures 7-8).

At step k the executed prefix (turns phi_1..phi_{k-1}) fixes the tip frame. The fan
(:func:`~needlesteer.planning.candidate_fan.fan_step`) gives M candidate paths from the
tip to the predicted target, scored by eq. 17; the cheapest that meets the end
constraint gives phi_k (with ``aim = "cost"``, refined first:
:func:`~needlesteer.planning.refine.refine`); the needle advances one segment; the
predicted target of the chosen path becomes the next aim; repeat. A predictor that is a
:class:`~needlesteer.planning.predictor.SteppingPredictor` is told where each step
starts. If at some step no candidate meets the end constraint the loop stops with the
closest candidate, status ``infeasible`` (or ``collision`` when candidates reach but
all collide).

Cost: n steps of one fan each (and of one refinement with ``aim = "cost"``), plus n
forward kinematics of the prefix, O(n) each.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from needlesteer.kinematics import forward_kinematics
from needlesteer.planning.candidate_fan import fan_step
from needlesteer.planning.objective import Evaluation
from needlesteer.planning.predictor import MarkerPredictor, SteppingPredictor
from needlesteer.planning.problem import PlanningProblem
from needlesteer.planning.refine import refine
from needlesteer.planning.result import Candidate, Status
from needlesteer.se3 import FloatArray

__all__ = ["Attempt", "roll"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Attempt:
    """The outcome of the rolling loop for one segment count.

    Attributes
    ----------
    status : Status
    best : Candidate
        The plan it ended with: the last chosen one if it reached, else the closest
        candidate of the step that failed.
    evaluation : Evaluation
        That plan's score.
    fan : tuple of Candidate
        The candidates of the first step.
    steps : int
        Rolling steps taken.
    """

    status: Status
    best: Candidate
    evaluation: Evaluation
    fan: tuple[Candidate, ...]
    steps: int


def roll(problem: PlanningProblem, predictor: MarkerPredictor, nominal: FloatArray) -> Attempt:
    """The rolling loop for one segment count: the ``nominal`` lengths (n,), the last one
    the upper bound of the last segment's; see the module docstring."""
    n = len(nominal)
    prefix_rot: list[float] = []
    prefix_len: list[float] = []
    # a predictor that caches the executed prefix's tissue state is told where each step
    # starts (the rolling tissue predictor); the others see whole plans only
    stepping = predictor if isinstance(predictor, SteppingPredictor) else None
    if stepping is not None:
        stepping.begin_step(np.zeros(0), np.zeros(0), float(nominal[0]))
    aim = predictor.predict(np.zeros(n), nominal, np.array([nominal.sum()])).final_target_mm
    first_fan: tuple[Candidate, ...] = ()
    chosen: tuple[Candidate, Evaluation] | None = None
    for k in range(n):
        T_k = forward_kinematics(problem.T_world_start, prefix_rot, prefix_len, problem.kappa)[-1]
        remaining = nominal[k:]
        room = problem.needle_length_mm - sum(prefix_len) - float(remaining[:-1].sum())
        upper = min(float(remaining[-1]), room)
        if stepping is not None and k > 0:
            longest = float(remaining[0]) if len(remaining) > 1 else upper
            stepping.begin_step(np.asarray(prefix_rot), np.asarray(prefix_len), longest)
        scored = fan_step(problem, predictor, T_k, prefix_rot, prefix_len, remaining, upper, aim)
        if k == 0:
            first_fan = tuple(c for c, _ in scored)
        feasible = [item for item in scored if item[0].feasible]
        if not feasible:
            reaching = [item for item in scored if item[0].residual_mm <= problem.tolerance_mm]
            status: Status = "collision" if reaching else "infeasible"
            pool = reaching or scored
            cand, ev = min(pool, key=lambda it: (it[0].residual_mm, it[0].cost))
            log.debug("n=%d step %d: no feasible candidate (%s)", n, k + 1, status)
            return Attempt(status, cand, ev, first_fan, k + 1)
        chosen = min(feasible, key=lambda it: it[0].cost)
        chosen = refine(problem, predictor, T_k, prefix_rot, prefix_len, upper, chosen)
        cand = chosen[0]
        prefix_rot.append(float(cand.rotations_rad[k]))
        prefix_len.append(float(cand.lengths_mm[k]))
        aim = chosen[1].target_mm
    assert chosen is not None
    return Attempt("reached", chosen[0], chosen[1], first_fan, n)
