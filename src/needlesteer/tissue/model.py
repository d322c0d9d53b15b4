"""The real-time tissue model: needle-tissue interaction by a modified local constraint method.

After DiMaio and Salcudean (IEEE TBME 2005) and the paper's reference [33] (Gao et al. 2016),
with SOFA-style constraint points placed by barycentric mapping inside elements (no
re-meshing). 2D, in the insertion (XOY) plane; forces are per unit thickness inside the FE
model (N/mm) and totals through the phantom's thickness outside it (N).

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

Cost per step: the constraint points touch the dofs of their elements; their compliance
columns are computed once each (one batched sparse Cholesky solve, see
:mod:`needlesteer.tissue.fe`) and cached. The step itself assembles the 2M x 2M Delassus
matrix ``G C G^T`` of the M points' normal and tangential rows from the cached operator
and solves the friction QP, warm-started from the last step (usually one or two dense
Cholesky solves of the free rows): O(M^3 + M |D|) for |D| touched dofs, independent of the
mesh. The points are kept as dense probes (each point's element dofs and shape-function
weights, :class:`needlesteer.tissue.fe.PointProbes`), so a step does no sparse-matrix
bookkeeping: the Delassus rows of the new points come from the cached block by a gather
and a weighted sum, and the operator of the points already on the shaft is carried over
from the previous step. The material points a step touches for the first time (the new
points under the tip and the cutting point ahead of it) are captured, X = p - u(X), and
located in the mesh together. At the paper's sizes (M up to 200) a step is bound by the
cost of its hundred-odd small numpy calls, not by its arithmetic, and its dense algebra is
too small for a second BLAS thread to help: a real-time loop runs it on one.
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from skfem import MeshTri

from needlesteer.scenario import InteractionParameters, MeshSettings, Region, Scenario
from needlesteer.se3 import FloatArray
from needlesteer.tissue.cache import ComplianceCache
from needlesteer.tissue.fe import (
    Compliance,
    ConstraintSet,
    ElasticModel,
    PointProbes,
    solve_condensed,
    solve_direct,
)
from needlesteer.tissue.friction import box_qp
from needlesteer.tissue.material import lame_parameters_mpa
from needlesteer.tissue.mesh import block_mesh, check_covers, read_mesh
from needlesteer.tissue.path import NeedlePath

__all__ = [
    "InteractionParameters",
    "MeshSettings",
    "TissueModel",
    "TissueState",
    "Trajectory",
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
    size_mm : (float, float)
        Block extents in x and y, mm.
    youngs_modulus_kpa, poisson_ratio : float
    plane : {"strain", "stress"}
    marker_names : sequence of str
    markers_mm : array_like, shape (K, 3)
        Marker positions at rest; the model moves their x, y and keeps their z.
    entry_xy_mm, direction_xy : array_like, shape (2,)
        Entry point and insertion direction in the plane.
    interaction : InteractionParameters
    mesh : MeshSettings
    corridor_x_mm : float, optional
        Centre of the refined corridor (default: the entry's x).
    mesh_override : skfem.MeshTri, optional
        A mesh to use instead of the structured block (read from a file).
    regions : sequence of Region
        Parts of the tissue with another Young's modulus (by element centroid).
    share : TissueModel, optional
        A model of the same tissue (same :attr:`fingerprint`: mesh, material, supports):
        its factored stiffness and compliance cache are shared, not rebuilt, so a new
        target, new obstacles or another interaction in the same phantom cost only the
        markers' location. Ignored when the tissue differs.
    cache : ComplianceCache, optional
        Where a compliance block of this tissue computed by an earlier run is read from
        (before any column is solved: a run that needs no new column never factorises the
        stiffness). The caller writes it back with ``cache.store``.
    """

    def __init__(
        self,
        size_mm: tuple[float, float],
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
        mesh_override: MeshTri | None = None,
        regions: tuple[Region, ...] = (),
        share: TissueModel | None = None,
        cache: ComplianceCache | None = None,
    ):
        self.interaction = interaction or InteractionParameters()
        self.mesh_settings = mesh or MeshSettings()
        ms = self.mesh_settings
        self.entry_xy = np.asarray(entry_xy_mm, dtype=np.float64)
        d = np.asarray(direction_xy, dtype=np.float64)
        self.direction_xy = d / np.linalg.norm(d)
        cx = float(self.entry_xy[0]) if corridor_x_mm is None else corridor_x_mm
        corridor = (cx, ms.corridor_half_width_mm, ms.corridor_element_size_mm)
        self.mesh = (
            mesh_override
            if mesh_override is not None
            else block_mesh(
                size_mm[0],
                size_mm[1],
                ms.element_size_mm,
                corridor if ms.corridor_half_width_mm > 0 else None,
            )
        )
        lam, mu = lame_parameters_mpa(youngs_modulus_kpa, poisson_ratio, plane)
        self._material = (poisson_ratio, plane)
        self.youngs_modulus_kpa = youngs_modulus_kpa
        centroids = self.mesh.p[:, self.mesh.t].mean(axis=1).T
        factor = np.ones(self.mesh.t.shape[1])
        for r in regions:  # later regions win where they overlap
            factor[r.contains(centroids)] = r.youngs_modulus_kpa / youngs_modulus_kpa
        self.modulus_factor = factor
        # a model of the same tissue lends its factorisation and compliance cache
        source = share if share is not None and share.fingerprint == self.fingerprint else None
        self.elastic: ElasticModel
        self.compliance: Compliance
        if source is not None:
            self.mesh = source.mesh
            self.elastic = source.elastic
        else:
            self.elastic = ElasticModel(self.mesh, lam, mu, ms.fixed_edges, ms.order, factor)
        self.marker_names = tuple(marker_names)
        self.markers_mm = np.asarray(markers_mm, dtype=np.float64).reshape(-1, 3)
        self._lo, self._hi = self.mesh.p.min(axis=1), self.mesh.p.max(axis=1)
        self.marker_points = self.elastic.locate(self.markers_mm[:, :2])
        self.marker_probes = self.marker_points.csr()
        self.marker_dofs = np.unique(self.marker_probes.indices)
        if source is not None:
            self.compliance = source.compliance
        else:
            self.compliance = Compliance(self.elastic, np.zeros(0, dtype=np.int64))
            if cache is not None:
                cache.restore(self.fingerprint, self.compliance)
        self.compliance.ensure(self.marker_dofs)
        self._entry_probe = self.elastic.probes(self.entry_xy[None, :])
        # True: every step by the full sparse KKT solve instead of the condensed one (slow;
        # the reference the tests and benchmarks compare the real-time step with)
        self.reference_solver = False
        # a tiny compliance of every constraint (mm^2/N: 1e-7 of a point's own scale 1/mu):
        # it keeps the contact solve regular when constraints nearly repeat one another
        self.constraint_compliance = 1e-7 / mu
        # a contact the tip has just made grows over one constraint spacing: its compliance
        # is this times (1 - w) / w, w the tip's advance past it over the spacing (0..1),
        # so a new point holds the tissue (and drags it) gradually, not all at once
        self.new_contact_compliance = 1.0 / mu
        self._indent_stiffness: float | None = None

    @classmethod
    def from_scenario(
        cls,
        s: Scenario,
        share: TissueModel | None = None,
        cache: ComplianceCache | None = None,
    ) -> TissueModel:
        """The model of a scenario: its tissue, mesh settings (or mesh file) and interaction.

        Markers are the target first, then the obstacles in order. ``share``: a model of
        the same tissue whose factorisation and compliance cache to reuse, ``cache`` a
        persistent cache to read its compliance from (see the class).

        Raises
        ------
        MeshError
            The scenario's mesh file cannot be read or is degenerate.
        """
        names = (s.target.name, *(o.name for o in s.obstacles))
        pts = np.vstack([np.asarray(s.target.position_mm)[None, :], s.obstacle_positions_mm])
        mesh_obj = read_mesh(s.mesh.file) if s.mesh.file else None
        if mesh_obj is not None:
            check_covers(mesh_obj, (s.tissue.size_mm[0], s.tissue.size_mm[1]), s.mesh.file)
        return cls(
            (s.tissue.size_mm[0], s.tissue.size_mm[1]),
            s.tissue.youngs_modulus_kpa,
            s.tissue.poisson_ratio,
            s.tissue.plane,
            names,
            pts,
            np.asarray(s.entry.start_mm[:2]),
            np.asarray(s.entry.direction[:2]),
            s.interaction,
            s.mesh,
            mesh_override=mesh_obj,
            regions=s.regions,
            share=share,
            cache=cache,
        )

    def probe(self, xy_mm: FloatArray) -> sp.csr_matrix:
        """Interpolation rows (2M, N) at points (M, 2): x components first, then y."""
        return self.elastic.probes(np.asarray(xy_mm, dtype=np.float64).reshape(-1, 2))

    def locate(self, xy_mm: FloatArray) -> PointProbes:
        """Interpolation at points (M, 2) in dense form (element dofs and weights)."""
        return self.elastic.locate(np.asarray(xy_mm, dtype=np.float64).reshape(-1, 2))

    def inside(self, xy_mm: FloatArray) -> np.ndarray:
        """Which points (M, 2) lie in the tissue block, (M,) bool."""
        xy = np.asarray(xy_mm, dtype=np.float64).reshape(-1, 2)
        return np.asarray(np.all((xy >= self._lo) & (xy <= self._hi), axis=1))

    def clamp(self, xy_mm: FloatArray) -> FloatArray:
        """Points moved inside the block (by at most a rounding distance), (M, 2)."""
        lo, hi = self._lo, self._hi
        eps = 1e-9 * float((hi - lo).max())
        return np.minimum(np.maximum(xy_mm, lo + eps), hi - eps)

    def displacement_at(
        self, xy_mm: FloatArray, load_dofs: np.ndarray, load: FloatArray
    ) -> FloatArray:
        """Displacement (M, 2) at points under a load (dofs, values) in N/mm."""
        return self.compliance.displacement(self.locate(xy_mm), load_dofs, load)

    @property
    def fingerprint(self) -> str:
        """A hash of everything the stiffness depends on (mesh, material, order, supports)."""
        h = hashlib.sha256()
        for a in (self.mesh.p, self.mesh.t, self.modulus_factor):
            h.update(np.ascontiguousarray(a).tobytes())
        h.update(
            repr(
                (
                    self.youngs_modulus_kpa,
                    self._material,
                    self.mesh_settings.order,
                    tuple(self.mesh_settings.fixed_edges),
                )
            ).encode()
        )
        return h.hexdigest()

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
        """Displacement at the mesh vertices, (n_vertices, 2), from a full dof vector."""
        return np.asarray(u[self.elastic.basis.nodal_dofs].T, dtype=np.float64)

    def prefetch(self, path: NeedlePath, spacing_mm: float = 0.25) -> None:
        """Compute, in one batch, the compliance of every dof the path's elements hold."""
        s = np.arange(0.0, float(path.s_mm[-1]), spacing_mm)
        xy, _ = path.at(s)
        inside = np.all((xy > self._lo) & (xy < self._hi), axis=1)
        self.compliance.ensure(np.unique(self.locate(xy[inside]).dofs))

    @property
    def indent_stiffness_n_per_mm(self) -> float:
        """Total reaction (N) per mm of surface indentation at the entry point."""
        if self._indent_stiffness is None:
            P = self._entry_probe
            d = self.direction_xy
            G = sp.vstack([P[0], P[1]]).tocsr()
            cs = ConstraintSet(G, d.copy(), np.zeros(self.elastic.n_dofs))
            lam, _ = solve_condensed(self.compliance, cs, self.marker_dofs)
            self._indent_stiffness = float(np.linalg.norm(lam)) * self.interaction.thickness_mm
        return self._indent_stiffness

    @property
    def puncture_base_mm(self) -> float:
        """Base travel spent indenting the surface before the tip cuts in, mm."""
        return self.interaction.puncture_force_n / self.indent_stiffness_n_per_mm


