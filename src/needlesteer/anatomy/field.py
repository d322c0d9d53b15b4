"""A signed distance field on an image's grid, and its trilinear interpolation.

A label of a label-map image is the set L of the centres of its voxels. The field at a grid
point is Euclidean, in millimetres, through the image's spacing (scipy.ndimage's exact
Euclidean distance transform):

- outside L: ``dist(g, L) - c``, the distance to the nearest labelled centre less
  ``c`` = half the smallest spacing (so that a structure of one voxel is one voxel across
  along an axis, as a viewer draws it);
- inside L: ``c - dist(g, not L)``, at most ``-c``.

The reference the field stands for is ``g(x) = dist(x, L) - c`` (1-Lipschitz). Between grid
points the field is interpolated trilinearly. For a 1-Lipschitz function sampled exactly at
the 8 corners of a cell, the interpolation errs by at most ``sum_i w_i |x - x_i|`` <=
``sqrt(sum_a h_a^2 u_a (1 - u_a))`` <= half the cell's diagonal, ``|h| / 2`` (Jensen, the
weights' variance along each axis). Inside L the grid values are at most g's, so the field
is never above ``g + |h| / 2``, and is within ``|h| / 2`` of g wherever the cell's corners
are all outside L. That is the bound a structure states (:attr:`DistanceField.bound_mm`):
the reported clearance is within it of the distance to the labelled voxels, or lower
(nearer) than that, never farther, near a collision.

Outside the image the field is extended by a lower bound: with x_c the nearest point of the
grid's box, every labelled centre l in the box has ``(x - x_c).(l - x_c) <= 0``, so
``|x - l|^2 >= |x - x_c|^2 + |x_c - l|^2`` and the field is taken as
``sqrt(|x - x_c|^2 + (F(x_c) + c)^2) - c`` (F(x_c) + c clipped at 0).

The image's axes must be orthogonal (a sheared grid has no Euclidean transform along its
axes); the direction cosines and the origin place it in the world.

Cost: building, two distance transforms of the grid, O(V) for V voxels (a 256^3 grid: a few
seconds and 4 bytes a voxel kept); a query, O(1) a point (``map_coordinates``, order 1).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy import ndimage

from needlesteer.se3 import FloatArray

__all__ = ["DistanceField", "shear_of"]


def shear_of(ijk_to_world: FloatArray) -> float:
    """How far an image's axes are from orthogonal: the largest |cosine| between two of them."""
    axes = np.asarray(ijk_to_world, dtype=np.float64)[:3, :3]
    unit = axes / np.linalg.norm(axes, axis=0)
    gram = unit.T @ unit
    return float(np.abs(gram - np.eye(3)).max())


@dataclass(frozen=True, eq=False)
class DistanceField:
    """Signed distances (I, J, K) on a grid placed by ``ijk_to_world`` (4, 4), mm.

    Attributes
    ----------
    values : ndarray, shape (I, J, K), float32
        The field at the grid points (see the module docstring).
    ijk_to_world : ndarray, shape (4, 4)
        Voxel index to world, mm; orthogonal axes.
    offset_mm : float
        ``c``: half the smallest spacing.
    """

    values: np.ndarray
    ijk_to_world: FloatArray
    offset_mm: float

    @classmethod
    def from_mask(cls, mask: ArrayLike, ijk_to_world: ArrayLike) -> DistanceField:
        """The field of the voxels where ``mask`` (I, J, K) is true.

        >>> m = np.zeros((5, 5, 5), bool); m[2, 2, 2] = True
        >>> f = DistanceField.from_mask(m, np.diag([2.0, 2.0, 2.0, 1.0]))
        >>> f.at([[4.0, 4.0, 4.0], [8.0, 4.0, 4.0], [4.0, 4.0, 10.0]]).round(4).tolist()
        [-1.0, 3.0, 3.4721]
        """
        inside = np.asarray(mask, dtype=bool)
        affine = np.asarray(ijk_to_world, dtype=np.float64)
        spacing = np.linalg.norm(affine[:3, :3], axis=0)
        c = 0.5 * float(spacing.min())
        out = ndimage.distance_transform_edt(~inside, sampling=spacing)
        values = np.where(
            inside, c - ndimage.distance_transform_edt(inside, sampling=spacing), out - c
        )
        return cls(values.astype(np.float32), affine, c)

    @classmethod
    def sampled(
        cls,
        distance: Callable[[FloatArray], FloatArray],
        lo: ArrayLike,
        hi: ArrayLike,
        spacing_mm: float,
        chunk: int = 200_000,
    ) -> DistanceField:
        """The field of a distance function on an axis-aligned grid from ``lo`` to (at
        least) ``hi`` (3,), mm, every ``spacing_mm``, the function called on chunks of points
        (M, 3); offset 0 (the function is the distance itself)."""
        lo = np.asarray(lo, dtype=np.float64)
        n = np.ceil((np.asarray(hi, dtype=np.float64) - lo) / spacing_mm).astype(int) + 1
        affine = np.diag([spacing_mm, spacing_mm, spacing_mm, 1.0])
        affine[:3, 3] = lo
        ijk = np.indices(tuple(n)).reshape(3, -1).T
        values = np.empty(len(ijk), dtype=np.float32)
        for s in range(0, len(ijk), chunk):
            values[s : s + chunk] = distance(lo + spacing_mm * ijk[s : s + chunk])
        return cls(values.reshape(tuple(n)), affine, 0.0)

    @property
    def spacing_mm(self) -> FloatArray:
        """The grid's spacing along its three axes, mm."""
        return np.asarray(np.linalg.norm(self.ijk_to_world[:3, :3], axis=0), dtype=np.float64)

    @property
    def bound_mm(self) -> float:
        """Half the cell's diagonal: the interpolation's bound (see the module docstring)."""
        return 0.5 * float(np.linalg.norm(self.spacing_mm))

    def at(self, points: ArrayLike) -> FloatArray:
        """The field at world points (..., 3), trilinear; mm."""
        x = np.asarray(points, dtype=np.float64)
        flat = x.reshape(-1, 3)
        world_to_ijk = np.linalg.inv(self.ijk_to_world)
        ijk = flat @ world_to_ijk[:3, :3].T + world_to_ijk[:3, 3]
        top = np.array(self.values.shape, dtype=np.float64) - 1.0
        clamped = np.clip(ijk, 0.0, top)
        inner = ndimage.map_coordinates(self.values, clamped.T, order=1, mode="nearest")
        value = inner.astype(np.float64)
        off = ijk != clamped
        if off.any():
            rows = off.any(axis=1)
            gap_ijk = ijk[rows] - clamped[rows]
            gap = np.linalg.norm(gap_ijk @ self.ijk_to_world[:3, :3].T, axis=1)
            near = np.maximum(value[rows] + self.offset_mm, 0.0)
            value[rows] = np.sqrt(gap * gap + near * near) - self.offset_mm
        return value.reshape(x.shape[:-1])
