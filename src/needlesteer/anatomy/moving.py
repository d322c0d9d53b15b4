"""Structures that move with the tissue: tracked by points, their distances to the needle.

A structure is tracked by points the tissue model carries as markers
(:func:`tracking_points`): a tube by its centre line points, so that it bends with the
tissue (each cone follows its two ends, its radii kept); a label or a surface by the 8
corners of a box about it (its extent and 2 mm), so that it deforms with the box: the
displacement u at a point is the trilinear interpolation of the corners' (a free-form
deformation of one cell), and the distance at x is the structure's at ``x - u(x)``, the
inverse map to first order (exact for a translation; for a strain eps the distance d is
off by at most about eps d, 0.1 mm at 10 mm for a 1 % strain; :class:`Deformed`).

:func:`moving_prefix_distances` gives the planner, for each needle and each sample j, the
distance from the needle inserted up to sample j to the structure where it is at sample j:
``min over i <= j of d(chord i, structure at j)`` (for a label or a surface, the samples
``p_i`` against the field at ``p_i - u_j(p_i)``, u_j the box's displacement at sample j).
Done directly that is O(N^2) pairs per needle. Pruned, exactly: every point of a structure
moves by at most ``Delta``, the largest displacement of its tracking points over the
insertion (a cone's points are convex combinations of its ends', a box's displacement one of
its corners', and D is 1-Lipschitz), so the distance of chord i at any sample is within
``Delta`` of its distance at rest ``r_i``; with ``M_j`` the least ``r_i`` up to j, only the
chords with ``r_i <= M_j + 2 Delta`` can hold the minimum at j, and only those are compared.
Cost: O(N C) for the rest distances, then O(N P) pair distances for the P chords near the
closest approach (a few on a path that passes a structure once; all of them where the
structure moves by more than the needle's clearance varies).

:func:`moving_polyline_clearance` bounds a plan's clearance over the insertion from below:
at each sample the whole needle against the structure there (:func:`polyline_clearance`),
less how far the structure moves to the next sample (between two samples the needle inserted
is within the later one and the structure within that motion of either).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from needlesteer.anatomy.images import LabelStructure
from needlesteer.anatomy.surface import Surface
from needlesteer.anatomy.tube import Tube, chord_cone_distance
from needlesteer.se3 import FloatArray

__all__ = [
    "TRACKING_PREFIX",
    "Deformed",
    "box_displacement",
    "box_weights",
    "chord_points",
    "executed_clearances",
    "is_tracking",
    "moved",
    "moving_polyline_clearance",
    "moving_prefix_distances",
    "tracking_points",
    "tracking_points_box",
]


TRACKING_PREFIX = "@"
"""The tissue model's markers that track a structure are named ``@NAME:k``; a scenario's
own names may not start with it."""


def is_tracking(name: str) -> bool:
    """Whether a marker name is a structure's tracking point (see :data:`TRACKING_PREFIX`)."""
    return name.startswith(TRACKING_PREFIX)


_CORNERS = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], dtype=float)
_PAD_MM = 2.0  # the box about a label or a surface reaches this far beyond it


def _extent(structure: LabelStructure | Surface) -> FloatArray:
    """Points on a label's or a surface's boundary (its voxels inside, its vertices)."""
    if isinstance(structure, LabelStructure):
        f = structure.field
        ijk = np.argwhere(f.values < 0.0).astype(np.float64)
        return np.asarray(ijk @ f.ijk_to_world[:3, :3].T + f.ijk_to_world[:3, 3])
    return np.asarray(structure.vertices_mm, dtype=np.float64)