@dataclass(frozen=True)
class TissueState:
    """The cheap state one step writes.

    Attributes
    ----------
    base_mm : float
        Base travel from the first contact, mm.
    tip_arc_mm : float
        Arc length of the tip inside the tissue, mm.
    points_xy0 : ndarray, shape (M, 2)
        Constraint points' material (rest) positions.
    points_s : ndarray, shape (M,)
        Their arc-length coordinates on the path.
    stick : ndarray of bool, shape (M,)
    tangential_n : ndarray, shape (M,)
        Tangential force on the tissue at each point (total through the thickness), N.
    markers_mm : ndarray, shape (K, 3)
        Marker positions.
    load_dofs, load : ndarray
        The current load on the tissue (constraint and applied forces), dofs and N/mm:
        the displacement anywhere is ``C[:, load_dofs] @ load``.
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
    """

    base_mm: float
    tip_arc_mm: float
    points_xy0: FloatArray
    points_s: FloatArray
    stick: np.ndarray
    tangential_n: FloatArray
    markers_mm: FloatArray
    load_dofs: np.ndarray = field(repr=False)
    load: FloatArray = field(repr=False)
    pause_s: float = 0.0
    pause_forces_n: FloatArray = field(default_factory=lambda: np.zeros(0), repr=False)
    points_born_mm: FloatArray = field(default_factory=lambda: np.zeros(0), repr=False)
    tip_contact_xy: FloatArray | None = field(default=None, repr=False)
    pause_tip_n: float = 0.0
    probes: PointProbes | None = field(default=None, repr=False)
    delassus_points: FloatArray | None = field(default=None, repr=False)
    delassus_markers: FloatArray | None = field(default=None, repr=False)

    @property
    def punctured(self) -> bool:
        """True once the tip has cut into the tissue."""
        return self.tip_arc_mm > 0.0 or len(self.points_s) > 0


