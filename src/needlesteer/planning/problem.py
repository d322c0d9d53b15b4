"""The planning problem: what the fan planner must reach and avoid, in the code's units.

Built once from a (valid) scenario (:meth:`PlanningProblem.from_scenario`): the entry
frame, the needle's curvature, length and radius, the target and the obstacles (point
markers, then the structures of real shape, :mod:`needlesteer.anatomy`), the
nominal segments, the tolerance, the weights of the general insertion error (eqs. 9-13)
and the planner's settings (fan size M, segment cap, aim). A frozen value: O(K) to build
for K obstacles; nothing is precomputed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from needlesteer.anatomy import Structure
from needlesteer.anatomy.moving import tracking_points
from needlesteer.cost import CostParameters
from needlesteer.scenario import Scenario
from needlesteer.se3 import FloatArray

__all__ = ["Aim", "PlanningProblem"]

Aim = Literal["exact", "cost"]
"""``exact``: inverse kinematics puts every candidate's tip on the predicted target (the
paper's). ``cost``: the chosen plan may end off the predicted target, within half the
tolerance (or the exact aim's own miss, if larger), where that lowers eq. 17's cost
(:func:`~needlesteer.planning.refine.refine`)."""

_AIMS: dict[str, Aim] = {"exact": "exact", "cost": "cost"}


@dataclass(frozen=True)
class PlanningProblem:
    """What the fan planner needs from a scenario, in the code's units (mm, rad, 1/mm).

    Attributes
    ----------
    T_world_start : ndarray, shape (4, 4)
        The tip frame at the entry.
    kappa : float
        Needle curvature, 1/mm.
    target_mm : ndarray, shape (3,)
        The target before the insertion.
    obstacle_names : tuple of str
        The K obstacles, in order.
    obstacle_radii_mm : ndarray, shape (K,)
    nominal_lengths_mm : ndarray, shape (n_0,)
        The scenario's nominal segments.
    needle_length_mm, needle_radius_mm, tolerance_mm : float
    cost : CostParameters
        Weights of the general insertion error and its depth sample spacing.
    candidates : int
        Fan size M.
    max_segments : int
        The most segments the planner tries (paper 3.4.2).
    aim : Aim
    obstacle_margins_mm : ndarray, shape (K,), optional
        Each obstacle's safety distance d0 (:attr:`margins_mm`; the cost's when None).
    structures : tuple of Structure
        Obstacles of real shape (:mod:`needlesteer.anatomy`): the last S of the K
        obstacles, each of radius 0 (its clearance is the distance to its surface).
    tracking_mm : tuple of ndarray, shape (M_s, 3)
        Each structure's tracking points at rest: a predictor that moves them gives them
        after the markers, in this order (:mod:`needlesteer.anatomy.moving`).
    tissue_size_mm : ndarray, shape (3,), optional
        The tissue block, from the origin to this corner: the sampling planners keep the
        tip inside it (the fan's plans are not bounded by it).
    duty_cycling : bool
        The fan may spin its plan's last segment (:mod:`needlesteer.duty_cycle`) where
        the needle's own curvature cannot end on the target (its dead zone).
    """

    T_world_start: FloatArray
    kappa: float
    target_mm: FloatArray
    obstacle_names: tuple[str, ...]
    obstacle_radii_mm: FloatArray
    nominal_lengths_mm: FloatArray
    needle_length_mm: float
    needle_radius_mm: float
    tolerance_mm: float
    cost: CostParameters
    candidates: int
    max_segments: int
    aim: Aim = "exact"
    obstacle_margins_mm: FloatArray | None = None
    structures: tuple[Structure, ...] = ()
    tracking_mm: tuple[FloatArray, ...] = ()
    tissue_size_mm: FloatArray | None = None
    duty_cycling: bool = False

    def tracking_columns(self, index: int) -> slice:
        """The columns of a predictor's obstacles that track structure ``index`` (after the
        marker_count point obstacles)."""
        start = self.marker_count + sum(len(t) for t in self.tracking_mm[:index])
        return slice(start, start + len(self.tracking_mm[index]))

    @property
    def marker_count(self) -> int:
        """The K point obstacles (markers) that come first in ``obstacle_names``; the
        structures follow them."""
        return len(self.obstacle_names) - len(self.structures)

    @property
    def margins_mm(self) -> FloatArray:
        """Each obstacle's safety distance d0 (K,): its own, or the cost's."""
        if self.obstacle_margins_mm is not None:
            return np.asarray(self.obstacle_margins_mm, dtype=np.float64)
        return np.full(len(self.obstacle_names), self.cost.d0_mm)

    @classmethod
    def from_scenario(cls, s: Scenario, candidates: int | None = None) -> PlanningProblem:
        """The problem of a (valid) scenario, optionally with another fan size M."""
        return cls(
            T_world_start=s.entry.pose(),
            kappa=s.needle.curvature_per_mm,
            target_mm=np.asarray(s.target.position_mm, dtype=np.float64),
            obstacle_names=(*(o.name for o in s.obstacles), *(t.name for t in s.structures)),
            obstacle_radii_mm=np.concatenate([s.obstacle_radii_mm, np.zeros(len(s.structures))]),
            nominal_lengths_mm=np.asarray(s.insertion.segment_lengths_mm, dtype=np.float64),
            needle_length_mm=s.needle.length_mm,
            needle_radius_mm=s.needle.radius_mm,
            tolerance_mm=s.tolerance_mm,
            cost=s.cost,
            candidates=s.planner.candidates if candidates is None else candidates,
            max_segments=s.planner.max_segments,
            aim=_AIMS[s.planner.aim],
            obstacle_margins_mm=np.concatenate([s.obstacle_margins_mm, s.structure_margins_mm]),
            structures=s.anatomy,
            tracking_mm=tuple(tracking_points(b) for b in s.anatomy),
            tissue_size_mm=np.asarray(s.tissue.size_mm, dtype=np.float64),
        )