def tracking_points(structure: Tube | LabelStructure | Surface) -> FloatArray:
    """The points (M, 3) the tissue model tracks for a structure: a tube's centre line
    points; the 8 corners of the box about a label or a surface (its extent and 2 mm), x
    slowest, z fastest.

    >>> t = Tube("v", np.array([[0.0, 0, 0], [10, 0, 0]]), np.array([1.0, 1.0]))
    >>> tracking_points(t).tolist()
    [[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]]
    """
    if isinstance(structure, Tube):
        return np.asarray(structure.points_mm, dtype=np.float64)
    points = _extent(structure)
    lo, hi = points.min(axis=0) - _PAD_MM, points.max(axis=0) + _PAD_MM
    return np.asarray(lo + _CORNERS * (hi - lo), dtype=np.float64)


def box_weights(points: ArrayLike, corners: ArrayLike) -> FloatArray:
    """Trilinear weights (..., 8) of points (..., 3) in the box of ``corners`` (8, 3) at
    rest, clamped to it (a point outside takes the nearest face's weights).

    >>> box_weights([[0.5, 0.5, 0.5]], tracking_points_box(np.zeros(3), np.ones(3)))[0].tolist()
    [0.125, 0.125, 0.125, 0.125, 0.125, 0.125, 0.125, 0.125]
    """
    c = np.asarray(corners, dtype=np.float64)
    lo, hi = c[0], c[7]
    t = np.clip((np.asarray(points, dtype=np.float64) - lo) / (hi - lo), 0.0, 1.0)
    w = np.where(_CORNERS.astype(bool), t[..., None, :], 1.0 - t[..., None, :])
    return np.asarray(w.prod(axis=-1), dtype=np.float64)


def box_displacement(points: ArrayLike, rest: ArrayLike, now: ArrayLike) -> FloatArray:
    """The displacement (..., 3) at points (..., 3) of the box whose corners (8, 3) move from
    ``rest`` to ``now`` ((8, 3), or one set per point, (..., 8, 3)): trilinear, clamped."""
    w = box_weights(points, rest)
    d = np.asarray(now, dtype=np.float64) - np.asarray(rest, dtype=np.float64)
    return np.asarray(np.einsum("...c,...cd->...d", w, np.broadcast_to(d, (*w.shape, 3))))


def tracking_points_box(lo: ArrayLike, hi: ArrayLike) -> FloatArray:
    """The 8 corners (8, 3) of the box from ``lo`` to ``hi``, in :func:`tracking_points`' order."""
    lo = np.asarray(lo, dtype=np.float64)
    return np.asarray(lo + _CORNERS * (np.asarray(hi, dtype=np.float64) - lo))


@dataclass(frozen=True, eq=False)
class Deformed:
    """A label or a surface deformed with its box: the displacement at a point is the
    trilinear interpolation of the corners' (``now_mm`` less ``rest_mm``, (8, 3) each), and
    the distance at x is the original's at ``x - u(x)`` (the inverse map to first order:
    exact for a translation, within ``|grad u|`` times the distance otherwise)."""

    structure: LabelStructure | Surface
    rest_mm: FloatArray
    now_mm: FloatArray

    @property
    def name(self) -> str:
        return self.structure.name

    @property
    def bound_mm(self) -> float:
        return self.structure.bound_mm

    @property
    def resolution_mm(self) -> float:
        return self.structure.resolution_mm

    def displacement(self, x: ArrayLike) -> FloatArray:
        """The box's displacement (..., 3) at points (..., 3), mm."""
        return box_displacement(x, self.rest_mm, self.now_mm)

    def point_distances(self, x: ArrayLike) -> FloatArray:
        """The deformed structure's distances at points (..., 3), mm."""
        p = np.asarray(x, dtype=np.float64)
        return self.structure.point_distances(p - self.displacement(p))


def moved(
    structure: Tube | LabelStructure | Surface,
    positions_mm: ArrayLike,
    rest: ArrayLike | None = None,
) -> Tube | Deformed:
    """The structure with its tracking points at ``positions_mm`` (M, 3) (``rest``: where
    they are at rest, computed when not given)."""
    p = np.asarray(positions_mm, dtype=np.float64).reshape(-1, 3)
    if isinstance(structure, Tube):
        return Tube(structure.name, p, structure.radii_mm, structure.margin_mm)
    at_rest = tracking_points(structure) if rest is None else np.asarray(rest, dtype=float)
    return Deformed(structure, at_rest.reshape(-1, 3), p)