def initial_state(model: TissueModel) -> TissueState:
    """The tissue at rest, the needle touching the entry point."""
    return TissueState(
        base_mm=0.0,
        tip_arc_mm=0.0,
        points_xy0=np.zeros((0, 2)),
        points_s=np.zeros(0),
        stick=np.zeros(0, dtype=bool),
        tangential_n=np.zeros(0),
        markers_mm=model.markers_mm.copy(),
        load_dofs=np.zeros(0, dtype=np.int64),
        load=np.zeros(0),
    )


def tip_arc_for_base(model: TissueModel, base_mm: float) -> float:
    """Tip arc length inside the tissue for a base travel (phase 1 and the axial loss)."""
    b_p = model.puncture_base_mm
    return max(0.0, (base_mm - b_p) * (1.0 - model.interaction.axial_loss))


@dataclass
class _Solved:
    lam: FloatArray
    u_points: FloatArray
    u_markers: FloatArray
    load_dofs: np.ndarray
    load: FloatArray


def _equilibrium(
    model: TissueModel,
    path: NeedlePath,
    X: FloatArray,
    Px: sp.csr_matrix,
    Py: sp.csr_matrix,
    s: FloatArray,
    tangential_fixed: np.ndarray,
    tangential_force_n: FloatArray,
    extra_force: tuple[FloatArray, FloatArray] | None,
    indent_mm: float | None = None,
    point_compliance: FloatArray | None = None,
    tangential_offset: FloatArray | None = None,
) -> _Solved:
    """One linear solve: normal rows for every point, tangential rows where fixed.

    A fixed point's tangential row holds it at ``tangential_offset`` (mm, default 0) along
    the path from ``s``: its needle station.
    """
    thick = model.interaction.thickness_mm
    n_dofs = model.elastic.n_dofs
    M = len(X)
    f = np.zeros(n_dofs)
    rows: list[sp.csr_matrix] = []
    g: list[float] = []
    c0 = model.constraint_compliance
    c_pts = np.full(M, c0) if point_compliance is None else point_compliance
    compliance: list[FloatArray] = []
    if M:
        p, t = path.at(s)
        nrm = np.stack([-t[:, 1], t[:, 0]], axis=1)
        gap = p - X
        Gn = sp.diags(nrm[:, 0]) @ Px + sp.diags(nrm[:, 1]) @ Py
        rows.append(Gn)
        g.extend(np.einsum("ij,ij->i", nrm, gap))
        compliance.append(c_pts)
        fixed = np.flatnonzero(tangential_fixed)
        if len(fixed):
            Gt = sp.diags(t[fixed, 0]) @ Px[fixed] + sp.diags(t[fixed, 1]) @ Py[fixed]
            rows.append(Gt)
            offset = np.zeros(M) if tangential_offset is None else tangential_offset
            g.extend(np.einsum("ij,ij->i", t[fixed], gap[fixed]) + offset[fixed])
            compliance.append(c_pts[fixed])
        free = np.flatnonzero(~tangential_fixed)
        if len(free):
            F = tangential_force_n[free] / thick
            f += Px[free].T @ (F * t[free, 0]) + Py[free].T @ (F * t[free, 1])
    if indent_mm is not None:
        Pe = model._entry_probe
        rows.append(sp.vstack([Pe[0], Pe[1]]).tocsr())
        g.extend(indent_mm * model.direction_xy)
        compliance.append(np.full(2, c0))
    if extra_force is not None:
        xy, force_n = extra_force
        Pc = model.probe(xy)
        f += (Pc[0].T * (force_n[0] / thick) + Pc[1].T * (force_n[1] / thick)).toarray().ravel()
    G = sp.vstack(rows).tocsr() if rows else sp.csr_matrix((0, n_dofs))
    cs = ConstraintSet(G, np.asarray(g, dtype=np.float64), f)
    point_dofs = (
        np.unique(np.concatenate([Px.indices, Py.indices])) if M else np.zeros(0, dtype=np.int64)
    )
    watch = np.concatenate([model.marker_dofs, point_dofs])
    c_rows = np.concatenate(compliance) if compliance else np.zeros(0)
    if model.reference_solver:
        lam, u_full = solve_direct(model.elastic, cs, c_rows)
        u_watch = u_full[watch]
    else:
        lam, u_watch = solve_condensed(model.compliance, cs, watch, c_rows)
    k = len(model.marker_dofs)
    u_m_dofs = np.zeros(n_dofs)
    u_m_dofs[model.marker_dofs] = u_watch[:k]
    um = model.marker_probes @ u_m_dofs
    K = len(model.markers_mm)
    u_markers = np.stack([um[:K], um[K:]], axis=1)
    u_points = np.zeros((M, 2))
    if M:
        u_p = np.zeros(n_dofs)
        u_p[point_dofs] = u_watch[k:]
        u_points = np.stack([Px @ u_p, Py @ u_p], axis=1)
    # the load on the tissue: applied forces plus constraint forces G^T lambda
    load_vec = f + (G.T @ lam if G.shape[0] else 0.0)
    load_dofs = np.flatnonzero(load_vec)
    return _Solved(lam, u_points, u_markers, load_dofs, load_vec[load_dofs])


