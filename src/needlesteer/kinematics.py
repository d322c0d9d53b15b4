"""Bevel-tip needle kinematics: forward kinematics, positions along a plan, the body curve.

A plan is n segments, each "turn the base by phi_i, then insert l_i along an arc of
curvature kappa" (paper eq. 5; the segment itself, in closed form, is
:mod:`needlesteer.segment`). Rotations are RELATIVE turns of the base before each segment
(what a rotator is commanded); their running sum is the absolute bevel angle of each
segment. Forward kinematics is the running product of the segments' transforms: O(n)
4 x 4 products. A tip position at a depth inside a segment lies on that segment's arc:
:func:`positions_at_depths_many` evaluates N depths of U plans in O(U (n + N)) with one
set of numpy calls. The body curve samples the inserted needle on its arcs, every segment
end included.

A segment may bend at its own curvature: every function here takes ``kappa`` as the
needle's one curvature or as one per segment (duty-cycled spinning lowers a segment's,
:mod:`needlesteer.duty_cycle`).

This module is also the one place to import the needle's kinematics from: it re-exports
the segment transforms (:mod:`needlesteer.segment`) and inverse kinematics
(:mod:`needlesteer.inverse_kinematics`).

All lengths are in mm, curvature in 1/mm, angles in radians.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from needlesteer.inverse_kinematics import (
    IKSolution,
    IKSolver,
    inverse_kinematics,
    inverse_kinematics_many,
)
from needlesteer.se3 import FloatArray
from needlesteer.segment import (
    arc_position,
    arc_transform,
    segment_transform,
    segment_transforms,
    wrap_angle,
)

__all__ = [
    "BodyCurve",
    "Curvature",
    "IKSolution",
    "IKSolver",
    "arc_transform",
    "body_curve",
    "forward_kinematics",
    "inverse_kinematics",
    "inverse_kinematics_many",
    "pose_at_depth",
    "positions_at_depths",
    "positions_at_depths_many",
    "sample_depths",
    "segment_transform",
    "wrap_angle",
]

Curvature = float | ArrayLike
"""A plan's curvature, 1/mm: the needle's one, or one per segment, shape (n,)."""


def per_segment(kappa: Curvature, n: int) -> FloatArray:
    """The curvature of each of ``n`` segments (n,), from one or from n values.

    >>> per_segment(0.01, 2)
    array([0.01, 0.01])
    """
    k = np.asarray(kappa, dtype=np.float64)
    if k.ndim == 0:
        return np.full(n, float(k))
    if k.shape != (n,):
        raise ValueError(f"kappa has shape {k.shape}: one curvature, or one per segment ({n},)")
    return k


def forward_kinematics(
    T_world_start: ArrayLike,
    rotations_rad: ArrayLike,
    lengths_mm: ArrayLike,
    kappa: Curvature,
) -> FloatArray:
    """Tip frames after each segment (paper eq. 5).

    Parameters
    ----------
    T_world_start : array_like, shape (4, 4)
        Tip frame at entry, world frame.
    rotations_rad : array_like, shape (n,)
        Relative base turns before each segment, rad.
    lengths_mm : array_like, shape (n,)
        Arc length of each segment, mm.
    kappa : float or array_like, shape (n,)
        Needle curvature, 1/mm (0 for a straight needle), or each segment's.

    Returns
    -------
    frames : ndarray, shape (n + 1, 4, 4)
        ``frames[0]`` is the start; ``frames[i]`` the tip after segment i (before turn i + 1).

    Examples
    --------
    >>> frames = forward_kinematics(np.eye(4), [0.0, np.pi], [10.0, 10.0], 0.01)
    >>> frames.shape
    (3, 4, 4)
    >>> round(float(frames[-1][1, 3]), 6)  # an S-curve: the second arc undoes the first's turn
    0.999167
    """
    rotations = np.asarray(rotations_rad, dtype=np.float64)
    lengths = np.asarray(lengths_mm, dtype=np.float64)
    k = per_segment(kappa, len(rotations))
    frames = np.empty((len(rotations) + 1, 4, 4))
    frames[0] = np.asarray(T_world_start, dtype=np.float64)
    for i, (phi, length) in enumerate(zip(rotations, lengths, strict=True)):
        frames[i + 1] = frames[i] @ segment_transform(float(phi), float(length), float(k[i]))
    return frames


def _segment_index(lengths: FloatArray, depths: FloatArray) -> tuple[FloatArray, np.ndarray]:
    """Segment index (0-based) and arc length within it for each depth."""
    ends = np.cumsum(lengths)
    starts = ends - lengths
    # a depth exactly at a boundary belongs to the segment that ends there
    idx = np.searchsorted(ends, depths, side="left")
    idx = np.clip(idx, 0, len(lengths) - 1)
    return depths - starts[idx], idx


def positions_at_depths(
    T_world_start: ArrayLike,
    rotations_rad: ArrayLike,
    lengths_mm: ArrayLike,
    kappa: Curvature,
    depths_mm: ArrayLike,
) -> FloatArray:
    """Tip positions (N, 3) in mm, world frame, at insertion depths ``depths_mm`` (N,).

    Depths run from 0 to ``sum(lengths_mm)``; a depth inside a segment lies on its arc.

    >>> positions_at_depths(np.eye(4), [0.0], [10.0], 0.0, [0.0, 2.5])[:, 2]
    array([0. , 2.5])
    """
    return positions_at_depths_many(
        T_world_start,
        np.asarray(rotations_rad, dtype=np.float64)[None],
        np.asarray(lengths_mm, dtype=np.float64)[None],
        kappa,
        np.asarray(depths_mm, dtype=np.float64)[None],
    )[0]


def positions_at_depths_many(
    T_world_start: ArrayLike,
    rotations_rad: ArrayLike,
    lengths_mm: ArrayLike,
    kappa: Curvature,
    depths_mm: ArrayLike,
) -> FloatArray:
    """:func:`positions_at_depths` of U plans of n segments at once: ``rotations_rad`` and
    ``lengths_mm`` (U, n), ``depths_mm`` (U, N), ``kappa`` one curvature, (n,) or (U, n);
    tip positions (U, N, 3).

    >>> positions_at_depths_many(np.eye(4), [[0.0], [0.0]], [[10.0], [20.0]], 0.0,
    ...                          [[5.0], [20.0]])[:, 0, 2]
    array([ 5., 20.])
    """
    rot = np.asarray(rotations_rad, dtype=np.float64)
    lengths = np.asarray(lengths_mm, dtype=np.float64)
    depths = np.asarray(depths_mm, dtype=np.float64)
    u, n = rot.shape
    k = np.broadcast_to(np.asarray(kappa, dtype=np.float64), (u, n))  # one, (n,) or (U, n)
    g = segment_transforms(rot, lengths, k)
    turned = np.empty((u, n, 4, 4))  # the frame of each segment, after its turn
    frame = np.broadcast_to(np.asarray(T_world_start, dtype=np.float64), (u, 4, 4))
    turn = segment_transforms(rot, np.zeros_like(lengths), k)  # Rz(phi)
    for i in range(n):
        turned[:, i] = frame @ turn[:, i]
        frame = frame @ g[:, i]
    ends = np.cumsum(lengths, axis=1)
    idx = np.minimum((ends[:, None, :] < depths[:, :, None]).sum(axis=2), n - 1)  # (U, N)
    local = depths - np.take_along_axis(ends - lengths, idx, axis=1)
    # (U, N, 3) in the turned segment frames, each at its segment's curvature
    arc = arc_position(np.take_along_axis(k, idx, axis=1), local)
    G = turned[np.arange(u)[:, None], idx]  # (U, N, 4, 4)
    return np.asarray(
        G[..., :3, 3] + np.einsum("unij,unj->uni", G[..., :3, :3], arc), dtype=np.float64
    )


def pose_at_depth(
    T_world_start: ArrayLike,
    rotations_rad: ArrayLike,
    lengths_mm: ArrayLike,
    kappa: Curvature,
    depth_mm: float,
) -> FloatArray:
    """Tip frame (4, 4) at insertion depth ``depth_mm``, possibly part-way through a segment.

    >>> T = pose_at_depth(np.eye(4), [0.0, 0.0], [10.0, 10.0], 0.0, 15.0)
    >>> float(T[2, 3])
    15.0
    """
    lengths = np.asarray(lengths_mm, dtype=np.float64)
    rotations = np.asarray(rotations_rad, dtype=np.float64)
    total = float(lengths.sum())
    if not -1e-9 <= depth_mm <= total + 1e-9:
        raise ValueError(f"depth {depth_mm} mm is outside the plan (0 to {total} mm)")
    local, idx = _segment_index(lengths, np.array([depth_mm]))
    i, k = int(idx[0]), per_segment(kappa, len(lengths))
    frames = forward_kinematics(T_world_start, rotations[:i], lengths[:i], k[:i])
    return frames[-1] @ segment_transform(float(rotations[i]), float(local[0]), float(k[i]))


@dataclass(frozen=True)
class BodyCurve:
    """The inserted needle sampled along its arcs.

    Attributes
    ----------
    points_mm : ndarray, shape (N, 3)
        World positions of the samples, from the entry point to the tip.
    depths_mm : ndarray, shape (N,)
        Insertion depth (arc length from entry) of each sample, increasing.
    """

    points_mm: FloatArray
    depths_mm: FloatArray


def sample_depths(lengths_mm: ArrayLike, depth_mm: float, spacing_mm: float) -> FloatArray:
    """Depths from 0 to ``depth_mm`` no more than ``spacing_mm`` apart, with every segment end.

    >>> sample_depths([3.0, 3.0], 4.0, 2.0)
    array([0. , 1.5, 3. , 4. ])
    """
    ends = np.cumsum(np.asarray(lengths_mm, dtype=np.float64))
    knots = np.concatenate([[0.0], ends[ends < depth_mm], [depth_mm]])
    pieces = [np.array([0.0])]
    for a, b in itertools.pairwise(knots):
        if b - a <= 0.0:
            continue
        n = max(1, int(np.ceil((b - a) / spacing_mm - 1e-9)))
        pieces.append(np.linspace(a, b, n + 1)[1:])
    return np.concatenate(pieces)


def body_curve(
    T_world_start: ArrayLike,
    rotations_rad: ArrayLike,
    lengths_mm: ArrayLike,
    kappa: Curvature,
    depth_mm: float | None = None,
    spacing_mm: float = 0.5,
) -> BodyCurve:
    """The needle body inserted to ``depth_mm`` (default: the whole plan), sampled on its arcs.

    Samples are at most ``spacing_mm`` apart and include every turning point exactly.

    >>> c = body_curve(np.eye(4), [0.0], [2.0], 0.0, spacing_mm=0.5)
    >>> c.depths_mm
    array([0. , 0.5, 1. , 1.5, 2. ])
    """
    lengths = np.asarray(lengths_mm, dtype=np.float64)
    depth = float(lengths.sum()) if depth_mm is None else float(depth_mm)
    depths = sample_depths(lengths, depth, spacing_mm)
    points = positions_at_depths(T_world_start, rotations_rad, lengths, kappa, depths)
    return BodyCurve(points_mm=points, depths_mm=depths)
