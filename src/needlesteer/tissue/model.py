"""The real-time tissue model: needle-tissue interaction by a modified local constraint method.

After DiMaio and Salcudean (IEEE TBME 2005) and the paper's reference [33] (Gao et al. 2016),
with SOFA-style constraint points placed by barycentric mapping inside elements (no
re-meshing). In 2D (the paper's model) the insertion (XOY) plane: forces are per unit
thickness inside the FE model (N/mm) and totals through the phantom's thickness outside it
(N). In 3D the solid block, meshed with tetrahedra, the needle its 3D curve: forces are
totals inside and out (:attr:`TissueModel.load_scale`). The dimension is the number of the
block's extents; every phase below is the same in both.

The model/data split: :class:`TissueModel` here is the unchanging description built once
(mesh, material, factorised stiffness, the markers' probes, and the compliance block it
holds as an explicit :class:`~needlesteer.tissue.compliance.Compliance` object, shared with models
of the same tissue and filled column by column as points reach new elements);
:class:`~needlesteer.tissue.state.TissueState` is the cheap state each step writes. The
rest lives in rooms of its own: the contact algebra (:mod:`needlesteer.tissue.contact`),
the friction step (:mod:`needlesteer.tissue.friction_step`), the step's phases
(:mod:`needlesteer.tissue.step`), the base-travel/tip-arc relation
(:mod:`needlesteer.tissue.travel`) and the insertion protocol
(:mod:`needlesteer.tissue.schedule`). The model satisfies
:class:`needlesteer.tissue.protocol.TissueSimulator`, the interface callers use.

Phases and what each step solves (one quasi-static equilibrium per step):

1. Contact, before the puncture: the tissue point at the entry is bonded to the tip and
   pushed in with the base. The reaction grows linearly with the indentation; when it
   reaches ``puncture_force_n`` the tip cuts in. The base travel spent indenting is lost
   (``puncture_base_mm``) and, after the puncture, a fraction ``axial_loss`` of every
   millimetre of base travel is lost too (shaft compression, slack): tip arc length
   ``s = (b - b_p)(1 - axial_loss)``. Plans report both.
2. Insertion: every ``constraint_spacing_mm`` of new arc length the tissue point under the
   tip becomes a constraint point, a material point X (barycentric in its element). Each
   point is held radially on the path (normal to the needle: one equation). Tangentially
   it sticks (it moves with its needle station, the shaft point it touches) or slips at
   the friction limit ``friction_kinetic_n_per_mm * spacing`` (N through the thickness).
   Which, is Coulomb's law over the step solved as one convex box-constrained QP over all
   the rows (:mod:`needlesteer.tissue.friction`): its solution is unique and continuous
   in the data, so no point chatters between stick and slip. A point's contact grows in
   as the tip advances one spacing past it (its friction limit scales with the growth
   w in 0..1, and its rows have a compliance ``(1 - w) / w`` times the tissue's own
   ``1 / mu``): the state does not jump when the tip reaches the next point, which keeps
   the model continuous in its parameters (calibration differentiates it) and in time.
   The tip pushes the tissue ahead with ``cutting_force_n`` on the material point half a
   spacing ahead of it.
3. Pause and hold (the base at rest): the cutting stops, but the tissue ahead of the tip
   cannot spring back through it: the tip holds the material point half a spacing ahead
   with a contact force from 0 up to the cutting force (one more box row of the QP). The
   same QP with the static limit ``friction_static_n_per_mm * spacing``: points stick
   where they are unless held past the limit, where they slip back to it. Then the
   interface relaxes (a standard linear solid's single time constant, lumped at the
   needle-tissue interface): the tangential forces and the tip's hold decay by
   ``relaxation_fraction`` with time constant ``relaxation_time_s``, and the tissue
   follows.
4. Retraction (the base moving back): the stations move back with the needle, so the
   friction reverses through the same QP; points ahead of the tip are released, their
   contact fading over the last spacing.

Cost. Building: the mesh, the assembly and one sparse Cholesky factorisation of the
stiffness (skipped when a model of the same tissue is shared or a cached compliance block
needs no new column). Per step: the constraint points touch the dofs of their elements;
their compliance columns are computed once each (one batched sparse Cholesky solve, see
:mod:`needlesteer.tissue.fe`) and cached. The step itself assembles the 2M x 2M Delassus
matrix ``G C G^T`` of the M points' normal and tangential rows from the cached operator
and solves the friction QP, warm-started from the last step (usually one or two dense
Cholesky solves of the free rows): O(M^3 + M |D|) for |D| touched dofs, independent of the
mesh. The points are kept as dense probes (each point's element dofs and shape-function
weights, :class:`needlesteer.tissue.fe.PointProbes`), so a step does no sparse-matrix
bookkeeping: the Delassus rows of the new points and of the cut come from the kept rows
of the points on the shaft and of the markers (each probe's row of the cached block,
weighed once, when it is laid: :mod:`needlesteer.tissue.compliance`) by a gather and a
weighted sum, and the operator of the points already on the shaft is carried over from
the previous step. At the paper's sizes a step is bound by the count of its small
numpy calls rather than by its arithmetic, and its dense algebra is too small for a
second BLAS thread to help. Measured times: ``benchmarks/RESULTS.md``.
"""