def _solve(
    model: TissueModel,
    contact: _Contact | None,
    path: NeedlePath,
    X: FloatArray,
    points: PointProbes,
    cut_probe: PointProbes | None,
    s: FloatArray,
    tangential_fixed: np.ndarray,
    tangential_force_n: FloatArray,
    cut: tuple[FloatArray, FloatArray] | None,
    point_compliance: FloatArray | None = None,
) -> _Solved:
    """The real-time solve, or the reference one (full KKT) when the model asks for it."""
    if model.reference_solver or contact is None or not len(X):
        P = points.csr()
        Px, Py = P[: len(X)], P[len(X) :]
        return _equilibrium(
            model,
            path,
            X,
            Px,
            Py,
            s,
            tangential_fixed,
            tangential_force_n,
            cut,
            point_compliance=point_compliance,
        )
    return _fast_equilibrium(
        model,
        contact,
        path.at(s),
        X,
        points,
        cut_probe,
        s,
        tangential_fixed,
        tangential_force_n,
        None if cut is None else cut[1],
        point_compliance,
    )


@dataclass
class _Contact:
    """The Delassus operator of the current points, in interleaved xy rows.

    B = P K^-1 P^T (2M, 2M) over the points, Q = P_m K^-1 P^T (2K, 2M) for the markers
    (rows x0, y0, x1, ...), and the same against the cutting point (Bc (2M, 2), Qc (2K, 2)).
    With them a solve is O(M^2): no sparse algebra and no gather of the compliance block
    per iteration.
    """

    B: FloatArray
    Q: FloatArray
    Bc: FloatArray
    Qc: FloatArray
    Bcc: FloatArray = field(default_factory=lambda: np.zeros((2, 2)))
    """The cutting point against itself (2, 2)."""


