"""Triangle meshes of the tissue: a graded structured block, or a file read through meshio.

:func:`block_mesh` meshes ``[0, X] x [0, Y]`` (mm) with a tensor grid whose x spacing is
finer in an optional needle corridor. Each grid cell is split into two triangles along
the diagonal that mirrors about the corridor's centre line, so that a mesh of a symmetric
problem is itself symmetric (scikit-fem's ``init_tensor`` splits every cell the same way).

:func:`read_mesh` takes any triangle (2D) or tetrahedron (3D) mesh meshio reads (gmsh
``.msh``, VTK ``.vtu``, ...), and refuses one whose elements are degenerate. The 3D
block's own meshers are in :mod:`needlesteer.tissue.mesh3d`.
"""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import numpy as np
from skfem import Mesh, MeshTet, MeshTri

from needlesteer.errors import NeedlesteerInputError
from needlesteer.se3 import FloatArray

__all__ = [
    "MeshError",
    "block_mesh",
    "check_covers",
    "element_measures",
    "graded_coordinates",
    "read_mesh",
]


class MeshError(NeedlesteerInputError):
    """A mesh that cannot be used (unreadable, no triangles, degenerate elements)."""


def graded_coordinates(
    length_mm: float,
    size_mm: float,
    fine: tuple[float, float, float] | None = None,
) -> FloatArray:
    """Grid coordinates on ``[0, length_mm]``: spacing ``size_mm``, finer inside ``fine``.

    Parameters
    ----------
    length_mm : float
    size_mm : float
        Spacing outside the fine band, mm.
    fine : (centre_mm, half_width_mm, size_mm), optional
        A band of finer spacing.

    Examples
    --------
    >>> graded_coordinates(10.0, 5.0)
    array([ 0.,  5., 10.])
    >>> graded_coordinates(10.0, 5.0, (5.0, 1.0, 1.0))
    array([ 0.,  4.,  5.,  6., 10.])
    """

    def spaced(a: float, b: float, h: float) -> FloatArray:
        n = max(1, int(np.ceil((b - a) / h - 1e-9)))
        return np.linspace(a, b, n + 1)

    if fine is None:
        return spaced(0.0, length_mm, size_mm)
    centre, half, h_fine = fine
    a, b = max(0.0, centre - half), min(length_mm, centre + half)
    pieces = []
    if a > 0.0:
        pieces.append(spaced(0.0, a, size_mm))
    # the fine band is laid out from its centre so it mirrors about it
    left = spaced(a, centre, h_fine) if centre > a else np.array([centre])
    right = spaced(centre, b, h_fine) if b > centre else np.array([centre])
    pieces += [left, right]
    if b < length_mm:
        pieces.append(spaced(b, length_mm, size_mm))
    return np.unique(np.concatenate(pieces))


def block_mesh(
    size_x_mm: float,
    size_y_mm: float,
    element_size_mm: float,
    corridor: tuple[float, float, float] | None = None,
) -> MeshTri:
    """A triangle mesh of the block, mirror-symmetric about the corridor centre line.

    Parameters
    ----------
    size_x_mm, size_y_mm : float
        The block ``[0, size_x] x [0, size_y]``.
    element_size_mm : float
        Grid spacing away from the corridor.
    corridor : (x_centre_mm, half_width_mm, element_size_mm), optional
        A band along y where the x spacing is finer (the needle's path).

    Examples
    --------
    >>> m = block_mesh(4.0, 2.0, 1.0)
    >>> m.p.shape, m.t.shape
    ((2, 15), (3, 16))
    """
    xs = graded_coordinates(size_x_mm, element_size_mm, corridor)
    h_y = element_size_mm if corridor is None else min(element_size_mm, corridor[2] * 2.0)
    ys = graded_coordinates(size_y_mm, h_y)
    centre = 0.5 * size_x_mm if corridor is None else corridor[0]
    nx, ny = len(xs), len(ys)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    p = np.vstack([X.ravel(), Y.ravel()])
    idx = np.arange(nx * ny).reshape(nx, ny)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()  # (i, j), (i + 1, j)
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()  # (i + 1, j + 1), (i, j + 1)
    mid_x = 0.5 * (xs[:-1] + xs[1:])
    left = np.repeat(mid_x < centre, ny - 1)
    # diagonal a-c on the left of the centre line, b-d on the right: a mirror image
    t1 = np.where(left, [a, b, c], [a, b, d])
    t2 = np.where(left, [a, c, d], [b, c, d])
    return MeshTri(p, np.hstack([t1, t2]))


