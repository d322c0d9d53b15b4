"""The candidate-fan rolling planner of the paper's section 3.4 (Figures 7-9, eqs. 17-20).

Algorithm, for a marker predictor P (the identity for the static planner):

1. Segment counts tried: n_0 (the scenario's nominal segments), then 2 j n_0 for
   j = 1, 2, ... while at most ``max_segments`` (50): 3, 6, 12, 18, ... (paper 3.4.2). The
   nominal lengths for 2 j n_0 segments split each nominal segment into 2 j equal parts, so
   lengths never grow along the plan (l_{k-1} >= l_k). They are then fitted to the
   target's depth (with a 1 % + tolerance margin): cut after the segment the tip stops in
   when the target is shallower (a target at 60 mm with 3 x 33.33 mm uses 2 segments; a
   last part under twice the margin is dropped, the kept ones stretched), or scaled up
   together when it is deeper. The last segment may only be shortened (bounds
   (0, l_n]), which keeps the order, and the depth within the needle's length.
2. For one count n, the rolling loop (online rolling prediction, 3.4.1): at step k the
   executed prefix (turns phi_1..phi_{k-1}) fixes the tip frame. From M initial values of
   the next relative turn spread uniformly over the full turn, [-180, 180] deg with both
   ends (M = 21: 18 deg apart, as the paper's Figure 9; the two ends are the same turn, so
   M values give M - 1 distinct starts), and the later turns starting at 0
   relative (the IK nudges such a planar guess off its plane), inverse kinematics gives M
   paths from the tip to the predicted target. Each whole path (prefix + candidate) is
   scored by the general insertion error summed over samples every ``sample_spacing_mm``
   of insertion depth (eq. 17), against the markers P predicts for that path. The
   cheapest candidate that meets the end constraint (final tip within the tolerance of the
   predicted final target, no collision) gives phi_k; the needle advances one segment;
   the predicted target of the chosen path becomes the next aim; repeat. With
   ``aim = "cost"`` the chosen candidate is first refined (:func:`_refine`): it may end off
   the target, within half the tolerance (or the exact aim's own miss, if larger), where
   that lowers its eq. 17 cost (a ring of offset aims for the side, then SLSQP over the
   remaining turns and the last arc).
3. If at some step no candidate meets the end constraint, the next count is tried. When
   every count fails, the result is the closest plan found, with status ``infeasible``
   (or ``collision``) and the reason: the reachability analysis of
   :mod:`needlesteer.reachability` (dead zone, out of reach) when it applies.

Cost: a count of n segments runs n steps of M inverse-kinematics solves (tens of O(n)
evaluations each, up to 4 rounds as the aim follows the predicted target) and M cost
evaluations (O(S K) for S depth samples and K fixed obstacles; O(S^2 K) for moving ones,
pruned); with ``aim = "cost"``, 8 aimed and scored plans per step and a local descent of
11-21 batches of n - k + 2 scored plans. The M candidates of a step are solved together
and scored together (one batch of numpy calls each, where one at a time paid each
call's overhead M times). The static plan of the paper phantom is 3 x 21 solves.
"""

from __future__ import annotations

import logging
import warnings
from collections.abc import Callable, Generator, Sequence
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
from numpy.typing import ArrayLike

from needlesteer.cost import (
    CostParameters,
    chord_to_arc_mm,
    epsilon,
    interval_clearance,
    prefix_clearance,
    prefix_clearances,
)
from needlesteer.kinematics import (
    forward_kinematics,
    inverse_kinematics_many,
    positions_at_depths,
    positions_at_depths_many,
)
from needlesteer.planning.predictor import MarkerPredictor, StaticPredictor, interpolate_rows
from needlesteer.planning.result import Candidate, ClearanceMethod, PlanResult, Status
from needlesteer.reachability import Reachability, lengths_to_depth, reachability
from needlesteer.scenario import Scenario
from needlesteer.se3 import FloatArray, inv

__all__ = [
    "Evaluation",
    "PlanningProblem",
    "evaluate_plan",
    "evaluate_plans",
    "fan_step",
    "fan_step_steps",
    "plan_clearance",
    "plan_fan",
    "plan_static",
]