def _pairs(
    rest: FloatArray, reach: FloatArray, available: np.ndarray | None = None
) -> tuple[np.ndarray, ...]:
    """(u, j, i) with item i inserted by sample j (``available[i] <= j``; i <= j by
    default) and ``rest[u, i] <= M[u, j] + 2 reach[u]``, M[u, j] the least ``rest`` of the
    items inserted by j; ``rest`` (U, I), for samples 0 .. N - 1 (N = I by default)."""
    u_count, count = rest.shape
    at = np.arange(count) if available is None else np.asarray(available)
    n = int(at.max()) + 1
    inserted = at[None, :] <= np.arange(n)[:, None]  # (j, i)
    out_u, out_j, out_i = [], [], []
    for u in range(u_count):
        running = np.where(inserted, rest[u][None, :], np.inf).min(axis=1)  # (N,) by j
        limit = running + 2.0 * reach[u] + 1e-9
        near = (rest[u][None, :] <= limit[:, None]) & inserted  # (j, i)
        j, i = np.nonzero(near)
        out_u.append(np.full(len(j), u))
        out_j.append(j)
        out_i.append(i)
    return np.concatenate(out_u), np.concatenate(out_j), np.concatenate(out_i)


def moving_prefix_distances(
    structure: Tube | LabelStructure | Surface,
    points: ArrayLike,
    tracks: ArrayLike,
    rest: ArrayLike | None = None,
) -> FloatArray:
    """Distances (U, N) from the needles ``points`` (U, N, 3) inserted up to each sample to
    the structure where its tracking points are at that sample, ``tracks`` (U, N, M, 3)
    (see the module: exact at the samples, pruned); ``rest``: its tracking points at rest
    (M, 3), computed when not given."""
    p = np.asarray(points, dtype=np.float64)
    track = np.asarray(tracks, dtype=np.float64)
    u, n = p.shape[:2]
    rest_points = tracking_points(structure) if rest is None else np.asarray(rest, dtype=float)
    reach = np.linalg.norm(track - rest_points, axis=-1).max(axis=(1, 2))  # (U,)
    if isinstance(structure, Tube):
        uu, jj, d = _tube_pairs(structure, p, track, reach)
    else:
        rest = structure.point_distances(p)
        uu, jj, ii = _pairs(rest, reach)
        at = p[uu, ii]
        d = structure.point_distances(at - box_displacement(at, rest_points, track[uu, jj]))
    out = np.full(u * n, np.inf)
    np.minimum.at(out, uu * n + jj, d)
    return out.reshape(u, n)


def _tube_pairs(
    tube: Tube, p: FloatArray, track: FloatArray, reach: FloatArray
) -> tuple[np.ndarray, np.ndarray, FloatArray]:
    """(u, j, distance) of the pruned pairs of :func:`moving_prefix_distances` for a tube:
    chord i (samples i - 1 and i; "chord" 0 the first sample alone) against the cones
    where the centre line is at sample j. Pruned twice, exactly: the pairs as
    :func:`_pairs` prunes them, and each pair's cones to those whose distance at rest is
    within ``2 reach`` of the nearest cone's (a cone moved by at most ``reach`` changes
    its distance to a chord by at most that, so no cone pruned is the nearest)."""
    a = np.concatenate([p[:, :1], p[:, :-1]], axis=1)
    cones = tube.cone_distances(a, p)  # (U, N, C) at rest
    rest = cones.min(axis=-1)
    uu, jj, ii = _pairs(rest, reach)
    at_rest = cones[uu, ii]  # (P, C)
    near = at_rest <= rest[uu, ii][:, None] + 2.0 * reach[uu][:, None] + 1e-9
    pair, k = np.nonzero(near)
    u, j, i = uu[pair], jj[pair], ii[pair]
    (k0, k1), r = tube.cone_ends, tube.radii_mm
    d = chord_cone_distance(
        a[u, i], p[u, i], track[u, j, k0[k]], track[u, j, k1[k]], r[k0[k]], r[k1[k]]
    )  # the centre line at sample j
    out = np.full(len(uu), np.inf)
    np.minimum.at(out, pair, d)
    return uu, jj, out


