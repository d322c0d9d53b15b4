"""The scenario's values: the needle, the entry frame, the insertion, markers, the planner.

Frozen dataclasses, built only by :func:`needlesteer.scenario.scenario_from_dict`, which
checks every field; a :class:`Scenario` that was built is valid, and the code behind it
trusts it. The tissue's own parameters (:class:`~needlesteer.tissue.params.Tissue`,
regions, interaction, mesh) live in :mod:`needlesteer.tissue.params`, so that the tissue
model reads them without importing this layer.

Units are in the field names, as in the file: mm, s, degrees, 1/mm, kPa.
:meth:`Entry.pose` gives the (4, 4) tip frame at entry (O(1)); the obstacle arrays of
:class:`Scenario` are built on each access, O(K) for K obstacles.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from needlesteer.anatomy import Structure
from needlesteer.cost import CostParameters
from needlesteer.errors import NeedlesteerInputError
from needlesteer.se3 import FloatArray
from needlesteer.tissue.params import InteractionParameters, MeshSettings, Region, Tissue

__all__ = [
    "AIMS",
    "FORMAT_VERSION",
    "MAX_ELEMENTS",
    "MAX_ELEMENTS_3D",
    "MAX_SEGMENTS",
    "Aim",
    "Entry",
    "Frame",
    "Insertion",
    "Marker",
    "Needle",
    "PlannerSettings",
    "Scenario",
    "ScenarioError",
    "StructureKind",
    "StructureSpec",
    "UncertainKind",
    "UncertainParameter",
]

FORMAT_VERSION = 1
"""The scenario file format this needlesteer reads and writes."""

MAX_SEGMENTS = 50
"""Paper 3.4.2: past 50 segments the target is unreachable."""

MAX_ELEMENTS = 2e6
"""The structured tissue mesh: larger ones do not fit a workstation's memory."""
MAX_ELEMENTS_3D = 3e5
"""The 3D tissue mesh's tetrahedra: P2 on more (about 1.3M dofs) is past what a sparse
Cholesky factorisation does on a workstation (85k dofs take about 70 s, ``benchmarks/
RESULTS.md``)."""

Aim = Literal["exact", "cost"]
Frame = Literal["RAS", "LPS"]
"""The anatomical frame a scenario's coordinates are in: RAS as 3D Slicer shows, LPS as
DICOM and ITK use (x and y negated). It says how the files for Slicer are written."""
"""What the planner aims at (see :class:`PlannerSettings`)."""

AIMS: dict[Aim, str] = {
    "exact": "every candidate's tip on the predicted target (the paper's)",
    "cost": "the chosen plan may end off the predicted target, within half the tolerance (or "
    "the exact aim's own miss if larger), where that lowers the general insertion error "
    "(eq. 17: wider of the obstacles within d0)",
}
"""``planner.aim``: its values, and what each does."""


class ScenarioError(NeedlesteerInputError):
    """A scenario that cannot be used; ``problems`` holds one line per problem."""

    def __init__(self, problems: list[str]):
        self.problems = list(problems)
        super().__init__("\n".join(self.problems))


@dataclass(frozen=True)
class Needle:
    """The needle: diameter and length in mm, bevel angle in degrees, curvature in 1/mm.

    ``bevel_offset_deg`` and ``torsion_lag``: how the tip's bevel follows the base's turns
    in this world (the tip at the base's angle plus the offset, turning ``1 - lag`` times
    each base turn; the planner commands base turns as if both were 0). They are what an
    executed world may get wrong (:data:`needlesteer.uncertainty.UNCERTAIN`), 0 by default.
    """

    diameter_mm: float
    length_mm: float
    bevel_angle_deg: float
    curvature_per_mm: float
    bevel_offset_deg: float = 0.0
    torsion_lag: float = 0.0

    def tip_turns(self, rotations_rad: FloatArray) -> FloatArray:
        """The tip's relative turns for the base's (the offset in the first)."""
        turns = (1.0 - self.torsion_lag) * np.asarray(rotations_rad, dtype=np.float64)
        if len(turns):
            turns[0] += np.radians(self.bevel_offset_deg)
        return turns

    @property
    def radius_mm(self) -> float:
        """Half the diameter, mm."""
        return 0.5 * self.diameter_mm