def _fast_equilibrium(
    model: TissueModel,
    contact: _Contact,
    frame: tuple[FloatArray, FloatArray],
    X: FloatArray,
    points: PointProbes,
    cut_probe: PointProbes | None,
    s: FloatArray,
    tangential_fixed: np.ndarray,
    tangential_force_n: FloatArray,
    cut_force_n: FloatArray | None,
    point_compliance: FloatArray | None = None,
) -> _Solved:
    """The same equilibrium as :func:`_equilibrium`, through the Delassus operator."""
    thick = model.interaction.thickness_mm
    M = len(X)
    p, t = frame
    nrm = np.stack([-t[:, 1], t[:, 0]], axis=1)
    gap = p - X
    fixed = np.flatnonzero(tangential_fixed)
    free = np.flatnonzero(~tangential_fixed)
    # constraint rows: (point, direction), normal for every point, tangential where fixed
    pts = np.concatenate([np.arange(M), fixed])
    dirs = np.vstack([nrm, t[fixed]])
    g = np.einsum("ij,ij->i", dirs, gap[pts])
    # the known forces: slip friction on the free points, the cut on its point
    F0 = np.zeros((M, 2))
    F0[free] = (tangential_force_n[free] / thick)[:, None] * t[free]
    fc = np.zeros(2) if cut_force_n is None else cut_force_n / thick
    B, Bc = contact.B, contact.Bc
    u0 = (B @ F0.ravel() + Bc @ fc).reshape(M, 2)
    # A = D^T B D with D the (2M, m) directions
    cols = np.stack([2 * pts, 2 * pts + 1])  # (2, m)
    BD = B[:, cols[0]] * dirs[:, 0] + B[:, cols[1]] * dirs[:, 1]  # (2M, m)
    A = BD[cols[0]] * dirs[:, 0:1] + BD[cols[1]] * dirs[:, 1:2]
    rhs = g - np.einsum("ij,ij->i", dirs, u0[pts])
    c_pts = (
        np.full(M, model.constraint_compliance) if point_compliance is None else point_compliance
    )
    A.flat[:: len(A) + 1] += c_pts[pts]
    mu = np.linalg.solve(A, rhs) if len(rhs) else np.zeros(0)
    F = F0.copy()
    F += mu[:M, None] * nrm  # the fixed points are distinct: no repeated index below
    F[fixed] += mu[M:, None] * t[fixed]
    return _response(contact, points, cut_probe if cut_force_n is not None else None, F, fc, mu)


def _response(
    contact: _Contact,
    points: PointProbes,
    cut_probe: PointProbes | None,
    F: FloatArray,
    fc: FloatArray,
    lam: FloatArray,
) -> _Solved:
    """Displacements and the load from the point forces (M, 2) and the cut (2,), N/mm."""
    M = len(F)
    Ff = F.ravel()
    u_points = (contact.B @ Ff + contact.Bc @ fc).reshape(M, 2)
    u_markers = (contact.Q @ Ff + contact.Qc @ fc).reshape(-1, 2)
    # the load on the tissue (N/mm), for the capture of new points and the full field
    if cut_probe is not None:
        load_dofs, load = points.concat(cut_probe).spread(np.vstack([F, fc[None, :]]))
    else:
        load_dofs, load = points.spread(F)
    return _Solved(lam, u_points, u_markers, load_dofs, load)


