"""Aiming: inverse kinematics at the target where the plan's own insertion moves it.

From a tip frame, R rows of guesses are solved together
(:func:`~needlesteer.kinematics.inverse_kinematics_many`) for the whole plans whose tip
ends at an offset from the predicted target; each plan's insertion moves the target, so
each row is re-aimed where its predictor puts the target, until the aim settles (within
5 % of the tolerance) or ``_AIM_ITERATIONS`` rounds (at once for a still tissue). Cost
per round: one batched solve (tens of O(n) evaluations per row) and one ``predict`` per
row still moving. A duty-cycled last segment is aimed in closed form instead
(:func:`last_arc_aimed`). The work is a generator, one round per ``next()``, so that a real-time
caller spreads it over its frames; :func:`drained` runs such a generator at once.
"""

from __future__ import annotations

from collections.abc import Callable, Generator
from typing import TypeVar

import numpy as np

from needlesteer.duty_cycle import arc_to_point
from needlesteer.kinematics import forward_kinematics, inverse_kinematics_many, wrap_angle
from needlesteer.planning.predictor import MarkerPredictor
from needlesteer.planning.problem import PlanningProblem
from needlesteer.planning.sizing import MIN_LAST_MM
from needlesteer.se3 import FloatArray

__all__ = ["Plan", "aimed_plans", "drained", "last_arc_aimed"]

_T = TypeVar("_T")
_AIM_ITERATIONS = 4  # inverse kinematics re-aimed at the predicted target, at most

Plan = tuple[FloatArray, FloatArray, FloatArray]
"""A plan's turns, arc lengths and curvatures, (n,) each."""


def aimed_plans(
    problem: PlanningProblem,
    predictor: MarkerPredictor,
    T_k: FloatArray,
    prefix: tuple[FloatArray, FloatArray],
    remaining: FloatArray,
    upper: float,
    guesses: FloatArray,
    goal: FloatArray,
    offsets: FloatArray,
    once: Callable[[list[tuple[FloatArray, FloatArray]]], list[int]] | None = None,
    curvatures: FloatArray | None = None,
) -> Generator[None, None, list[tuple[FloatArray, FloatArray]]]:
    """The whole plans (one per row of ``guesses`` (R, n) and ``offsets`` (R, 3)) whose
    tip ends at its offset from where its insertion moves the target (first expected at
    ``goal``): inverse kinematics from ``T_k``, re-aimed as the target moves, until each
    aim settles (at once for a still tissue); the rows are solved together, one round per
    ``next()``. ``once``, given the first solutions, names the rows to go on with (the
    fan: one of the starts that reached the same plan); the others keep them.
    ``curvatures`` (len(remaining),): the remaining segments' (duty-cycled ones below the
    needle's); the needle's by default."""
    goals = np.repeat(np.asarray(goal, dtype=np.float64)[None], len(guesses), axis=0)
    guess = np.asarray(guesses, dtype=np.float64).copy()
    plans: list[tuple[FloatArray, FloatArray]] = [(prefix[0], prefix[1])] * len(guesses)
    rows = list(range(len(guesses)))
    for i in range(_AIM_ITERATIONS):
        sols = inverse_kinematics_many(
            T_k,
            goals[rows] + offsets[rows],
            remaining,
            problem.kappa if curvatures is None else curvatures,
            guess[rows],
            last_length_bounds_mm=(MIN_LAST_MM, upper),
            tol_mm=problem.tolerance_mm,
        )
        for j, sol in zip(rows, sols, strict=True):
            plans[j] = (
                np.concatenate([prefix[0], sol.rotations_rad]),
                np.concatenate([prefix[1], sol.lengths_mm]),
            )
            guess[j] = sol.rotations_rad
        if i == 0 and once is not None:
            rows = once(plans)
        yield
        if i == _AIM_ITERATIONS - 1:
            break
        # each plan's own insertion moves the target: aim where it predicts the target
        going = []
        for j in rows:
            rot, lens = plans[j]
            moved = predictor.predict(rot, lens, np.array([lens.sum()])).final_target_mm
            if np.linalg.norm(moved - goals[j]) > 0.05 * problem.tolerance_mm:
                goals[j] = moved
                going.append(j)
        rows = going
        if not rows:
            break
    return plans


def drained(steps: Generator[None, None, _T]) -> _T:
    """Run a generator of stages to its end; its return value."""
    while True:
        try:
            next(steps)
        except StopIteration as done:
            return done.value


def last_arc_aimed(problem: PlanningProblem, plan: Plan, aim: np.ndarray) -> Plan:
    """The plan's last segment replaced by the one arc to ``aim`` from where it starts
    (unchanged where no arc within the needle's curvature and length reaches it)."""
    rot, lens, bends = plan
    frames = forward_kinematics(problem.T_world_start, rot[:-1], lens[:-1], bends[:-1])
    arc = arc_to_point(frames[-1], aim, problem.kappa)
    room = problem.needle_length_mm - float(lens[:-1].sum())
    if arc is None or not 0.0 < arc.length_mm <= room:
        return plan
    turn = float(wrap_angle(arc.phi_rad))
    return (
        np.append(rot[:-1], turn),
        np.append(lens[:-1], arc.length_mm),
        np.append(bends[:-1], arc.curvature_per_mm),
    )
