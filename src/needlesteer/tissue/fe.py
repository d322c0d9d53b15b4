"""The finite element core: linear elasticity in 2D or 3D, factored once, and its condensation.

Model (built once per scenario, after pinocchio's model/data split):

1. Assemble the stiffness K of ``div sigma(u) + b = 0`` with scikit-fem: P2 triangles (2D:
   plane strain or plane stress, by the Lame parameters given) or P2 tetrahedra (3D) by
   default (P1 locks as nu -> 0.5), an optional modulus factor per element (inclusions,
   layers). Cost: O(N) for N dofs. The dimension is the mesh's: nothing below it is 2D or
   3D only.
2. Fix the chosen edges (u = 0) and factor the free block once, by sparse Cholesky (K_ff
   is symmetric positive definite): CHOLMOD, or MKL PARDISO in 3D where it is installed
   (:mod:`needlesteer.tissue.factor`). Either is several times cheaper per batched column
   solve than scipy's SuperLU, whose LU fills in far more (``benchmarks/RESULTS.md``).
3. Compliance, lazily: the columns ``K^-1 e_j`` for the dofs j that constraints or forces
   touch, computed in batches of triangular solves and cached, keeping only the rows at the
   touched and the markers' dofs: memory grows with the needle, not with the mesh. K^-1 is
   symmetric: a new dof's column also gives its row against every cached column.

Step (the real-time part): constraints ``G u = g`` (m rows, each a combination of the few
dofs of one element, through barycentric weights) and point forces f. With the compliance
block C over the touched dofs D,

    (G_D C_DD G_D^T) lambda = g - G_D C_DD f_D,    u_W = C_WD (f_D + G_D^T lambda),

an m x m dense solve plus small products: its cost depends on the needle, not on the mesh.
:func:`solve_direct` solves it by the full saddle-point (KKT) system; the tests compare.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu
from scipy.spatial import cKDTree
from skfem import (
    Basis,
    BilinearForm,
    ElementTetP1,
    ElementTetP2,
    ElementTriP1,
    ElementTriP2,
    ElementVector,
    Mesh,
    MeshTet,
    asm,
)
from skfem.helpers import ddot, sym_grad, trace

from needlesteer.se3 import FloatArray
from needlesteer.tissue.compliance import BATCH_BYTES, Compliance
from needlesteer.tissue.factor import Factor, factorise, resolve_solver
from needlesteer.tissue.probes import PointProbes
from needlesteer.tissue.simplex import (
    first_barycentric,
    inverse_maps,
    lagrange_weights,
    shape_count,
)

__all__ = [
    "EDGES",
    "FACES",
    "Compliance",
    "ConstraintSet",
    "ElasticModel",
    "PointProbes",
    "solve_condensed",
    "solve_direct",
]

EDGES = ("x_min", "x_max", "y_min", "y_max")
"""The 2D block's edges, by the coordinate that is extreme on them."""
FACES = (*EDGES, "z_min", "z_max")
"""The 3D block's faces."""
_CANDIDATES = 6  # elements tried per point by the locator, nearest centroids first
_WIDER = 64  # then, for the points none of those holds (a graded mesh's coarse elements)


@BilinearForm
def _elasticity(u, v, w):  # type: ignore[no-untyped-def]
    eps_u, eps_v = sym_grad(u), sym_grad(v)
    lam, mu = w["lam"], w["mu"]
    return lam * trace(eps_u) * trace(eps_v) + 2.0 * mu * ddot(eps_u, eps_v)


def _edge_selector(mesh: Mesh, edge: str) -> Callable[[FloatArray], np.ndarray]:
    lo, hi = mesh.p.min(axis=1), mesh.p.max(axis=1)
    axis = "xyz".index(edge[0])
    value = lo[axis] if edge.endswith("min") else hi[axis]
    tol = 1e-9 * float(np.ptp(mesh.p, axis=1).max())
    return lambda x: np.abs(x[axis] - value) < tol


