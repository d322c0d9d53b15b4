"""The planner's objective: a whole plan scored by eq. 17, and its clearance bounded.

:func:`evaluate_plans` scores plans from the entry against the markers a predictor gives
for each: eq. 17, the general insertion error of eq. 13 (:mod:`needlesteer.cost`) summed
over depth samples every ``sample_spacing_mm`` of insertion, the segments' ends added for
the clearance (a plan's clearance is taken on the exact arcs, sampled). Plans of a fan
are scored together: their samples padded to one count, the tips of all of them in one
:func:`~needlesteer.kinematics.positions_at_depths_many`, the clearances in one
:func:`~needlesteer.cost.prefix_clearance` (still markers, a running minimum: O(S K) for
S samples and K obstacles) or :func:`~needlesteer.cost.prefix_clearances` (moving ones,
pruned: O(S^2 K / B) and the few close segments exactly). A collision is an infinite
cost.

:func:`plan_clearance` bounds a chosen plan's clearance from below over the whole
insertion, between the samples too (:func:`~needlesteer.cost.interval_clearance`), from
the predictor's knots where it gives them (:class:`~needlesteer.planning.predictor.KnotPredictor`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from needlesteer.anatomy import polyline_clearance, prefix_distances
from needlesteer.anatomy.moving import moving_polyline_clearance, moving_prefix_distances
from needlesteer.cost import (
    chord_to_arc_mm,
    epsilon,
    interval_clearance,
    prefix_clearance,
    prefix_clearances,
)
from needlesteer.kinematics import positions_at_depths, positions_at_depths_many
from needlesteer.planning.predictor import (
    KnotPredictor,
    MarkerPredictor,
    MarkerTrack,
    interpolate_rows,
)
from needlesteer.planning.problem import PlanningProblem
from needlesteer.planning.result import ClearanceMethod
from needlesteer.se3 import FloatArray

__all__ = ["Evaluation", "evaluate_plan", "evaluate_plans", "plan_clearance", "score_plans"]

_ROUNDING_MM = 1e-7  # a reported clearance's bound, less this: more than its rounding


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
    curvatures: FloatArray | None = None,
) -> Evaluation:
    """Score a whole plan from the entry: eq. 17's sum of eq. 13 over uniform depth samples
    (``curvatures``: each segment's, duty-cycled; the needle's by default)."""
    bends = None if curvatures is None else [curvatures]
    return evaluate_plans(problem, predictor, [rotations_rad], [lengths_mm], curvatures=bends)[0]


def evaluate_plans(
    problem: PlanningProblem,
    predictor: MarkerPredictor,
    rotations_rad: Sequence[FloatArray],
    lengths_mm: Sequence[FloatArray],
    obstacles: ArrayLike | None = None,
    curvatures: Sequence[FloatArray] | None = None,
) -> list[Evaluation]:
    """:func:`evaluate_plan` of several plans, their clearances computed together (the
    plans of a fan differ only in their depth's last samples: they are padded with their
    last sample to one count). ``obstacles``: the indices of the obstacles to score (and
    to give clearances for), all by default; ``curvatures``: each plan's per segment (the
    needle's by default)."""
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
    bends = np.full((len(rotations_rad), count), problem.kappa)
    for u, (r, ls) in enumerate(zip(rotations_rad, lengths_mm, strict=True)):
        rots[u, : len(r)], arcs[u, : len(ls)] = r, ls
        if curvatures is not None:
            bends[u, : len(ls)] = curvatures[u]
    # padded like the depths: a plan's last point repeated
    points = positions_at_depths_many(problem.T_world_start, rots, arcs, bends, at)
    rows = []
    for u, (rot, lens) in enumerate(zip(rotations_rad, lengths_mm, strict=True)):
        depths, in_uniform = sampled[u]
        track = predictor.predict(rot, lens, depths)
        rows.append((in_uniform, points[u, : len(depths)], track))
    targets = np.array([padded(np.broadcast_to(t.target_mm, (len(p), 3))) for _, p, t in rows])
    d_on = _clearances(problem, kept, points, [(p, t) for _, p, t in rows], padded)
    eps = epsilon(
        points,
        targets,
        d_on,
        problem.cost,
        problem.needle_radius_mm,
        problem.obstacle_radii_mm[kept],
        problem.margins_mm[kept],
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


def _clearances(
    problem: PlanningProblem,
    kept: np.ndarray,
    points: FloatArray,
    rows: list[tuple[FloatArray, MarkerTrack]],
    padded: Callable[[FloatArray], FloatArray],
) -> FloatArray:
    """``d_on`` (U, n, len(kept)) of the plans: the markers where their tracks put them
    (still: a running minimum; moving: pruned), then the structures (still)."""
    k = problem.marker_count
    markers, shaped = kept[kept < k], kept[kept >= k] - k
    if all(t.obstacles_mm.ndim == 2 for _, t in rows):  # still obstacles: a running min
        d_on = np.array([padded(prefix_clearance(p, t.obstacles_mm[markers])) for p, t in rows])
    else:
        moving = [
            padded(np.broadcast_to(t.obstacles_mm[..., markers, :], (len(p), len(markers), 3)))
            for p, t in rows
        ]
        d_on = prefix_clearances(points, np.array(moving))
    d_on = d_on.reshape(len(rows), points.shape[1], len(markers))
    if len(shaped):
        d_on = np.concatenate(
            [d_on, _structure_distances(problem, shaped, points, rows, padded)], 2
        )
    order = np.concatenate([markers, shaped + k])
    return d_on[..., np.argsort(order, kind="stable")[np.argsort(np.argsort(kept))]]


def _structure_distances(
    problem: PlanningProblem,
    shaped: np.ndarray,
    points: FloatArray,
    rows: list[tuple[FloatArray, MarkerTrack]],
    padded: Callable[[FloatArray], FloatArray],
) -> FloatArray:
    """``d_on`` (U, n, S) of structures ``shaped``: still, or where the tracks move their
    tracking points (a predictor that gives them: :mod:`needlesteer.anatomy.moving`)."""
    k = problem.marker_count
    structures = [problem.structures[j] for j in shaped]
    if not all(t.obstacles_mm.ndim == 3 and t.obstacles_mm.shape[1] > k for _, t in rows):
        return prefix_distances(structures, points)
    out = []
    for j, s in zip(shaped, structures, strict=True):
        cols = problem.tracking_columns(int(j))
        tracks = np.array([padded(t.obstacles_mm[:, cols]) for _, t in rows])
        out.append(moving_prefix_distances(s, points, tracks, problem.tracking_mm[j]))
    return np.stack(out, axis=-1)


def score_plans(
    problem: PlanningProblem,
    predictor: MarkerPredictor,
    plans: Sequence[tuple[FloatArray, FloatArray]],
    obstacles: ArrayLike | None = None,
    curvatures: FloatArray | None = None,
) -> list[Evaluation]:
    """:func:`evaluate_plans` of (turns, arcs) pairs, every one with the segments'
    ``curvatures`` (n,) where given."""
    bends = None if curvatures is None else [curvatures] * len(plans)
    return evaluate_plans(
        problem, predictor, [p[0] for p in plans], [p[1] for p in plans], obstacles, bends
    )


def plan_clearance(
    problem: PlanningProblem,
    predictor: MarkerPredictor,
    rotations_rad: FloatArray,
    lengths_mm: FloatArray,
    curvatures: FloatArray | None = None,
) -> tuple[FloatArray, ClearanceMethod]:
    """A lower bound (K,) of each obstacle's clearance over a plan's insertion (its
    segments at ``curvatures``, the needle's by default), and how it was found: what a plan
    reports (the planner scores candidates at the depth samples only, :func:`evaluate_plans`).

    The clearance is the minimum, over every instant of the insertion, of the distance
    from the obstacle's centre to the needle's axis inserted so far (its exact arcs),
    the obstacles where ``predictor`` moves them; for a (still) structure of real shape,
    from its surface to the needle's chords (:func:`~needlesteer.anatomy.polyline_clearance`),
    less their departure from the arcs. With a predictor that gives its knots
    (a :class:`~needlesteer.planning.predictor.KnotPredictor`)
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

    Cost: :func:`~needlesteer.cost.interval_clearance` of the samples and knots, twice,
    and one ``knots`` and ``predict`` of the plan.

    Examples
    --------
    A straight needle in the paper phantom, the tissue held still: O5 is 0.6 mm across and
    0.15 mm through the thickness off its line, and the bound is that distance,
    sqrt(0.6^2 + 0.15^2) = 0.618466 mm, less 1e-7 mm.

    >>> from dataclasses import replace
    >>> from needlesteer.planning import StaticPredictor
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
    k = problem.marker_count
    tracks, method = _tracks(problem, predictor, rot, lens)
    bends = np.full(len(lens), problem.kappa) if curvatures is None else curvatures
    out = np.full(k, np.inf)
    for at, rows in tracks:
        points = positions_at_depths(problem.T_world_start, rot, lens, bends, at)
        h = float(np.diff(at).max()) if len(at) > 1 else 0.0
        obstacles = np.broadcast_to(rows[..., :k, :], (len(at), k, 3))
        if len(at) and (obstacles == obstacles[:1]).all():
            obstacles = obstacles[0]  # still: the exact distance to the chords, at once
        d = interval_clearance(points, obstacles) - chord_to_arc_mm(float(bends.max()), h)
        out = np.minimum(out, d - _ROUNDING_MM)
    out = np.concatenate([out, _structure_clearance(problem, rot, lens, bends, tracks)])
    return np.maximum(out, 0.0), method


def _tracks(
    problem: PlanningProblem, predictor: MarkerPredictor, rot: FloatArray, lens: FloatArray
) -> tuple[list[tuple[FloatArray, FloatArray]], ClearanceMethod]:
    """The (depths, obstacles) tracks :func:`plan_clearance` bounds the clearance over."""
    depth = float(lens.sum())
    uniform = np.append(np.arange(0.0, depth, problem.cost.sample_spacing_mm), depth)
    body = np.unique(np.concatenate([uniform, np.cumsum(lens)[:-1]]))
    if not isinstance(predictor, KnotPredictor):
        return [(body, predictor.predict(rot, lens, body).obstacles_mm)], "interval-linear-assumed"
    knots = predictor.knots(rot, lens)
    q, o = knots.depth_mm, knots.obstacles_mm
    kept = q <= depth
    # every state in order, with the needle's samples between them
    extra = body[~np.isin(body, q[kept])]
    at = np.concatenate([q[kept], extra])
    order = np.argsort(at, kind="stable")  # the knots of one depth keep their order
    rows = np.concatenate([o[kept], interpolate_rows(extra, q, o)])
    # and what predict says: linear between the knots' depths
    said = np.unique(np.concatenate([body, q[kept]]))
    return [
        (at[order], rows[order]),
        (said, predictor.predict(rot, lens, said).obstacles_mm),
    ], "interval-bound"


def _structure_clearance(
    problem: PlanningProblem,
    rot: FloatArray,
    lens: FloatArray,
    bends: FloatArray,
    tracks: list[tuple[FloatArray, FloatArray]],
) -> FloatArray:
    """A lower bound (S,) of each structure's clearance: the needle's chords through its
    samples, less their departure from the arcs and the rounding; against the structure
    still, or where each track moves its tracking points (the least over the tracks)."""
    out = np.full(len(problem.structures), np.inf)
    for at, rows in tracks:
        points = positions_at_depths(problem.T_world_start, rot, lens, bends, at)
        h = float(np.diff(at).max()) if len(at) > 1 else 0.0
        sag = chord_to_arc_mm(float(bends.max()), h) + _ROUNDING_MM
        moving = rows.ndim == 3 and rows.shape[1] > problem.marker_count
        for j, s in enumerate(problem.structures):
            if moving:
                track = rows[:, problem.tracking_columns(j)]
                d = moving_polyline_clearance(s, points, track, problem.tracking_mm[j])
            else:
                d = polyline_clearance(s, points)
            out[j] = min(out[j], d - sag)
    return out