def _friction_step(
    model: TissueModel,
    contact: _Contact,
    path: NeedlePath,
    X: FloatArray,
    points: PointProbes,
    cut_probe: PointProbes | None,
    s: FloatArray,
    station: FloatArray,
    stick: np.ndarray,
    tangential_n: FloatArray,
    limit_n: FloatArray,
    cut: tuple[FloatArray, FloatArray] | None,
    point_compliance: FloatArray,
    tip_contact: tuple[FloatArray, FloatArray, FloatArray] | None = None,
) -> tuple[FloatArray, np.ndarray, _Solved, float]:
    """Coulomb friction over a step as a box QP (:mod:`needlesteer.tissue.friction`).

    Rows: the normal of every point (free), then its tangential row, within plus or minus
    its friction limit, whose target is the point's needle station. While the base rests,
    one more row: the tissue ahead of the tip (``tip_contact``: material point, where it
    is, tip direction) cannot pass through the tip, so the tip holds it where it is with a
    force from 0 up to the cutting force. Warm-started from the last stick/slip state.
    Returns the tangential forces (M,) in N, the stick flags, the solution (the reference
    solver re-solves the same active set by the full KKT system) and the tip's contact
    force, N.
    """
    ip = model.interaction
    thick = ip.thickness_mm
    M = len(X)
    p, t = path.at(s)
    nrm = np.stack([-t[:, 1], t[:, 0]], axis=1)
    gap = p - X
    fc = np.zeros(2) if cut is None else cut[1] / thick
    u0 = (contact.Bc @ fc).reshape(M, 2)
    pts = np.concatenate([np.arange(M), np.arange(M)])
    dirs = np.vstack([nrm, t])
    g = np.concatenate(
        [np.einsum("ij,ij->i", nrm, gap), np.einsum("ij,ij->i", t, gap) + (station - s)]
    )
    compliance = np.concatenate([point_compliance, point_compliance])
    bound = limit_n / thick
    lo = np.concatenate([np.full(M, -np.inf), -bound])
    hi = np.concatenate([np.full(M, np.inf), bound])
    warm = np.concatenate([np.zeros(M), np.where(stick, 0.0, np.sign(tangential_n))])
    B = contact.B
    if tip_contact is not None:
        # the cutting point is body M: its rows of the operator are Bc and Bcc
        B = np.block([[B, contact.Bc], [contact.Bc.T, contact.Bcc]])
        x_c, p_c, t_c = tip_contact
        pts = np.append(pts, M)
        dirs = np.vstack([dirs, t_c])
        g = np.append(g, t_c @ (p_c - x_c))
        u0 = np.vstack([u0, np.zeros(2)])
        compliance = np.append(compliance, model.constraint_compliance)
        lo, hi = np.append(lo, 0.0), np.append(hi, ip.cutting_force_n / thick)
        warm = np.append(warm, 1.0)
    cols = np.stack([2 * pts, 2 * pts + 1])
    BD = B[:, cols[0]] * dirs[:, 0] + B[:, cols[1]] * dirs[:, 1]
    A = BD[cols[0]] * dirs[:, 0:1] + BD[cols[1]] * dirs[:, 1:2]
    A.flat[:: len(A) + 1] += compliance
    r = g - np.einsum("ij,ij->i", dirs, u0[pts])
    lam, state = box_qp(A, r, lo, hi, warm.astype(np.int8))
    stuck = state[M : 2 * M] == 0
    lam_t = lam[M : 2 * M] * thick
    tip_n = 0.0
    if tip_contact is not None:
        tip_n = float(lam[-1]) * thick
        fc = lam[-1] * tip_contact[2]
        cut = (tip_contact[0], tip_n * tip_contact[2])
    if model.reference_solver:
        P = points.csr()
        sol = _equilibrium(
            model,
            path,
            X,
            P[:M],
            P[M:],
            s,
            stuck,
            lam_t,
            cut,
            point_compliance=point_compliance,
            tangential_offset=station - s,
        )
    else:
        F = nrm * lam[:M, None] + t * lam[M : 2 * M, None]
        sol = _response(contact, points, cut_probe if cut is not None else None, F, fc, lam)
    return lam_t, stuck, sol, tip_n


