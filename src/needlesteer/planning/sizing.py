"""Segment sizing for the fan planner: the counts tried and the nominal lengths of each.

Segment counts (paper 3.4.2): n_0 (the scenario's nominal segments), then 2 j n_0 for
j = 1, 2, ... while at most ``max_segments``: 3, 6, 12, 18, ... The nominal lengths for
2 j n_0 segments split each nominal segment into 2 j equal parts, so lengths never grow
along the plan (l_{k-1} >= l_k). They are then fitted to the target's depth (with a 1 % +
tolerance margin): cut after the segment the tip stops in when the target is shallower
(a target at 60 mm with 3 x 33.33 mm uses 2 segments; a last part under twice the margin
is dropped, the kept ones stretched), or scaled up together when it is deeper. The last
segment may only be shortened (bounds (``MIN_LAST_MM``, l_n]), which keeps the order,
and the depth within the needle's length. Cost: O(n) per count.
"""

from __future__ import annotations

import numpy as np

from needlesteer.planning.problem import PlanningProblem
from needlesteer.reachability import lengths_to_depth
from needlesteer.se3 import FloatArray, inv

__all__ = ["MIN_LAST_MM", "nominal_lengths", "segment_counts"]

MIN_LAST_MM = 1e-3  # the shortest last segment a plan may have, mm


def segment_counts(n0: int, max_segments: int) -> list[int]:
    """n_0, then 2 j n_0 for j = 1, 2, ... up to the cap (paper 3.4.2)."""
    counts = [n0]
    j = 1
    while 2 * j * n0 <= max_segments:
        counts.append(2 * j * n0)
        j += 1
    return counts


def nominal_lengths(
    problem: PlanningProblem, n: int, base: FloatArray, target_mm: FloatArray
) -> FloatArray:
    """Non-increasing nominal lengths for n segments (n a multiple of the base count).

    Each base segment is split into n / n_0 equal parts. The lengths then just cover the
    target's depth, with a margin: cut where the target is shallower (the tip stops there,
    so later segments are not used and the last one is shortened; a last part shorter than
    twice the margin is dropped and the kept segments stretched to the depth instead), or
    scaled up together where it is deeper, within the needle's length.
    """
    lengths = np.repeat(base / (n // len(base)), n // len(base))
    q = (inv(problem.T_world_start) @ np.append(target_mm, 1.0))[:3]
    axial, radial = max(float(q[2]), 1e-9), float(np.hypot(q[0], q[1]))
    needed = min(
        problem.needle_length_mm,
        1.01 * (axial + radial * radial / (2.0 * axial)) + problem.tolerance_mm,
    )
    if lengths.sum() < needed:
        return lengths * needed / lengths.sum()
    cut = lengths_to_depth(lengths, needed)
    if len(cut) > 1 and cut[-1] < 2.0 * (needed - axial - radial * radial / (2.0 * axial)):
        # a sliver of a last segment cannot take up the margin (it may only be shortened,
        # and the tip could not stop short enough): end on the segment before instead,
        # the kept segments stretched together to the depth
        kept = lengths[: len(cut) - 1]
        return kept * needed / kept.sum()
    return cut
