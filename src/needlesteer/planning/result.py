"""What a planner returns: a plan with a status, never an exception for "no path".

:class:`PlanResult` is a frozen value (the plan, its status and reason, its cost and
clearances, the first step's fan); :class:`Candidate` is one path of a fan. Their
properties are O(n) in the plan's segments.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from needlesteer.kinematics import wrap_angle
from needlesteer.se3 import FloatArray

__all__ = ["Candidate", "ClearanceMethod", "PlanResult", "Planner", "Status", "Tissue"]

Status = Literal["reached", "infeasible", "collision"]
"""``reached``: the tip ends within the tolerance and touches no obstacle. ``infeasible``: no
plan met the end constraint; the result is the closest plan found. ``collision``: plans met
the end constraint but every one of them hits an obstacle; the result is the closest."""

Planner = Literal["static", "dynamic", "rrt", "ao-rrt"]
"""Which planner made a plan: ``static``, the tissue held still
(:func:`~needlesteer.planning.fan.plan_static`); ``dynamic``, the markers where the tissue
model moves them (:func:`~needlesteer.planning.rolling.plan_dynamic`); ``rrt`` and
``ao-rrt``, the sampling planners on OMPL, the tissue held still
(:func:`~needlesteer.planning.sampling.plan_sampling`)."""

Tissue = Literal["still", "model"]
"""Where a plan's numbers come from: the markers held still, or where the tissue model moves
them (the dynamic planner's, and any plan checked by its full insertion in the model)."""

ClearanceMethod = Literal["samples", "interval-bound", "interval-linear-assumed"]
"""How a plan's clearances were found. ``samples``: the minimum at the depth samples (the
obstacles may come closer between them). ``interval-bound``: a lower bound of the true
minimum over the insertion, the needle's exact arcs against the obstacles as the
predictor moves them (linear between its knots; exact on the chords, less the chords'
departure from the arcs: :func:`~needlesteer.planning.objective.plan_clearance`).
``interval-linear-assumed``: the same, from a predictor that gave no knots, its markers
taken as linear between the needle's depth samples (a bound only if they are)."""


@dataclass(frozen=True)
class Candidate:
    """One path of the candidate fan (paper Figure 9), from the entry.

    Attributes
    ----------
    rotations_rad, lengths_mm : ndarray, shape (n,)
        The whole plan (executed prefix and the candidate's remainder).
    cost : float
        Sum of the general insertion error over depth samples (eq. 17); inf on a collision.
    residual_mm : float
        Distance from the final tip to the (predicted) final target.
    feasible : bool
        Meets the end constraint and collides with nothing.
    curvatures : ndarray, shape (n,), optional
        Each segment's curvature, where some are duty-cycled (None: the needle's).
    """

    rotations_rad: FloatArray
    lengths_mm: FloatArray
    cost: float
    residual_mm: float
    feasible: bool
    curvatures: FloatArray | None = None


@dataclass(frozen=True)
class PlanResult:
    """A plan and how good it is.

    Attributes
    ----------
    planner : Planner
        Which planner produced it.
    status : Status
    reason : str
        Why the status is not ``reached`` (empty when it is), or notes such as the segment
        count having been raised.
    rotations_rad : ndarray, shape (n,)
        Relative base turns before each segment.
    lengths_mm : ndarray, shape (n,)
        Arc length of each segment.
    cost : float
        Sum of epsilon over samples uniform in insertion depth; ``inf`` on a collision.
    tip_final_mm, target_final_mm : ndarray, shape (3,)
    clearance_mm : dict of str to float
        Minimum distance from the needle axis to each obstacle's centre over the insertion,
        found as ``clearance_method`` says.
    segment_counts_tried : tuple of int
        The segment counts the planner tried, in order (paper 3.4.2).
    fan : tuple of Candidate
        The candidates of the first planning step (for figures).
    replans : int
        Planning steps taken (one per executed segment).
    clearance_method : ClearanceMethod
        How ``clearance_mm`` was found; the planners give ``interval-bound`` (a lower
        bound), a result built without saying ``samples``.
    duty_cycle : ndarray, shape (n,), optional
        Each segment's spinning share (:mod:`needlesteer.duty_cycle`); None: no spinning,
        every segment at the needle's curvature.
    tissue : Tissue
        Whether its numbers hold the markers still or come from the tissue model.
    """

    planner: Planner
    status: Status
    reason: str
    rotations_rad: FloatArray
    lengths_mm: FloatArray
    cost: float
    tip_final_mm: FloatArray
    target_final_mm: FloatArray
    clearance_mm: dict[str, float]
    segment_counts_tried: tuple[int, ...]
    fan: tuple[Candidate, ...] = field(default=(), repr=False)
    replans: int = 0
    clearance_method: ClearanceMethod = "samples"
    duty_cycle: FloatArray | None = None
    tissue: Tissue = "still"

    @property
    def duty_cycles(self) -> FloatArray:
        """Each segment's spinning share (zeros without spinning)."""
        if self.duty_cycle is None:
            return np.zeros(self.n_segments)
        return np.asarray(self.duty_cycle, dtype=np.float64)

    def curvatures(self, kappa: float) -> FloatArray:
        """Each segment's curvature on a needle of curvature ``kappa`` (1/mm)."""
        return kappa * (1.0 - self.duty_cycles)

    @property
    def n_segments(self) -> int:
        """Number of segments of the plan."""
        return len(self.lengths_mm)

    @property
    def bevel_rad(self) -> FloatArray:
        """Absolute bevel orientation of each segment: the running sum of the turns, wrapped."""
        return wrap_angle(np.cumsum(self.rotations_rad))

    @property
    def insertion_depths_mm(self) -> FloatArray:
        """Cumulative depth at the end of each segment, mm."""
        return np.cumsum(self.lengths_mm)

    @property
    def target_error_mm(self) -> float:
        """Distance from the final tip to the final target, mm."""
        return float(np.linalg.norm(self.tip_final_mm - self.target_final_mm))

    @property
    def min_clearance_mm(self) -> float:
        """Smallest clearance over all obstacles (inf with no obstacles), mm."""
        return min(self.clearance_mm.values(), default=float("inf"))