def step(
    model: TissueModel,
    path: NeedlePath,
    state: TissueState,
    base_mm: float,
    dt_s: float = 0.0,
) -> TissueState:
    """Advance the base to ``base_mm`` (or rest for ``dt_s`` when it does not move).

    Parameters
    ----------
    model : TissueModel
    path : NeedlePath
        The path the needle follows (its plan, projected onto the plane).
    state : TissueState
    base_mm : float
        New base travel, mm. Equal to ``state.base_mm``: the base rests (pause, hold).
    dt_s : float
        Time since the previous step, s (used by the relaxation during rests).

    Returns
    -------
    TissueState
    """
    ip = model.interaction
    h = ip.constraint_spacing_mm
    moving = base_mm != state.base_mm
    s_tip = tip_arc_for_base(model, base_mm)
    d_tip = s_tip - state.tip_arc_mm

    if s_tip <= 0.0 and not state.punctured:
        # phase 1: the surface is indented, the tip has not cut in
        empty = sp.csr_matrix((0, model.elastic.n_dofs))
        sol = _equilibrium(
            model,
            path,
            np.zeros((0, 2)),
            empty,
            empty,
            np.zeros(0),
            np.zeros(0, bool),
            np.zeros(0),
            None,
            indent_mm=base_mm,
        )
        return replace(
            state,
            base_mm=base_mm,
            markers_mm=_moved(model, sol.u_markers),
            load_dofs=sol.load_dofs,
            load=sol.load,
        )

    # the indentation springs back when the tip cuts in: the first cut sees the tissue at rest
    load_dofs, load = (
        (state.load_dofs, state.load)
        if state.punctured
        else (np.zeros(0, dtype=np.int64), np.zeros(0))
    )
    X, s = state.points_xy0.copy(), state.points_s.copy()
    born = state.points_born_mm.copy()
    nb = 6 if model.elastic.order == 2 else 3
    pp = state.probes if state.probes is not None else PointProbes.empty(model.elastic.n_dofs, nb)
    stick = state.stick.copy()
    tang = state.tangential_n.copy()
    if moving and state.pause_s > 0:
        stick[:] = True  # the base starts again: points at rest on the shaft stick first
    p_new = np.zeros((0, 2))  # where the new constraint points are (none at rest)
    if moving:
        # stuck points ride with the needle; released ahead of a retracting tip
        # each point's needle station (the shaft point it touched) moves with the needle
        station = s + d_tip
        s = np.where(stick, station, s)
        # points ahead of the tip are off the needle: a retracting tip withdraws from them,
        # and tissue the cutting force pushed past the tip has left the shaft
        keep = (s <= s_tip + 1e-9) & (s >= 0.0)
        X, s, stick, tang, born = X[keep], s[keep], stick[keep], tang[keep], born[keep]
        station = station[keep]
        kept = np.flatnonzero(keep)
        kept_old = kept
        pp = pp.take(kept)
        # new constraint points under the advancing tip, at rest where the tissue is now
        # points sit at s_k = (k + 1/2) h; add those the tip has passed in this step
        k0 = int(np.ceil(state.tip_arc_mm / h - 0.5 + 1e-9)) if state.tip_arc_mm > 0 else 0
        k1 = int(np.floor(s_tip / h - 0.5 + 1e-9))
        new_s: FloatArray = (
            (np.arange(k0, k1 + 1) + 0.5) * h if d_tip > 0 else np.zeros(0)
        ).astype(np.float64)
        if len(new_s):
            p_new, _ = path.at(new_s)
            inside = model.inside(p_new)
            new_s, p_new = new_s[inside], p_new[inside]  # past the far face: out of the tissue
        if len(new_s):
            s = np.concatenate([s, new_s])
            born = np.concatenate([born, new_s])
            station = np.concatenate([station, new_s])
            stick = np.concatenate([stick, np.ones(len(new_s), dtype=bool)])
            tang = np.concatenate([tang, np.zeros(len(new_s))])
        friction = ip.friction_kinetic_n_per_mm
        pause_s, pause_forces, pause_tip = 0.0, np.zeros(0), 0.0
    else:
        kept_old = np.arange(len(X))
        stick = np.ones(len(X), dtype=bool)
        station = s.copy()
        friction = ip.friction_static_n_per_mm
        pause_s = state.pause_s + dt_s
        pause_forces = state.pause_forces_n
        pause_tip = state.pause_tip_n

    # the material points the step touches for the first time, where they are now (p):
    # the new points under the tip (their rest position X = p - u(X), two fixed-point
    # iterations) and the cutting point ahead of it (one); at rest, the point the tip holds
    at_mm, iterations = [p_new], [np.full(len(p_new), 2 if ip.capture_deformed else 0)]
    cut_point = False
    if (d_tip > 0 or not moving) and s_tip > 0 and ip.cutting_force_n > 0:
        p_tip, t_tip = path.at(np.array([s_tip + 0.5 * h]))
        cut_point = bool(model.inside(p_tip)[0])  # the tip at the far face cuts no more
        if cut_point:
            holding = state.tip_contact_xy if not moving else None
            at_mm.append(p_tip if holding is None else holding[None, :])
            iterations.append(np.array([1 if holding is None and ip.capture_deformed else 0]))
    X_touched, touched = _captured(
        model, np.vstack(at_mm), np.concatenate(iterations), load_dofs, load
    )
    n_new_points = len(p_new)
    if n_new_points:
        X = np.vstack([X, X_touched[:n_new_points]])
        pp = pp.concat(touched.take(np.arange(n_new_points)))
    cut = None  # the cutting force, a known force while the tip advances
    tip_contact = None  # at rest: the tissue ahead of the tip, held by contact
    cut_probe = None
    if cut_point:
        x_cut = X_touched[n_new_points:]
        cut_probe = touched.take(np.arange(n_new_points, n_new_points + 1))
        if moving:
            cut = (x_cut, ip.cutting_force_n * t_tip[0])
        else:
            tip_contact = (x_cut[0], p_tip[0], t_tip[0])
    # the Delassus operator: kept rows of the last one, new rows for the new points
    B_old, Q_old = state.delassus_points, state.delassus_markers
    n_old = 0 if B_old is None else len(kept_old)
    K2 = 2 * len(model.markers_mm)
    B = np.zeros((2 * len(X), 2 * len(X)))
    Q = np.zeros((K2, 2 * len(X)))
    if n_old and B_old is not None and Q_old is not None:
        if 2 * n_old == len(B_old):  # every point kept (kept_old is 0, 1, ...): no gather
            B[: 2 * n_old, : 2 * n_old] = B_old
            Q[:, : 2 * n_old] = Q_old
        else:
            k2 = np.ravel(np.column_stack([2 * kept_old, 2 * kept_old + 1]))
            B[: 2 * n_old, : 2 * n_old] = B_old[np.ix_(k2, k2)]
            Q[:, : 2 * n_old] = Q_old[:, k2]
    # the new rows (new points, the cutting point) against everything, in one product
    n_new = 2 * (len(X) - n_old)
    Bc, Qc, Bcc = np.zeros((2 * len(X), 2)), np.zeros((K2, 2)), np.zeros((2, 2))
    if n_new or cut_probe is not None:
        rows = pp.take(np.arange(n_old, len(X)))
        if cut_probe is not None:
            rows = rows.concat(cut_probe)
        columns = pp.concat(*(() if cut_probe is None else (cut_probe,)), model.marker_points)
        W = model.compliance.cross_points(rows, columns)
        m2 = 2 * len(X)
        mc = m2 + (0 if cut_probe is None else 2)
        if n_new:
            B[2 * n_old :, :] = W[:n_new, :m2]
            B[: 2 * n_old, 2 * n_old :] = B[2 * n_old :, : 2 * n_old].T
            Q[:, 2 * n_old :] = W[:n_new, mc:].T
        if cut_probe is not None:
            Bc, Qc, Bcc = W[n_new:, :m2].T, W[n_new:, mc:].T, W[n_new:, m2:mc]
    contact = _Contact(B, Q, Bc, Qc, Bcc)

    # each point stands for one spacing of shaft, its contact grown by w (0..1)
    grown = np.minimum(np.maximum((s_tip - born) / h, 1e-6), 1.0)
    c_pts = model.constraint_compliance + model.new_contact_compliance * (1.0 - grown) / grown
    limit = friction * h * grown  # N through the thickness: kinetic moving, static at rest
    relaxing = not moving and len(pause_forces) == len(X) and pause_s > 0
    tip_n = 0.0
    if not relaxing:
        if len(X):
            lam_t, stick, sol, tip_n = _friction_step(
                model,
                contact,
                path,
                X,
                pp,
                cut_probe,
                s,
                station,
                stick,
                tang,
                limit,
                cut,
                c_pts,
                tip_contact,
            )
        else:  # no points yet: the cut alone
            sol = _solve(
                model,
                contact,
                path,
                X,
                pp,
                cut_probe,
                s,
                stick,
                np.zeros(len(X)),
                cut,
                point_compliance=c_pts,
            )
            lam_t = np.zeros(len(X))
        tang = lam_t
        if len(X):
            s = np.where(stick, station, path.project(X + sol.u_points, s))
        if not moving and len(pause_forces) != len(X):
            # the pause begins: the forces the interface holds now are where it relaxes from
            pause_forces = tang.copy()
            pause_tip = tip_n
            relaxing = pause_s > 0
    if relaxing:
        decay = 1.0 - ip.relaxation_fraction * (1.0 - np.exp(-pause_s / ip.relaxation_time_s))
        forces = pause_forces * decay
        held = None  # the tip's hold on the tissue ahead relaxes with the interface
        if tip_contact is not None and pause_tip > 0:
            held = (tip_contact[0][None, :], pause_tip * decay * tip_contact[2])
        sol = _solve(
            model,
            contact,
            path,
            X,
            pp,
            cut_probe if held is not None else None,
            s,
            np.zeros(len(X), bool),
            forces,
            held,
            point_compliance=c_pts,
        )
        tang = forces
        stick = np.zeros(len(X), dtype=bool)
    return TissueState(
        base_mm=base_mm,
        tip_arc_mm=s_tip,
        points_xy0=X,
        points_s=s,
        stick=stick,
        tangential_n=tang,
        markers_mm=_moved(model, sol.u_markers),
        load_dofs=sol.load_dofs,
        load=sol.load,
        pause_s=pause_s,
        pause_forces_n=pause_forces,
        points_born_mm=born,
        tip_contact_xy=None if tip_contact is None else tip_contact[0],
        pause_tip_n=pause_tip,
        probes=pp,
        delassus_points=contact.B,
        delassus_markers=contact.Q,
    )