from __future__ import annotations

import logging
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp
from skfem import Mesh

from needlesteer.kinematics import Curvature
from needlesteer.se3 import FloatArray
from needlesteer.tissue.cache import ComplianceCache
from needlesteer.tissue.compliance import Compliance
from needlesteer.tissue.contact import Solver, normal_frames
from needlesteer.tissue.fe import (
    ConstraintSet,
    ElasticModel,
    PointProbes,
    solve_condensed,
)
from needlesteer.tissue.material import lame_parameters_mpa
from needlesteer.tissue.mesh import block_mesh, check_covers, read_mesh
from needlesteer.tissue.mesh3d import block_mesh_3d, corridor_mesh_3d
from needlesteer.tissue.needle_loads import NeedleLoads
from needlesteer.tissue.params import InteractionParameters, MeshSettings, Region
from needlesteer.tissue.path import NeedlePath
from needlesteer.tissue.scaled import stiffness, stiffness_key
from needlesteer.tissue.schedule import Trajectory, run
from needlesteer.tissue.state import TissueState, initial_state
from needlesteer.tissue.step import step
from needlesteer.tissue.travel import base_for_tip_arc, tip_arc_for_base

if TYPE_CHECKING:
    from needlesteer.scenario import Scenario

__all__ = [
    "InteractionParameters",
    "MeshSettings",
    "TissueModel",
    "TissueState",
    "Trajectory",
    "base_for_tip_arc",
    "initial_state",
    "run",
    "step",
    "tip_arc_for_base",
]

log = logging.getLogger(__name__)


