"""Marker predictors: where the target and obstacles will be while a candidate is inserted.

A planner asks a predictor, for a whole candidate plan (relative turns and segment lengths
from the entry), where the target and the obstacles are at each sampled insertion depth.
This is the seam through which the tissue model makes planning dynamic: the candidate's
own insertion is what moves the markers. :class:`StaticPredictor` is the identity (the
tissue held still, markers at their pre-operative positions): the "traditional" planner.
:class:`RecordedPredictor` replays one recorded insertion for every plan: the markers
where that insertion had them at each depth (a world the sampling planner searches in,
:func:`~needlesteer.planning.sampling_tissue.plan_rrt`).

The protocol is :class:`MarkerPredictor` (``predict``); a predictor may offer two
optional hooks, each an explicit protocol that the planners check with ``isinstance``:

- :class:`KnotPredictor`, ``knots(rotations_rad, lengths_mm) -> MarkerKnots``: how its
  markers move between the depths it is asked about, every state it knows along the
  insertion, linear in depth from one to the next (at a rest, where the depth stays, one
  state after the other). A plan's clearance is then bounded exactly between them
  (:func:`~needlesteer.planning.objective.plan_clearance`).
- :class:`SteppingPredictor`, ``begin_step(prefix_rotations_rad, prefix_lengths_mm,
  next_length_mm)``: the rolling loop tells it the executed prefix at the start of each
  step (:func:`~needlesteer.planning.rolling_loop.roll`), so that it computes what the
  step's candidates share once (the rolling tissue predictor caches the prefix's tissue
  state).

The planners see only these protocols; the tissue model's adapters are
:mod:`needlesteer.planning.tissue_predictor` and :mod:`needlesteer.planning.rolling`.
Cost: :func:`interpolate_rows` is one binary search of the m depths, O(m log n), for
all the columns; :class:`StaticPredictor` is O(1) per call.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from needlesteer.se3 import FloatArray

__all__ = [
    "KnotPredictor",
    "MarkerKnots",
    "MarkerPredictor",
    "MarkerTrack",
    "RecordedPredictor",
    "StaticPredictor",
    "SteppingPredictor",
    "interpolate_rows",
]


def interpolate_rows(x: FloatArray, xp: FloatArray, fp: FloatArray) -> FloatArray:
    """``np.interp`` of every column of ``fp`` (n, ...) at ``x`` (m,): (m, ...).

    ``xp`` (n,) increasing, repeats allowed (the later sample wins); ``x`` is clamped to
    its range. One search for all columns, where a loop of ``np.interp`` searches again
    for each (the predictors interpolate 3 K columns per call).

    >>> interpolate_rows(np.array([0.5, 2.0]), np.array([0.0, 1.0]),
    ...                  np.array([[0.0, 10.0], [1.0, 20.0]])).tolist()
    [[0.5, 15.0], [1.0, 20.0]]
    """
    xs = np.minimum(np.maximum(np.asarray(x, dtype=np.float64), xp[0]), xp[-1])
    if len(xp) == 1:
        return np.repeat(fp[:1], len(xs), axis=0)
    i = np.minimum(np.searchsorted(xp, xs, side="right") - 1, len(xp) - 2)
    span = xp[i + 1] - xp[i]
    w = np.where(span > 0.0, (xs - xp[i]) / np.where(span > 0.0, span, 1.0), 1.0)
    w = w.reshape(-1, *([1] * (fp.ndim - 1)))
    return np.asarray(fp[i] + (fp[i + 1] - fp[i]) * w, dtype=np.float64)


@dataclass(frozen=True)
class MarkerTrack:
    """Marker positions along an insertion.

    Attributes
    ----------
    target_mm : ndarray, shape (N, 3) or (3,)
        Target position at each sampled depth, or one position when it does not move.
    obstacles_mm : ndarray, shape (N, K, 3) or (K, 3)
        Obstacle centres at each sampled depth, or fixed positions.
    """

    target_mm: FloatArray
    obstacles_mm: FloatArray

    @property
    def final_target_mm(self) -> FloatArray:
        """Target position at the last sample, (3,)."""
        return self.target_mm if self.target_mm.ndim == 1 else self.target_mm[-1]


@dataclass(frozen=True)
class MarkerKnots:
    """Every obstacle position a predictor knows along an insertion, in order.

    Between consecutive knots the obstacles move linearly with the depth; where the depth
    repeats (the surface indented before the puncture, a rest after a rotation) they move
    from one state to the next while the needle stays. Before the first knot and after
    the last they stay.

    Attributes
    ----------
    depth_mm : ndarray, shape (S,)
        Tip arc length of each knot, non-decreasing, mm.
    obstacles_mm : ndarray, shape (S, K, 3)
        Obstacle centres at each knot.
    """

    depth_mm: FloatArray
    obstacles_mm: FloatArray


@runtime_checkable
class MarkerPredictor(Protocol):
    """Predicts marker positions for a candidate plan executed from the entry."""

    def predict(
        self, rotations_rad: FloatArray, lengths_mm: FloatArray, depths_mm: FloatArray
    ) -> MarkerTrack:
        """Marker positions at insertion depths ``depths_mm`` (N,) along the plan."""
        ...


@runtime_checkable
class KnotPredictor(MarkerPredictor, Protocol):
    """A predictor that also gives every marker state it knows along a plan's insertion."""

    def knots(self, rotations_rad: FloatArray, lengths_mm: FloatArray) -> MarkerKnots:
        """The obstacles at every state along the plan, in order of insertion."""
        ...


