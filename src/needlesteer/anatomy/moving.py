"""Structures that move with the tissue: tracked by points, their distances to the needle.

A structure is tracked by points the tissue model carries as markers
(:func:`tracking_points`): a tube by its centre line points, so that it bends with the
tissue (each cone follows its two ends, its radii kept); a label or a surface by its centroid,
so that it is translated by the displacement there (its shape kept: a rigid shift, which is
what the displacement of a small structure is to first order).

:func:`moving_prefix_distances` gives the planner, for each needle and each sample j, the
distance from the needle inserted up to sample j to the structure where it is at sample j:
``min over i <= j of d(chord i, structure at j)`` (for a label or a surface, the samples
``p_i`` against the field shifted by the centroid's displacement ``delta_j``:
``D(p_i - delta_j)``). Done directly that is O(N^2) pairs per needle. Pruned, exactly: every
point of a structure moves by at most ``Delta``, the largest displacement of its tracking
points over the insertion (a cone's points are convex combinations of its ends'), so the
distance of chord i at any sample is within ``Delta`` of its distance at rest ``r_i``; with
``M_j`` the least ``r_i`` up to j, only the chords with ``r_i <= M_j + 2 Delta`` can hold the
minimum at j, and only those are compared. Cost: O(N C) for the rest distances, then
O(N P) pair distances for the P chords near the closest approach (a few on a path that
passes a structure once; all of them where the structure moves by more than the needle's
clearance varies).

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
    "Shifted",
    "executed_clearances",
    "is_tracking",
    "moved",
    "moving_polyline_clearance",
    "moving_prefix_distances",
    "tracking_points",
]


TRACKING_PREFIX = "@"
"""The tissue model's markers that track a structure are named ``@NAME:k``; a scenario's
own names may not start with it."""


def is_tracking(name: str) -> bool:
    """Whether a marker name is a structure's tracking point (see :data:`TRACKING_PREFIX`)."""
    return name.startswith(TRACKING_PREFIX)


def tracking_points(structure: Tube | LabelStructure | Surface) -> FloatArray:
    """The points (M, 3) the tissue model tracks for a structure: a tube's centre line
    points; the centroid of a label's voxels or of a surface's vertices.

    >>> t = Tube("v", np.array([[0.0, 0, 0], [10, 0, 0]]), np.array([1.0, 1.0]))
    >>> tracking_points(t).tolist()
    [[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]]
    """
    if isinstance(structure, Tube):
        return np.asarray(structure.points_mm, dtype=np.float64)
    if isinstance(structure, LabelStructure):
        f = structure.field
        ijk = np.argwhere(f.values < 0.0).mean(axis=0)
        return np.asarray((f.ijk_to_world[:3, :3] @ ijk + f.ijk_to_world[:3, 3])[None, :])
    return np.asarray(structure.vertices_mm, dtype=np.float64).mean(axis=0)[None, :]


@dataclass(frozen=True, eq=False)
class Shifted:
    """A label or a surface translated by ``shift_mm`` (3,): its distances are the
    original's at the points less the shift."""

    structure: LabelStructure | Surface
    shift_mm: FloatArray

    @property
    def name(self) -> str:
        return self.structure.name

    @property
    def bound_mm(self) -> float:
        return self.structure.bound_mm

    @property
    def resolution_mm(self) -> float:
        return self.structure.resolution_mm

    def point_distances(self, x: ArrayLike) -> FloatArray:
        """The translated structure's distances at points (..., 3), mm."""
        return self.structure.point_distances(np.asarray(x, dtype=np.float64) - self.shift_mm)


def moved(
    structure: Tube | LabelStructure | Surface,
    positions_mm: ArrayLike,
    rest: ArrayLike | None = None,
) -> Tube | Shifted:
    """The structure with its tracking points at ``positions_mm`` (M, 3) (``rest``: where
    they are at rest, computed when not given)."""
    p = np.asarray(positions_mm, dtype=np.float64).reshape(-1, 3)
    if isinstance(structure, Tube):
        return Tube(structure.name, p, structure.radii_mm, structure.margin_mm)
    at_rest = tracking_points(structure) if rest is None else np.asarray(rest, dtype=float)
    return Shifted(structure, p[0] - at_rest.reshape(-1, 3)[0])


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
        # chord i joins samples i - 1 and i; "chord" 0 is the first sample alone
        a = np.concatenate([p[:, :1], p[:, :-1]], axis=1)
        rest = structure.chord_distances(a, p)
        uu, jj, ii = _pairs(rest, reach)
        c = track[uu, jj]  # (P, M, 3): the centre line at sample j
        r = structure.radii_mm
        d = chord_cone_distance(
            a[uu, ii][:, None], p[uu, ii][:, None], c[:, :-1], c[:, 1:], r[:-1], r[1:]
        ).min(axis=1)
    else:
        rest = structure.point_distances(p)
        uu, jj, ii = _pairs(rest, reach)
        shift = track[uu, jj, 0] - rest_points[0]
        d = structure.point_distances(p[uu, ii] - shift)
    out = np.full(u * n, np.inf)
    np.minimum.at(out, uu * n + jj, d)
    return out.reshape(u, n)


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
    dense, owner = _chord_points(p, spacing)
    rest_d = structure.point_distances(dense)[None, :]
    reach = np.linalg.norm(track - at_rest, axis=-1).max()[None]
    _, jj, ii = _pairs(rest_d, reach, owner)
    shift = track[jj, 0] - at_rest[0]
    values = structure.point_distances(dense[ii] - shift) - step[jj]
    return float(values.min()) - 0.5 * spacing - structure.bound_mm


def _chord_points(p: FloatArray, spacing: float) -> tuple[FloatArray, np.ndarray]:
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