class ElasticModel:
    """Assembled and factored linear elastic tissue (the unchanging part).

    Parameters
    ----------
    mesh : skfem.MeshTri or skfem.MeshTet
        Coordinates in mm: triangles (2D) or tetrahedra (3D).
    lam_mpa, mu_mpa : float
        Lame parameters, MPa (see :func:`needlesteer.tissue.material.lame_parameters_mpa`).
    fixed_edges : sequence of str
        Edges (2D) or faces (3D) of the bounding box held at u = 0: any of ``x_min, x_max,
        y_min, y_max`` (and ``z_min, z_max`` in 3D).
    order : {1, 2}
        Lagrange element order.
    modulus_factor : ndarray, shape (n_elements,), optional
        Multiplies both Lame parameters element by element (a stiffer inclusion, a layer).
    roller_faces : sequence of str
        Edges or faces where only the displacement normal to them is held (they slide:
        ``z_min`` and ``z_max`` of a slab make it plane strain).
    sparse_solver : {"auto", "cholmod", "pardiso"}
        The sparse factorisation of the stiffness (:mod:`needlesteer.tissue.factor`);
        :attr:`sparse_solver` is the one used.
    """

    def __init__(
        self,
        mesh: Mesh,
        lam_mpa: float,
        mu_mpa: float,
        fixed_edges: Sequence[str] = ("x_min", "x_max", "y_max"),
        order: int = 2,
        modulus_factor: FloatArray | None = None,
        roller_faces: Sequence[str] = (),
        sparse_solver: str = "auto",
    ):
        self.dim = 3 if isinstance(mesh, MeshTet) else 2
        self.sparse_solver = resolve_solver(sparse_solver, self.dim)
        scalar = {
            (2, 1): ElementTriP1,
            (2, 2): ElementTriP2,
            (3, 1): ElementTetP1,
            (3, 2): ElementTetP2,
        }[(self.dim, order)]
        element = ElementVector(scalar())
        self.mesh = mesh
        self.order = order
        self._element = element
        # the dofs (numbering, supports, element dofs) need no quadrature: a one-point rule
        # gives them without evaluating every basis function at every quadrature point of
        # every element (2 of the 3 s of a 50k-node P2 model's set-up); :attr:`basis`,
        # with the full rule, is built when something integrates
        centroid = np.full((self.dim, 1), 1.0 / (self.dim + 1))
        self._dofs = Basis(mesh, element, quadrature=(centroid, np.ones(1)))
        factor = np.ones(mesh.t.shape[1]) if modulus_factor is None else modulus_factor
        self._lame = (lam_mpa, mu_mpa, np.asarray(factor, dtype=np.float64))
        fixed: list[np.ndarray] = [
            self._dofs.get_dofs(_edge_selector(mesh, e)).all() for e in fixed_edges
        ]
        # a roller holds only the displacement normal to its face (the face slides)
        fixed += [
            self._dofs.get_dofs(_edge_selector(mesh, e)).all([f"u^{'xyz'.index(e[0]) + 1}"])
            for e in roller_faces
        ]
        self.fixed = np.unique(np.concatenate(fixed)) if fixed else np.zeros(0, dtype=np.int64)
        self.free = np.setdiff1d(np.arange(self._dofs.N), self.fixed)
        self._tree: cKDTree | None = None
        self._dofs_by_point = np.zeros((0, self.dim, 0), dtype=np.int64)
        self._inv_a = self._origin = np.zeros(0)
        self._free_pos = np.full(self._dofs.N, -1, dtype=np.int64)
        self._free_pos[self.free] = np.arange(len(self.free))

    @cached_property
    def basis(self) -> Basis:
        """scikit-fem's basis of the vector element on the mesh, with the quadrature rule of
        degree 2 x order (built when first used: the stiffness, loads and norms)."""
        return Basis(self.mesh, self._element, intorder=2 * self.order)

    @property
    def element_dofs(self) -> np.ndarray:
        """Each element's dofs (d nb, E), scikit-fem's local order (:attr:`basis`'s)."""
        return np.asarray(self._dofs.element_dofs)

    @property
    def nodal_dofs(self) -> np.ndarray:
        """Each mesh vertex's dofs (d, n_vertices), x, y (, z) (:attr:`basis`'s)."""
        return np.asarray(self._dofs.nodal_dofs)

    @cached_property
    def K(self) -> sp.csr_matrix:  # noqa: N802 (the stiffness is K in every text)
        """The stiffness matrix (N, N), N/mm per unit thickness in 2D, N/mm in 3D: assembled
        when first used.

        On straight-sided simplices with an element-wise constant modulus the integrand is
        a polynomial of degree 2 (order - 1), so a rule of that degree integrates it
        exactly: in 3D a third of the points of the basis's own rule for P2 tetrahedra,
        six times faster. (2D keeps the basis's rule: the same matrix to a rounding, and
        the 2D results stay those of the golden files to the last digit.)
        """
        lam, mu, factor = self._lame
        exact = max(1, 2 * (self.order - 1))
        basis = self.basis if self.dim == 2 else Basis(self.mesh, self._element, intorder=exact)
        field = np.repeat(factor[:, None], basis.X.shape[1], axis=1)
        return asm(_elasticity, basis, lam=lam * field, mu=mu * field).tocsr()

    @cached_property
    def _factor(self) -> Factor:
        """The sparse Cholesky factor of K over the free dofs: computed at the first solve,
        so a model whose every compliance column is cached never factorises."""
        return factorise(self.K[self.free][:, self.free], self.sparse_solver)

    @property
    def factorised(self) -> bool:
        """True once the stiffness has been factorised (the first solve)."""
        return "_factor" in self.__dict__

    def _solve_free(self, rhs: FloatArray) -> FloatArray:
        """K_ff^-1 rhs for rhs of shape (n_free,) or (n_free, k)."""
        return self._factor.solve(rhs)

    @property
    def n_dofs(self) -> int:
        """Number of displacement degrees of freedom (2 or 3 per node of the element)."""
        return int(self._dofs.N)

    def solve(self, f: FloatArray, u_fixed: FloatArray | None = None) -> FloatArray:
        """Displacement (N,) for a force vector (N,) in N, with u = ``u_fixed`` on fixed dofs."""
        u = np.zeros(self.n_dofs)
        rhs = f[self.free].copy()
        if u_fixed is not None:
            u[self.fixed] = u_fixed[self.fixed]
            rhs -= self.K[self.free][:, self.fixed] @ u[self.fixed]
        u[self.free] = self._solve_free(rhs)
        return u

    def probes(self, points_mm: FloatArray) -> sp.csr_matrix:
        """Interpolation (dP, N) at points (P, d): rows x-components of all points, then y
        (then z).

        The sparse form of :meth:`locate` (scikit-fem's ``Basis.probes``, which the tests
        compare it with).
        """
        return self.locate(points_mm).csr()

    def locate(self, points_mm: FloatArray) -> PointProbes:
        """Each point's element and shape-function weights, (P, d) points in the mesh.

        The element is found among the ``_CANDIDATES`` elements with the nearest centroids
        (a k-d tree built once), by its barycentric coordinates; a point none of them holds
        (a graded mesh's coarse elements) among the ``_WIDER`` nearest, and failing those in
        every element (see :meth:`_find`). The weights are the Lagrange
        shape functions written out in scikit-fem's local order (vertices, then the edges'
        midpoints), so a marker's displacement is interpolated inside its element, not
        snapped to a node. Cost: O(P log n_elements).

        Raises
        ------
        ValueError
            A point lies outside the mesh.
        """
        d = self.dim
        pts = np.asarray(points_mm, dtype=np.float64).reshape(-1, d)
        nb = shape_count(d, self.order)
        if len(pts) == 0:
            return PointProbes.empty(self.n_dofs, nb, d)
        cells, xi = self._find(pts)
        w = lagrange_weights(xi, self.order)
        # the vector element interleaves the components: dof d i + c is function i, part c
        dofs = self._dofs_by_point[cells]
        return PointProbes(dofs, w, self.n_dofs)

    def cells(self, points_mm: FloatArray) -> np.ndarray:
        """The elements (P,) holding points (P, d), P >= 1 (see :meth:`locate`)."""
        return self._find(np.asarray(points_mm, dtype=np.float64).reshape(-1, self.dim))[0]

    def _find(self, pts: FloatArray) -> tuple[np.ndarray, FloatArray]:
        """Elements holding the points (P,) and the points' reference coordinates (d, P).

        Among the ``_CANDIDATES`` elements of the nearest centroids, the one the point is
        deepest in (its least barycentric coordinate the largest); a point none of them
        holds is looked for among ``_WIDER`` nearest, taken from there only if it lies
        strictly inside one (there is then no other), else among every element.
        """
        if self._tree is None:
            p, t = self.mesh.p, self.mesh.t
            nb = self.element_dofs.shape[0] // self.dim
            self._dofs_by_point = np.ascontiguousarray(
                self.element_dofs.reshape(nb, self.dim, -1).transpose(2, 1, 0)
            )  # (E, d, nb)
            self._tree = cKDTree(p[:, t].mean(axis=1).T)
            # affine maps x = A xi + b, inverted once: xi = invA (x - b), element by element
            self._inv_a = np.ascontiguousarray(inverse_maps(p, t).transpose(2, 0, 1))  # (E, d, d)
            self._origin = np.ascontiguousarray(p[:, t[0]].T)  # (E, d)
        n_elements = self.mesh.t.shape[1]
        cells, found, worst = self._deepest(pts, min(_CANDIDATES, n_elements))
        lost = np.flatnonzero(worst < -1e-12)
        if len(lost) and n_elements > _CANDIDATES:  # not among the nearest: more of them
            c, x, w = self._deepest(pts[lost], min(_WIDER, n_elements))
            inside = w > 1e-12
            cells[lost[inside]], found[:, lost[inside]] = c[inside], x[:, inside]
            lost = lost[~inside]
        for i in lost:  # every element
            every = np.arange(n_elements)[None, :]
            xe = self._reference(pts[i : i + 1], every)
            we = np.minimum(xe.min(axis=0), first_barycentric(xe))[0]
            if we.max() < -1e-9:
                where = ", ".join(f"{c:g}" for c in pts[i])
                raise ValueError(f"point ({where}) mm is outside the mesh")
            cells[i] = int(np.argmax(we))
            found[:, i] = xe[:, 0, cells[i]]
        return cells, found

    def _deepest(self, pts: FloatArray, k: int) -> tuple[np.ndarray, FloatArray, FloatArray]:
        """Among the k elements of the nearest centroids, the one each point (P, d) is
        deepest in (P,), its reference coordinates there (d, P) and its least barycentric
        coordinate there (P,): negative if none of them holds the point."""
        cand = self._tree.query(pts, k)[1].reshape(len(pts), k)  # type: ignore[union-attr]
        xi = self._reference(pts, cand)  # (d, P, k)
        worst = np.minimum(xi.min(axis=0), first_barycentric(xi))  # (P, k)
        best = np.argmax(worst, axis=1)
        rows = np.arange(len(pts))
        return cand[rows, best], xi[:, rows, best], worst[rows, best]

    def _reference(self, pts: FloatArray, cells: np.ndarray) -> FloatArray:
        """Reference coordinates (d, P, k) of points (P, d) in elements ``cells`` (P, k)."""
        dx = pts[:, None, :] - self._origin[cells]  # (P, k, d)
        inv = self._inv_a[cells]  # (P, k, d, d), each element's block contiguous
        out = inv[..., 0] * dx[..., 0, None]
        for j in range(1, self.dim):
            out = out + inv[..., j] * dx[..., j, None]
        return np.asarray(out.transpose(2, 0, 1))

    def free_solve_columns(self, dofs: np.ndarray) -> FloatArray:
        """Columns (N, k) of K^-1 for the given dofs (zero for fixed dofs), in batches."""
        dofs = np.asarray(dofs, dtype=np.int64)
        out = np.zeros((self.n_dofs, len(dofs)))
        pos = self._free_pos[dofs]
        live = np.flatnonzero(pos >= 0)
        batch = max(1, BATCH_BYTES // (8 * max(1, len(self.free))))
        for start in range(0, len(live), batch):
            cols = live[start : start + batch]
            rhs = np.zeros((len(self.free), len(cols)))
            rhs[pos[cols], np.arange(len(cols))] = 1.0
            out[self.free[:, None], cols[None, :]] = self._solve_free(rhs)
        return out


@dataclass(frozen=True)
class ConstraintSet:
    """Linear constraints ``G u = g`` and point forces on the tissue.

    Attributes
    ----------
    G : scipy.sparse matrix, shape (m, N)
    g : ndarray, shape (m,)
        Prescribed values, mm.
    f : ndarray, shape (N,)
        Nodal force vector, N (mostly zero: forces act through probe weights).
    """

    G: sp.csr_matrix
    g: FloatArray
    f: FloatArray


def _touched(cs: ConstraintSet) -> np.ndarray:
    G = sp.csr_matrix(cs.G)
    G.eliminate_zeros()
    return np.unique(np.concatenate([G.indices, np.flatnonzero(cs.f)])).astype(np.int64)


def solve_condensed(
    compliance: Compliance,
    cs: ConstraintSet,
    watch_dofs: np.ndarray,
    constraint_compliance: float | FloatArray = 0.0,
) -> tuple[FloatArray, FloatArray]:
    """Constraint forces (m,) and displacements at ``watch_dofs`` by the condensed system.

    ``K u = f + G^T lambda`` with ``G u = g - c lambda``: lambda are the forces (N) the
    constraints put on the tissue, c their compliance (mm/N, a number or one per row).

    Cost: the compliance block over the touched dofs (cached), then an m x m dense solve.
    """
    D = _touched(cs)
    G_D = sp.csr_matrix(cs.G)[:, D]  # sparse: a dozen entries a row
    f_D = cs.f[D]
    C_DD = compliance.block(D, D)
    lam = np.zeros(0)
    load = f_D
    if G_D.shape[0]:
        GC = np.asarray(G_D @ C_DD)  # (m, |D|), O(m nnz_row |D|)
        A = np.asarray(G_D @ GC.T).T  # G C G^T, symmetric positive definite
        A[np.diag_indices_from(A)] += constraint_compliance
        lam = np.linalg.solve(A, cs.g - GC @ f_D)
        load = f_D + G_D.T @ lam
    u_watch = compliance.block(np.asarray(watch_dofs, dtype=np.int64), D) @ load
    return lam, u_watch


def solve_direct(
    model: ElasticModel, cs: ConstraintSet, compliance: float | FloatArray = 0.0
) -> tuple[FloatArray, FloatArray]:
    """Multipliers (m,) and the full displacement (N,) from the sparse KKT system.

    The reference for :func:`solve_condensed`: ``[[K_ff, G_f^T], [G_f, -c I]] [u; mu] =
    [f_f; g]``, one sparse LU of the whole saddle-point matrix; ``c`` is the constraints'
    compliance (0: rigid; a number or one per row), so that ``G u = g - c lambda``.
    """
    free = model.free
    K_ff = model.K[free][:, free]
    G_f = sp.csr_matrix(cs.G)[:, free]
    m = G_f.shape[0]
    c = np.broadcast_to(np.asarray(compliance, dtype=np.float64), (m,))
    corner = -sp.diags(c, format="csc") if np.any(c) else None
    kkt = sp.bmat([[K_ff, G_f.T], [G_f, corner]], format="csc")
    rhs = np.concatenate([cs.f[free], cs.g])
    sol = splu(kkt).solve(rhs)
    u = np.zeros(model.n_dofs)
    u[free] = sol[: len(free)]
    # the KKT system reads K u + G^T mu = f; the force the constraints put on the tissue is
    # lambda = -mu, so that K u = f + G^T lambda as in the condensed form
    return -sol[len(free) : len(free) + m], u
