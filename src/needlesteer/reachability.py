"""Which points a bevel-tip needle can reach from a pose, and from where a target is reachable.

Geometry used here. Seen from a start frame, the set of tips reachable with free relative
turns is symmetric about the start axis (a turn of the first segment rotates the whole
path about it), so reachability depends only on a point's axial depth ``a`` and radial
offset ``r`` in that frame.

- Outer bound: no curvature-bounded path gets further from the axis, at axial depth a, than
  the single arc, ``r_max(a) = (1 - sqrt(1 - (kappa a)^2)) / kappa`` (and nothing beyond
  ``a = 1 / kappa`` with a single turn direction is needed here: the needle radii are metres).
- Dead zone: with n segments of fixed nominal length, to first order in kappa the lateral
  offset of the tip at depth D is ``kappa * sum_i c_i u_i`` with unit vectors u_i (the
  bend directions) and ``c_i = integral over segment i of (D - s) ds``. The smallest
  reachable offset is ``kappa * max(0, 2 max_i c_i - sum_i c_i)`` (a polygon closes only when
  its longest side is no longer than the rest). For 3 segments of 33.33 mm to the paper's
  target (D = 97.64 mm) that is 631 kappa mm (SPEC.md). Adding segments removes it.
- The decision itself is numerical: inverse kinematics from several starts; a point is
  reachable when one of them ends within the tolerance. The analytic bounds above give
  the reason when it is not. Cost: O(1) for a point the bounds rule out, else up to
  ``n_starts`` inverse-kinematics solves (tens of O(n) evaluations each).

:func:`insertion_points` is the search of the paper's eq. 14 over a face of the tissue;
:func:`insertion_pose` is eq. 14 itself.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from needlesteer.kinematics import IKSolution, forward_kinematics, inverse_kinematics
from needlesteer.se3 import FloatArray, inv

__all__ = [
    "Reachability",
    "ReachabilityKind",
    "dead_zone_offset_mm",
    "insertion_points",
    "insertion_pose",
    "lengths_to_depth",
    "outer_offset_mm",
    "reachability",
]


ReachabilityKind = Literal[
    "reachable", "behind", "too_deep", "beyond_bend", "straight_offset", "dead_zone", "no_solution"
]
"""``reachable``; or why not: ``behind``, ``too_deep``, ``beyond_bend``,
``straight_offset`` (no number of segments helps), ``dead_zone`` or ``no_solution`` (more
segments may help)."""


@dataclass(frozen=True)
class Reachability:
    """Whether a point is reachable, how close the best attempt got, and why not.

    Attributes
    ----------
    reachable : bool
    residual_mm : float
        Distance from the best tip found to the point.
    reason : str
        Empty when reachable; otherwise one sentence a person can act on.
    solution : IKSolution or None
        The best inverse-kinematics solution tried.
    axial_mm, radial_mm : float
        The point's depth along, and distance from, the start axis.
    kind : ReachabilityKind
        ``reachable``; or why not: ``behind``, ``too_deep``, ``beyond_bend``,
        ``straight_offset`` (no number of segments helps), ``dead_zone`` or ``no_solution``
        (more segments may help).
    """

    reachable: bool
    residual_mm: float
    reason: str
    solution: IKSolution | None
    axial_mm: float
    radial_mm: float
    kind: ReachabilityKind = "reachable"

    @property
    def more_segments_may_help(self) -> bool:
        """False when the point is out of reach whatever the number of segments."""
        return self.kind in ("reachable", "dead_zone", "no_solution")


def lengths_to_depth(lengths_mm: ArrayLike, depth_mm: float) -> FloatArray:
    """Nominal lengths cut (or the last one stretched) so that they add up to ``depth_mm``.

    >>> lengths_to_depth([10.0, 10.0, 10.0], 25.0)
    array([10., 10.,  5.])
    >>> lengths_to_depth([10.0, 10.0], 25.0)
    array([10., 15.])
    """
    lengths = np.asarray(lengths_mm, dtype=np.float64)
    ends = np.cumsum(lengths)
    n = int(np.searchsorted(ends, depth_mm - 1e-12)) + 1
    n = min(n, len(lengths))
    out = lengths[:n].copy()
    out[-1] = depth_mm - (ends[n - 2] if n > 1 else 0.0)
    return out


def dead_zone_offset_mm(kappa: float, lengths_mm: ArrayLike, depth_mm: float) -> float:
    """Smallest lateral tip offset reachable at ``depth_mm`` with these segments, first order.

    Parameters
    ----------
    kappa : float
        Curvature, 1/mm.
    lengths_mm : array_like, shape (n,)
        Nominal segment lengths; the last is stretched or the list cut to reach ``depth_mm``.
    depth_mm : float
        Arc length at which the tip stops.

    Examples
    --------
    SPEC.md's numbers: 3 segments of 33.33 mm to the paper's target depth, radius 664 mm:

    >>> round(dead_zone_offset_mm(1 / 664, [33.33] * 3, 97.64) * 664)
    631
    """
    ls = lengths_to_depth(lengths_mm, depth_mm)
    ends = np.cumsum(ls)
    starts = ends - ls
    c = ls * (depth_mm - 0.5 * (starts + ends))
    return float(kappa * max(0.0, 2.0 * c.max() - c.sum()))


def outer_offset_mm(kappa: float, axial_mm: float) -> float:
    """Largest lateral offset at axial depth ``axial_mm`` of any path of curvature ``kappa``.

    The bound holds while the arc has turned less than 90 degrees (``kappa * axial < 1``);
    past that a path can curl back and reach any offset, and the bound is infinite.

    >>> round(outer_offset_mm(0.01, 60.0), 6)  # an arc of radius 100 mm, 60 mm ahead
    20.0
    >>> outer_offset_mm(0.01, 100.0)
    inf
    """
    if kappa == 0.0:
        return 0.0
    ka = kappa * axial_mm
    if ka >= 1.0:
        return float("inf")
    return float(ka * ka / (1.0 + np.sqrt(1.0 - ka * ka)) / kappa)


def reachability(
    T_world_start: ArrayLike,
    point_mm: ArrayLike,
    kappa: float,
    lengths_mm: ArrayLike,
    max_depth_mm: float,
    tol_mm: float = 0.5,
    n_starts: int = 8,
) -> Reachability:
    """Can the tip end within ``tol_mm`` of ``point_mm`` from ``T_world_start``?

    The first segments keep their nominal lengths; the last one stops the tip on the point,
    and the total depth stays within ``max_depth_mm``.

    Parameters
    ----------
    T_world_start : array_like, shape (4, 4)
        Tip frame where the insertion (or its remainder) starts.
    point_mm : array_like, shape (3,)
    kappa : float
        Curvature, 1/mm; 0 for a straight needle.
    lengths_mm : array_like, shape (n,)
        Nominal segment lengths, mm.
    max_depth_mm : float
        The needle length left, mm.
    tol_mm : float
    n_starts : int
        Initial guesses of the second turn tried, spread over the full turn.

    Examples
    --------
    >>> r = reachability(np.eye(4), [0.0, 0.1, 97.64], 1 / 664, [33.33] * 3, 150.0, 0.5)
    >>> r.reachable, 'dead zone' in r.reason
    (False, True)
    >>> reachability(np.eye(4), [0.0, 3.0, 97.64], 1 / 664, [33.33] * 3, 150.0).reachable
    True
    """
    T0 = np.asarray(T_world_start, dtype=np.float64)
    q = (inv(T0) @ np.append(np.asarray(point_mm, dtype=np.float64), 1.0))[:3]
    out_of_bounds = _outside_bounds(T0, point_mm, q, kappa, max_depth_mm, tol_mm)
    if out_of_bounds is not None:
        return out_of_bounds
    return _searched(
        T0,
        point_mm,
        q,
        kappa,
        np.asarray(lengths_mm, dtype=np.float64),
        max_depth_mm,
        tol_mm,
        n_starts,
    )


def _outside_bounds(
    T0: FloatArray,
    point_mm: ArrayLike,
    q: FloatArray,
    kappa: float,
    max_depth_mm: float,
    tol_mm: float,
) -> Reachability | None:
    """The analytic answer where there is one (the point ``q`` (3,) in the start frame):
    behind the start, a straight needle, too deep, or beyond the bend; None where only the
    numerical search can tell."""
    axial, radial = float(q[2]), float(np.hypot(q[0], q[1]))

    def fail(kind: ReachabilityKind, reason: str, residual: float) -> Reachability:
        return Reachability(False, residual, reason, None, axial, radial, kind)

    if axial <= 0.0:
        return fail(
            "behind",
            f"the point is {max(0.0, -axial):.3g} mm behind the start (it must lie ahead)",
            float(np.linalg.norm(q)),
        )
    if kappa == 0.0:
        residual = (
            radial if axial <= max_depth_mm else float(np.hypot(radial, axial - max_depth_mm))
        )
        if residual <= tol_mm:
            sol = inverse_kinematics(
                T0,
                point_mm,
                [axial],
                0.0,
                [0.0],
                last_length_bounds_mm=(0.0, max_depth_mm),
                tol_mm=tol_mm,
            )
            return Reachability(True, sol.residual_mm, "", sol, axial, radial)
        return fail(
            "straight_offset",
            f"a straight needle passes {radial:.3g} mm from the point (tolerance {tol_mm:g} mm)",
            residual,
        )
    if axial > max_depth_mm:
        return fail(
            "too_deep",
            f"the point is {axial:.4g} mm deep, beyond the {max_depth_mm:.4g} mm of needle left",
            axial - max_depth_mm,
        )
    r_out = outer_offset_mm(kappa, axial)
    if radial > r_out + tol_mm:
        return fail(
            "beyond_bend",
            f"the point is {radial:.3g} mm off the axis at {axial:.4g} mm depth; a needle "
            f"of radius {1 / kappa:.4g} mm bends at most {r_out:.3g} mm there",
            radial - r_out,
        )
    return None


def _searched(
    T0: FloatArray,
    point_mm: ArrayLike,
    q: FloatArray,
    kappa: float,
    lengths: FloatArray,
    max_depth_mm: float,
    tol_mm: float,
    n_starts: int,
) -> Reachability:
    """The numerical answer: inverse kinematics from ``n_starts`` second turns; where none
    reaches, the dead zone (or no solution) as the reason."""
    axial, radial = float(q[2]), float(np.hypot(q[0], q[1]))
    # needle-free guess of the depth: the arc length of a single arc to the point
    depth_guess = min(max_depth_mm, axial + radial * radial / (2 * axial) if axial > 0 else axial)
    nominal = lengths_to_depth(lengths, max(depth_guess, 1e-3))
    # the first turn points the bevel at the point; the second is spread over the turn
    phi1 = float(np.arctan2(-q[0], q[1]))
    fixed = float(nominal[:-1].sum())
    bounds = (0.0, max_depth_mm - fixed)
    best: IKSolution | None = None
    for j in range(n_starts if len(nominal) > 1 else 1):
        guess = np.zeros(len(nominal))
        guess[0] = phi1
        if len(nominal) > 1:
            guess[1] = -np.pi + 2 * np.pi * j / n_starts
        sol = inverse_kinematics(
            T0, point_mm, nominal, kappa, guess, last_length_bounds_mm=bounds, tol_mm=tol_mm
        )
        if best is None or sol.residual_mm < best.residual_mm:
            best = sol
        if sol.reachable:
            return Reachability(True, sol.residual_mm, "", sol, axial, radial)
    assert best is not None
    dz = dead_zone_offset_mm(kappa, lengths, axial)
    kind: ReachabilityKind = "dead_zone" if radial < dz else "no_solution"
    if kind == "dead_zone":
        reason = (
            f"the point lies in the dead zone near the straight line: {radial:.3g} mm off "
            f"the axis, but {len(nominal)} segments of these lengths cannot end less than "
            f"{dz:.3g} mm off it; more (shorter) segments remove the dead zone"
        )
    else:
        reason = (
            f"no turn sequence of {len(nominal)} segments ends within {tol_mm:g} mm "
            f"(best {best.residual_mm:.3g} mm)"
        )
    return Reachability(False, best.residual_mm, reason, best, axial, radial, kind)


def insertion_pose(
    T_world_target: ArrayLike, rotations_rad: ArrayLike, lengths_mm: ArrayLike, kappa: float
) -> FloatArray:
    """Entry frame from which a plan ends at ``T_world_target`` (paper eq. 14).

    ``g_01 = g_n(Phi) g_{n-1,n}^-1 ... g_{1,2}^-1``: walk the plan back from the target frame.

    >>> T = insertion_pose(np.eye(4), [0.0], [10.0], 0.0)
    >>> float(T[2, 3])
    -10.0
    """
    T_start_tip = forward_kinematics(np.eye(4), rotations_rad, lengths_mm, kappa)[-1]
    return np.asarray(T_world_target, dtype=np.float64) @ inv(T_start_tip)


def insertion_points(
    target_mm: ArrayLike,
    candidates_mm: ArrayLike,
    direction: ArrayLike,
    bevel_zero_direction: ArrayLike,
    kappa: float,
    lengths_mm: ArrayLike,
    max_depth_mm: float,
    tol_mm: float = 0.5,
) -> tuple[FloatArray, FloatArray]:
    """Which entry points (from a grid on the entry face) reach the target (paper eq. 14).

    Parameters
    ----------
    target_mm : array_like, shape (3,)
    candidates_mm : array_like, shape (P, 3)
        Points on the tissue surface to test.
    direction, bevel_zero_direction : array_like, shape (3,)
        The insertion direction and the bevel-0 direction at every candidate (unit vectors).
    kappa, lengths_mm, max_depth_mm, tol_mm
        As in :func:`reachability`.

    Returns
    -------
    reachable : ndarray of bool, shape (P,)
    residual_mm : ndarray, shape (P,)

    Examples
    --------
    On the axis (dead zone), 3 mm off it, and 30 mm off it (beyond the bend):

    >>> pts = [[0.0, 0.0, 0.0], [3.0, 0.0, 0.0], [30.0, 0.0, 0.0]]
    >>> ok, res = insertion_points([0.0, 97.0, 0.0], pts, [0, 1, 0], [-1, 0, 0],
    ...                            1 / 664, [33.33] * 3, 150.0)
    >>> ok.tolist()
    [False, True, False]
    """
    z = np.asarray(direction, dtype=np.float64)
    y = np.asarray(bevel_zero_direction, dtype=np.float64)
    pts = np.asarray(candidates_mm, dtype=np.float64).reshape(-1, 3)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2] = np.cross(y, z), y, z
    reachable = np.zeros(len(pts), dtype=bool)
    residual = np.empty(len(pts))
    for i, p in enumerate(pts):
        T[:3, 3] = p
        r = reachability(T, target_mm, kappa, lengths_mm, max_depth_mm, tol_mm)
        reachable[i], residual[i] = r.reachable, r.residual_mm
    return reachable, residual