def moving_polyline_clearance(
    structure: Tube | LabelStructure | Surface,
    points: ArrayLike,
    tracks: ArrayLike,
    rest: ArrayLike | None = None,
) -> float:
    """A lower bound of the clearance over an insertion: the needle ``points`` (N, 3), the
    tracking points at each sample ``tracks`` (N, M, 3) (see the module)."""
    p = np.asarray(points, dtype=np.float64)
    track = np.asarray(tracks, dtype=np.float64)
    at_rest = tracking_points(structure) if rest is None else np.asarray(rest, dtype=float)
    step = np.zeros(len(p))
    if len(p) > 1:
        step[:-1] = np.linalg.norm(np.diff(track, axis=0), axis=-1).max(axis=-1)
    if isinstance(structure, Tube):  # exact on the chords
        d = moving_prefix_distances(structure, p[None], track[None], at_rest)[0]
        return float((d - step).min())
    # the chords sampled every resolution_mm, each point inserted by its chord's later sample
    spacing = structure.resolution_mm
    dense, owner = chord_points(p, spacing)
    rest_d = structure.point_distances(dense)[None, :]
    reach = np.linalg.norm(track - at_rest, axis=-1).max()[None]
    _, jj, ii = _pairs(rest_d, reach, owner)
    at = dense[ii]
    values = structure.point_distances(at - box_displacement(at, at_rest, track[jj])) - step[jj]
    return float(values.min()) - 0.5 * spacing - structure.bound_mm


def chord_points(p: FloatArray, spacing: float) -> tuple[FloatArray, np.ndarray]:
    """Points every ``spacing`` or closer along the polyline p (N, 3), and for each the
    sample that inserts it (its chord's later end; 0 for the first point)."""
    if len(p) == 1:
        return p.copy(), np.zeros(1, dtype=np.intp)
    length = np.linalg.norm(np.diff(p, axis=0), axis=1)
    pieces = np.maximum(np.ceil(length / spacing).astype(int), 1)
    chord = np.repeat(np.arange(len(length)), pieces)
    start = np.repeat(np.cumsum(pieces) - pieces, pieces)
    t = (np.arange(len(chord)) - start + 1) / np.repeat(pieces, pieces)
    dense = p[chord] + t[:, None] * (p[chord + 1] - p[chord])
    return np.vstack([p[:1], dense]), np.concatenate([[0], chord + 1])


def executed_clearances(
    structures: Sequence[Tube | LabelStructure | Surface],
    tip_mm: ArrayLike,
    names: Sequence[str],
    markers_mm: ArrayLike,
) -> dict[str, float]:
    """Each structure's clearance to an executed needle: the tip's track ``tip_mm`` (N, 3)
    (the needle follows its tip), the structure where the run's markers ``markers_mm``
    (N, K, 3), named ``names``, put its tracking points (``@NAME:k``), or still where the
    run has none (:func:`moving_polyline_clearance`, :func:`polyline_clearance`)."""
    from needlesteer.anatomy import polyline_clearance

    tip = np.asarray(tip_mm, dtype=np.float64)
    markers = np.asarray(markers_mm, dtype=np.float64)
    out = {}
    for s in structures:
        cols = [k for k, n in enumerate(names) if n.startswith(f"{TRACKING_PREFIX}{s.name}:")]
        if cols:
            out[s.name] = moving_polyline_clearance(s, tip, markers[:, cols])
        else:
            out[s.name] = polyline_clearance(s, tip)
    return out
