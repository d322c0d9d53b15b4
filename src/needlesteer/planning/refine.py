"""Refinement for ``aim = "cost"``: the chosen plan may end off the target to lower eq. 17.

Inverse kinematics aims every candidate at the predicted target exactly; but where an
obstacle lies within d0 the general insertion error (eq. 17) is often lower for a path
that passes it wider and ends a little off the target, within the end constraint. The
refinement minimises eq. 17 under that constraint, the end bound being ``_AIM_SHARE`` of
the tolerance (the rest is left for execution), or the exact aim's own residual where
that is larger: first coarsely, for the side, with ``_RING`` aims at the bound around
the target across the tip's final heading; then a local descent (SLSQP) over the
remaining turns and the last arc from the cheapest of those and the exact plan. The
cheapest plan wins, the exact aim included, so a refined plan never costs more.

Cost per rolling step: ``_RING`` aimed plans and their evaluations, then one batch of
n - k + 2 evaluations (a point and its forward differences) for each point SLSQP visits,
at most ``_DESCENT_ITERATIONS`` iterations.
"""

from __future__ import annotations

import warnings

import numpy as np

from needlesteer.kinematics import forward_kinematics
from needlesteer.planning.aiming import aimed_plans, drained
from needlesteer.planning.objective import Evaluation, score_plans
from needlesteer.planning.predictor import MarkerPredictor
from needlesteer.planning.problem import PlanningProblem
from needlesteer.planning.result import Candidate
from needlesteer.planning.sizing import MIN_LAST_MM
from needlesteer.se3 import FloatArray

__all__ = ["descend", "refine"]

_AIM_SHARE = 0.5  # a refined plan may end this share of the tolerance off the target
_RING = 8  # directions the refinement tries at that distance, for the side
_DESCENT_STEP = 1e-5  # forward-difference step of the refinement's gradients, rad and mm
_DESCENT_ITERATIONS = 30
_DESCENT_FTOL = 1e-4  # its stop, in eq. 17's units (the plans it compares differ by 0.01-10)
_DESCENT_MARGIN_MM = 1e-4  # the descent aims this far inside the end bound: its last
# iterates, on the bound to SLSQP's precision, are then within it
_WALL = 1e6  # the descent's cost (above the start's) where a plan collides
_NEAR_MM = 1.0  # the descent scores the obstacles within d0 + this of its start


def refine(
    problem: PlanningProblem,
    predictor: MarkerPredictor,
    T_k: FloatArray,
    prefix_rot: list[float],
    prefix_len: list[float],
    upper: float,
    chosen: tuple[Candidate, Evaluation],
) -> tuple[Candidate, Evaluation]:
    """The chosen plan, allowed to end off the predicted target where that lowers its cost.

    See the module docstring. ``T_k``: the tip frame after the executed prefix
    (``prefix_rot``, ``prefix_len``); ``upper``: the last arc's bound; ``chosen``: the
    fan's cheapest feasible candidate. The ring's aims are taken from the chosen plan's
    final heading; the descent (:func:`descend`) starts from the cheapest of them and
    the exact plan. The earlier steps' exact aims end on the target, so their bound is
    the share; the last step's may not, and a plan left on the bound by the step before
    ends a little beyond it. Where no obstacle is within d0, or with ``aim = "exact"``
    (the paper's), the exact aim stays.
    """
    cand, ev = chosen
    surface = ev.clearance_mm - problem.obstacle_radii_mm
    if (
        problem.aim != "cost"
        or not np.isfinite(ev.cost)
        or not (surface < problem.margins_mm).any()
    ):
        return chosen
    bound = max(_AIM_SHARE * problem.tolerance_mm, ev.residual_mm)
    k = len(prefix_rot)
    prefix = (np.asarray(prefix_rot, dtype=np.float64), np.asarray(prefix_len, dtype=np.float64))
    T_end = forward_kinematics(
        problem.T_world_start, cand.rotations_rad, cand.lengths_mm, problem.kappa
    )[-1]
    across = T_end[:3, :2].T  # two unit directions normal to the final heading
    ring = np.linspace(0.0, 2.0 * np.pi, _RING, endpoint=False)
    # aimed just inside the bound, as the descent is: on it, rounding would decide
    r = bound - _DESCENT_MARGIN_MM
    offsets = r * (np.cos(ring)[:, None] * across[0] + np.sin(ring)[:, None] * across[1])
    guesses = np.repeat(cand.rotations_rad[None, k:], _RING, axis=0)
    remaining = np.asarray(cand.lengths_mm[k:], dtype=np.float64)
    plans = drained(
        aimed_plans(
            problem, predictor, T_k, prefix, remaining, upper, guesses, ev.target_mm, offsets
        )
    )
    tried = [chosen] + [
        (Candidate(rot, lens, e.cost, e.residual_mm, True), e)
        for (rot, lens), e in zip(plans, score_plans(problem, predictor, plans), strict=True)
        if e.residual_mm <= bound and np.isfinite(e.cost)
    ]
    start = min(tried, key=lambda it: it[0].cost)
    tried += descend(problem, predictor, prefix, start, upper, bound)
    return min(tried, key=lambda it: it[0].cost)