log = logging.getLogger(__name__)
_T = TypeVar("_T")

_MIN_LAST_MM = 1e-3
_AIM_ITERATIONS = 4  # inverse kinematics re-aimed at the predicted target, at most
_AIM_SHARE = 0.5  # a refined plan may end this share of the tolerance off the target
_RING = 8  # directions the refinement tries at that distance, for the side
_DESCENT_STEP = 1e-5  # forward-difference step of the refinement's gradients, rad and mm
_DESCENT_ITERATIONS = 30
_DESCENT_FTOL = 1e-4  # its stop, in eq. 17's units (the plans it compares differ by 0.01-10)
_DESCENT_MARGIN_MM = 1e-4  # the descent aims this far inside the end bound: its last
# iterates, on the bound to SLSQP's precision, are then within it
_WALL = 1e6  # the descent's cost (above the start's) where a plan collides
_NEAR_MM = 1.0  # the descent scores the obstacles within d0 + this of its start
_ROUNDING_MM = 1e-7  # a reported clearance's bound, less this: more than its rounding


@dataclass(frozen=True)
class PlanningProblem:
    """What the fan planner needs from a scenario, in the code's units (mm, rad, 1/mm)."""

    T_world_start: FloatArray
    kappa: float
    target_mm: FloatArray
    obstacle_names: tuple[str, ...]
    obstacle_radii_mm: FloatArray
    nominal_lengths_mm: FloatArray
    needle_length_mm: float
    needle_radius_mm: float
    tolerance_mm: float
    cost: CostParameters
    candidates: int
    max_segments: int
    aim: str = "exact"

    @classmethod
    def from_scenario(cls, s: Scenario, candidates: int | None = None) -> PlanningProblem:
        """The problem of a (valid) scenario, optionally with another fan size M."""
        return cls(
            T_world_start=s.entry.pose(),
            kappa=s.needle.curvature_per_mm,
            target_mm=np.asarray(s.target.position_mm, dtype=np.float64),
            obstacle_names=tuple(o.name for o in s.obstacles),
            obstacle_radii_mm=s.obstacle_radii_mm,
            nominal_lengths_mm=np.asarray(s.insertion.segment_lengths_mm, dtype=np.float64),
            needle_length_mm=s.needle.length_mm,
            needle_radius_mm=s.needle.radius_mm,
            tolerance_mm=s.tolerance_mm,
            cost=s.cost,
            candidates=s.planner.candidates if candidates is None else candidates,
            max_segments=s.planner.max_segments,
            aim=s.planner.aim,
        )


@dataclass(frozen=True)
class Evaluation:
    """A whole plan scored against the markers a predictor gives for it.

    Attributes
    ----------
    cost : float
        Sum of epsilon over the depth samples (eq. 17); inf on a collision.
    residual_mm : float
        Final tip to final target.
    clearance_mm : ndarray, shape (K,)
        Minimum axis-to-centre distance to each obstacle at the depth samples (what the
        planner compares plans by; the obstacles may come closer between the samples:
        :func:`plan_clearance` bounds that).
    tip_mm, target_mm : ndarray, shape (3,)
        Final tip and final (predicted) target.
    """

    cost: float
    residual_mm: float
    clearance_mm: FloatArray
    tip_mm: FloatArray
    target_mm: FloatArray


def evaluate_plan(
    problem: PlanningProblem,
    predictor: MarkerPredictor,
    rotations_rad: FloatArray,
    lengths_mm: FloatArray,
) -> Evaluation:
    """Score a whole plan from the entry: eq. 17's sum of eq. 13 over uniform depth samples."""
    return evaluate_plans(problem, predictor, [rotations_rad], [lengths_mm])[0]