class TissueModel:
    """The unchanging part: mesh, factored stiffness, markers, compliance cache.

    Parameters
    ----------
    size_mm : (float, float) or (float, float, float)
        Block extents in x and y (the 2D plane model) or x, y and z (the 3D solid), mm:
        the number of extents is the model's dimension d.
    youngs_modulus_kpa, poisson_ratio : float
    plane : {"strain", "stress"}
        The 2D model's plane state (not used in 3D).
    marker_names : sequence of str
    markers_mm : array_like, shape (K, 3)
        Marker positions at rest; the 2D model moves their x, y and keeps their z, the 3D
        model moves all three.
    entry_xy_mm, direction_xy : array_like, shape (d,)
        Entry point and insertion direction (in the plane, in 2D).
    interaction : InteractionParameters
    mesh : MeshSettings
    corridor_x_mm : float, optional
        Centre of the refined corridor (default: the entry's x).
    mesh_override : skfem.MeshTri or skfem.MeshTet, optional
        A mesh to use instead of the block's own (read from a file).
    regions : sequence of Region
        Parts of the tissue with another Young's modulus (by element centroid).
    needle_radius_mm : float
        The needle's radius, mm: the size of its loads when ``interaction.loads`` is
        ``"distributed"`` (:mod:`needlesteer.tissue.patches`).
    share : TissueModel, optional
        A model of the same tissue (same :attr:`fingerprint`: mesh, material, supports):
        its factored stiffness and compliance cache are shared, not rebuilt, so a new
        target, new obstacles or another interaction in the same phantom cost only the
        markers' location. Ignored when the tissue differs, unless ``scaled_share`` and
        it differs in its modulus alone: then both are lent scaled
        (:mod:`needlesteer.tissue.scaled`; exact, but rounded differently from a model
        built afresh, which is why it is asked for, not the default).
    private : bool
        With ``share``: lend the factorisation but a copy of the compliance block, so
        that what this model computes stays its own and ``share`` is left as it was. The
        entries of the block are each one column solve's, and which of the two columns
        of a pair gives an entry depends on the order the dofs were added, so two models
        that share one block see each other's history in the last bits; a plan's fan is
        chaotic enough to turn those into another plan. Private copies of an untouched
        lender make each model's results depend on its own work alone (a study's tasks,
        the worlds of a probability of success), at one copy of the block each.
    cache : ComplianceCache, optional
        Where a compliance block of this tissue computed by an earlier run is read from
        (before any column is solved: a run that needs no new column never factorises the
        stiffness). The caller writes it back with ``cache.store``.

    Examples
    --------
    A 20 x 30 mm block, the needle entering at (10, 0) along +y, one marker:

    >>> from needlesteer.tissue.params import MeshSettings
    >>> model = TissueModel((20.0, 30.0), 30.0, 0.45, "strain", ("m",),
    ...     np.array([[12.0, 10.0, 0.0]]), np.array([10.0, 0.0]), np.array([0.0, 1.0]),
    ...     mesh=MeshSettings(element_size_mm=3.0, corridor_half_width_mm=0.0))
    >>> model.marker_names, model.markers_mm.shape, model.elastic.order
    (('m',), (1, 3), 2)
    >>> bool(model.puncture_base_mm > 0.0)
    True
    """

    def __init__(
        self,
        size_mm: tuple[float, ...],
        youngs_modulus_kpa: float,
        poisson_ratio: float,
        plane: str,
        marker_names: tuple[str, ...],
        markers_mm: FloatArray,
        entry_xy_mm: FloatArray,
        direction_xy: FloatArray,
        interaction: InteractionParameters | None = None,
        mesh: MeshSettings | None = None,
        corridor_x_mm: float | None = None,
        mesh_override: Mesh | None = None,
        regions: tuple[Region, ...] = (),
        share: TissueModel | None = None,
        cache: ComplianceCache | None = None,
        needle_radius_mm: float = 0.29,
        scaled_share: bool = False,
        private: bool = False,
    ):
        self.interaction = interaction or InteractionParameters()
        self.mesh_settings = mesh or MeshSettings()
        ms = self.mesh_settings
        self.dim = len(size_mm)
        self.entry_mm = np.asarray(entry_xy_mm, dtype=np.float64)
        d = np.asarray(direction_xy, dtype=np.float64)
        self.entry_direction = d / np.linalg.norm(d)
        cx = float(self.entry_mm[0]) if corridor_x_mm is None else corridor_x_mm
        self.mesh = (
            mesh_override
            if mesh_override is not None
            else tissue_mesh(size_mm, ms, self.entry_mm, self.entry_direction, cx)
        )
        # 3D: the Lame parameters of plane strain are those of the solid
        lam, mu = lame_parameters_mpa(
            youngs_modulus_kpa, poisson_ratio, plane if self.dim == 2 else "strain"
        )
        self._material = (poisson_ratio, plane)
        self.youngs_modulus_kpa = youngs_modulus_kpa
        centroids = self.mesh.p[:2, self.mesh.t].mean(axis=1).T  # regions are prisms in 3D
        factor = np.ones(self.mesh.t.shape[1])
        for r in regions:  # later regions win where they overlap
            factor[r.contains(centroids)] = r.youngs_modulus_kpa / youngs_modulus_kpa
        self.modulus_factor = factor
        self.elastic: ElasticModel
        self.compliance: Compliance
        self.mesh, self.elastic, self.compliance, built = stiffness(
            self, lam, mu, share, scaled_share, private
        )
        if built and cache is not None:  # a lent compliance is the lender's
            cache.restore(self.fingerprint, self.compliance)
        self.marker_names = tuple(marker_names)
        self.markers_mm = np.asarray(markers_mm, dtype=np.float64).reshape(-1, 3)
        self._lo, self._hi = self.mesh.p.min(axis=1), self.mesh.p.max(axis=1)
        self.marker_points = self.elastic.locate(self.markers_mm[:, : self.dim])
        self.marker_probes = self.marker_points.csr()
        self.marker_dofs = np.unique(self.marker_probes.indices)
        self.compliance.ensure(self.marker_dofs)
        self.poisson_ratio, self.plane = poisson_ratio, plane
        self.needle_loads = loads = NeedleLoads(self, needle_radius_mm)
        entry = loads.probes(self.entry_mm[None], self.entry_direction[None], "section")
        self.entry_probe = entry.csr()
        # a point's own compliance scale: 1/mu per mm of thickness in 2D (mm^2/N); in 3D
        # (mm/N) 1/mu over the length of shaft the point stands for, its spacing
        scale = 1.0 / mu if self.dim == 2 else 1.0 / (mu * self.interaction.constraint_spacing_mm)
        # a tiny compliance of every constraint (1e-7 of it) keeps the contact solve regular
        self.constraint_compliance = 1e-7 * scale
        # a contact the tip has just made grows over one constraint spacing: its compliance
        # is the scale times (1 - w) / w, w the tip's advance past it over the spacing
        # (0..1), so a new point holds the tissue (and drags it) gradually, not all at once
        self.new_contact_compliance = scale

    @classmethod
    def from_scenario(
        cls,
        s: Scenario,
        share: TissueModel | None = None,
        cache: ComplianceCache | None = None,
        scaled_share: bool = False,
        private: bool = False,
    ) -> TissueModel:
        """The model of a scenario: its tissue, mesh settings (or mesh file) and interaction.

        Markers are the target first, then the obstacles in order, then the points that
        track the structures of real shape (``@NAME:k``). ``share``: a model of
        the same tissue whose factorisation and compliance cache to reuse, ``cache`` a
        persistent cache to read its compliance from, ``scaled_share`` whether a share of
        another modulus alone lends them scaled (see the class).

        Raises
        ------
        MeshError
            The scenario's mesh file cannot be read or is degenerate.
        """
        tracked, at = s.tracking_markers  # the structures' points, after the obstacles
        names = (s.target.name, *(o.name for o in s.obstacles), *tracked)
        pts = np.vstack([np.asarray(s.target.position_mm)[None, :], s.obstacle_positions_mm, at])
        d = s.mesh.dimension
        size = tuple(float(v) for v in s.tissue.size_mm[:d])
        mesh_obj = read_mesh(s.mesh.file, d) if s.mesh.file else None
        if mesh_obj is not None:
            check_covers(mesh_obj, size, s.mesh.file)
        return cls(
            size,
            s.tissue.youngs_modulus_kpa,
            s.tissue.poisson_ratio,
            s.tissue.plane,
            names,
            pts,
            np.asarray(s.entry.start_mm[:d]),
            np.asarray(s.entry.direction[:d]),
            s.interaction,
            s.mesh,
            mesh_override=mesh_obj,
            regions=s.regions,
            share=share,
            cache=cache,
            needle_radius_mm=s.needle.radius_mm,
            scaled_share=scaled_share,
            private=private,
        )

    def probe(self, xy_mm: FloatArray) -> sp.csr_matrix:
        """Interpolation rows (dM, N) at points (M, d): x components first, then y (then z)."""
        return self.elastic.probes(np.asarray(xy_mm, dtype=np.float64).reshape(-1, self.dim))

    def locate(self, xy_mm: FloatArray) -> PointProbes:
        """Interpolation at points (M, d) in dense form (element dofs and weights)."""
        return self.elastic.locate(np.asarray(xy_mm, dtype=np.float64).reshape(-1, self.dim))

    def inside(self, xy_mm: FloatArray) -> np.ndarray:
        """Which points (M, d) lie in the tissue block, (M,) bool."""
        xy = np.asarray(xy_mm, dtype=np.float64).reshape(-1, self.dim)
        return np.asarray(np.all((xy >= self._lo) & (xy <= self._hi), axis=1))

    def clamp(self, xy_mm: FloatArray) -> FloatArray:
        """Points moved inside the block (by at most a rounding distance), (M, d)."""
        lo, hi = self._lo, self._hi
        eps = 1e-9 * float((hi - lo).max())
        return np.minimum(np.maximum(xy_mm, lo + eps), hi - eps)

    def displacement_at(
        self, xy_mm: FloatArray, load_dofs: np.ndarray, load: FloatArray
    ) -> FloatArray:
        """Displacement (M, d) at points under a load (dofs, values), in the FE model's units
        (N/mm in 2D, N in 3D)."""
        return self.compliance.displacement(self.locate(xy_mm), load_dofs, load)

    @property
    def fingerprint(self) -> str:
        """A hash of everything the stiffness and its columns depend on (mesh, material,
        order, supports, the factorisation)."""
        return stiffness_key(self, (self.youngs_modulus_kpa,))

    @property
    def stiffness_pattern(self) -> str:
        """:attr:`fingerprint` less the modulus: models that agree in it have stiffnesses
        that are multiples of each other (:mod:`needlesteer.tissue.scaled`)."""
        return stiffness_key(self, ())

    def save(self, folder: Path) -> None:
        """Save the compliance block (the expensive part of the model) in a cache folder."""
        ComplianceCache(Path(folder)).store(self.fingerprint, self.compliance)

    def load(self, folder: Path) -> bool:
        """Restore a saved compliance block from a cache folder; False (nothing changed) if
        the folder holds none of this model's that can be used."""
        return ComplianceCache(Path(folder)).restore(self.fingerprint, self.compliance)

    def field(self, load_dofs: np.ndarray, load: FloatArray) -> FloatArray:
        """The full displacement (N,) under a load: one sparse solve, only when asked for."""
        f = np.zeros(self.elastic.n_dofs)
        f[load_dofs] = load
        return self.elastic.solve(f)

    def vertex_displacements(self, u: FloatArray) -> FloatArray:
        """Displacement at the mesh vertices, (n_vertices, d), from a full dof vector."""
        return np.asarray(u[self.elastic.nodal_dofs].T, dtype=np.float64)

    def prefetch(
        self, path: NeedlePath, spacing_mm: float = 0.25, radius_mm: float | None = None
    ) -> None:
        """Compute, in one batch, the compliance of every dof the path's elements hold, and
        those of the elements within ``radius_mm`` of it (six points around the path every
        ``spacing_mm``: the material points the tip captures sit off the path by the
        tissue's motion). Default radius: 0 in 2D, 1 mm in 3D, where it takes the
        paper's 3-rotation insertion from about 120 columns computed by the steps (steps
        of up to 0.4 s, at 12k nodes) to none, for 1.9 times the columns ahead; with
        distributed loads the patches' radius is added (their samples lie that far off
        the path)."""
        if radius_mm is None:
            spread = self.needle_loads.patch_radius_mm if self.needle_loads.distributed else 0.0
            radius_mm = spread + (0.0 if self.dim == 2 else 1.0)
        s = np.arange(0.0, float(path.s_mm[-1]), spacing_mm)
        xy, t = path.at(s)
        points = [xy]
        frames = normal_frames(t)
        for radius, angle in self.needle_loads.prefetch_rings(radius_mm):
            offset = np.cos(angle) * frames[:, 0]
            if self.dim == 3:
                offset = offset + np.sin(angle) * frames[:, 1]
            points.append(xy + radius * offset)
        pts = np.vstack(points)
        inside = np.all((pts > self._lo) & (pts < self._hi), axis=1)
        self.compliance.ensure(np.unique(self.locate(pts[inside]).dofs))

    @cached_property
    def indent_stiffness_n_per_mm(self) -> float:
        """Total reaction (N) per mm of surface indentation at the entry point.

        One condensed solve, the first time it is asked for (then kept).
        """
        G, g, c = self.needle_loads.entry_rows
        cs = ConstraintSet(G, g, np.zeros(self.elastic.n_dofs))
        # (point loads: the rows' own tiny compliance left out, as it always was)
        lam, _ = solve_condensed(
            self.compliance, cs, self.marker_dofs, 0.0 if self.interaction.loads == "point" else c
        )
        return float(np.linalg.norm(lam)) * self.load_scale

    @property
    def load_scale(self) -> float:
        """What a force (N) is divided by to load the FE model: the 2D model is per mm of
        thickness, so the phantom's thickness (mm); the 3D model takes forces whole (1)."""
        return self.interaction.thickness_mm if self.dim == 2 else 1.0

    @property
    def puncture_base_mm(self) -> float:
        """Base travel spent indenting the surface before the tip cuts in, mm."""
        return self.interaction.puncture_force_n / self.indent_stiffness_n_per_mm

    # -- the simulator interface (:class:`needlesteer.tissue.protocol.TissueSimulator`) --

    def needle_path(
        self,
        T_world_start: FloatArray,
        rotations_rad: FloatArray,
        lengths_mm: FloatArray,
        kappa: Curvature,
    ) -> NeedlePath:
        """The needle of a plan in world coordinates, as this model sees it: the path's
        projection onto the model's plane in 2D, the 3D curve in 3D
        (:meth:`NeedlePath.from_plan`).

        ``T_world_start`` (4, 4): the entry pose; ``rotations_rad``, ``lengths_mm`` (n,):
        the plan's turns and arc lengths (mm); ``kappa``: the curvature (1/mm), or each
        segment's.
        """
        return NeedlePath.from_plan(T_world_start, rotations_rad, lengths_mm, kappa, dim=self.dim)

    def initial_state(self) -> TissueState:
        """The tissue at rest, the needle touching the entry (:func:`initial_state`)."""
        return initial_state(self)

    def step(
        self,
        path: NeedlePath,
        state: TissueState,
        base_mm: float,
        dt_s: float = 0.0,
        solver: Solver = "fast",
    ) -> TissueState:
        """One step to base travel ``base_mm`` or a rest of ``dt_s`` (:func:`step`)."""
        return step(self, path, state, base_mm, dt_s, solver)

    def tip_arc_for_base(self, base_mm: float) -> float:
        """Tip arc length (mm) for a base travel (mm) (:func:`tip_arc_for_base`)."""
        return tip_arc_for_base(self, base_mm)

    def base_for_tip_arc(self, arc_mm: FloatArray) -> FloatArray:
        """Base travel (mm) for tip arc lengths (N,) in mm (:func:`base_for_tip_arc`)."""
        return base_for_tip_arc(self, arc_mm)


