"""Closed triangle surfaces (an organ, a segmented vessel tree) and the exact distance from the
needle to them.

A surface is read through trimesh (STL, OBJ, PLY, OFF) or meshio (VTK, VTP, VTU), checked
closed (every edge shared by exactly two faces with consistent winding: trimesh's
``is_watertight`` and ``is_winding_consistent``) and placed in the scenario's frame: 3D
Slicer writes its frame into model files (``SPACE=RAS`` or ``SPACE=LPS`` in the header);
where a file says none, the scenario must (``frame = "LPS"``), and where both say, they
must agree.

The distance from a point x to the surface is the least distance to its faces; to a face,
the distance to its plane where x projects inside the face, else the least distance to
its three edges. The search is pruned, exactly, by a k-d tree of the faces' centroids
(scipy's cKDTree): with R the largest distance from a centroid to its face's corners, a
face whose centroid is d from x is at least d - R from it. Beyond the safety margin the
distance does not change the cost (eq. 12's repulsion is 0 there), so only what can
matter is searched:

1. the nearest centroids of each point within ``exact_within_mm`` + R (the scenario sets
   it to the margin and 1 mm), the bound doubled until some point finds one: an upper
   bound u (the exact distance to those faces) and a lower bound, the nearest centroid's
   distance less R;
2. the points whose lower bound is within ``exact_within_mm`` are compared exactly with
   every face whose centroid is within u + R of them;
3. the others keep their lower bound, which is above ``exact_within_mm`` and within 2 R of
   the distance where a centroid was found (the distance is at most u, at most the nearest
   centroid's distance and R).

So the cost and the collisions are exact, and a distance is exact up to
``exact_within_mm`` and beyond it a lower bound within 2 R.

That search costs about 50 us a point near a fine surface (the ball holds tens of faces),
too slow to score a fan of needles against a surface of 100,000 faces. The planner asks a
field instead (:attr:`Surface.field`): the exact distances at the points of a grid every
``spacing_mm`` round the surface (beyond ``exact_within_mm``, that bound and the distance to
the nearest point under it, less a spacing), interpolated trilinearly, so within half the
cell's diagonal, ``sqrt(3) / 2`` spacings, of the exact distance wherever that is under
``exact_within_mm`` (:mod:`needlesteer.anatomy.field`).

The distance is unsigned:
a needle starts outside every structure (a scenario with its entry or target inside one is
an error), so the least distance along it reaches the needle's radius where it crosses a
surface, which the planner counts as a collision; whether a point is inside is decided
by the parity of a ray's crossings (:meth:`Surface.contains`).

Cost: the exact search, O(F log F) for the tree of F faces, then O(log F + C) a point for
its C candidate faces; the field, that search at the grid points within
``exact_within_mm`` of the surface (82,000 faces, a grid of 0.5 mm: about 20 s, once) and
O(1) a point asked about.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from scipy import ndimage
from scipy.spatial import cKDTree

from needlesteer.anatomy.field import DistanceField
from needlesteer.anatomy.images import AnatomyError, frame_flip
from needlesteer.clearance import segment_distance
from needlesteer.se3 import FloatArray

__all__ = ["Surface", "point_triangle_distances", "read_surface"]

_TRIMESH = (".stl", ".obj", ".ply", ".off")
_MESHIO = (".vtk", ".vtp", ".vtu")
_SPACE = re.compile(rb"SPACE\s*=\s*(RAS|LPS)")
_NEAREST = 4  # centroids for the first upper bound


def _dot(a: FloatArray, b: FloatArray) -> FloatArray:
    return np.asarray(np.einsum("...i,...i->...", a, b), dtype=np.float64)


def point_triangle_distances(x: ArrayLike, a: ArrayLike, b: ArrayLike, c: ArrayLike) -> FloatArray:
    """Distances (...,) from points x to triangles a b c (..., 3), broadcast.

    >>> float(point_triangle_distances([0.2, 0.2, 3.0], [0, 0, 0], [1, 0, 0], [0, 1, 0]))
    3.0
    >>> float(point_triangle_distances([2.0, 0.0, 0.0], [0, 0, 0], [1, 0, 0], [0, 1, 0]))
    1.0
    """
    x, a, b, c = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in (x, a, b, c)))
    edges = np.minimum(
        np.minimum(segment_distance(x, a, b), segment_distance(x, b, c)), segment_distance(x, c, a)
    )
    e0, e1, r = b - a, c - a, x - a
    d00, d01, d11 = _dot(e0, e0), _dot(e0, e1), _dot(e1, e1)
    normal = np.cross(e0, e1)
    nn = _dot(normal, normal)
    solid = nn > 1e-16 * d00 * d11
    safe = np.where(solid, nn, 1.0)
    d20, d21 = _dot(r, e0), _dot(r, e1)
    v = (d11 * d20 - d01 * d21) / safe
    w = (d00 * d21 - d01 * d20) / safe
    inside = solid & (v >= 0.0) & (w >= 0.0) & (v + w <= 1.0)
    plane = np.abs(_dot(r, normal)) / np.sqrt(safe)
    return np.asarray(np.where(inside, np.minimum(plane, edges), edges), dtype=np.float64)


@dataclass(frozen=True, eq=False)
class Surface:
    """A closed triangle surface: vertices (V, 3), world frame, mm, and faces (F, 3).

    ``margin_mm``: its safety distance d0 (the cost's when None); ``source``: the file.
    """

    name: str
    vertices_mm: FloatArray
    faces: np.ndarray
    source: str = ""
    margin_mm: float | None = None
    exact_within_mm: float = 3.0
    spacing_mm: float = 0.5

    kind = "surface"

    @property
    def bound_mm(self) -> float:
        """The planner's field's bound, where the distance is under ``exact_within_mm``."""
        return self.field.bound_mm

    @property
    def resolution_mm(self) -> float:
        """The spacing at which a chord is sampled: half the field's."""
        return 0.5 * self.spacing_mm

    @cached_property
    def field(self) -> DistanceField:
        """The distances on a grid every ``spacing_mm`` round the surface (see the module)."""
        h, cap = self.spacing_mm, self.exact_within_mm
        pad = cap + 2.0 * h
        lo, hi = self.vertices_mm.min(axis=0) - pad, self.vertices_mm.max(axis=0) + pad
        f = DistanceField.sampled(lambda p: self.exact_distances(p, far=False), lo, hi, h)
        near = f.values < cap
        if not near.all():
            beyond = ndimage.distance_transform_edt(~near, sampling=h)
            f.values[~near] = np.maximum(cap, cap + beyond[~near] - h)
        return f

    def point_distances(self, x: ArrayLike) -> FloatArray:
        """The field at points (..., 3), mm (unsigned; see the module)."""
        return self.field.at(x)

    @cached_property
    def _triangles(self) -> FloatArray:
        return np.asarray(self.vertices_mm[self.faces], dtype=np.float64)  # (F, 3, 3)

    @cached_property
    def _tree(self) -> tuple[cKDTree, float]:
        tri = self._triangles
        centroids = tri.mean(axis=1)
        reach = float(np.linalg.norm(tri - centroids[:, None], axis=2).max())
        return cKDTree(centroids), reach

    def exact_distances(self, x: ArrayLike, far: bool = True) -> FloatArray:
        """Unsigned distances (...,) from points (..., 3) to the surface, mm: exact up to
        :attr:`exact_within_mm`, a lower bound above it (see the module); ``far=False``
        skips the search beyond it (those points get ``exact_within_mm``)."""
        pts = np.asarray(x, dtype=np.float64)
        flat = pts.reshape(-1, 3)
        tri = self._triangles
        tree, reach = self._tree
        k = min(_NEAREST, len(tri))
        radius = self.exact_within_mm + reach
        while True:  # the bound doubled until some point finds a centroid
            centre, near = tree.query(flat, k=k, distance_upper_bound=radius)
            centre, near = centre.reshape(len(flat), k), near.reshape(len(flat), k)
            if np.isfinite(centre[:, 0]).any() or not far:
                break
            radius *= 2.0
        seen = np.isfinite(centre[:, 0])
        out = np.maximum(np.where(seen, centre[:, 0], radius) - reach, 0.0)
        asked = np.flatnonzero(seen & (out <= self.exact_within_mm))
        found = np.isfinite(centre[asked])
        f = tri[np.where(found, near[asked], 0)]  # (A, k, 3, 3)
        d = point_triangle_distances(flat[asked, None], f[..., 0, :], f[..., 1, :], f[..., 2, :])
        upper = np.where(found, d, np.inf).min(axis=1)
        groups = tree.query_ball_point(flat[asked], upper + reach)
        counts = np.array([len(g) for g in groups], dtype=np.intp)
        faces = np.fromiter((f for g in groups for f in g), dtype=np.intp, count=counts.sum())
        owner = np.repeat(np.arange(len(asked)), counts)
        d = point_triangle_distances(
            flat[asked][owner], tri[faces, 0], tri[faces, 1], tri[faces, 2]
        )
        np.minimum.at(upper, owner, d)
        out[asked] = upper
        return out.reshape(pts.shape[:-1])

    def contains(self, x: ArrayLike) -> np.ndarray:
        """Whether points (M, 3) are inside: the parity of a ray's crossings, O(F) a point."""
        pts = np.asarray(x, dtype=np.float64).reshape(-1, 3)
        tri = self._triangles
        ray = np.array([0.5773502691896258, 0.5773502691896257, 0.5773502691896259])
        ray = ray + np.array([1e-3, -2e-3, 0.0])  # off every axis and diagonal
        out = np.zeros(len(pts), dtype=bool)
        e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        h = np.cross(ray, e2)
        det = _dot(e1, h)
        ok = np.abs(det) > 1e-14
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        for i, p in enumerate(pts):  # Moller-Trumbore against every face
            s = p - tri[:, 0]
            u = _dot(s, h) * inv
            q = np.cross(s, e1)
            v = (q @ ray) * inv
            t = _dot(e2, q) * inv
            hit = ok & (u >= 0.0) & (v >= 0.0) & (u + v <= 1.0) & (t > 0.0)
            out[i] = bool(hit.sum() % 2)
        return out


def _declared_space(path: Path) -> str | None:
    with path.open("rb") as f:
        head = f.read(4096)
    m = _SPACE.search(head)
    return m.group(1).decode() if m else None


def _load(path: Path) -> tuple[FloatArray, np.ndarray]:
    suffix = path.suffix.lower()
    if suffix in _TRIMESH:
        import trimesh

        mesh: Any = trimesh.load(str(path), force="mesh", process=True)
        return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces)
    import meshio

    m = meshio.read(str(path))
    faces = [c.data for c in m.cells if c.type == "triangle"]
    if not faces:
        raise ValueError("it holds no triangles")
    return np.asarray(m.points, dtype=np.float64)[:, :3], np.vstack(faces)