def evaluate_plans(
    problem: PlanningProblem,
    predictor: MarkerPredictor,
    rotations_rad: Sequence[FloatArray],
    lengths_mm: Sequence[FloatArray],
    obstacles: ArrayLike | None = None,
) -> list[Evaluation]:
    """:func:`evaluate_plan` of several plans, their clearances computed together (the
    plans of a fan differ only in their depth's last samples: they are padded with their
    last sample to one count). ``obstacles``: the indices of the obstacles to score (and
    to give clearances for), all by default."""
    kept = (
        np.arange(len(problem.obstacle_names))
        if obstacles is None
        else np.asarray(obstacles, dtype=np.intp)
    )
    spacing = problem.cost.sample_spacing_mm
    sampled = []
    for lens in lengths_mm:
        depth = float(lens.sum())
        uniform = np.append(np.arange(0.0, depth, spacing), depth)
        depths = np.unique(np.concatenate([uniform, np.cumsum(lens)[:-1]]))
        sampled.append((depths, np.isin(depths, uniform)))
    n = max(len(d) for d, _ in sampled)
    k = len(kept)

    def padded(x: FloatArray) -> FloatArray:  # (N_u, ...) -> (n, ...), the last row repeated
        return np.concatenate([x, np.repeat(x[-1:], n - len(x), axis=0)])

    at = np.array([padded(d) for d, _ in sampled])
    # plans of fewer segments end in segments of length 0 (no depth falls in them)
    count = max(len(r) for r in rotations_rad)
    rots, arcs = np.zeros((len(rotations_rad), count)), np.zeros((len(rotations_rad), count))
    for u, (r, ls) in enumerate(zip(rotations_rad, lengths_mm, strict=True)):
        rots[u, : len(r)], arcs[u, : len(ls)] = r, ls
    # padded like the depths: a plan's last point repeated
    points = positions_at_depths_many(problem.T_world_start, rots, arcs, problem.kappa, at)
    rows = []
    for u, (rot, lens) in enumerate(zip(rotations_rad, lengths_mm, strict=True)):
        depths, in_uniform = sampled[u]
        track = predictor.predict(rot, lens, depths)
        rows.append((in_uniform, points[u, : len(depths)], track))
    targets = np.array([padded(np.broadcast_to(t.target_mm, (len(p), 3))) for _, p, t in rows])
    if all(t.obstacles_mm.ndim == 2 for _, _, t in rows):  # still obstacles: a running min
        d_on = np.array([padded(prefix_clearance(p, t.obstacles_mm[kept])) for _, p, t in rows])
    else:
        moving = [
            padded(np.broadcast_to(t.obstacles_mm[..., kept, :], (len(p), k, 3)))
            for _, p, t in rows
        ]
        d_on = prefix_clearances(points, np.array(moving))
    eps = epsilon(
        points,
        targets,
        d_on,
        problem.cost,
        problem.needle_radius_mm,
        problem.obstacle_radii_mm[kept],
    )
    out = []
    for u, (in_uniform, p, track) in enumerate(rows):
        e, d = eps[u, : len(p)], d_on[u, : len(p)]
        cost = float("inf") if np.isinf(e).any() else float(e[in_uniform].sum())
        target = np.asarray(track.final_target_mm, dtype=np.float64)
        out.append(
            Evaluation(
                cost,
                float(np.linalg.norm(p[-1] - target)),
                d.min(axis=0) if k else np.zeros(0),
                p[-1],
                target,
            )
        )
    return out


