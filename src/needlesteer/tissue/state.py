"""The tissue's state: the cheap record one step of the model writes (the model's "data").

:class:`TissueState` holds the constraint points on the shaft (material positions, arc
lengths, stick flags, forces, their dense probes and the Delassus operator carried to the
next step), the markers and the load on the tissue. It is frozen: a step returns a new
one. Its size is O(M^2) for M points (the carried operator), independent of the mesh.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from needlesteer.se3 import FloatArray
from needlesteer.tissue.fe import PointProbes
from needlesteer.tissue.probes import HeldLoad, PointLoad

if TYPE_CHECKING:
    from needlesteer.tissue.model import TissueModel

__all__ = ["TissueState", "initial_state"]


@dataclass(frozen=True)
class TissueState(HeldLoad):
    """The cheap state one step writes.

    Attributes
    ----------
    base_mm : float
        Base travel from the first contact, mm.
    tip_arc_mm : float
        Arc length of the tip inside the tissue, mm.
    points_xy0 : ndarray, shape (M, d)
        Constraint points' material (rest) positions (xy in 2D, xyz in 3D).
    points_s : ndarray, shape (M,)
        Their arc-length coordinates on the path.
    stick : ndarray of bool, shape (M,)
    tangential_n : ndarray, shape (M,)
        Tangential force on the tissue at each point (total through the thickness), N.
    markers_mm : ndarray, shape (K, 3)
        Marker positions.
    load_dofs, load : ndarray
        The current load on the tissue (constraint and applied forces), dofs and N/mm:
        the displacement anywhere is ``C[:, load_dofs] @ load`` (properties: the load is
        held as ``on_dofs`` or as ``load_forces``, spread on the dofs when first asked for).
    on_dofs : (ndarray, ndarray) or None
        The load on its dofs, where a sparse solve made it so (the indentation).
    load_forces : PointLoad or None
        The load as the forces at the points and the cut that make it, where the step's
        solve has them (None before the puncture and after a sparse solve).
    pause_s : float
        Time since the base stopped (0 while it moves), s.
    pause_forces_n : ndarray, shape (M,)
        Tangential forces when the pause began (the relaxation starts from them).
    points_born_mm : ndarray, shape (M,)
        Tip arc length at which each point was made: its contact grows as the tip
        advances one spacing past it (and fades as a retracting tip comes back).
    tip_contact_xy : ndarray, shape (2,), or None
        While the base rests: the material point ahead of the tip that the tip holds.
    pause_tip_n : float
        The tip's contact force when the pause began, N (it relaxes from there).
    probes : PointProbes or None
        The points' element dofs and shape-function weights (None before any point).
    delassus_points, delassus_markers : ndarray or None
        The Delassus operator of the points, (2M, 2M), and of the markers against them,
        (2K, 2M): the next step keeps the rows of the points it keeps.
    """

    base_mm: float
    tip_arc_mm: float
    points_xy0: FloatArray
    points_s: FloatArray
    stick: np.ndarray
    tangential_n: FloatArray
    markers_mm: FloatArray
    pause_s: float = 0.0
    pause_forces_n: FloatArray = field(default_factory=lambda: np.zeros(0), repr=False)
    points_born_mm: FloatArray = field(default_factory=lambda: np.zeros(0), repr=False)
    tip_contact_xy: FloatArray | None = field(default=None, repr=False)
    pause_tip_n: float = 0.0
    probes: PointProbes | None = field(default=None, repr=False)
    delassus_points: FloatArray | None = field(default=None, repr=False)
    delassus_markers: FloatArray | None = field(default=None, repr=False)
    on_dofs: tuple[np.ndarray, FloatArray] | None = field(default=None, repr=False)
    load_forces: PointLoad | None = field(default=None, repr=False)

    @property
    def punctured(self) -> bool:
        """True once the tip has cut into the tissue."""
        return self.tip_arc_mm > 0.0 or len(self.points_s) > 0


def initial_state(model: TissueModel) -> TissueState:
    """The tissue at rest, the needle touching the entry point."""
    return TissueState(
        base_mm=0.0,
        tip_arc_mm=0.0,
        points_xy0=np.zeros((0, model.elastic.dim)),
        points_s=np.zeros(0),
        stick=np.zeros(0, dtype=bool),
        tangential_n=np.zeros(0),
        markers_mm=model.markers_mm.copy(),
    )
