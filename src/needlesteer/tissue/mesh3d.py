"""Tetrahedral meshes of the 3D tissue block: a graded structured grid, or gmsh's size fields.

Two meshers, for two uses:

- :func:`block_mesh_3d`, a tensor grid whose x and z spacing is finer in a corridor around
  the insertion line, each hexahedral cell split into the six tetrahedra of Kuhn's
  triangulation (along its main diagonal). The diagonal is mirrored in the cells on the
  low side of the corridor's centre lines, so that the mesh of a problem symmetric about
  the needle's planes is itself symmetric, and the triangulation stays conforming (a
  mirror leaves the shared faces' diagonals alone). Deterministic and cheap, O(cells);
  but the fine lines of a tensor grid run through the whole block.
- :func:`corridor_mesh_3d`, gmsh's Delaunay mesher with a size field: elements of the
  corridor's size within a radius of the expected needle path (a polyline), growing
  linearly to the coarse size away from it. A tube rather than a cross of slabs: for the
  paper's phantom about a fifth of the nodes of the tensor grid at the same corridor size.
  gmsh runs single-threaded with a fixed seed, so the same input gives the same mesh.

Both return a scikit-fem :class:`~skfem.MeshTet` in mm, positively oriented.
"""

from __future__ import annotations

import itertools
import threading

import numpy as np
from skfem import MeshTet

from needlesteer.se3 import FloatArray
from needlesteer.tissue.mesh import graded_coordinates

__all__ = ["block_mesh_3d", "corridor_mesh_3d", "oriented"]

_GMSH = threading.Lock()  # gmsh is one global model per process


def oriented(p: FloatArray, t: np.ndarray) -> np.ndarray:
    """The tetrahedra ``t`` (4, E) with two vertices swapped where the volume is negative.

    >>> p = np.array([[0.0, 0, 1, 0], [0, 1, 0, 0], [0, 0, 0, 1]])
    >>> oriented(p, np.array([[0], [1], [2], [3]])).ravel().tolist()
    [0, 2, 1, 3]
    """
    e = [p[:, t[k]] - p[:, t[0]] for k in (1, 2, 3)]
    vol = np.einsum("ij,ij->j", e[0], np.cross(e[1], e[2], axis=0))
    out = t.copy()
    neg = vol < 0
    out[1, neg], out[2, neg] = t[2, neg], t[1, neg]
    return out


def block_mesh_3d(
    size_mm: tuple[float, float, float],
    element_size_mm: float,
    corridor: tuple[float, float, float, float] | None = None,
) -> MeshTet:
    """A tetrahedral mesh of ``[0, X] x [0, Y] x [0, Z]``, finer around a line along y.

    Parameters
    ----------
    size_mm : (float, float, float)
        The block's extents, mm.
    element_size_mm : float
        Grid spacing away from the corridor, mm.
    corridor : (x_centre_mm, z_centre_mm, half_width_mm, element_size_mm), optional
        The insertion line (along y through x_centre, z_centre) and the band around it
        where the x and z spacing is finer; y is spaced at twice the fine size (at most
        ``element_size_mm``), as in the 2D block.

    Examples
    --------
    >>> m = block_mesh_3d((2.0, 1.0, 1.0), 1.0)
    >>> m.p.shape, m.t.shape
    ((3, 12), (4, 12))
    """
    sx, sy, sz = size_mm
    if corridor is None:
        xs = graded_coordinates(sx, element_size_mm)
        zs = graded_coordinates(sz, element_size_mm)
        ys = graded_coordinates(sy, element_size_mm)
        cx, cz = 0.5 * sx, 0.5 * sz
    else:
        cx, cz, half, h = corridor
        xs = graded_coordinates(sx, element_size_mm, (cx, half, h))
        zs = graded_coordinates(sz, element_size_mm, (cz, half, h))
        ys = graded_coordinates(sy, min(element_size_mm, 2.0 * h))
    X, Y, Z = np.meshgrid(xs, ys, zs, indexing="ij")
    p = np.vstack([X.ravel(), Y.ravel(), Z.ravel()])
    idx = np.arange(p.shape[1]).reshape(len(xs), len(ys), len(zs))
    cells = np.indices((len(xs) - 1, len(ys) - 1, len(zs) - 1)).reshape(3, -1)  # (3, cells)
    # cells on the low side of a centre line are mirrored there
    flip = np.zeros_like(cells)
    flip[0] = 0.5 * (xs[:-1] + xs[1:])[cells[0]] < cx
    flip[2] = 0.5 * (zs[:-1] + zs[1:])[cells[2]] < cz

    def corner(offset: np.ndarray) -> np.ndarray:
        at = cells + (offset[:, None] ^ flip)
        return np.asarray(idx[at[0], at[1], at[2]])

    tets = []
    for perm in itertools.permutations(range(3)):  # Kuhn: six paths from (0,0,0) to (1,1,1)
        offset = np.zeros(3, dtype=np.int64)
        verts = [corner(offset)]
        for axis in perm:
            offset[axis] = 1
            verts.append(corner(offset))
        tets.append(np.stack(verts))
    t = np.hstack(tets)
    return MeshTet(p, oriented(p, t))