def plan_clearance(
    problem: PlanningProblem,
    predictor: MarkerPredictor,
    rotations_rad: FloatArray,
    lengths_mm: FloatArray,
) -> tuple[FloatArray, ClearanceMethod]:
    """A lower bound (K,) of each obstacle's clearance over a plan's insertion, and how it
    was found: what a plan reports (the planner scores candidates at the depth samples
    only, :func:`evaluate_plans`).

    The clearance is the minimum, over every instant of the insertion, of the distance
    from the obstacle's centre to the needle's axis inserted so far (its exact arcs),
    the obstacles where ``predictor`` moves them. With a predictor that gives its knots
    (``knots(rotations_rad, lengths_mm)``, :class:`~needlesteer.planning.MarkerKnots`)
    the method is ``"interval-bound"``: the obstacles move linearly between the knots, so
    :func:`~needlesteer.cost.interval_clearance` is exact between them and the needle's
    samples (every ``sample_spacing_mm`` and the segments' ends), on the chords; less
    ``kappa h^2 / 8`` for the arcs (:func:`~needlesteer.cost.chord_to_arc_mm`, h the
    longest interval) and 1e-7 mm for rounding, it is a bound. It is taken twice, the
    smaller kept: over every state the predictor knows in order (the rests' and the
    indentation's included) and over what its ``predict`` says (linear between the
    knots' depths, where a rest's last state stands for the rest). Without knots the
    markers are taken as linear between the needle's samples (``"interval-linear-assumed"``:
    a bound only if they are).

    Cost: :func:`~needlesteer.cost.interval_clearance` of the samples and knots (a few
    hundred on the paper's paths), twice, and one ``knots`` and ``predict`` of the plan.

    Examples
    --------
    A straight needle in the paper phantom, the tissue held still: O5 is 0.6 mm across and
    0.15 mm through the thickness off its line, and the bound is that distance,
    sqrt(0.6^2 + 0.15^2) = 0.618466 mm, less 1e-7 mm.

    >>> from dataclasses import replace
    >>> from needlesteer.scenario import load_scenario
    >>> s = load_scenario("paper-phantom")
    >>> problem = replace(PlanningProblem.from_scenario(s), kappa=0.0)
    >>> still = StaticPredictor(problem.target_mm, s.obstacle_positions_mm)
    >>> clearance, method = plan_clearance(problem, still, np.zeros(1), np.array([90.0]))
    >>> round(float(clearance[4]), 6), method
    (0.618466, 'interval-bound')
    """
    rot = np.asarray(rotations_rad, dtype=np.float64)
    lens = np.asarray(lengths_mm, dtype=np.float64)
    depth = float(lens.sum())
    uniform = np.append(np.arange(0.0, depth, problem.cost.sample_spacing_mm), depth)
    body = np.unique(np.concatenate([uniform, np.cumsum(lens)[:-1]]))
    k = len(problem.obstacle_names)
    knots_of = getattr(predictor, "knots", None)
    tracks: list[tuple[FloatArray, FloatArray]] = []
    method: ClearanceMethod
    if knots_of is None:
        tracks.append((body, predictor.predict(rot, lens, body).obstacles_mm))
        method = "interval-linear-assumed"
    else:
        knots = knots_of(rot, lens)
        q, o = knots.depth_mm, knots.obstacles_mm
        kept = q <= depth
        # every state in order, with the needle's samples between them
        extra = body[~np.isin(body, q[kept])]
        at = np.concatenate([q[kept], extra])
        order = np.argsort(at, kind="stable")  # the knots of one depth keep their order
        rows = np.concatenate([o[kept], interpolate_rows(extra, q, o)])
        tracks.append((at[order], rows[order]))
        # what predict says: linear between the knots' depths
        at = np.unique(np.concatenate([body, q[kept]]))
        tracks.append((at, predictor.predict(rot, lens, at).obstacles_mm))
        method = "interval-bound"
    out = np.full(k, np.inf)
    for at, rows in tracks:
        points = positions_at_depths(problem.T_world_start, rot, lens, problem.kappa, at)
        h = float(np.diff(at).max()) if len(at) > 1 else 0.0
        obstacles = np.broadcast_to(rows, (len(at), k, 3)) if rows.ndim == 2 else rows
        d = interval_clearance(points, obstacles) - chord_to_arc_mm(problem.kappa, h)
        out = np.minimum(out, d - _ROUNDING_MM)
    return np.maximum(out, 0.0), method