@dataclass(frozen=True)
class Entry:
    """The entry frame: point on the tissue surface, insertion direction, bevel-0 direction.

    ``direction`` is body z and ``bevel_zero_direction`` body y (the way the tip curves at
    bevel angle 0); both unit vectors in the world frame. ``region_mm``: an entry region,
    offsets from ``start_mm`` along the entry face's two axes in world order ((min, max)
    each, mm: x and z for a face y = const), searched every ``region_spacing_mm``
    (:mod:`needlesteer.planning.entry_search`); None for the one entry point.
    """

    start_mm: tuple[float, float, float]
    direction: tuple[float, float, float]
    bevel_zero_direction: tuple[float, float, float]
    region_mm: tuple[tuple[float, float], tuple[float, float]] | None = None
    region_spacing_mm: float = 4.0

    def pose(self) -> FloatArray:
        """Tip frame at entry, (4, 4), world frame: columns body x, y, z and the start point.

        >>> e = Entry((53.0, 0.0, 5.0), (0.0, 1.0, 0.0), (-1.0, 0.0, 0.0))
        >>> e.pose()[:3, 0]  # body x = world -z, as in SPEC.md
        array([ 0.,  0., -1.])
        """
        z = np.asarray(self.direction, dtype=np.float64)
        y = np.asarray(self.bevel_zero_direction, dtype=np.float64)
        T = np.eye(4)
        T[:3, 0] = np.cross(y, z)
        T[:3, 1] = y
        T[:3, 2] = z
        T[:3, 3] = self.start_mm
        return T


@dataclass(frozen=True)
class Insertion:
    """How the needle is driven: speed, pauses after rotations, nominal segment lengths.

    Attributes
    ----------
    speed_mm_s : float
        Base insertion speed, mm/s.
    pause_after_rotation_s : float
        Rest after each base rotation, s.
    segment_lengths_mm : tuple of float
        Nominal segment lengths, mm, not growing along the plan.
    camera_rate_hz : float
        The timeline's sampling, Hz.
    hold_at_end_s : float
        Rest after the last segment, s.
    """

    speed_mm_s: float
    pause_after_rotation_s: float
    segment_lengths_mm: tuple[float, ...]
    camera_rate_hz: float = 12.0
    hold_at_end_s: float = 10.0


@dataclass(frozen=True)
class Marker:
    """A named point (or sphere of ``radius_mm``) in the tissue, world frame, mm; an
    obstacle may have its own safety margin ``margin_mm`` (the cost's d0 when None)."""

    name: str
    position_mm: tuple[float, float, float]
    radius_mm: float = 0.0
    margin_mm: float | None = None


StructureKind = Literal["tube", "surface", "label"]


@dataclass(frozen=True)
class StructureSpec:
    """A structure to avoid, as the scenario says it (:mod:`needlesteer.scenario.structures`
    builds it: :attr:`Scenario.anatomy`).

    Attributes
    ----------
    name : str
    kind : StructureKind
        ``tube`` (``points_mm`` and ``radii_mm``), ``surface`` (a closed triangle surface in
        ``file``) or ``label`` (label ``label`` of the label map in ``file``).
    margin_mm : float or None
        Its safety distance d0 (the cost's when None).
    points_mm : tuple of (x, y, z)
        A tube's centre line, world frame, mm.
    radii_mm : tuple of float
        A tube's radius at each centre line point, mm.
    file : str
        A surface's or label map's file; absolute once loaded.
    label : int
        The label of a label map.
    frame : str or None
        The frame the file's coordinates are in, where the scenario says it (checked
        against what the file says).
    spacing_mm : float
        The grid spacing of a surface's distance field, mm.
    """

    name: str
    kind: StructureKind
    margin_mm: float | None = None
    points_mm: tuple[tuple[float, float, float], ...] = ()
    radii_mm: tuple[float, ...] = ()
    file: str = ""
    label: int = 0
    frame: str | None = None
    spacing_mm: float = 0.5


