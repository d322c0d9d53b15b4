"""The general insertion error of the paper's section 3.3 (eqs. 9-13), as pure functions of points.

- ``d_gt``: distance from the tip to the target (eq. 9, 10).
- ``d_on_i``: minimum distance from the inserted needle axis (a polyline through samples of
  the exact arcs) to obstacle i's centre (eq. 9). This is what plans report as clearance.
- ``rho_i = 1/s_i - 1/d0`` when ``s_i <= d0`` else 0 (eq. 12), where ``s_i = d_on_i - r_i``
  is the distance to the obstacle's surface (``r_i = 0`` for the paper's point markers).
- ``epsilon = kappa_g/2 * d_gt^2 + kappa_o/2 * sum_i rho_i^2`` (eqs. 11, 13).
- A collision, ``d_on_i <= r_needle + r_i``, is an infinite error; ``rho`` never divides by
  zero because a collision is decided before it is evaluated.

A path's cost (eq. 17) is the sum of epsilon over samples uniform in insertion depth, so that
speed and pauses do not change which plan wins.

The clearance ``d_on`` itself, the distances from the obstacles to the needle inserted so
far at the samples and between them, is :mod:`needlesteer.clearance` (re-exported here).
Cost of the error: O(N K) for N samples and K obstacles, given ``d_on``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from needlesteer.clearance import (
    chord_to_arc_mm,
    interval_clearance,
    point_polyline_distance,
    point_segment_distances,
    prefix_clearance,
    prefix_clearances,
    segment_distance,
)
from needlesteer.se3 import FloatArray

__all__ = [
    "CostParameters",
    "chord_to_arc_mm",
    "epsilon",
    "epsilon_gt",
    "epsilon_on",
    "interval_clearance",
    "point_polyline_distance",
    "point_segment_distances",
    "prefix_clearance",
    "prefix_clearances",
    "rho",
    "segment_distance",
]


@dataclass(frozen=True)
class CostParameters:
    """Weights of the general insertion error.

    Attributes
    ----------
    kappa_g : float
        Attractive factor (1/mm^2 scale), paper value 1.
    kappa_o : float
        Repulsive factor, paper value 10.
    d0_mm : float
        Safety distance under which an obstacle repels, mm; paper value 2.
    sample_spacing_mm : float
        Spacing in insertion depth of the samples summed into a path's cost, mm.
    """

    kappa_g: float = 1.0
    kappa_o: float = 10.0
    d0_mm: float = 2.0
    sample_spacing_mm: float = 0.5


def rho(surface_distance_mm: ArrayLike, d0_mm: ArrayLike) -> FloatArray:
    """Repulsion ``1/s - 1/d0`` for ``s <= d0``, else 0 (eq. 12); inf at ``s <= 0`` (touching).

    >>> rho([0.0, 1.0, 2.0, 3.0], 2.0)
    array([inf, 0.5, 0. , 0. ])
    """
    s = np.asarray(surface_distance_mm, dtype=np.float64)
    d0 = np.asarray(d0_mm, dtype=np.float64)
    safe = np.where(s > 0.0, s, 1.0)
    out = np.where(s <= d0, 1.0 / safe - 1.0 / d0, 0.0)
    return np.asarray(np.where(s > 0.0, out, np.inf), dtype=np.float64)


def epsilon_gt(d_gt_mm: ArrayLike, kappa_g: float) -> FloatArray:
    """Targeting error ``kappa_g / 2 * d_gt^2`` (eq. 11).

    >>> epsilon_gt([2.0], 1.0)
    array([2.])
    """
    d = np.asarray(d_gt_mm, dtype=np.float64)
    return np.asarray(0.5 * kappa_g * d * d, dtype=np.float64)


def epsilon_on(
    d_on_mm: ArrayLike, kappa_o: float, d0_mm: ArrayLike, obstacle_radii_mm: ArrayLike = 0.0
) -> FloatArray:
    """Obstacle error ``kappa_o / 2 * sum_i rho_i^2`` over the last axis of ``d_on_mm`` (eq. 11);
    ``d0_mm`` one safety distance for all, or one per obstacle (K,).

    >>> float(epsilon_on([[1.0, 5.0]], 10.0, 2.0)[0])
    1.25
    """
    d = np.asarray(d_on_mm, dtype=np.float64)
    r = rho(d - np.asarray(obstacle_radii_mm, dtype=np.float64), d0_mm)
    return np.asarray(0.5 * kappa_o * np.sum(r * r, axis=-1), dtype=np.float64)


def epsilon(
    tip_mm: ArrayLike,
    target_mm: ArrayLike,
    d_on_mm: ArrayLike,
    params: CostParameters,
    needle_radius_mm: float,
    obstacle_radii_mm: ArrayLike = 0.0,
    obstacle_margins_mm: ArrayLike | None = None,
) -> FloatArray:
    """General insertion error per sample (eq. 13); ``inf`` where the needle hits an obstacle.

    Parameters
    ----------
    tip_mm, target_mm : array_like, shape (N, 3)
        Tip and target positions at each sample.
    d_on_mm : array_like, shape (N, K)
        Axis-to-centre clearance of each obstacle at each sample.
    params : CostParameters
    needle_radius_mm : float
    obstacle_radii_mm : float or array_like, shape (K,)
    obstacle_margins_mm : float or array_like, shape (K,), optional
        Each obstacle's safety distance d0 (``params.d0_mm`` for all by default).

    Returns
    -------
    eps : ndarray, shape (N,)

    Examples
    --------
    >>> params = CostParameters()
    >>> epsilon([[0, 0, 0], [0, 0, 0]], [[0, 0, 1], [0, 0, 1]], [[1.0], [0.2]], params, 0.29)
    array([1., inf])
    """
    tip = np.asarray(tip_mm, dtype=np.float64)
    target = np.asarray(target_mm, dtype=np.float64)
    d_on = np.asarray(d_on_mm, dtype=np.float64)
    radii = np.broadcast_to(np.asarray(obstacle_radii_mm, dtype=np.float64), d_on.shape[-1:])
    hit = np.any(d_on <= needle_radius_mm + radii, axis=-1)
    d_safe = np.where(d_on <= needle_radius_mm + radii, np.inf, d_on)
    eps = epsilon_gt(np.linalg.norm(tip - target, axis=-1), params.kappa_g) + epsilon_on(
        d_safe,
        params.kappa_o,
        params.d0_mm if obstacle_margins_mm is None else obstacle_margins_mm,
        radii,
    )
    return np.asarray(np.where(hit, np.inf, eps), dtype=np.float64)