def _captured(
    model: TissueModel,
    p: FloatArray,
    iterations: np.ndarray,
    load_dofs: np.ndarray,
    load: FloatArray,
) -> tuple[FloatArray, PointProbes]:
    """Material points X (P, 2) now displaced to ``p`` (P, 2) under the load, and their probes.

    X = p - u(X), by ``iterations`` (P,) fixed-point iterations per point (0: X = p), all
    points of an iteration located and interpolated together.
    """
    X = p.copy()
    for k in range(int(iterations.max(initial=0))):
        active = np.flatnonzero(iterations > k)
        u = model.displacement_at(X[active], load_dofs, load)
        X[active] = model.clamp(p[active] - u)
    return X, model.locate(X)


def _moved(model: TissueModel, u_markers: FloatArray) -> FloatArray:
    out = model.markers_mm.copy()
    out[:, :2] += u_markers
    return out


@dataclass(frozen=True)
class Trajectory:
    """Marker positions and tip progress over a sequence of base positions.

    Attributes
    ----------
    t_s, base_mm, tip_arc_mm : ndarray, shape (T,)
    markers_mm : ndarray, shape (T, K, 3)
    final : TissueState
    """

    t_s: FloatArray
    base_mm: FloatArray
    tip_arc_mm: FloatArray
    markers_mm: FloatArray
    final: TissueState


def run(
    model: TissueModel,
    path: NeedlePath,
    t_s: FloatArray,
    base_mm: FloatArray,
    progress: Callable[[int, int], None] | None = None,
) -> Trajectory:
    """Step the model through base positions ``base_mm`` (T,) at times ``t_s`` (T,).

    ``progress(done, total)`` is called after every step when given.
    """
    state = initial_state(model)
    markers = np.empty((len(t_s), len(model.markers_mm), 3))
    tips = np.empty(len(t_s))
    t_prev = float(t_s[0])
    for i, (t, b) in enumerate(zip(t_s, base_mm, strict=True)):
        state = step(model, path, state, float(b), float(t) - t_prev)
        t_prev = float(t)
        markers[i] = state.markers_mm
        tips[i] = state.tip_arc_mm
        if progress is not None:
            progress(i + 1, len(t_s))
    return Trajectory(
        np.asarray(t_s, dtype=np.float64),
        np.asarray(base_mm, dtype=np.float64),
        tips,
        markers,
        state,
    )