def _nominal_lengths(
    problem: PlanningProblem, n: int, base: FloatArray, target_mm: FloatArray
) -> FloatArray:
    """Non-increasing nominal lengths for n segments (n a multiple of the base count).

    Each base segment is split into n / n_0 equal parts. The lengths then just cover the
    target's depth, with a margin: cut where the target is shallower (the tip stops there,
    so later segments are not used and the last one is shortened; a last part shorter than
    twice the margin is dropped and the kept segments stretched to the depth instead), or
    scaled up together where it is deeper, within the needle's length.
    """
    lengths = np.repeat(base / (n // len(base)), n // len(base))
    q = (inv(problem.T_world_start) @ np.append(target_mm, 1.0))[:3]
    axial, radial = max(float(q[2]), 1e-9), float(np.hypot(q[0], q[1]))
    needed = min(
        problem.needle_length_mm,
        1.01 * (axial + radial * radial / (2.0 * axial)) + problem.tolerance_mm,
    )
    if lengths.sum() < needed:
        return lengths * needed / lengths.sum()
    cut = lengths_to_depth(lengths, needed)
    if len(cut) > 1 and cut[-1] < 2.0 * (needed - axial - radial * radial / (2.0 * axial)):
        # a sliver of a last segment cannot take up the margin (it may only be shortened,
        # and the tip could not stop short enough): end on the segment before instead,
        # the kept segments stretched together to the depth
        kept = lengths[: len(cut) - 1]
        return kept * needed / kept.sum()
    return cut


@dataclass(frozen=True)
class _Attempt:
    status: Status
    best: Candidate
    evaluation: Evaluation
    fan: tuple[Candidate, ...]
    steps: int


def _fan_angles(m: int) -> FloatArray:
    """M initial turns over the full turn, both ends included (paper eq. 20)."""
    return np.linspace(-np.pi, np.pi, m)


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
    return _drained(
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
    phis = _fan_angles(problem.candidates)
    guesses = np.zeros((len(phis), len(remaining)))
    guesses[:, 0] = phis
    leader: list[int] = []

    def once(plans: list[tuple[FloatArray, FloatArray]]) -> list[int]:
        first: dict[bytes, int] = {}
        for j, (rot, lens) in enumerate(plans):
            leader.append(first.setdefault(_plan_key(rot, lens), j))
        return sorted(set(leader))

    offsets = np.zeros((len(phis), 3))
    plans = yield from _aimed(
        problem, predictor, T_k, prefix, remaining, upper, guesses, aim, offsets, once
    )
    rows = sorted(set(leader))
    evaluations = dict(
        zip(rows, _scored(problem, predictor, [plans[j] for j in rows]), strict=True)
    )
    yield
    scored = []
    for j in leader:
        (rot, lens), ev = plans[j], evaluations[j]
        feasible = ev.residual_mm <= problem.tolerance_mm and np.isfinite(ev.cost)
        scored.append((Candidate(rot, lens, ev.cost, ev.residual_mm, bool(feasible)), ev))
    return scored


def _aimed(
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
) -> Generator[None, None, list[tuple[FloatArray, FloatArray]]]:
    """The whole plans (one per row of ``guesses`` (R, n) and ``offsets`` (R, 3)) whose
    tip ends at its offset from where its insertion moves the target (first expected at
    ``goal``): inverse kinematics from ``T_k``, re-aimed as the target moves, until each
    aim settles (at once for a still tissue); the rows are solved together, one round per
    ``next()``. ``once``, given the first solutions, names the rows to go on with (the
    fan: one of the starts that reached the same plan); the others keep them."""
    goals = np.repeat(np.asarray(goal, dtype=np.float64)[None], len(guesses), axis=0)
    guess = np.asarray(guesses, dtype=np.float64).copy()
    plans: list[tuple[FloatArray, FloatArray]] = [(prefix[0], prefix[1])] * len(guesses)
    rows = list(range(len(guesses)))
    for i in range(_AIM_ITERATIONS):
        sols = inverse_kinematics_many(
            T_k,
            goals[rows] + offsets[rows],
            remaining,
            problem.kappa,
            guess[rows],
            last_length_bounds_mm=(_MIN_LAST_MM, upper),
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


def _drained(steps: Generator[None, None, _T]) -> _T:
    """Run a generator of stages to its end; its return value."""
    while True:
        try:
            next(steps)
        except StopIteration as done:
            return done.value


def _refine(
    problem: PlanningProblem,
    predictor: MarkerPredictor,
    T_k: FloatArray,
    prefix_rot: list[float],
    prefix_len: list[float],
    upper: float,
    chosen: tuple[Candidate, Evaluation],
) -> tuple[Candidate, Evaluation]:
    """The chosen plan, allowed to end off the predicted target where that lowers its cost.

    Inverse kinematics aims every candidate at the predicted target exactly; but where an
    obstacle lies within d0 the general insertion error (eq. 17) is often lower for a path
    that passes it wider and ends a little off the target, within the end constraint.
    With ``aim = "cost"`` the planner minimises eq. 17 under that constraint, the end
    bound being ``_AIM_SHARE`` of the tolerance (the rest is left for execution), or the
    exact aim's own residual where that is larger. First coarsely, for the side: from the
    chosen plan it aims at ``_RING`` offsets at the bound around the target, across the
    tip's final heading. Then from the cheapest of those and the exact plan, a local
    descent over the remaining turns and the last arc (:func:`_descend`). The earlier
    steps' exact aims end on the target, so their bound is the share; the last step's may
    not, and a plan left on the bound by the step before ends a little beyond it (0.29
    and 0.31 mm on the paper scenarios, for 0.25). The cheapest plan wins, the exact
    aim included, so a refined plan never costs more. Where no obstacle is within d0, or
    with ``aim = "exact"`` (the paper's), the exact aim stays. Cost per rolling step:
    ``_RING`` aimed plans and their evaluations, then one batch of n - k + 2 evaluations
    for each point SLSQP visits (11-21 on the paper scenarios, at most
    ``_DESCENT_ITERATIONS`` iterations).
    """
    cand, ev = chosen
    surface = ev.clearance_mm - problem.obstacle_radii_mm
    if (
        problem.aim != "cost"
        or not np.isfinite(ev.cost)
        or not (surface < problem.cost.d0_mm).any()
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
    plans = _drained(
        _aimed(problem, predictor, T_k, prefix, remaining, upper, guesses, ev.target_mm, offsets)
    )
    tried = [chosen] + [
        (Candidate(rot, lens, e.cost, e.residual_mm, True), e)
        for (rot, lens), e in zip(plans, _scored(problem, predictor, plans), strict=True)
        if e.residual_mm <= bound and np.isfinite(e.cost)
    ]
    start = min(tried, key=lambda it: it[0].cost)
    tried += _descend(problem, predictor, prefix, start, upper, bound)
    return min(tried, key=lambda it: it[0].cost)


def _descend(
    problem: PlanningProblem,
    predictor: MarkerPredictor,
    prefix: tuple[FloatArray, FloatArray],
    start: tuple[Candidate, Evaluation],
    upper: float,
    bound: float,
) -> list[tuple[Candidate, Evaluation]]:
    """A local minimum of eq. 17 near ``start``, ending within ``bound`` of the target.

    The variables are the turns after the executed ``prefix`` and the last arc (in
    [``_MIN_LAST_MM``, ``upper``]); the middle arcs stay. SLSQP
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
    if upper <= _MIN_LAST_MM:
        return []
    cand, ev = start
    k = len(prefix[0])
    middle = np.asarray(cand.lengths_mm[k:-1], dtype=np.float64)
    before = float(prefix[1].sum() + middle.sum())  # the depth before the last arc
    spacing = problem.cost.sample_spacing_mm
    x0 = np.append(cand.rotations_rad[k:], cand.lengths_mm[-1])
    near = np.flatnonzero(
        ev.clearance_mm - problem.obstacle_radii_mm < problem.cost.d0_mm + _NEAR_MM
    )
    batches: dict[bytes, tuple[float, FloatArray, float, FloatArray]] = {}
    best: tuple[float, FloatArray] = (0.0, x0)

    def plan(x: FloatArray) -> tuple[FloatArray, FloatArray]:
        return np.concatenate([prefix[0], x[:-1]]), np.concatenate([prefix[1], middle, x[-1:]])

    def batch(x: FloatArray) -> tuple[float, FloatArray, float, FloatArray]:
        nonlocal best
        key = x.tobytes()
        if key not in batches:
            h = np.full(len(x), _DESCENT_STEP)
            depth = before + x[-1]
            if x[-1] + h[-1] > upper or (depth + h[-1]) // spacing != depth // spacing:
                h[-1] = -h[-1]
            evs = _scored(problem, predictor, [plan(p) for p in [x, *(x + np.diag(h))]], near)
            cost = np.array([e.cost for e in evs]) - cand.cost
            res = np.array([e.residual_mm for e in evs])
            if np.isfinite(cost[0]) and res[0] <= bound and cost[0] < best[0]:
                best = (cost[0], x.copy())
            if np.isfinite(cost).all():
                batches[key] = (cost[0], (cost[1:] - cost[0]) / h, res[0], (res[1:] - res[0]) / h)
            else:  # a collision at or next to x: a wall the line search backs off from
                batches[key] = (_WALL, np.zeros(len(x)), res[0], (res[1:] - res[0]) / h)
        return batches[key]

    from scipy.optimize import minimize  # aim cost only: scipy.optimize loads slowly

    with warnings.catch_warnings():
        # SLSQP may step an ulp past the last arc's bound; scipy clips it back and says so
        warnings.filterwarnings("ignore", "Values in x were outside bounds", RuntimeWarning)
        minimize(
            lambda x: batch(x)[:2],
            x0,
            jac=True,
            method="SLSQP",
            bounds=[(None, None)] * (len(x0) - 1) + [(_MIN_LAST_MM, upper)],
            constraints=[
                {
                    "type": "ineq",
                    "fun": lambda x: bound - _DESCENT_MARGIN_MM - batch(x)[2],
                    "jac": lambda x: -batch(x)[3],
                }
            ],
            options={"maxiter": _DESCENT_ITERATIONS, "ftol": _DESCENT_FTOL},
        )
    if best[1] is x0:
        return []
    rot, lens = plan(best[1])
    [e] = _scored(problem, predictor, [(rot, lens)])
    if not np.isfinite(e.cost):
        return []  # a far obstacle, not scored while it descended, is hit
    return [(Candidate(rot, lens, e.cost, e.residual_mm, True), e)]


def _scored(
    problem: PlanningProblem,
    predictor: MarkerPredictor,
    plans: Sequence[tuple[FloatArray, FloatArray]],
    obstacles: ArrayLike | None = None,
) -> list[Evaluation]:
    """:func:`evaluate_plans` of (turns, arcs) pairs."""
    return evaluate_plans(
        problem, predictor, [p[0] for p in plans], [p[1] for p in plans], obstacles
    )


def _plan_key(rot: FloatArray, lens: FloatArray) -> bytes:
    """Two plans with this key are the same: turns modulo a full turn to 1e-6 rad, arcs to
    1e-6 mm (what inverse kinematics from different starts agrees to)."""
    key = np.round(np.concatenate([np.angle(np.exp(1j * rot)), lens]), 6)
    return (key + 0.0).tobytes()  # + 0.0: -0.0 and 0.0 are one key


def _roll(problem: PlanningProblem, predictor: MarkerPredictor, nominal: FloatArray) -> _Attempt:
    """The rolling loop for one segment count."""
    n = len(nominal)
    prefix_rot: list[float] = []
    prefix_len: list[float] = []
    # a predictor that caches the executed prefix's tissue state is told where each step
    # starts (the rolling tissue predictor); the others see whole plans only
    begin = getattr(predictor, "begin_step", None)
    if begin is not None:
        begin(np.zeros(0), np.zeros(0), float(nominal[0]))
    aim = predictor.predict(np.zeros(n), nominal, np.array([nominal.sum()])).final_target_mm
    first_fan: tuple[Candidate, ...] = ()
    chosen: tuple[Candidate, Evaluation] | None = None
    for k in range(n):
        T_k = forward_kinematics(problem.T_world_start, prefix_rot, prefix_len, problem.kappa)[-1]
        remaining = nominal[k:]
        room = problem.needle_length_mm - sum(prefix_len) - float(remaining[:-1].sum())
        upper = min(float(remaining[-1]), room)
        if begin is not None and k > 0:
            longest = float(remaining[0]) if len(remaining) > 1 else upper
            begin(np.asarray(prefix_rot), np.asarray(prefix_len), longest)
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
            return _Attempt(status, cand, ev, first_fan, k + 1)
        chosen = min(feasible, key=lambda it: it[0].cost)
        chosen = _refine(problem, predictor, T_k, prefix_rot, prefix_len, upper, chosen)
        cand = chosen[0]
        prefix_rot.append(float(cand.rotations_rad[k]))
        prefix_len.append(float(cand.lengths_mm[k]))
        aim = chosen[1].target_mm
    assert chosen is not None
    return _Attempt("reached", chosen[0], chosen[1], first_fan, n)


def _segment_counts(n0: int, max_segments: int) -> list[int]:
    """n_0, then 2 j n_0 for j = 1, 2, ... up to the cap (paper 3.4.2)."""
    counts = [n0]
    j = 1
    while 2 * j * n0 <= max_segments:
        counts.append(2 * j * n0)
        j += 1
    return counts


def plan_fan(
    problem: PlanningProblem,
    predictor: MarkerPredictor,
    *,
    planner: str,
    n_segments: int | None = None,
    length_target_mm: FloatArray | None = None,
) -> PlanResult:
    """Plan with the candidate fan and a marker predictor; see the module docstring.

    Parameters
    ----------
    problem : PlanningProblem
    predictor : MarkerPredictor
        Where the markers will be for a candidate plan.
    planner : str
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
    counts = _segment_counts(len(base), problem.max_segments)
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
    tried: list[int] = []
    best: _Attempt | None = None
    rank = {"reached": 0, "collision": 1, "infeasible": 2}
    for n in counts:
        goal = problem.target_mm if length_target_mm is None else length_target_mm
        nominal = _nominal_lengths(problem, n, base, np.asarray(goal, dtype=np.float64))
        if tried and len(nominal) == tried[-1]:
            continue  # a shallow target: this count gives the same segments as the last
        tried.append(len(nominal))
        attempt = _roll(problem, predictor, nominal)
        if best is None or (rank[attempt.status], attempt.best.residual_mm) < (
            rank[best.status],
            best.best.residual_mm,
        ):
            best = attempt
        if attempt.status == "reached":
            break
    assert best is not None
    reason = _reason(problem, best, tried, reach)
    ev = best.evaluation
    # the chosen plan's clearance, between the samples too (a rolling predictor is where
    # the last attempt left it: for a plan that reached, at its last step, whose
    # prediction its cost came from; another plan it simulates in full)
    clearance, method = plan_clearance(
        problem, predictor, best.best.rotations_rad, best.best.lengths_mm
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
    )


def _reason(problem: PlanningProblem, best: _Attempt, tried: list[int], reach: Reachability) -> str:
    counts = ", ".join(str(n) for n in tried)
    if best.status == "reached":
        if len(tried) == 1:
            return ""
        return (
            f"{tried[0]} segments could not meet the end constraint; the segment count was "
            f"raised (tried {counts}) and {tried[-1]} segments reach the target"
        )
    if best.status == "collision":
        worst = min(zip(best.evaluation.clearance_mm, problem.obstacle_names, strict=True))
        return (
            f"every candidate that reaches the target hits an obstacle (closest plan passes "
            f"{worst[0]:.3g} mm from {worst[1]!r}; tried {counts} segments)"
        )
    why = (
        reach.reason
        if not reach.reachable
        else (f"no candidate ended within {problem.tolerance_mm:g} mm of the target")
    )
    if not reach.more_segments_may_help:
        why += "; more segments cannot help"
    return f"{why} (tried {counts} segments; best plan ends {best.best.residual_mm:.3g} mm away)"


def plan_static(
    scenario: Scenario, *, n_segments: int | None = None, candidates: int | None = None
) -> PlanResult:
    """The traditional planner: the fan planner with the tissue held still.

    Examples
    --------
    >>> from needlesteer.scenario import load_scenario
    >>> result = plan_static(load_scenario("paper-phantom"))
    >>> result.status, result.target_error_mm <= 0.5
    ('reached', True)
    """
    problem = PlanningProblem.from_scenario(scenario, candidates)
    predictor = StaticPredictor(problem.target_mm, scenario.obstacle_positions_mm)
    return plan_fan(problem, predictor, planner="static", n_segments=n_segments)