def read_mesh(path: str | Path, dim: int = 2) -> Mesh:
    """Read a triangle mesh (``dim`` 2; z is dropped) or a tetrahedral one (``dim`` 3) with
    meshio (gmsh ``.msh``, VTK ``.vtu``, ...).

    Raises
    ------
    MeshError
        The file cannot be read, holds no elements of the kind, or has degenerate ones.
    """
    import meshio

    chatter = io.StringIO()
    try:
        with contextlib.redirect_stderr(chatter), contextlib.redirect_stdout(chatter):
            m = meshio.read(str(path))
    except (Exception, SystemExit) as exc:  # meshio raises many types, and its XML reader exits
        why = str(exc) if not isinstance(exc, SystemExit) else "not a mesh meshio can read"
        raise MeshError(f"mesh file {str(path)!r} cannot be read: {why}") from None
    kind, what = ("triangle", "triangles (a 2D triangle mesh)") if dim == 2 else (
        "tetra", "tetrahedra (a 3D tetrahedral mesh)")  # fmt: skip
    cells = [c.data for c in m.cells if c.type == kind]
    if not cells:
        raise MeshError(f"mesh file {str(path)!r} holds no {what}")
    t = np.vstack(cells).T.astype(np.int64)
    used = np.unique(t)
    remap = np.full(len(m.points), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    pts = np.asarray(m.points, dtype=np.float64)
    if pts.shape[1] < dim:
        raise MeshError(f"mesh file {str(path)!r} has {pts.shape[1]}D points, not {dim}D")
    p = np.ascontiguousarray(pts[used, :dim].T)
    t = remap[t]
    size = element_measures(p, t)
    scale = float(np.ptp(p, axis=1).max()) ** dim
    if np.any(size <= 1e-12 * scale):
        bad = int(np.argmin(size))
        unit = "mm^2" if dim == 2 else "mm^3"
        name = "triangle" if dim == 2 else "tetrahedron"
        raise MeshError(
            f"mesh file {str(path)!r}: {name} {bad} is degenerate ({size[bad]:.3g} {unit})"
        )
    if dim == 2:
        return MeshTri(p, t)
    from needlesteer.tissue.mesh3d import oriented

    return MeshTet(p, oriented(p, t))


def element_measures(p: FloatArray, t: np.ndarray) -> FloatArray:
    """Areas of triangles or volumes of tetrahedra (E,), from points (d, V) and elements
    (d + 1, E).

    >>> element_measures(np.array([[0.0, 1, 0], [0, 0, 1]]), np.array([[0], [1], [2]]))
    array([0.5])
    """
    e = [p[:, t[k]] - p[:, t[0]] for k in range(1, p.shape[0] + 1)]
    if p.shape[0] == 2:
        return np.asarray(0.5 * np.abs(e[0][0] * e[1][1] - e[0][1] * e[1][0]))
    return np.asarray(np.abs(np.einsum("ij,ij->j", e[0], np.cross(e[1], e[2], axis=0))) / 6.0)


def check_covers(mesh: Mesh, size_mm: tuple[float, ...], source: str) -> None:
    """A mesh read from a file must be the tissue block ``[0, sx] x [0, sy] (x [0, sz])``:
    its bounding box the block's (to 0.1 % of its size) and its area or volume the
    block's (no holes, no overlap).

    Raises
    ------
    MeshError
        Naming the mesh's extent and the block's.
    """
    size = np.asarray(size_mm, dtype=np.float64)
    lo, hi = mesh.p.min(axis=1), mesh.p.max(axis=1)
    tol = 1e-3 * float(size.max())
    measure = float(element_measures(mesh.p, mesh.t).sum())
    box = np.all(np.abs(lo) <= tol) and np.all(np.abs(hi - size) <= tol)
    if not box or abs(measure - size.prod()) > 1e-3 * size.prod():
        extent = ", ".join(f"{c} {a:g}..{b:g}" for c, a, b in zip("xyz", lo, hi, strict=False))
        block = " x ".join(f"0..{v:g}" for v in size)
        unit = "mm^2" if len(size) == 2 else "mm^3"
        raise MeshError(
            f"mesh file {source!r} covers {extent} mm ({measure:.6g} {unit}), not the tissue "
            f"block {block} mm of tissue.size_mm: mesh the whole block, in mm"
        )
