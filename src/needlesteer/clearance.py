"""The clearance ``d_on`` of the paper's eq. 9: obstacles to the needle inserted so far.

Distances to a polyline are exact (point to segment, clamped projection). For obstacles that
do not move, the clearance of every prefix of the needle is a running minimum over its
segments: O(N K) for N samples and K obstacles. For obstacles that move with the insertion
(one position per sample), sample j must be compared with every segment inserted so far, which
is O(N^2 K) done directly. :func:`prefix_clearance` prunes it, still exactly: the samples are
taken in blocks of B; in a block, obstacle k stays in a ball of centre c and radius r (the
tissue moves it little over a few mm of insertion), so a segment at distance D from c is
between D - r and D + r from every position in the block. If M is the smallest D over the
segments a sample has seen, a segment with D > M + 2 r cannot hold that sample's minimum.
The segments before the block are pruned with the bound of its first sample, the block's
own segments sample by sample; the few that remain (near the closest approach, one or two
on the paper's paths, and the tip's last segments while it approaches) are compared
exactly. Cost O(N^2 K / B) for the distances to the balls' centres, plus O(N K C) for C
candidates per sample, against N^2 K. :func:`prefix_clearances` does U needles at once
(the fan's candidates), in the same numpy calls.

Those are distances at the samples: between two samples a moving obstacle may come closer
to the needle than at either, so their minimum is no bound on the true one. What a plan
reports as its clearance is :func:`interval_clearance`, the exact minimum between the
samples too: from sample j to j + 1 the tip and the obstacle move linearly in one
parameter tau in [0, 1] (the obstacle from o_j to o_{j+1}, the tip along the chord from
p_j to p_{j+1}). Over that interval the distance from the obstacle to a chord i < j
already inserted is the distance between two segments, the obstacle's path
[o_j, o_{j+1}] and the chord (the minimum of a convex quadratic over the unit square:
its interior critical point, else the four point-segment distances of its edges); to the
growing chord, the points p_j + sigma (p_{j+1} - p_j) with 0 <= sigma <= tau, it is the
distance from the origin to the triangle o_j - p_j, o_{j+1} - p_j, o_{j+1} - p_{j+1} (the
differences o(tau) - p over that set). A sample may repeat the tip's position (the needle
rests while the tissue relaxes): its interval is the obstacle's motion alone. Pruning,
exactly: the growing chords' distances give an upper bound U_k of the answer; the
intervals are taken in blocks of B, obstacle k staying within a ball of radius r in a
block, and a chord farther than U_k + r from the ball's centre cannot hold the minimum.
Cost O(N K) for the growing chords and the balls, O(N^2 K / B) for the chords' distances
to the balls, and O(N K C B) segment-segment distances for the C chords per block that
remain (those near the closest approach). The distances are to the chords; a needle of
curvature kappa departs from its chord of arc length h by at most kappa h^2 / 8 (the
interpolation error of a curve with ``|x''| = kappa``), which the caller subtracts to
bound the distance to the arcs (:func:`chord_to_arc_mm`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from needlesteer.se3 import FloatArray

__all__ = [
    "chord_to_arc_mm",
    "interval_clearance",
    "point_polyline_distance",
    "point_segment_distances",
    "prefix_clearance",
    "prefix_clearances",
    "segment_distance",
]


def point_segment_distances(points: ArrayLike, a: ArrayLike, b: ArrayLike) -> FloatArray:
    """Distances (P, S) from points (P, 3) to segments from ``a`` (S, 3) to ``b`` (S, 3).

    >>> point_segment_distances([[0.0, 1.0, 0.0], [3.0, 0.0, 0.0]],
    ...                         [[0.0, 0.0, 0.0]], [[2.0, 0.0, 0.0]])
    array([[1.],
           [1.]])
    """
    p = np.asarray(points, dtype=np.float64)[:, None, :]
    a = np.asarray(a, dtype=np.float64)[None, :, :]
    b = np.asarray(b, dtype=np.float64)[None, :, :]
    ab = b - a
    denom = np.einsum("...i,...i->...", ab, ab)
    t = np.einsum("...i,...i->...", p - a, ab) / np.where(denom > 0.0, denom, 1.0)
    t = np.clip(np.where(denom > 0.0, t, 0.0), 0.0, 1.0)
    closest = a + t[..., None] * ab
    return np.asarray(np.linalg.norm(p - closest, axis=-1), dtype=np.float64)


def point_polyline_distance(points: ArrayLike, polyline: ArrayLike) -> FloatArray:
    """Exact distance (P,) from points (P, 3) to a polyline (N, 3), N >= 1.

    >>> point_polyline_distance([[1.0, 1.0, 0.0]], [[0, 0, 0], [2, 0, 0], [2, 2, 0]])
    array([1.])
    """
    line = np.asarray(polyline, dtype=np.float64)
    if len(line) == 1:
        line = np.vstack([line, line])
    return point_segment_distances(points, line[:-1], line[1:]).min(axis=1)


def prefix_clearance(polyline: ArrayLike, obstacles: ArrayLike, block: int = 16) -> FloatArray:
    """``d_on`` (N, K): distance from obstacle k to the needle inserted up to sample j.

    Parameters
    ----------
    polyline : array_like, shape (N, 3)
        Needle axis samples in order of insertion depth; sample j is the tip at step j.
    obstacles : array_like, shape (K, 3) or (N, K, 3)
        Obstacle centres, fixed, or one position per sample (moving with the tissue).
    block : int
        Samples per block in the moving case (see the module docstring).

    Returns
    -------
    d_on : ndarray, shape (N, K)

    Examples
    --------
    >>> prefix_clearance([[0, 0, 0], [0, 0, 1], [0, 0, 2]], [[1.0, 0.0, 2.0]])
    array([[2.23606798],
           [1.41421356],
           [1.        ]])
    """
    line = np.asarray(polyline, dtype=np.float64)
    obs = np.asarray(obstacles, dtype=np.float64)
    n = len(line)
    if obs.ndim == 2:
        if obs.shape[0] == 0:
            return np.zeros((n, 0))
        first = np.linalg.norm(obs - line[0], axis=1)[None, :]
        if n == 1:
            return first
        seg = point_segment_distances(obs, line[:-1], line[1:]).T  # (N - 1, K)
        return np.minimum.accumulate(np.vstack([first, seg]), axis=0)
    return prefix_clearances(line[None], obs[None], block)[0]


def prefix_clearances(polylines: ArrayLike, obstacles: ArrayLike, block: int = 16) -> FloatArray:
    """:func:`prefix_clearance` of U needles at once, with moving obstacles: ``d_on``
    (U, N, K) for ``polylines`` (U, N, 3) and ``obstacles`` (U, N, K, 3).

    The needles share the numpy calls, not the pruning: each block of each needle keeps
    its own candidate segments (a ragged list). The fan planner scores its candidates
    this way; a needle shorter than the others is padded with copies of its last sample
    (a zero-length segment changes no minimum).

    >>> line = np.array([[[0, 0, 0], [0, 0, 1], [0, 0, 2]]], dtype=float)
    >>> prefix_clearances(line, np.full((1, 3, 1, 3), [1.0, 0.0, 2.0]))[0, :, 0].round(4)
    array([2.2361, 1.4142, 1.    ])
    """
    line = np.asarray(polylines, dtype=np.float64)
    obs = np.asarray(obstacles, dtype=np.float64)
    u, n, k = obs.shape[:3]
    out = np.empty((u, n, k))
    out[:, 0] = np.linalg.norm(obs[:, 0] - line[:, :1], axis=2)
    if n == 1 or k == 0:
        return out
    s0 = 1  # the first sample the blocks cover
    shared = _shared_prefix(line, obs, block)
    if shared is not None:
        out[:, : len(shared)] = shared
        s0 = len(shared)
        if s0 == n:
            return out
    blocks = _ball_blocks(line, obs, s0, block)
    best = _before_each_block(line, blocks)
    best = _within_each_block(line, blocks, best)
    d = np.sqrt(np.maximum(best, 0.0)).reshape(u, blocks.count, k, block)
    out[:, s0:] = d.transpose(0, 1, 3, 2).reshape(u, blocks.count * block, k)[:, : n - s0]
    return out


def _shared_prefix(line: FloatArray, obs: FloatArray, block: int) -> FloatArray | None:
    """``d_on`` (S, K) of the first S samples, when every needle shares them (a fan's
    executed prefix: computed once) and S >= 2; else None."""
    u, n = obs.shape[:2]
    if u <= 1:
        return None
    same = (line == line[:1]).all(axis=(0, 2)) & (obs == obs[:1]).all(axis=(0, 2, 3))
    shared = n if same.all() else int(np.argmin(same))
    if shared < 2:
        return None
    return prefix_clearances(line[:1, :shared], obs[:1, :shared], block)[0]


@dataclass(frozen=True)
class _Blocks:
    """The samples s0.. of U needles in blocks of B, each obstacle's positions in a block
    within a ball, and the squared distances from the balls' centres to every segment.

    Attributes
    ----------
    count : int
        Blocks, the last one padded with copies of the last sample.
    starts : ndarray, shape (blocks,)
        The global index of each block's first sample.
    rel : ndarray, shape (U * blocks * K, B, 3)
        Each (needle, block, obstacle) group's positions about its ball's centre.
    centre : ndarray, shape (U * blocks * K, 3)
        The centre of each group's ball.
    far, running : ndarray, shape (U, blocks, K, N - 1)
        Squared distances from each ball's centre to the segments, and their running
        minimum over the segments.
    slack : ndarray, shape (U, blocks, K)
        Twice each ball's radius, and 1e-6 mm (more than the rounding of the expanded
        squares, so pruning loses nothing).
    """

    count: int
    starts: np.ndarray
    rel: FloatArray
    centre: FloatArray
    far: FloatArray
    running: FloatArray
    slack: FloatArray


def _ball_blocks(line: FloatArray, obs: FloatArray, s0: int, block: int) -> _Blocks:
    """The blocks of samples s0.. of :func:`prefix_clearances` and their balls."""
    u, n, k = obs.shape[:3]
    a, b = line[:, :-1], line[:, 1:]
    # blocks of samples s0.., the last one padded with copies of the last sample
    nb = -(-(n - s0) // block)
    pad = np.concatenate([obs[:, s0:], np.repeat(obs[:, -1:], nb * block - (n - s0), axis=1)], 1)
    here = pad.reshape(u, nb, block, k, 3)
    starts = s0 + block * np.arange(nb)
    centres = here.mean(axis=2)  # (U, blocks, K, 3)
    radii = np.linalg.norm(here - centres[:, :, None], axis=4).max(axis=2)  # (U, blocks, K)
    flat = centres.reshape(u, -1, 3)
    centre = flat.mean(axis=1)[:, None]  # (U, 1, 3)
    far = _squared_by_products((flat - centre).transpose(0, 2, 1), a - centre, b - a)
    far = far.transpose(0, 2, 1).reshape(u, nb, k, n - 1)  # squared, as every bound below
    return _Blocks(
        count=nb,
        starts=starts,
        rel=(here - centres[:, :, None]).transpose(0, 1, 3, 2, 4).reshape(-1, block, 3),
        centre=centres.reshape(-1, 3),  # of each (needle, block, obstacle) group
        far=far,
        running=np.minimum.accumulate(far, axis=3),
        slack=2.0 * radii + 1e-6,  # (U, blocks, K)
    )


def _group_squared(
    line: FloatArray,
    blocks: _Blocks,
    p: FloatArray,
    group: np.ndarray,
    uu: np.ndarray,
    seg: np.ndarray,
) -> FloatArray:
    """(T, P): points p (T, P, 3), about their group's centre, to needle uu's segment."""
    a, b = line[:, :-1], line[:, 1:]
    a0 = a[uu, seg] - blocks.centre[group]
    ab = b[uu, seg] - a[uu, seg]
    return _squared_by_products(p.transpose(0, 2, 1), a0[:, None], ab[:, None])[:, 0]


def _before_each_block(line: FloatArray, blocks: _Blocks) -> FloatArray:
    """The squared minimum (U * blocks * K, B) over the segments before each block, each
    against the block's samples.

    Sample j (global index) sees segments 0 .. j - 1; M_i, the running minimum of the
    distances from the block's centre to segments 0 .. i, bounds its minimum by
    M_{j-1} + r, and a segment farther than M_{j-1} + 2 r cannot hold it. Segments before
    the block are pruned with the bound of its first sample (the loosest), the block's own
    segments pair by pair (:func:`_within_each_block`).
    """
    _, nb, k, m = blocks.far.shape
    n = m + 1
    first = np.minimum(blocks.starts, n - 1) - 1  # the segment before each block's first sample
    m0 = blocks.running[:, np.arange(nb), :, first].transpose(1, 0, 2)  # (U, blocks, K)
    bound0 = (np.sqrt(m0) + blocks.slack) ** 2
    i = np.arange(n - 1)
    before = (blocks.far <= bound0[..., None]) & (i < blocks.starts[:, None])[None, :, None, :]
    uu, bb, kk, ii = np.nonzero(before)
    group = (uu * nb + bb) * k + kk
    best = _group_squared(line, blocks, blocks.rel[group], group, uu, ii)
    return np.minimum.reduceat(best, np.flatnonzero(np.diff(group, prepend=-1)), axis=0)


def _within_each_block(line: FloatArray, blocks: _Blocks, best: FloatArray) -> FloatArray:
    """``best`` lowered by the block's own segments: sample s (global j = start + s) with
    segment start + q, q < s, where the segment is within the sample's bound."""
    _, nb, k, m = blocks.far.shape
    n = m + 1
    block = blocks.rel.shape[1]
    starts = blocks.starts
    q = np.arange(block)
    own = np.minimum(starts[:, None] + q[None, :], n - 2)  # (blocks, B) segment indices
    sample_prev = np.minimum(starts[:, None] + q[None, :], n - 1) - 1  # j - 1 for each s
    m_ = blocks.running[:, np.arange(nb)[:, None], :, sample_prev].transpose(2, 0, 1, 3)
    bound = (np.sqrt(m_.transpose(0, 1, 3, 2)) + blocks.slack[:, :, :, None]) ** 2
    far_own = blocks.far[:, np.arange(nb)[:, None], :, own].transpose(2, 0, 1, 3)
    far_own = far_own.transpose(0, 1, 3, 2)  # (U, blocks, K, B): by own segment
    pair = (far_own[:, :, :, None, :] <= bound[..., None]) & (q[None, :] < q[:, None])
    uu, bb, kk, ss, qq = np.nonzero(pair)  # (U, blocks, K, sample s, own segment q)
    if len(uu):
        group = (uu * nb + bb) * k + kk
        d2 = _group_squared(line, blocks, blocks.rel[group, ss][:, None], group, uu, own[bb, qq])
        d2 = d2[:, 0]
        flat_gs = group * block + ss
        cut = np.flatnonzero(np.diff(flat_gs, prepend=-1))
        where = flat_gs[cut]
        best = best.reshape(-1)
        best[where] = np.minimum(best[where], np.minimum.reduceat(d2, cut))
    return best


