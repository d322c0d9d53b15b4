"""The contact algebra: one quasi-static equilibrium of the tissue under needle constraints.

Each constraint point (a material point X, barycentric in its element) is held by rows: a
normal row for every point and normal direction (it stays on the path: one direction in 2D,
two in 3D) and a tangential row where it sticks (it stays at its needle station); a point
that slips carries a known tangential force instead. Nothing here is 2D or 3D only: the
dimension d is the model's, and point vectors are interleaved x0, y0, (z0,) x1, ...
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
from needlesteer.tissue.probes import HeldLoad, PointLoad

if TYPE_CHECKING:
    from needlesteer.tissue.model import TissueModel

__all__ = [
    "Delassus",
    "Solved",
    "Solver",
    "delassus_equilibrium",
    "directional_block",
    "equilibrium",
    "normal_frames",
    "normals",
    "point_rows",
    "reference_equilibrium",
    "response",
]

Solver = Literal["fast", "reference"]
"""How a step solves its equilibrium: ``"fast"``, the real-time step through the Delassus
operator (the condensed solve where it has none); ``"reference"``, every solve by the full
sparse KKT system of the mesh (slow: the reference the tests and benchmarks use)."""


@dataclass(frozen=True)
class Solved(HeldLoad):
    """One equilibrium: the constraint forces and what they do.

    Attributes
    ----------
    lam : ndarray, shape (m,)
        Constraint forces of the rows, N/mm.
    u_points : ndarray, shape (M, d)
        Displacement of the constraint points, mm.
    u_markers : ndarray, shape (K, d)
        Displacement of the markers (in the plane, in 2D), mm.
    on_dofs : (ndarray, ndarray) or None
        The load on the tissue (applied plus constraint forces), dofs and N/mm, where the
        solve made it on the dofs (the sparse solves).
    load_forces : PointLoad or None
        The load as forces at the points (and the cut), where the solve has them (the
        Delassus solve), for the displacement elsewhere at the points' cost; spread on
        the dofs only when asked for (:attr:`load_dofs`, :attr:`load`).
    """

    lam: FloatArray
    u_points: FloatArray
    u_markers: FloatArray
    on_dofs: tuple[np.ndarray, FloatArray] | None = field(default=None, repr=False)
    load_forces: PointLoad | None = field(default=None, repr=False)


@dataclass(frozen=True)
class Delassus:
    """The Delassus operator of the current points, in interleaved rows.

    B = P K^-1 P^T (dM, dM) over the points, Q = P_m K^-1 P^T (dK, dM) for the markers
    (rows x0, y0, (z0,) x1, ...), and the same against the cutting point (Bc (dM, d),
    Qc (dK, d)).
    With them a solve is O(M^2): no sparse algebra and no gather of the compliance block
    per iteration.
    """

    B: FloatArray
    Q: FloatArray
    Bc: FloatArray
    Qc: FloatArray
    Bcc: FloatArray = field(default_factory=lambda: np.zeros((2, 2)))
    """The cutting point against itself (d, d)."""


def normals(t: FloatArray) -> FloatArray:
    """Unit normals (M, 2) of unit tangents (M, 2): the tangents turned a quarter left.

    >>> normals(np.array([[0.0, 1.0]])).tolist()
    [[-1.0, 0.0]]
    """
    return np.stack([-t[:, 1], t[:, 0]], axis=1)


def normal_frames(t: FloatArray) -> FloatArray:
    """Orthonormal bases (M, d - 1, d) of the planes normal to unit tangents (M, d).

    2D: the one normal of :func:`normals`. 3D: ``n1`` the coordinate axis least aligned
    with the tangent, made normal to it, and ``n2 = t x n1``. The basis may turn from one
    point to the next; the normal rows are equalities, so the equilibrium does not depend
    on it (their compliance is isotropic too).

    >>> f = normal_frames(np.array([[0.0, 1.0, 0.0]]))
    >>> f.round(12).tolist()
    [[[1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]]
    """
    if t.shape[1] == 2:
        return normals(t)[:, None, :]
    # written out component by component: these are small arrays, met in every step, where
    # np.cross and np.linalg.norm cost more in their set-up than in their arithmetic
    rows = np.arange(len(t))
    axis = np.argmin(np.abs(t), axis=1)
    n1 = -t[rows, axis][:, None] * t
    n1[rows, axis] += 1.0
    n1 /= np.sqrt(n1[:, 0] * n1[:, 0] + n1[:, 1] * n1[:, 1] + n1[:, 2] * n1[:, 2])[:, None]
    (a, b, c), (x, y, z) = t.T, n1.T
    out = np.empty((len(t), 2, 3))
    out[:, 0] = n1
    out[:, 1, 0] = b * z - c * y
    out[:, 1, 1] = c * x - a * z
    out[:, 1, 2] = a * y - b * x
    return out


def reference_equilibrium(
    model: TissueModel,
    path: NeedlePath,
    X: FloatArray,
    P: tuple[sp.csr_matrix, ...],
    s: FloatArray,
    tangential_fixed: np.ndarray,
    tangential_force_n: FloatArray,
    extra_force: tuple[FloatArray, FloatArray] | None,
    indent_mm: float | None = None,
    point_compliance: FloatArray | None = None,
    tangential_offset: FloatArray | None = None,
    solver: Solver = "fast",
    extra_probe: PointProbes | None = None,
) -> Solved:
    """One linear solve with sparse rows: normal rows for every point, tangential where fixed.

    ``P``: the points' interpolation rows, one sparse (M, N) matrix per component (x, y,
    in 3D z). A fixed point's tangential row holds it at ``tangential_offset`` (mm, default
    0) along the path from ``s``, its needle station. ``indent_mm``: the entry pushed in by
    that much. ``extra_force`` (material point, force) acts through ``extra_probe`` if
    given (the cut's patch), else at the point. Solved by the condensed operator of the
    dofs the rows touch, or (``solver="reference"``) the full KKT system."""
    thick = model.load_scale
    n_dofs = model.elastic.n_dofs
    d = model.elastic.dim
    M = len(X)
    f = np.zeros(n_dofs)
    rows: list[sp.csr_matrix] = []
    g: list[float] = []
    c_pts = np.full(M, model.constraint_compliance)
    c_pts = c_pts if point_compliance is None else point_compliance
    compliance: list[FloatArray] = []
    if M:
        p, t = path.at(s)
        frames = normal_frames(t)
        gap = p - X
        for k in range(d - 1):
            nrm = frames[:, k]
            rows.append(_along(P, nrm))
            g.extend(np.einsum("ij,ij->i", nrm, gap))
            compliance.append(c_pts + model.needle_loads.subgrid.shaft_normal)
        fixed = np.flatnonzero(tangential_fixed)
        if len(fixed):
            rows.append(_along(tuple(Pc[fixed] for Pc in P), t[fixed]))
            offset = np.zeros(M) if tangential_offset is None else tangential_offset
            g.extend(np.einsum("ij,ij->i", t[fixed], gap[fixed]) + offset[fixed])
            compliance.append(c_pts[fixed] + model.needle_loads.subgrid.shaft_tangential)
        free = np.flatnonzero(~tangential_fixed)
        if len(free):
            F = tangential_force_n[free] / thick
            for c in range(d):
                f += P[c][free].T @ (F * t[free, c])
    if indent_mm is not None:
        G_entry, g_entry, c_entry = model.needle_loads.entry_rows
        rows.append(G_entry)
        g.extend(indent_mm * g_entry)
        compliance.append(c_entry)
    if extra_force is not None:
        xy, force_n = extra_force
        Pc = model.probe(xy) if extra_probe is None else extra_probe.csr()
        for c in range(d):
            f += (Pc[c].T * (force_n[c] / thick)).toarray().ravel()
    G = sp.vstack(rows).tocsr() if rows else sp.csr_matrix((0, n_dofs))
    cs = ConstraintSet(G, np.asarray(g, dtype=np.float64), f)
    point_dofs = (
        np.unique(np.concatenate([Pc.indices for Pc in P])) if M else np.zeros(0, dtype=np.int64)
    )
    watch = np.concatenate([model.marker_dofs, point_dofs])
    c_rows = np.concatenate(compliance) if compliance else np.zeros(0)
    if solver == "reference":
        lam, u_full = solve_direct(model.elastic, cs, c_rows)
        u_watch = u_full[watch]
    else:
        lam, u_watch = solve_condensed(model.compliance, cs, watch, c_rows)
    u_markers, u_points = _watched(model, u_watch, P, point_dofs, M)
    # the load on the tissue: applied forces plus constraint forces G^T lambda
    load_vec = f + (G.T @ lam if G.shape[0] else 0.0)
    load_dofs = np.flatnonzero(load_vec)
    return Solved(lam, u_points, u_markers, on_dofs=(load_dofs, load_vec[load_dofs]))


def _along(P: tuple[sp.csr_matrix, ...], direction: FloatArray) -> sp.csr_matrix:
    """The rows ``sum_c diag(direction[:, c]) P[c]``: each point's displacement along its
    direction (M, d)."""
    out = sp.diags(direction[:, 0]) @ P[0]
    for c in range(1, len(P)):
        out = out + sp.diags(direction[:, c]) @ P[c]
    return sp.csr_matrix(out)


def _watched(
    model: TissueModel,
    u_watch: FloatArray,
    P: tuple[sp.csr_matrix, ...],
    point_dofs: np.ndarray,
    M: int,
) -> tuple[FloatArray, FloatArray]:
    """The markers' (K, d) and the M points' (M, d) displacements from the watched dofs'
    (the markers' dofs, then ``point_dofs``)."""
    n_dofs = model.elastic.n_dofs
    d = model.elastic.dim
    k = len(model.marker_dofs)
    u_m_dofs = np.zeros(n_dofs)
    u_m_dofs[model.marker_dofs] = u_watch[:k]
    um = model.marker_probes @ u_m_dofs
    u_markers = np.ascontiguousarray(um.reshape(d, -1).T)
    u_points = np.zeros((M, d))
    if M:
        u_p = np.zeros(n_dofs)
        u_p[point_dofs] = u_watch[k:]
        u_points = np.stack([Pc @ u_p for Pc in P], axis=1)
    return u_markers, u_points


def point_rows(points: PointProbes) -> tuple[sp.csr_matrix, ...]:
    """The points' sparse interpolation rows, one (M, N) matrix per component."""
    P = points.csr()
    M = len(points)
    return tuple(P[c * M : (c + 1) * M] for c in range(points.dim))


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
        return reference_equilibrium(
            model,
            path,
            X,
            point_rows(points),
            s,
            tangential_fixed,
            tangential_force_n,
            cut,
            point_compliance=point_compliance,
            solver=solver,
            extra_probe=cut_probe,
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

    ``frame``: the path's positions and unit tangents (M, d) at the points' arc lengths.
    """
    thick = model.load_scale
    M = len(X)
    p, t = frame
    d = t.shape[1]
    frames = normal_frames(t)
    gap = p - X
    fixed = np.flatnonzero(tangential_fixed)
    free = np.flatnonzero(~tangential_fixed)
    # constraint rows: (point, direction), the normals of every point, tangential where fixed
    pts = np.concatenate([*(np.arange(M) for _ in range(d - 1)), fixed])
    dirs = np.vstack([*(frames[:, k] for k in range(d - 1)), t[fixed]])
    g = np.einsum("ij,ij->i", dirs, gap[pts])
    # the known forces: slip friction on the free points, the cut on its point
    F0 = np.zeros((M, d))
    F0[free] = (tangential_force_n[free] / thick)[:, None] * t[free]
    fc = np.zeros(d) if cut_force_n is None else cut_force_n / thick
    B, Bc = contact.B, contact.Bc
    u0 = (B @ F0.ravel() + Bc @ fc).reshape(M, d)
    A = directional_block(B, pts, dirs, (M, d - 1))
    rhs = g - np.einsum("ij,ij->i", dirs, u0[pts])
    c_pts = (
        np.full(M, model.constraint_compliance) if point_compliance is None else point_compliance
    )
    sub = (
        model.needle_loads.subgrid
    )  # the needle's near field the mesh cannot see (zero: point loads)
    A.flat[:: len(A) + 1] += c_pts[pts] + np.concatenate(
        [np.full((d - 1) * M, sub.shaft_normal), np.full(len(fixed), sub.shaft_tangential)]
    )
    mu = np.linalg.solve(A, rhs) if len(rhs) else np.zeros(0)
    F = F0.copy()
    for k in range(d - 1):  # the points of one normal are distinct: no repeated index
        F += mu[k * M : (k + 1) * M, None] * frames[:, k]
    F[fixed] += mu[(d - 1) * M :, None] * t[fixed]
    return response(contact, points, cut_probe if cut_force_n is not None else None, F, fc, mu)


def directional_block(
    B: FloatArray, pts: np.ndarray, dirs: FloatArray, tiles: tuple[int, int] = (0, 0)
) -> FloatArray:
    """``A = D^T B D`` (m, m): the operator B (dM, dM) between rows that each take one
    point's displacement along one direction (``pts`` (m,), ``dirs`` (m, d)). O(m^2 d).

    ``tiles`` (n, G): the first G n rows are G groups of the points 0 .. n - 1 in order
    (a direction of every point, group by group), read through strided views of B rather
    than gathered; the rest is gathered. The same sums in the same order either way.
    """
    d = dirs.shape[1]
    n, groups = tiles
    head = n * groups
    if head and not np.array_equal(pts[:head], np.tile(np.arange(n), groups)):
        raise ValueError(f"directional_block: the first {head} points are not {groups} runs")
    BD = np.empty((len(B), len(pts)))
    Bv = B.reshape(len(B), -1, d)[:, :n]  # (dM, n, d): the columns of points 0 .. n - 1
    for g in range(groups):
        BD[:, g * n : (g + 1) * n] = _along_last(Bv, dirs[g * n : (g + 1) * n])
    if head < len(pts):
        rest, cols = dirs[head:], d * pts[head:]
        acc = B[:, cols] * rest[:, 0]
        for c in range(1, d):
            acc = acc + B[:, cols + c] * rest[:, c]
        BD[:, head:] = acc
    A = np.empty((len(pts), len(pts)))
    Rv = BD.reshape(-1, d, len(pts))[:n]  # (n, d, m): the rows of points 0 .. n - 1
    for g in range(groups):
        D = dirs[g * n : (g + 1) * n]
        acc = Rv[:, 0] * D[:, 0:1]
        for c in range(1, d):
            acc = acc + Rv[:, c] * D[:, c : c + 1]
        A[g * n : (g + 1) * n] = acc
    if head < len(pts):
        rest, rows = dirs[head:], d * pts[head:]
        acc = BD[rows] * rest[:, 0:1]
        for c in range(1, d):
            acc = acc + BD[rows + c] * rest[:, c : c + 1]
        A[head:] = acc
    return A


def _along_last(V: FloatArray, D: FloatArray) -> FloatArray:
    """``sum_c V[:, :, c] * D[:, c]`` (R, n) in the order c = 0, 1, ..., V (R, n, d),
    D (n, d): of each of n points, its d components taken along its direction."""
    acc = V[:, :, 0] * D[:, 0]
    for c in range(1, D.shape[1]):
        acc = acc + V[:, :, c] * D[:, c]
    return np.asarray(acc)


def response(
    contact: Delassus,
    points: PointProbes,
    cut_probe: PointProbes | None,
    F: FloatArray,
    fc: FloatArray,
    lam: FloatArray,
) -> Solved:
    """Displacements and the load from the point forces (M, d) and the cut (d,), N/mm."""
    M, d = F.shape
    Ff = F.ravel()
    u_points = (contact.B @ Ff + contact.Bc @ fc).reshape(M, d)
    u_markers = (contact.Q @ Ff + contact.Qc @ fc).reshape(-1, d)
    # the load on the tissue (N/mm), for the capture of new points and the full field
    forces = PointLoad(points, F, cut_probe, fc) if cut_probe is not None else PointLoad(points, F)
    return Solved(lam, u_points, u_markers, load_forces=forces)
