"""Tubes (a vessel: a centre line with a radius at each point) and the exact distance from the
needle to them.

A tube is a chain of round cones: cone i is the convex hull of the balls of radius r_i at
c_i and r_{i+1} at c_{i+1}, which is the union of the balls centred at
``c(t) = c_i + t (c_{i+1} - c_i)`` of radius ``r(t) = r_i + t (r_{i+1} - r_i)``, t in
[0, 1] (a point of the hull is a convex combination of a point of each end ball, so it lies
in the ball of the same combination). The distance from a point x outside a union of balls
is the least distance to one of them, so the distance from x to the cone is
``min_t |x - c(t)| - r(t)``, and from the needle's chord ``p(s) = p_0 + s (p_1 - p_0)`` it is

    D = min over (s, t) in [0, 1]^2 of  |p(s) - c(t)| - r(t),

the minimum of a convex function (the norm of an affine map, less a linear one) over the
unit square. Negative values mean the chord enters the cone (a collision; the value is then
no distance). The minimum is at the function's unconstrained minimiser when that lies in
the square, else on one of the four edges. Each is closed form:

- an edge t = 0 or 1 is a point-segment distance less r_0 or r_1;
- an edge s = 0 or 1 is a point against the cone, ``min_t |e - t f| - dr t`` with
  ``e = p_s - c_0``, ``f = c_1 - c_0``, ``dr = r_1 - r_0``;
- the interior: for each t the best s projects onto the chord, which leaves the same
  one-dimensional problem with e and f projected normal to the chord.

The one-dimensional problem ``h(t) = |e - t f| - dr t``: with ``F = f.f``, ``g = e.f``,
``E = e.e``, ``h'(t) = 0`` gives ``(F t - g)^2 (F - dr^2) = dr^2 (E F - g^2)`` with
``F t - g`` of the sign of dr, one root when ``F > dr^2`` (else one ball holds the other
and h is monotone over the line). h is convex, so its least value over [0, 1] is at the
root clipped to [0, 1] or at an end; all three are evaluated.

Cost: O(S C) for S needle chords and C cones, about 150 floating point operations a pair,
in numpy over all pairs at once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from needlesteer.clearance import norms3 as _norm
from needlesteer.clearance import segment_distance
from needlesteer.se3 import FloatArray

__all__ = ["Tube", "chord_cone_distance", "point_cone_distance"]


def _dot(a: FloatArray, b: FloatArray) -> FloatArray:
    return np.asarray(np.einsum("...i,...i->...", a, b), dtype=np.float64)


def _line_min(e: FloatArray, f: FloatArray, dr: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``min over t in [0, 1] of |e - t f| - dr t`` (...,) and its t, for e, f (..., 3)."""
    big_f, g, big_e = _dot(f, f), _dot(e, f), _dot(e, e)
    steep = big_f > dr * dr
    safe = np.where(steep, big_f - dr * dr, 1.0)
    u = np.sign(dr) * np.abs(dr) * np.sqrt(np.maximum(big_e * big_f - g * g, 0.0) / safe)
    root = np.where(steep & (big_f > 0.0), (g + u) / np.where(big_f > 0.0, big_f, 1.0), 0.0)
    # h at t = 0, 1 and the clipped root, the first least kept (as argmin keeps it)
    t = np.clip(root, 0.0, 1.0)
    best, at = _norm(e), np.zeros_like(t)
    for value, where in ((_norm(e - f) - dr, 1.0), (_norm(e - t[..., None] * f) - dr * t, t)):
        lower = value < best
        best, at = np.where(lower, value, best), np.where(lower, where, at)
    return best, at


def point_cone_distance(
    x: ArrayLike, c0: ArrayLike, c1: ArrayLike, r0: ArrayLike, r1: ArrayLike
) -> FloatArray:
    """Distance (...,) from points x to the round cones of balls (c0, r0) and (c1, r1),
    broadcast; negative inside.

    >>> float(point_cone_distance([0.0, 3.0, 0.0], [0, 0, 0], [10, 0, 0], 1.0, 1.0))
    2.0
    """
    x, c0, c1 = (np.asarray(v, dtype=np.float64) for v in (x, c0, c1))
    r0 = np.asarray(r0, dtype=np.float64)
    dr = np.broadcast_to(np.asarray(r1, dtype=np.float64) - r0, np.broadcast(x[..., 0], r0).shape)
    value, _ = _line_min(x - c0, np.broadcast_to(c1 - c0, (x - c0).shape), dr)
    return np.asarray(value - r0, dtype=np.float64)