def corridor_mesh_3d(
    size_mm: tuple[float, float, float],
    path_mm: FloatArray,
    element_size_mm: float,
    corridor_element_size_mm: float,
    corridor_radius_mm: float,
) -> MeshTet:
    """An unstructured tetrahedral mesh of the block, fine in a tube around a path (gmsh).

    Parameters
    ----------
    size_mm : (float, float, float)
        The block ``[0, X] x [0, Y] x [0, Z]``, mm.
    path_mm : ndarray, shape (n, 3)
        The expected needle path, a polyline (mm); the mesh is fine within
        ``corridor_radius_mm`` of it.
    element_size_mm : float
        Element size far from the path, mm.
    corridor_element_size_mm : float
        Element size within the corridor, mm; it grows linearly to ``element_size_mm``
        over four times the corridor's radius beyond it.
    corridor_radius_mm : float

    Raises
    ------
    ImportError
        gmsh is not installed.
    """
    import gmsh

    path = np.asarray(path_mm, dtype=np.float64).reshape(-1, 3)
    with _GMSH:
        gmsh.initialize(interruptible=False)
        try:
            gmsh.option.setNumber("General.Terminal", 0)
            gmsh.option.setNumber("General.NumThreads", 1)
            gmsh.option.setNumber("Mesh.RandomSeed", 1)
            gmsh.model.add("tissue")
            occ = gmsh.model.occ
            occ.addBox(0.0, 0.0, 0.0, *size_mm)
            points = [occ.addPoint(*q) for q in path]
            lines = [occ.addLine(a, b) for a, b in itertools.pairwise(points)]
            occ.synchronize()
            field = gmsh.model.mesh.field
            dist = field.add("Distance")
            field.setNumbers(dist, "CurvesList", lines)
            field.setNumber(
                dist, "Sampling", max(20, int(4 * _length(path) / corridor_element_size_mm))
            )
            size = field.add("Threshold")
            field.setNumber(size, "InField", dist)
            field.setNumber(size, "SizeMin", corridor_element_size_mm)
            field.setNumber(size, "SizeMax", element_size_mm)
            field.setNumber(size, "DistMin", corridor_radius_mm)
            field.setNumber(size, "DistMax", 5.0 * corridor_radius_mm + element_size_mm)
            field.setAsBackgroundMesh(size)
            for option in (
                "MeshSizeExtendFromBoundary",
                "MeshSizeFromPoints",
                "MeshSizeFromCurvature",
            ):
                gmsh.option.setNumber(f"Mesh.{option}", 0)
            gmsh.option.setNumber("Mesh.Algorithm3D", 1)  # Delaunay, deterministic
            gmsh.model.mesh.generate(3)
            tags, xyz, _ = gmsh.model.mesh.getNodes()
            _, _, conn = gmsh.model.mesh.getElements(3)
        finally:
            gmsh.finalize()
    where = np.full(int(tags.max()) + 1, -1, dtype=np.int64)
    where[tags.astype(np.int64)] = np.arange(len(tags))
    t = where[np.asarray(conn[0], dtype=np.int64).reshape(-1, 4).T]
    used = np.unique(t)
    remap = np.full(len(tags), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    p = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)[used].T
    t = remap[t]
    return MeshTet(np.ascontiguousarray(p), oriented(p, t))


def _length(path: FloatArray) -> float:
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