@dataclass(frozen=True)
class PlannerSettings:
    """Candidate fan size M (paper eq. 20), the cap on the segment count (paper 3.4.2) and
    the aim.

    ``aim``: one of :data:`AIMS`, ``"exact"`` (the paper's: inverse kinematics puts every
    candidate's tip on the predicted target) or ``"cost"`` (see
    :func:`needlesteer.planning.refine.refine`).
    """

    candidates: int = 21
    max_segments: int = MAX_SEGMENTS
    aim: Aim = "exact"


UncertainKind = Literal["uniform", "normal"]


@dataclass(frozen=True)
class UncertainParameter:
    """One uncertain parameter as the scenario's ``[uncertainty]`` table states it
    (:mod:`needlesteer.scenario.uncertainty_table`; drawn by :mod:`needlesteer.uncertainty`).

    ``a, b``: ``low, high`` of a uniform, ``mean, sd`` of a normal; ``relative``: of a
    factor on the scenario's value.
    """

    name: str
    kind: UncertainKind
    a: float
    b: float
    relative: bool = False


@dataclass(frozen=True)
class Scenario:
    """Everything a planner needs; valid by construction (see :func:`scenario_from_dict`)."""

    name: str
    description: str
    tissue: Tissue
    needle: Needle
    entry: Entry
    insertion: Insertion
    target: Marker
    tolerance_mm: float
    obstacles: tuple[Marker, ...]
    cost: CostParameters = field(default_factory=CostParameters)
    planner: PlannerSettings = field(default_factory=PlannerSettings)
    interaction: InteractionParameters = field(default_factory=InteractionParameters)
    mesh: MeshSettings = field(default_factory=MeshSettings)
    regions: tuple[Region, ...] = ()
    frame: Frame = "RAS"
    structures: tuple[StructureSpec, ...] = ()
    target_alternatives: tuple[tuple[tuple[float, float, float], float], ...] = ()
    uncertainty: tuple[UncertainParameter, ...] = ()

    @property
    def obstacle_positions_mm(self) -> FloatArray:
        """Obstacle centres, (K, 3), mm."""
        return np.array([o.position_mm for o in self.obstacles], dtype=np.float64).reshape(-1, 3)

    @property
    def obstacle_radii_mm(self) -> FloatArray:
        """Obstacle radii, (K,), mm."""
        return np.array([o.radius_mm for o in self.obstacles], dtype=np.float64)

    @property
    def anatomy(self) -> tuple[Structure, ...]:
        """The structures, read and built (cached: :mod:`needlesteer.scenario.structures`)."""
        from needlesteer.scenario.structures import build_structure

        return tuple(build_structure(self, i) for i in range(len(self.structures)))

    @property
    def tracking_markers(self) -> tuple[tuple[str, ...], FloatArray]:
        """The names and positions (M, 3) of the points the tissue model tracks for the
        structures (``@NAME:k``: :func:`needlesteer.scenario.structures.tracking_markers`)."""
        from needlesteer.scenario.structures import tracking_markers

        return tracking_markers(self)

    @property
    def structure_margins_mm(self) -> FloatArray:
        """Each structure's safety margin d0, (S,), mm: its own, or the cost's ``d0_mm``."""
        d0 = self.cost.d0_mm
        return np.array(
            [d0 if t.margin_mm is None else t.margin_mm for t in self.structures], dtype=np.float64
        )

    @property
    def obstacle_margins_mm(self) -> FloatArray:
        """Each obstacle's safety margin d0, (K,), mm: its own, or the cost's ``d0_mm``."""
        d0 = self.cost.d0_mm
        return np.array(
            [d0 if o.margin_mm is None else o.margin_mm for o in self.obstacles], dtype=np.float64
        )