def _squared_by_products(p: FloatArray, a: FloatArray, ab: FloatArray) -> FloatArray:
    """Squared distances (..., W, P) from points ``p`` (..., 3, P) to segments ``a + t ab``
    (..., W, 3).

    In matrix products (no (W, P, 3) array): ``|p - a - t ab|^2`` expanded, with p and a
    taken about a nearby origin so that the expanded squares lose no precision.
    """
    pa = np.matmul(a, p)
    along = np.matmul(ab, p) - np.einsum("...wi,...wi->...w", a, ab)[..., None]  # (p-a).ab
    abab = np.einsum("...wi,...wi->...w", ab, ab)[..., None]
    aa = np.einsum("...wi,...wi->...w", a, a)[..., None]
    pp = (p * p).sum(axis=-2)[..., None, :]
    t = np.minimum(np.maximum(along / np.where(abab > 0.0, abab, 1.0), 0.0), 1.0)
    d2 = pp - 2.0 * pa + aa - t * (2.0 * along - t * abab)
    return np.asarray(np.maximum(d2, 0.0), dtype=np.float64)


def chord_to_arc_mm(kappa: float, arc_mm: float) -> float:
    """How far an arc of curvature ``kappa`` (1/mm) and length ``arc_mm`` (mm) departs from
    its chord, at most: ``|kappa| h^2 / 8``, mm.

    It bounds both the distance of the arc to its chord and the distance from the point at
    arc length s to the point at the same fraction s / h of the chord (the interpolation
    error of a curve with ``|x''| = kappa``, ``kappa s (h - s) / 2``); the exact sagitta,
    ``(1 - cos(kappa h / 2)) / kappa``, is below it.

    >>> chord_to_arc_mm(0.01, 2.0)
    0.005
    """
    return abs(kappa) * arc_mm * arc_mm / 8.0


