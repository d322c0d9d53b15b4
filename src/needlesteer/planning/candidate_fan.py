"""One step of the rolling loop: the fan of M candidates from the tip frame, scored.

From M initial values of the next relative turn spread uniformly over the full turn,
[-180, 180] deg with both ends (M = 21: 18 deg apart, as the paper's Figure 9 and eq. 20;
the two ends are the same turn, so M values give M - 1 distinct starts), and the later
turns starting at 0 relative (the inverse kinematics nudges such a planar guess off its
plane), the M paths from the tip to the predicted target are aimed together
(:func:`~needlesteer.planning.aiming.aimed_plans`). Starts that reach the same plan (on
the last segments most of the fan converges to one or two) are aimed and scored once.
Each whole path (prefix + candidate) is scored by eq. 17 against the markers the
predictor gives for it (:func:`~needlesteer.planning.objective.evaluate_plans`), and is
feasible when its tip ends within the tolerance of the predicted target and it hits no
obstacle.

Cost per step: M inverse-kinematics solves in one batch, up to 4 rounds as the aim
follows the predicted target, and one batch of evaluations of the distinct plans.
"""

from __future__ import annotations

from collections.abc import Generator

import numpy as np

from needlesteer.planning.aiming import aimed_plans, drained
from needlesteer.planning.objective import Evaluation, score_plans
from needlesteer.planning.predictor import MarkerPredictor
from needlesteer.planning.problem import PlanningProblem
from needlesteer.planning.result import Candidate
from needlesteer.se3 import FloatArray

__all__ = ["fan_angles", "fan_step", "fan_step_steps", "plan_key"]


def fan_angles(m: int) -> FloatArray:
    """M initial turns over the full turn, both ends included (paper eq. 20)."""
    return np.linspace(-np.pi, np.pi, m)


def plan_key(rot: FloatArray, lens: FloatArray) -> bytes:
    """Two plans with this key are the same: turns modulo a full turn to 1e-6 rad, arcs to
    1e-6 mm (what inverse kinematics from different starts agrees to)."""
    key = np.round(np.concatenate([np.angle(np.exp(1j * rot)), lens]), 6)
    return (key + 0.0).tobytes()  # + 0.0: -0.0 and 0.0 are one key


def fan_step(
    problem: PlanningProblem,
    predictor: MarkerPredictor,
    T_k: FloatArray,
    prefix_rot: list[float] | FloatArray,
    prefix_len: list[float] | FloatArray,
    remaining: FloatArray,
    upper: float,
    aim: FloatArray,
) -> list[tuple[Candidate, Evaluation]]:
    """One step of the rolling loop: the M candidates from the tip frame ``T_k``, scored.

    ``prefix_rot``, ``prefix_len``: the executed turns and arcs before ``T_k`` (the whole
    plan a candidate makes is prefix + its remainder); ``remaining``: the nominal arcs left,
    the last bounded by ``upper``; ``aim``: where the target is expected (each candidate
    re-aims where its own insertion moves it). The closed loop calls it from an estimated
    tip frame, with an empty prefix.
    """
    return drained(
        fan_step_steps(problem, predictor, T_k, prefix_rot, prefix_len, remaining, upper, aim)
    )


def fan_step_steps(
    problem: PlanningProblem,
    predictor: MarkerPredictor,
    T_k: FloatArray,
    prefix_rot: list[float] | FloatArray,
    prefix_len: list[float] | FloatArray,
    remaining: FloatArray,
    upper: float,
    aim: FloatArray,
    curvatures: FloatArray | None = None,
) -> Generator[None, None, list[tuple[Candidate, Evaluation]]]:
    """:func:`fan_step`, one stage per ``next()`` (a real-time caller spreads the fan over
    its frames): the M inverse kinematics solves, each round of re-aiming, the scoring;
    the scored list is the generator's return value.

    The M candidates are solved together (:func:`~needlesteer.kinematics.inverse_kinematics_many`)
    and scored together (:func:`evaluate_plans`); starts whose first solution is one
    plan (on the last segments most of the fan converges to one or two) are aimed and
    scored once.
    """
    prefix = (np.asarray(prefix_rot, dtype=np.float64), np.asarray(prefix_len, dtype=np.float64))
    phis = fan_angles(problem.candidates)
    guesses = np.zeros((len(phis), len(remaining)))
    guesses[:, 0] = phis
    leader: list[int] = []

    def once(plans: list[tuple[FloatArray, FloatArray]]) -> list[int]:
        first: dict[bytes, int] = {}
        for j, (rot, lens) in enumerate(plans):
            leader.append(first.setdefault(plan_key(rot, lens), j))
        return sorted(set(leader))

    offsets = np.zeros((len(phis), 3))
    # a duty-cycled plan's remaining segments are solved and scored at their curvatures
    ahead = None if curvatures is None else np.asarray(curvatures)[len(prefix[0]) :]
    plans = yield from aimed_plans(
        problem, predictor, T_k, prefix, remaining, upper, guesses, aim, offsets, once, ahead
    )
    rows = sorted(set(leader))
    scores = score_plans(problem, predictor, [plans[j] for j in rows], None, curvatures)
    evaluations = dict(zip(rows, scores, strict=True))
    yield
    scored = []
    for j in leader:
        (rot, lens), ev = plans[j], evaluations[j]
        feasible = ev.residual_mm <= problem.tolerance_mm and np.isfinite(ev.cost)
        cand = Candidate(rot, lens, ev.cost, ev.residual_mm, bool(feasible), curvatures)
        scored.append((cand, ev))
    return scored