def tissue_mesh(
    size_mm: tuple[float, ...],
    settings: MeshSettings,
    entry_mm: FloatArray,
    direction: FloatArray,
    corridor_x_mm: float,
) -> Mesh:
    """The block's mesh by the settings: 2D triangles, or 3D tetrahedra by gmsh's corridor
    mesher or the structured grid, fine around the straight insertion line."""
    ms = settings
    fine = ms.corridor_half_width_mm > 0
    if len(size_mm) == 2:
        corridor = (corridor_x_mm, ms.corridor_half_width_mm, ms.corridor_element_size_mm)
        return block_mesh(size_mm[0], size_mm[1], ms.element_size_mm, corridor if fine else None)
    size3 = (float(size_mm[0]), float(size_mm[1]), float(size_mm[2]))
    if ms.mesher == "structured" or not fine:
        c3 = (corridor_x_mm, float(entry_mm[2]), ms.corridor_half_width_mm,
              ms.corridor_element_size_mm)  # fmt: skip
        return block_mesh_3d(size3, ms.element_size_mm, c3 if fine else None)
    # the straight line from the entry to where it leaves the block
    hi = np.asarray(size3)
    with np.errstate(divide="ignore"):
        exits = np.where(direction > 0, (hi - entry_mm) / direction,
                         np.where(direction < 0, -entry_mm / direction, np.inf))  # fmt: skip
    line = np.array([entry_mm, entry_mm + float(exits.min()) * direction])
    return corridor_mesh_3d(
        size3, line, ms.element_size_mm, ms.corridor_element_size_mm, ms.corridor_half_width_mm
    )
