"""The entry points along a scenario's entry face from which a point is reachable (eq. 14).

The face is scanned in the insertion plane: from the scenario's entry, along the axis of
its bevel-0 direction, every ``spacing_mm`` across the tissue; each candidate is judged by
:func:`needlesteer.reachability.insertion_points` (inverse kinematics from several starts,
the analytic bounds giving the reason when a point is not reachable). The reachable
candidates are reported as intervals of consecutive ones. :func:`dead_zone_or_none` is the
first-order dead zone at a depth where that order holds. Cost: one inverse-kinematics
search a candidate, ``size / spacing_mm`` candidates.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from needlesteer.reachability import dead_zone_offset_mm, insertion_points

if TYPE_CHECKING:
    from needlesteer.scenario import Scenario
    from needlesteer.se3 import FloatArray

__all__ = ["EntryScan", "dead_zone_or_none", "scan_entry_face", "true_runs"]


@dataclass(frozen=True)
class EntryScan:
    """The entry face scanned: ``axis`` (0, 1 or 2) the coordinate varied, ``coords_mm``
    (K,) its values, ``reachable`` (K,) whether the point is reachable from each, and
    ``intervals_mm`` the runs of reachable coordinates as (first, last)."""

    axis: int
    coords_mm: FloatArray
    reachable: np.ndarray
    intervals_mm: list[tuple[float, float]]


def true_runs(values: np.ndarray, ok: np.ndarray) -> list[tuple[float, float]]:
    """Runs of consecutive True in ``ok`` as (first, last) values.

    >>> true_runs(np.arange(6.0), np.array([1, 1, 0, 1, 0, 1], dtype=bool))
    [(0.0, 1.0), (3.0, 3.0), (5.0, 5.0)]
    """
    runs: list[tuple[float, float]] = []
    start = None
    for i, flag in enumerate(ok):
        if flag and start is None:
            start = i
        if start is not None and (not flag or i == len(ok) - 1):
            end = i if flag else i - 1
            runs.append((float(values[start]), float(values[end])))
            start = None
    return runs


def dead_zone_or_none(kappa: float, lengths_mm: ArrayLike, axial_mm: float) -> float | None:
    """The dead zone's first-order offset (mm) at a depth, or None where first order is
    wrong (the path turns by more than 0.5 rad); 0 for a straight needle or no depth."""
    if kappa <= 0 or axial_mm <= 0:
        return 0.0
    if kappa * axial_mm > 0.5:
        return None
    return dead_zone_offset_mm(kappa, lengths_mm, axial_mm)


def scan_entry_face(scenario: Scenario, point_mm: FloatArray, spacing_mm: float) -> EntryScan:
    """Entry points along the face, in the insertion plane (direction, bevel-0 direction),
    every ``spacing_mm``, from which ``point_mm`` (3,) is reachable."""
    kappa = scenario.needle.curvature_per_mm
    lengths = scenario.insertion.segment_lengths_mm
    start = np.asarray(scenario.entry.start_mm)
    across = np.asarray(scenario.entry.bevel_zero_direction)
    size = np.asarray(scenario.tissue.size_mm)
    axis = int(np.argmax(np.abs(across)))
    coords = np.arange(0.0, size[axis] + 1e-9, spacing_mm)
    candidates = np.repeat(start[None, :], len(coords), axis=0)
    candidates[:, axis] = coords
    ok, _ = insertion_points(
        point_mm,
        candidates,
        scenario.entry.direction,
        across,
        kappa,
        lengths,
        scenario.needle.length_mm,
        scenario.tolerance_mm,
    )
    coord = candidates[:, axis]
    return EntryScan(axis, coord, ok, true_runs(coord, ok))