def read_surface(
    path: str | Path,
    name: str,
    frame: str,
    field: str,
    declared: str | None = None,
    margin_mm: float | None = None,
    **grid: float,
) -> Surface:
    """The closed surface at ``path`` as a structure in ``frame`` (see the module);
    ``grid``: ``exact_within_mm`` and ``spacing_mm`` of its field."""
    import trimesh

    p = Path(path)
    if p.suffix.lower() not in _TRIMESH + _MESHIO:
        allowed = ", ".join(_TRIMESH + _MESHIO)
        raise AnatomyError([f"{field}: {p} is not a surface; allowed: {allowed}"])
    try:
        said = _declared_space(p)
        vertices, faces = _load(p)
    except Exception as exc:  # a reader's own error: the file is unreadable
        raise AnatomyError([f"{field}: cannot read {p}: {exc}"]) from None
    if said is not None and declared is not None and said != declared:
        raise AnatomyError([f"{field}: frame = {declared!r} but {p} says SPACE={said}"])
    own = said or declared
    if own is None:
        raise AnatomyError(
            [f'{field}: {p} does not say its frame (no SPACE=); give frame = "RAS" or "LPS"']
        )
    mesh = trimesh.Trimesh(vertices, faces, process=True)
    if len(mesh.faces) == 0 or not (mesh.is_watertight and mesh.is_winding_consistent):
        raise AnatomyError(
            [f"{field}: {p} is not a closed surface (an edge not shared by exactly two faces)"]
        )
    flip = frame_flip(own, frame)
    world = np.asarray(mesh.vertices, dtype=np.float64) * flip.diagonal()[:3]
    return Surface(name, world, np.asarray(mesh.faces), str(p), margin_mm, **grid)
