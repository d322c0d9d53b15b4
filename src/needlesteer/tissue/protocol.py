"""The tissue simulator's interface: what planners, simulations and the closed loop ask of it.

It speaks world coordinates: markers are 3D points (K, 3) in mm, the needle is given as a
plan in the world (entry pose (4, 4), turns, arc lengths, curvature) and the simulator
turns it into its own needle representation (:meth:`TissueSimulator.needle_path`). The
insertion advances by base travel (mm) and rests by time (s).
:class:`needlesteer.tissue.model.TissueModel` implements it in 2D (the needle is the
path's projection onto the model's plane) and in 3D (tetrahedra, the needle its 3D
curve); the callers (:mod:`needlesteer.simulate`, the marker predictors,
:func:`needlesteer.tissue.schedule.run_schedule`) do not know which.

A structural interface (:class:`typing.Protocol`), checked statically by mypy and at run
time by ``isinstance`` (the members' presence only). No cost of its own.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol, TypeVar, runtime_checkable

from needlesteer.kinematics import Curvature
from needlesteer.se3 import FloatArray

if TYPE_CHECKING:
    from needlesteer.tissue.contact import Solver

__all__ = ["SimulatorState", "TissueSimulator"]


class SimulatorState(Protocol):
    """What callers read of a simulator's state (a frozen record the simulator writes)."""

    @property
    def base_mm(self) -> float:
        """Base travel from the first contact, mm."""
        ...

    @property
    def tip_arc_mm(self) -> float:
        """Arc length of the tip inside the tissue, mm."""
        ...

    @property
    def markers_mm(self) -> FloatArray:
        """Marker positions in the world, (K, 3), mm."""
        ...


StateT = TypeVar("StateT", bound=SimulatorState)
PathT = TypeVar("PathT")


@runtime_checkable
class TissueSimulator(Protocol[StateT, PathT]):
    """A tissue model the needle is inserted into, in world coordinates.

    Attributes
    ----------
    marker_names : tuple of str
        The markers' names, (K,).
    markers_mm : ndarray, shape (K, 3)
        The markers at rest, mm.
    """

    marker_names: tuple[str, ...]
    markers_mm: FloatArray

    @property
    def puncture_base_mm(self) -> float:
        """Base travel spent indenting the surface before the tip cuts in, mm."""
        ...

    def needle_path(
        self,
        T_world_start: FloatArray,
        rotations_rad: FloatArray,
        lengths_mm: FloatArray,
        kappa: Curvature,
    ) -> PathT:
        """The needle of a plan (entry pose (4, 4), turns and arc lengths (n,) in rad and
        mm, curvature in 1/mm, one or each segment's) as this simulator represents it."""
        ...

    def prefetch(self, path: PathT) -> None:
        """Precompute what stepping along ``path`` will need (optional work ahead)."""
        ...

    def initial_state(self) -> StateT:
        """The tissue at rest, the needle touching the entry."""
        ...

    def step(
        self,
        path: PathT,
        state: StateT,
        base_mm: float,
        dt_s: float = 0.0,
        solver: Solver = "fast",
    ) -> StateT:
        """Advance the base to ``base_mm`` (mm), or rest ``dt_s`` (s) when it does not move."""
        ...

    def tip_arc_for_base(self, base_mm: float) -> float:
        """Tip arc length in the tissue (mm) for a base travel (mm)."""
        ...

    def base_for_tip_arc(self, arc_mm: FloatArray) -> FloatArray:
        """Base travel (mm) for tip arc lengths (N,), mm."""
        ...