def descend(
    problem: PlanningProblem,
    predictor: MarkerPredictor,
    prefix: tuple[FloatArray, FloatArray],
    start: tuple[Candidate, Evaluation],
    upper: float,
    bound: float,
) -> list[tuple[Candidate, Evaluation]]:
    """A local minimum of eq. 17 near ``start``, ending within ``bound`` of the target.

    The variables are the turns after the executed ``prefix`` and the last arc (in
    [``MIN_LAST_MM``, ``upper``]); the middle arcs stay. SLSQP
    (:func:`scipy.optimize.minimize`), with the cost's and the residual's gradients by
    forward differences: a point and its neighbours are scored in one batch, which costs
    little more than the point alone. The last arc's difference is taken on the side that
    keeps the depth within its bound and between the same two of eq. 17's depth samples
    (a sample more adds its epsilon: a jump, not a slope). Only the obstacles within
    d0 + ``_NEAR_MM`` of the start are scored while it descends (the others add nothing to
    eq. 17 unless the path comes within d0 of them). Returns the cheapest plan it saw
    within ``bound``, scored against all the obstacles, or nothing if it found none
    cheaper than the start (or that plan hits a far obstacle).
    """
    if upper <= MIN_LAST_MM:
        return []
    descent = _Descent(problem, predictor, prefix, start, upper, bound)
    from scipy.optimize import minimize  # aim cost only: scipy.optimize loads slowly

    with warnings.catch_warnings():
        # SLSQP may step an ulp past the last arc's bound; scipy clips it back and says so
        warnings.filterwarnings("ignore", "Values in x were outside bounds", RuntimeWarning)
        minimize(
            lambda x: descent.batch(x)[:2],
            descent.x0,
            jac=True,
            method="SLSQP",
            bounds=[(None, None)] * (len(descent.x0) - 1) + [(MIN_LAST_MM, upper)],
            constraints=[
                {
                    "type": "ineq",
                    "fun": lambda x: bound - _DESCENT_MARGIN_MM - descent.batch(x)[2],
                    "jac": lambda x: -descent.batch(x)[3],
                }
            ],
            options={"maxiter": _DESCENT_ITERATIONS, "ftol": _DESCENT_FTOL},
        )
    if descent.best[1] is descent.x0:
        return []
    rot, lens = descent.plan(descent.best[1])
    [e] = score_plans(problem, predictor, [(rot, lens)])
    if not np.isfinite(e.cost):
        return []  # a far obstacle, not scored while it descended, is hit
    return [(Candidate(rot, lens, e.cost, e.residual_mm, True), e)]


class _Descent:
    """The state of one :func:`descend`: its variables x (the turns after the prefix and
    the last arc), the scored batches by point, and the cheapest point within the bound.

    ``batch(x)`` is (cost - the start's cost, its gradient, the residual, its gradient)
    at x, by forward differences from one scored batch of x and its neighbours.
    """

    def __init__(
        self,
        problem: PlanningProblem,
        predictor: MarkerPredictor,
        prefix: tuple[FloatArray, FloatArray],
        start: tuple[Candidate, Evaluation],
        upper: float,
        bound: float,
    ):
        cand, ev = start
        k = len(prefix[0])
        self.problem, self.predictor, self.prefix = problem, predictor, prefix
        self.upper, self.bound, self.start_cost = upper, bound, cand.cost
        self.middle = np.asarray(cand.lengths_mm[k:-1], dtype=np.float64)
        self.before = float(prefix[1].sum() + self.middle.sum())  # the depth before the last arc
        self.x0 = np.append(cand.rotations_rad[k:], cand.lengths_mm[-1])
        self.near = np.flatnonzero(
            ev.clearance_mm - problem.obstacle_radii_mm < problem.margins_mm + _NEAR_MM
        )
        self.batches: dict[bytes, tuple[float, FloatArray, float, FloatArray]] = {}
        self.best: tuple[float, FloatArray] = (0.0, self.x0)

    def plan(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """The whole plan (turns, arcs) of the point x."""
        return np.concatenate([self.prefix[0], x[:-1]]), np.concatenate(
            [self.prefix[1], self.middle, x[-1:]]
        )

    def batch(self, x: FloatArray) -> tuple[float, FloatArray, float, FloatArray]:
        """The cost and residual at x and their gradients (cached by point)."""
        key = x.tobytes()
        if key not in self.batches:
            spacing = self.problem.cost.sample_spacing_mm
            h = np.full(len(x), _DESCENT_STEP)
            depth = self.before + x[-1]
            if x[-1] + h[-1] > self.upper or (depth + h[-1]) // spacing != depth // spacing:
                h[-1] = -h[-1]
            points = [self.plan(p) for p in [x, *(x + np.diag(h))]]
            evs = score_plans(self.problem, self.predictor, points, self.near)
            cost = np.array([e.cost for e in evs]) - self.start_cost
            res = np.array([e.residual_mm for e in evs])
            if np.isfinite(cost[0]) and res[0] <= self.bound and cost[0] < self.best[0]:
                self.best = (cost[0], x.copy())
            if np.isfinite(cost).all():
                self.batches[key] = (
                    cost[0],
                    (cost[1:] - cost[0]) / h,
                    res[0],
                    (res[1:] - res[0]) / h,
                )
            else:  # a collision at or next to x: a wall the line search backs off from
                self.batches[key] = (_WALL, np.zeros(len(x)), res[0], (res[1:] - res[0]) / h)
        return self.batches[key]