@runtime_checkable
class SteppingPredictor(MarkerPredictor, Protocol):
    """A predictor that is told the executed prefix at the start of each rolling step."""

    def begin_step(
        self,
        prefix_rotations_rad: FloatArray,
        prefix_lengths_mm: FloatArray,
        next_length_mm: float = 0.0,
    ) -> None:
        """Step k begins with these k executed turns and arcs (mm); the candidates' next
        segment is at most ``next_length_mm`` long."""
        ...


class StaticPredictor:
    """The tissue held still: markers stay at their pre-operative positions.

    Parameters
    ----------
    target_mm : array_like, shape (3,)
    obstacles_mm : array_like, shape (K, 3)

    Examples
    --------
    >>> p = StaticPredictor([0.0, 0.0, 10.0], [[1.0, 0.0, 5.0]])
    >>> p.predict(np.zeros(1), np.ones(1), np.linspace(0, 1, 3)).final_target_mm
    array([ 0.,  0., 10.])
    """

    def __init__(self, target_mm: ArrayLike, obstacles_mm: ArrayLike):
        self._track = MarkerTrack(
            target_mm=np.array(target_mm, dtype=np.float64),
            obstacles_mm=np.array(obstacles_mm, dtype=np.float64).reshape(-1, 3),
        )

    def predict(
        self, rotations_rad: FloatArray, lengths_mm: FloatArray, depths_mm: FloatArray
    ) -> MarkerTrack:
        """The pre-operative positions, whatever the plan."""
        return self._track

    def knots(self, rotations_rad: FloatArray, lengths_mm: FloatArray) -> MarkerKnots:
        """One knot at the entry: the obstacles never move."""
        return MarkerKnots(np.zeros(1), self._track.obstacles_mm[None].copy())


class RecordedPredictor:
    """The markers as one recorded insertion moved them, whatever the plan: at each depth,
    where that insertion had them when its tip was there.

    Parameters
    ----------
    depth_mm : array_like, shape (S,)
        Tip arc length of each recorded state, non-decreasing (a rest repeats a depth).
    markers_mm : array_like, shape (S, 1 + K, 3)
        The target and the K obstacles at each state.

    Examples
    --------
    A target pushed 1 mm ahead over the first 10 mm of insertion:

    >>> p = RecordedPredictor([0.0, 10.0], [[[0, 0, 20.0]], [[0, 0, 21.0]]])
    >>> p.predict(np.zeros(1), np.full(1, 5.0), np.array([5.0])).final_target_mm.tolist()
    [0.0, 0.0, 20.5]
    """

    def __init__(self, depth_mm: ArrayLike, markers_mm: ArrayLike):
        self.depth_mm = np.array(depth_mm, dtype=np.float64)
        self.markers_mm = np.array(markers_mm, dtype=np.float64)
        if self.markers_mm.ndim != 3 or len(self.markers_mm) != len(self.depth_mm):
            raise ValueError("markers_mm must be (S, 1 + K, 3) for S recorded depths")
        if np.any(np.diff(self.depth_mm) < 0.0):
            raise ValueError("the recorded depths must not decrease")
        # at a repeated depth (a rest) the last state stands for it
        last = np.append(np.diff(self.depth_mm) > 1e-12, True)
        self.track_depth_mm = self.depth_mm[last]
        self.track_mm = self.markers_mm[last]

    @property
    def final_target_mm(self) -> FloatArray:
        """Where the recorded insertion left the target, (3,)."""
        return np.asarray(self.markers_mm[-1, 0], dtype=np.float64)

    def predict(
        self, rotations_rad: FloatArray, lengths_mm: FloatArray, depths_mm: FloatArray
    ) -> MarkerTrack:
        """The recorded markers at ``depths_mm`` (linear between the recorded depths, held
        beyond them)."""
        at = interpolate_rows(np.asarray(depths_mm, dtype=np.float64), self.track_depth_mm,
                              self.track_mm)  # fmt: skip
        return MarkerTrack(target_mm=at[:, 0], obstacles_mm=at[:, 1:])

    def knots(self, rotations_rad: FloatArray, lengths_mm: FloatArray) -> MarkerKnots:
        """Every recorded state's obstacles, in order."""
        return MarkerKnots(self.depth_mm.copy(), self.markers_mm[:, 1:].copy())