def interval_clearance(polyline: ArrayLike, obstacles: ArrayLike, block: int = 16) -> FloatArray:
    """The exact minimum (K,) over the insertion of the distance from each obstacle to the
    needle inserted so far, between the samples too (see the module docstring).

    Parameters
    ----------
    polyline : array_like, shape (N, 3)
        The tip at each sample, in order of insertion: the needle at sample j is the
        polyline up to it. Consecutive samples may be equal (the needle rests).
    obstacles : array_like, shape (N, K, 3) or (K, 3)
        Obstacle centres at each sample, moving linearly from one to the next; or fixed.
    block : int
        Intervals per block of the pruning.

    Returns
    -------
    d_on_min : ndarray, shape (K,)
        Distances to the chords between the samples, mm (not to the arcs they stand for:
        see :func:`chord_to_arc_mm`).

    Examples
    --------
    An obstacle crossing ahead of the tip: 1.5 mm from the needle at the first sample and
    1.118 mm at the second, it comes within sqrt(0.45) = 0.671 mm between them.

    >>> tip = [[0.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    >>> obstacle = [[[1.0, 0.5, 1.0]], [[-1.0, 0.5, 1.0]]]
    >>> prefix_clearance(tip, obstacle)[:, 0].round(4)
    array([1.5  , 1.118])
    >>> interval_clearance(tip, obstacle).round(4)
    array([0.6708])
    """
    p = np.asarray(polyline, dtype=np.float64)
    o = np.asarray(obstacles, dtype=np.float64)
    n = len(p)
    if o.ndim == 2 and len(o) and n > 1:  # fixed obstacles: the distance to every chord
        return np.asarray(point_segment_distances(o, p[:-1], p[1:]).min(axis=1))
    if o.ndim == 2:
        o = np.broadcast_to(o, (n, *o.shape))
    k = o.shape[1]
    if k == 0:
        return np.zeros(0)
    if n == 1:
        return np.asarray(np.linalg.norm(o[0] - p[0], axis=1), dtype=np.float64)
    # the growing chord of each interval (its first sample included): an upper bound U_k
    grow = _origin_triangle_distance(
        o[:-1] - p[:-1, None], o[1:] - p[:-1, None], o[1:] - p[1:, None]
    )
    best = np.asarray(grow.min(axis=0), dtype=np.float64)  # (K,)
    # the chords inserted before an interval, blocks of B intervals pruned by their balls
    m = n - 1
    nb = -(-m // block)
    intervals = np.minimum(np.arange(nb * block), m - 1).reshape(nb, block)  # last padded
    ends = np.concatenate([o[intervals], o[intervals + 1]], axis=1)  # (blocks, 2 B, K, 3)
    centre = 0.5 * (ends.min(axis=1) + ends.max(axis=1))  # (blocks, K, 3)
    radius = np.linalg.norm(ends - centre[:, None], axis=3).max(axis=1)  # (blocks, K)
    far = point_segment_distances(centre.reshape(-1, 3), p[:-1], p[1:]).reshape(nb, k, m)
    # (1e-9 mm: more than the rounding of these distances, so pruning loses nothing)
    near = far - radius[..., None] <= best[None, :, None] + 1e-9
    near &= np.arange(m)[None, None, :] < intervals[:, -1][:, None, None]
    bb, kk, ii = np.nonzero(near)
    after = intervals[bb] > ii[:, None]  # (pairs, B): the block's intervals after the chord
    pair, q = np.nonzero(after)
    r, kk, ii = intervals[bb[pair], q], kk[pair], ii[pair]
    if len(r):
        d = _segment_segment_distance(o[r, kk], o[r + 1, kk], p[ii], p[ii + 1])
        np.minimum.at(best, kk, d)
    return best


def _dot(a: FloatArray, b: FloatArray) -> FloatArray:
    return np.asarray(np.einsum("...i,...i->...", a, b), dtype=np.float64)


def segment_distance(x: ArrayLike, a: ArrayLike, b: ArrayLike) -> FloatArray:
    """Distances (...,) from points x to the segments a b, element by element (broadcast
    (..., 3)); :func:`point_segment_distances` gives every point against every segment.

    >>> float(segment_distance([1.0, 1.0, 0.0], [0.0, 0.0, 0.0], [2.0, 0.0, 0.0]))
    1.0
    """
    x = np.asarray(x, dtype=np.float64)
    return _origin_segment_distance(np.asarray(a) - x, np.asarray(b) - x)


def _origin_segment_distance(a: FloatArray, b: FloatArray) -> FloatArray:
    """Distances (...) from the origin to the segments from ``a`` (..., 3) to ``b``."""
    ab = b - a
    den = _dot(ab, ab)
    t = np.clip(-_dot(a, ab) / np.where(den > 0.0, den, 1.0), 0.0, 1.0)
    return norms3(a + t[..., None] * ab)


def norms3(v: FloatArray) -> FloatArray:
    """|v| (...,) of vectors v (..., 3), summed as ``np.linalg.norm`` sums them (x, y, z,
    so the same bits) without its set-up, which dominates on the many small arrays of a
    planner's clearances (other lengths: ``np.linalg.norm``)."""
    if v.shape[-1] != 3:
        return np.asarray(np.linalg.norm(v, axis=-1), dtype=np.float64)
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    return np.asarray(np.sqrt(x * x + y * y + z * z), dtype=np.float64)


# A triangle or a pair of segments this flat (|cross|^2 under this share of the product of
# the squared lengths: an angle under 1e-8 rad) is taken by its edges alone, which are then
# within 1e-8 times its size of the exact distance; for the others an interior minimum is
# taken as the distance to their plane (or between the two lines), never above the exact.
_FLAT = 1e-16
_INSIDE = 1e-12  # a projection this close to the boundary counts as inside (the lower value)


def _origin_triangle_distance(a: FloatArray, b: FloatArray, c: FloatArray) -> FloatArray:
    """Distances (...) from the origin to the triangles ``a, b, c`` (..., 3), degenerate
    ones (a segment, a point) included."""
    edges = np.minimum(
        np.minimum(_origin_segment_distance(a, b), _origin_segment_distance(b, c)),
        _origin_segment_distance(c, a),
    )
    e0, e1 = b - a, c - a
    d00, d01, d11 = _dot(e0, e0), _dot(e0, e1), _dot(e1, e1)
    normal = np.cross(e0, e1)
    nn = _dot(normal, normal)
    solid = nn > _FLAT * d00 * d11
    safe = np.where(solid, nn, 1.0)
    d20, d21 = -_dot(a, e0), -_dot(a, e1)
    v = (d11 * d20 - d01 * d21) / safe  # barycentric coordinates of the origin's projection
    w = (d00 * d21 - d01 * d20) / safe
    inside = solid & (v >= -_INSIDE) & (w >= -_INSIDE) & (v + w <= 1.0 + _INSIDE)
    plane = np.abs(_dot(a, normal)) / np.sqrt(safe)
    return np.asarray(np.where(inside, np.minimum(plane, edges), edges), dtype=np.float64)


def _segment_segment_distance(
    p0: FloatArray, p1: FloatArray, q0: FloatArray, q1: FloatArray
) -> FloatArray:
    """Distances (...) between the segments ``p0 p1`` and ``q0 q1`` (..., 3): the minimum
    of ``|p0 + s (p1 - p0) - q0 - t (q1 - q0)|`` over the unit square, at its interior
    critical point or on its four edges."""
    ends_p = np.minimum(
        _origin_segment_distance(q0 - p0, q1 - p0), _origin_segment_distance(q0 - p1, q1 - p1)
    )
    ends_q = np.minimum(
        _origin_segment_distance(p0 - q0, p1 - q0), _origin_segment_distance(p0 - q1, p1 - q1)
    )
    edges = np.minimum(ends_p, ends_q)
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a, e, b = _dot(d1, d1), _dot(d2, d2), _dot(d1, d2)
    c, f = _dot(d1, r), _dot(d2, r)
    normal = np.cross(d1, d2)
    nn = _dot(normal, normal)  # a e - b^2, without its cancellation
    skew = nn > _FLAT * a * e
    safe = np.where(skew, nn, 1.0)
    s = (b * f - c * e) / safe
    t = (a * f - b * c) / safe
    inside = skew & (s >= -_INSIDE) & (s <= 1.0 + _INSIDE) & (t >= -_INSIDE) & (t <= 1.0 + _INSIDE)
    lines = np.abs(_dot(r, normal)) / np.sqrt(safe)
    return np.asarray(np.where(inside, np.minimum(lines, edges), edges), dtype=np.float64)
