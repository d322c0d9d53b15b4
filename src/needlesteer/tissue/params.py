"""The tissue's parameters: the block, its regions, the needle-tissue interaction, the mesh.

Frozen values that a scenario file sets and the tissue model reads
(:class:`needlesteer.tissue.model.TissueModel`). They live here, below the scenario
module, so that the tissue layer never imports the file-format layer above it. Each
value was checked where it was read (:func:`needlesteer.scenario.scenario_from_dict`);
nothing here validates. The only computations are the membership tests
:meth:`Tissue.contains` (O(1)) and :meth:`Region.contains` (O(N) for N points).

Units are in the field names: mm, s, N, kPa, as in the scenario file.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from needlesteer.se3 import FloatArray

__all__ = [
    "InteractionParameters",
    "Loads",
    "MeshEdge",
    "MeshSettings",
    "Mesher",
    "Plane",
    "Region",
    "RegionShape",
    "SparseSolver",
    "Tissue",
]

Plane = Literal["strain", "stress"]
"""The 2D model: plane strain (a thick phantom) or plane stress (a thin sheet)."""

RegionShape = Literal["circle", "box"]
"""The outline of a :class:`Region` in the XOY plane."""

MeshEdge = Literal["x_min", "x_max", "y_min", "y_max", "z_min", "z_max"]
"""An edge of the 2D tissue block (a face of the 3D one), by the coordinate that is extreme
on it (z only in 3D)."""

Mesher = Literal["gmsh", "structured"]
"""How the 3D block is meshed (:class:`MeshSettings`)."""

SparseSolver = Literal["auto", "cholmod", "pardiso"]
"""The sparse factorisation of the stiffness (:mod:`needlesteer.tissue.factor`)."""

Loads = Literal["point", "distributed"]
"""Where the needle's loads act on the tissue (:class:`InteractionParameters`): on single
material points (the paper's model), or spread over the needle's own size
(:mod:`needlesteer.tissue.patches`), which converges as the mesh is refined."""


@dataclass(frozen=True)
class Tissue:
    """The tissue block ``[0, size_x] x [0, size_y] x [0, size_z]`` in mm, world frame.

    Attributes
    ----------
    size_mm : tuple of 3 float
        Extent along x, y, z, mm.
    youngs_modulus_kpa : float
        Young's modulus, kPa.
    poisson_ratio : float
        Dimensionless, 0 <= nu < 0.5.
    plane : Plane
        The 2D model, plane ``"strain"`` or ``"stress"``.
    """

    size_mm: tuple[float, float, float]
    youngs_modulus_kpa: float
    poisson_ratio: float
    plane: Plane = "strain"

    def contains(self, point_mm: FloatArray, margin_mm: float = 0.0) -> bool:
        """True when the point (3,), mm, lies in the block (grown by ``margin_mm``).

        >>> Tissue((10.0, 10.0, 5.0), 30.0, 0.45).contains(np.array([5.0, 10.0, 0.0]))
        True
        """
        p = np.asarray(point_mm, dtype=np.float64)
        size = np.asarray(self.size_mm)
        return bool(np.all(p >= -margin_mm) and np.all(p <= size + margin_mm))


@dataclass(frozen=True)
class Region:
    """A part of the tissue with another Young's modulus (an inclusion, a stiffer layer).

    ``shape`` is ``circle`` (``centre_mm``, ``radius_mm``) or ``box`` (``min_mm``,
    ``max_mm``), in the XOY plane of the 2D model, mm; elements whose centroid lies inside
    take ``youngs_modulus_kpa`` (kPa; the Poisson ratio stays the tissue's).
    """

    name: str
    shape: RegionShape
    youngs_modulus_kpa: float
    centre_mm: tuple[float, float] = (0.0, 0.0)
    radius_mm: float = 0.0
    min_mm: tuple[float, float] = (0.0, 0.0)
    max_mm: tuple[float, float] = (0.0, 0.0)

    def contains(self, xy_mm: FloatArray) -> np.ndarray:
        """Which points (N, 2), mm, lie inside, (N,) bool.

        >>> Region("r", "circle", 60.0, centre_mm=(0.0, 0.0), radius_mm=1.0).contains(
        ...     np.array([[0.5, 0.0], [2.0, 0.0]])).tolist()
        [True, False]
        """
        xy = np.asarray(xy_mm, dtype=np.float64).reshape(-1, 2)
        if self.shape == "circle":
            return np.asarray(np.hypot(*(xy - self.centre_mm).T) <= self.radius_mm)
        lo, hi = np.asarray(self.min_mm), np.asarray(self.max_mm)
        return np.asarray(np.all((xy >= lo) & (xy <= hi), axis=1))


@dataclass(frozen=True)
class InteractionParameters:
    """Needle-tissue interaction, in totals through the phantom's thickness.

    Attributes
    ----------
    friction_static_n_per_mm, friction_kinetic_n_per_mm : float
        Friction force per mm of inserted shaft at the stick limit and while slipping, N/mm.
        Equal by default: a static limit above the kinetic force makes the tissue jerk
        (stick-slip), and the marker paths then depend on the step size.
    cutting_force_n : float
        Force with which the tip pushes the tissue ahead while it cuts, N.
    puncture_force_n : float
        Reaction of the indented surface at which the tip cuts in, N.
    axial_loss : float
        Fraction of base travel that does not reach the tip after the puncture, 0..0.5.
    relaxation_time_s : float
        Time constant of the interface relaxation during pauses, s (> 0).
    relaxation_fraction : float
        Fraction of the interface forces that relax during a long pause, 0..1.
    constraint_spacing_mm : float
        Arc length between constraint points, mm.
    capture_deformed : bool
        A new constraint point is the material point under the tip in the deformed tissue
        (True, the physics), or at rest (False: then the model is exactly linear in the
        loads when no point sticks, which the tests use).
    thickness_mm : float
        Phantom thickness the 2D model stands for, mm: FE forces are totals / thickness.
    loads : Loads
        ``"point"``: the indentation, the cut and each constraint point act on one
        material point (the paper's model; its values hold for one mesh only, since a
        point load softens without bound as the mesh is refined). ``"distributed"``: each
        is the mean over a patch of the needle's size (its cross-section; one spacing of
        its shaft), which converges under refinement (:mod:`needlesteer.tissue.patches`).
    """

    friction_static_n_per_mm: float = 0.026
    friction_kinetic_n_per_mm: float = 0.026
    cutting_force_n: float = 0.6
    puncture_force_n: float = 0.25
    axial_loss: float = 0.0105
    relaxation_time_s: float = 3.0
    relaxation_fraction: float = 0.3
    constraint_spacing_mm: float = 1.0
    thickness_mm: float = 20.0
    capture_deformed: bool = True
    loads: Loads = "point"


@dataclass(frozen=True)
class MeshSettings:
    """How the tissue block is meshed (see :func:`needlesteer.tissue.mesh.block_mesh`).

    Attributes
    ----------
    element_size_mm : float
        Element size away from the needle's corridor, mm.
    corridor_half_width_mm : float
        Half the width of the finer corridor along the insertion line, mm (0: none).
    corridor_element_size_mm : float
        Element size in the corridor, mm.
    order : int
        Polynomial order of the elements, 1 or 2.
    fixed_edges : tuple of MeshEdge
        The block's edges (2D) or faces (3D) held fixed.
    roller_faces : tuple of MeshEdge
        Edges or faces held only normal to themselves: they slide (a phantom on a
        slippery floor; ``z_min`` and ``z_max`` make a 3D slab plane strain).
    file : str
        A mesh file (gmsh ``.msh``, VTK, ...) instead of the structured block; "" for none.
    dimension : int
        2, the plane model of the XOY plane (the paper's), or 3, the solid block meshed
        with tetrahedra.
    mesher : Mesher
        3D only: ``"gmsh"`` (a tube of fine elements of radius ``corridor_half_width_mm``
        around the insertion line) or ``"structured"`` (a graded tensor grid, symmetric
        about the needle's planes).
    sparse_solver : SparseSolver
        The sparse factorisation of the stiffness: ``"auto"`` (MKL PARDISO in 3D where it
        is installed, else CHOLMOD), ``"cholmod"`` or ``"pardiso"``
        (:mod:`needlesteer.tissue.factor`). The results agree to about 1e-13.
    """

    element_size_mm: float = 2.0
    corridor_half_width_mm: float = 6.0
    corridor_element_size_mm: float = 1.0
    order: int = 2
    fixed_edges: tuple[MeshEdge, ...] = ("x_min", "x_max", "y_max")
    roller_faces: tuple[MeshEdge, ...] = ()
    file: str = ""
    dimension: int = 2
    mesher: Mesher = "gmsh"
    sparse_solver: SparseSolver = "auto"
