"""The contact algebra: one quasi-static equilibrium of the tissue under needle constraints.

Each constraint point (a material point X, barycentric in its element) is held by rows: a
normal row for every point (it stays on the path) and a tangential row where it sticks (it
stays at its needle station); a point that slips carries a known tangential force instead.
A cutting force on the material point ahead of the tip is a known force too. The
constraint forces lambda solve

    (G C G^T + c) lambda = g - G C f

with C the tissue's compliance, G the rows, g their targets, f the known forces and c each
row's own small compliance. Two ways to the same solution, chosen by :data:`Solver`:

- ``"fast"`` (:func:`delassus_equilibrium`): through the Delassus operator ``B = P C P^T``
  of the points (:class:`Delassus`), carried from step to step: O(m^3) for m rows, no
  sparse algebra. Where there is no operator (the indentation, no points yet) the sparse
  rows of :func:`reference_equilibrium` are solved by the condensed compliance of the dofs
  they touch (:func:`needlesteer.tissue.fe.solve_condensed`).
- ``"reference"`` (:func:`reference_equilibrium`): every solve by sparse rows and the full
  sparse KKT system of the mesh (:func:`needlesteer.tissue.fe.solve_direct`), the
  reference the tests and benchmarks compare the real-time step with: a sparse
  factorisation per solve, far costlier than the step.

:func:`equilibrium` chooses between them; :func:`response` turns point forces into the
displacements of the points and markers and the load on the tissue.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

import numpy as np
import scipy.sparse as sp

from needlesteer.se3 import FloatArray
from needlesteer.tissue.fe import ConstraintSet, PointProbes, solve_condensed, solve_direct
from needlesteer.tissue.path import NeedlePath

if TYPE_CHECKING:
    from needlesteer.tissue.model import TissueModel

__all__ = [
    "Delassus",
    "Solved",
    "Solver",
    "delassus_equilibrium",
    "equilibrium",
    "normals",
    "reference_equilibrium",
    "response",
]

Solver = Literal["fast", "reference"]
"""How a step solves its equilibrium: ``"fast"``, the real-time step through the Delassus
operator (the condensed solve where it has none); ``"reference"``, every solve by the full
sparse KKT system of the mesh (slow: the reference the tests and benchmarks use)."""


@dataclass(frozen=True)
class Solved:
    """One equilibrium: the constraint forces and what they do.

    Attributes
    ----------
    lam : ndarray, shape (m,)
        Constraint forces of the rows, N/mm.
    u_points : ndarray, shape (M, 2)
        Displacement of the constraint points, mm.
    u_markers : ndarray, shape (K, 2)
        Displacement of the markers in the plane, mm.
    load_dofs, load : ndarray
        The load on the tissue (applied plus constraint forces), dofs and N/mm.
    """

    lam: FloatArray
    u_points: FloatArray
    u_markers: FloatArray
    load_dofs: np.ndarray
    load: FloatArray


@dataclass(frozen=True)
class Delassus:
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


def normals(t: FloatArray) -> FloatArray:
    """Unit normals (M, 2) of unit tangents (M, 2): the tangents turned a quarter left.

    >>> normals(np.array([[0.0, 1.0]])).tolist()
    [[-1.0, 0.0]]
    """
    return np.stack([-t[:, 1], t[:, 0]], axis=1)


def reference_equilibrium(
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
    solver: Solver = "fast",
) -> Solved:
    """One linear solve with sparse rows: normal rows for every point, tangential where fixed.

    A fixed point's tangential row holds it at ``tangential_offset`` (mm, default 0) along
    the path from ``s``: its needle station. ``indent_mm``: the entry point pushed in by
    that much (the indentation before the puncture). The rows are solved by the condensed
    operator of the dofs they touch, or with ``solver="reference"`` the full KKT system.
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
        nrm = normals(t)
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
        Pe = model.entry_probe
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
    if solver == "reference":
        lam, u_full = solve_direct(model.elastic, cs, c_rows)
        u_watch = u_full[watch]
    else:
        lam, u_watch = solve_condensed(model.compliance, cs, watch, c_rows)
    u_markers, u_points = _watched(model, u_watch, Px, Py, point_dofs, M)
    # the load on the tissue: applied forces plus constraint forces G^T lambda
    load_vec = f + (G.T @ lam if G.shape[0] else 0.0)
    load_dofs = np.flatnonzero(load_vec)
    return Solved(lam, u_points, u_markers, load_dofs, load_vec[load_dofs])


def _watched(
    model: TissueModel,
    u_watch: FloatArray,
    Px: sp.csr_matrix,
    Py: sp.csr_matrix,
    point_dofs: np.ndarray,
    M: int,
) -> tuple[FloatArray, FloatArray]:
    """The markers' (K, 2) and the M points' (M, 2) displacements from the watched dofs'
    (the markers' dofs, then ``point_dofs``)."""
    n_dofs = model.elastic.n_dofs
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
    return u_markers, u_points


def equilibrium(
    model: TissueModel,
    contact: Delassus | None,
    path: NeedlePath,
    X: FloatArray,
    points: PointProbes,
    cut_probe: PointProbes | None,
    s: FloatArray,
    tangential_fixed: np.ndarray,
    tangential_force_n: FloatArray,
    cut: tuple[FloatArray, FloatArray] | None,
    point_compliance: FloatArray | None = None,
    solver: Solver = "fast",
) -> Solved:
    """The equilibrium by the Delassus operator, or by sparse rows when there is none (no
    points yet) or the reference ``solver`` is asked for."""
    if solver == "reference" or contact is None or not len(X):
        P = points.csr()
        Px, Py = P[: len(X)], P[len(X) :]
        return reference_equilibrium(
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
            solver=solver,
        )
    return delassus_equilibrium(
        model,
        contact,
        path.at(s),
        X,
        points,
        cut_probe,
        tangential_fixed,
        tangential_force_n,
        None if cut is None else cut[1],
        point_compliance,
    )


def delassus_equilibrium(
    model: TissueModel,
    contact: Delassus,
    frame: tuple[FloatArray, FloatArray],
    X: FloatArray,
    points: PointProbes,
    cut_probe: PointProbes | None,
    tangential_fixed: np.ndarray,
    tangential_force_n: FloatArray,
    cut_force_n: FloatArray | None,
    point_compliance: FloatArray | None = None,
) -> Solved:
    """The same equilibrium as :func:`reference_equilibrium`, through the Delassus operator.

    ``frame``: the path's positions and unit tangents (M, 2) at the points' arc lengths.
    """
    thick = model.interaction.thickness_mm
    M = len(X)
    p, t = frame
    nrm = normals(t)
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
    return response(contact, points, cut_probe if cut_force_n is not None else None, F, fc, mu)


def response(
    contact: Delassus,
    points: PointProbes,
    cut_probe: PointProbes | None,
    F: FloatArray,
    fc: FloatArray,
    lam: FloatArray,
) -> Solved:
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
    return Solved(lam, u_points, u_markers, load_dofs, load)