def chord_cone_distance(
    p0: ArrayLike,
    p1: ArrayLike,
    c0: ArrayLike,
    c1: ArrayLike,
    r0: ArrayLike,
    r1: ArrayLike,
) -> FloatArray:
    """Distance (...,) from the segments p0 p1 to the round cones (c0, r0), (c1, r1), all
    broadcast against each other (see the module docstring); negative where they overlap.

    Examples
    --------
    A chord crossing 4 mm above a cylinder of radius 1.5 is 2.5 mm from it; where the radius
    grows from 1 to 2 along the axis, the cone's side leans towards the chord (the least of
    ``sqrt((5 - 10 t)^2 + 16) - 1 - t``, at ``t = 0.5 + 4 / (10 sqrt(99))``):

    >>> float(chord_cone_distance([5, 4, -3], [5, 4, 3], [0, 0, 0], [10, 0, 0], 1.5, 1.5))
    2.5
    >>> round(float(chord_cone_distance([5, 4, -3], [5, 4, 3], [0, 0, 0], [10, 0, 0],
    ...                                 1.0, 2.0)), 9)
    2.479949748
    """
    arrays = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in (p0, p1, c0, c1)))
    p0, p1, c0, c1 = arrays
    shape = p0.shape[:-1]
    r0 = np.broadcast_to(np.asarray(r0, dtype=np.float64), shape)
    dr = np.broadcast_to(np.asarray(r1, dtype=np.float64), shape) - r0
    f = c1 - c0
    # the edges t = 0 and t = 1: a ball against the chord
    best = np.minimum(segment_distance(c0, p0, p1) - r0, segment_distance(c1, p0, p1) - r0 - dr)
    # the edges s = 0 and s = 1: an end of the chord against the cone
    for p in (p0, p1):
        best = np.minimum(best, _line_min(p - c0, f, dr)[0] - r0)
    # the interior: the best s for each t, then the one-dimensional problem
    d1 = p1 - p0
    dd = _dot(d1, d1)
    safe = np.where(dd > 0.0, dd, 1.0)[..., None]
    e0 = p0 - c0
    e = e0 - d1 * _dot(e0, d1)[..., None] / safe
    fp = f - d1 * _dot(f, d1)[..., None] / safe
    value, t = _line_min(e, fp, dr)
    s = -_dot(e0 - t[..., None] * f, d1) / safe[..., 0]
    inside = (dd > 0.0) & (s >= 0.0) & (s <= 1.0)
    return np.asarray(np.where(inside, np.minimum(best, value - r0), best), dtype=np.float64)


@dataclass(frozen=True, eq=False)
class Tube:
    """A tube: centre line points (P, 3), mm, world frame, and a radius (P,) at each, mm.

    ``margin_mm``: the structure's safety distance d0 (the cost's when None).
    """

    name: str
    points_mm: FloatArray
    radii_mm: FloatArray
    margin_mm: float | None = None

    kind = "tube"
    bound_mm = 0.0  # distances are exact

    def chord_distances(self, a: ArrayLike, b: ArrayLike) -> FloatArray:
        """Distance (...,) from the chords a b (..., 3) to the tube's surface, mm; negative
        where a chord enters it. Exact (see the module docstring).

        >>> t = Tube("v", np.array([[0.0, 0, 0], [10, 0, 0]]), np.array([1.0, 1.0]))
        >>> t.chord_distances([[5.0, 3.0, -1.0]], [[5.0, 3.0, 1.0]]).tolist()
        [2.0]
        """
        a = np.asarray(a, dtype=np.float64)
        b = np.asarray(b, dtype=np.float64)
        c, r = self.points_mm, self.radii_mm
        if len(c) == 1:  # a single ball
            return segment_distance(c[0], a, b) - r[0]
        return np.asarray(self.cone_distances(a, b).min(axis=-1), dtype=np.float64)

    def cone_distances(self, a: ArrayLike, b: ArrayLike) -> FloatArray:
        """Distance (..., C) from the chords a b (..., 3) to each of the tube's C cones,
        mm: cone i joins the centre line's points ``cone_ends[0][i]`` and
        ``cone_ends[1][i]`` (i and i + 1; a tube of one point is one ball, a cone of equal
        ends)."""
        a = np.asarray(a, dtype=np.float64)[..., None, :]
        b = np.asarray(b, dtype=np.float64)[..., None, :]
        i, j = self.cone_ends
        c, r = self.points_mm, self.radii_mm
        return chord_cone_distance(a, b, c[i], c[j], r[i], r[j])

    @property
    def cone_ends(self) -> tuple[np.ndarray, np.ndarray]:
        """The centre line points each cone joins (two index arrays, (C,) each)."""
        n = len(self.points_mm)
        first = np.arange(max(n - 1, 1))
        return first, np.minimum(first + 1, n - 1)

    def point_distances(self, x: ArrayLike) -> FloatArray:
        """Distance (...,) from points x (..., 3) to the tube's surface, mm; negative inside
        (the chords' distance of points, by the one-dimensional problem alone).

        >>> t = Tube("v", np.array([[0.0, 0, 0], [10, 0, 0]]), np.array([1.0, 2.0]))
        >>> x = np.array([[5.0, 4.0, 0.0], [-3.0, 0.0, 4.0]])
        >>> bool(np.allclose(t.point_distances(x), t.chord_distances(x, x), atol=1e-12))
        True
        """
        x = np.asarray(x, dtype=np.float64)
        c, r = self.points_mm, self.radii_mm
        if len(c) == 1:  # a single ball
            return np.asarray(np.linalg.norm(x - c[0], axis=-1) - r[0], dtype=np.float64)
        d = point_cone_distance(x[..., None, :], c[:-1], c[1:], r[:-1], r[1:])
        return np.asarray(d.min(axis=-1), dtype=np.float64)
