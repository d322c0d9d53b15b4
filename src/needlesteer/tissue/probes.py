"""Interpolation at points in dense form: each point's element dofs and shape-function weights.

A point's displacement is a weighted sum over the few dofs of its element, so a set of P
points is stored as two small arrays (dofs (P, 2, nb), weights (P, nb)) instead of a
sparse matrix: taking, concatenating, spreading forces and interpolating are O(P nb)
numpy operations with no sparse bookkeeping, which would dominate at the few points a
real-time step adds. :meth:`PointProbes.csr` gives the same rows as a sparse matrix for
the direct solves.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse as sp

from needlesteer.se3 import FloatArray

__all__ = ["HeldLoad", "PointLoad", "PointProbes"]


@dataclass(frozen=True)
class PointProbes:
    """Interpolation at points, stored densely: each point's element dofs and weights.

    A point's displacement is ``u[dofs[p, c]] @ weights[p]`` for component c (0: x, 1: y,
    2: z in 3D): the element's shape functions at the point (barycentric for P1). The same rows as a
    sparse matrix, for the direct solves, come from :meth:`csr`. Dense arrays cost no
    sparse bookkeeping, which dominates at the few points a real-time step adds.

    Attributes
    ----------
    dofs : ndarray of int, shape (P, d, nb)
        d the dimension (2 or 3), nb the element's shape functions.
    weights : ndarray, shape (P, nb)
    n_dofs : int
    """

    dofs: np.ndarray
    weights: FloatArray
    n_dofs: int

    def __len__(self) -> int:
        return int(self.weights.shape[0])

    @property
    def dim(self) -> int:
        """The number of displacement components per point (2 or 3)."""
        return int(self.dofs.shape[1])

    @classmethod
    def empty(cls, n_dofs: int, nb: int, dim: int = 2) -> PointProbes:
        """No points."""
        return cls(np.zeros((0, dim, nb), dtype=np.int64), np.zeros((0, nb)), n_dofs)

    def take(self, index: np.ndarray) -> PointProbes:
        """The probes of some of the points (an index or a mask)."""
        return PointProbes(self.dofs[index], self.weights[index], self.n_dofs)

    def concat(self, *others: PointProbes) -> PointProbes:
        """These points followed by the others'. Probes of different widths (a point's
        element against a patch's dofs, :mod:`needlesteer.tissue.patches`) are padded to
        the widest with their first dof at weight 0."""
        parts = (self, *others)
        width = max(p.weights.shape[1] for p in parts)
        return PointProbes(
            np.concatenate([p.widened(width).dofs for p in parts]),
            np.concatenate([p.widened(width).weights for p in parts]),
            self.n_dofs,
        )

    def widened(self, width: int) -> PointProbes:
        """The same probes on ``width`` >= nb dofs each: padded with the first dof at 0."""
        n, nb = self.weights.shape
        if width == nb:
            return self
        pad = width - nb
        first = self.dofs[:, :, :1] if nb else np.zeros((n, self.dim, 1), dtype=np.int64)
        return PointProbes(
            np.concatenate([self.dofs, np.repeat(first, pad, axis=2)], axis=2),
            np.concatenate([self.weights, np.zeros((n, pad))], axis=1),
            self.n_dofs,
        )

    def csr(self) -> sp.csr_matrix:
        """The sparse rows (dP, N): x components of every point, then the y components
        (then z)."""
        n, nb = self.weights.shape
        d = self.dim
        rows = np.repeat(np.arange(d * n).reshape(d, n).T[:, :, None], nb, axis=2)
        w = np.repeat(self.weights[:, None, :], d, axis=1)
        return sp.csr_matrix(
            (w.ravel(), (rows.ravel(), self.dofs.ravel())), shape=(d * n, self.n_dofs)
        )

    def spread(self, forces: FloatArray) -> tuple[np.ndarray, FloatArray]:
        """Point forces (P, d) as a load on the dofs: (sorted dofs, values)."""
        if not len(self):
            return np.zeros(0, dtype=np.int64), np.zeros(0)
        values = self.weights[:, None, :] * np.asarray(forces, dtype=np.float64)[:, :, None]
        dofs, where = np.unique(self.dofs.ravel(), return_inverse=True)
        summed = np.bincount(where, weights=values.ravel(), minlength=len(dofs))
        return dofs, np.asarray(summed, dtype=np.float64)

    def interpolate(self, u: FloatArray) -> FloatArray:
        """Displacement (P, d) at the points from a full dof vector (N,)."""
        return np.asarray(np.einsum("pcj,pj->pc", u[self.dofs], self.weights))


@dataclass(frozen=True)
class PointLoad:
    """A load on the tissue as forces at probed points, before it is spread on the dofs:
    the shaft's points, and the cut's or the hold's patch while the tip has one.

    The displacement it makes at other points is a product with the points' rows of the
    compliance, which the step keeps (:meth:`~needlesteer.tissue.compliance.Compliance.
    load_displacement`), O(d M) per probed dof instead of O(|load dofs|).

    Attributes
    ----------
    points : PointProbes
    forces : ndarray, shape (M, d)
        N/mm (the tissue model's units).
    extra : PointProbes or None
        One more probe (the cut's patch).
    extra_force : ndarray, shape (d,)
    """

    points: PointProbes
    forces: FloatArray
    extra: PointProbes | None = None
    extra_force: FloatArray | None = None

    @cached_property
    def on_dofs(self) -> tuple[np.ndarray, FloatArray]:
        """The load on the dofs: (sorted dofs, values), as :meth:`PointProbes.spread`;
        spread when first asked for (a step needs it only for the full field)."""
        if self.extra is None or self.extra_force is None:
            return self.points.spread(self.forces)
        both = self.points.concat(self.extra)
        return both.spread(np.vstack([self.forces, self.extra_force[None, :]]))


class HeldLoad:
    """What holds a load on the tissue, on its dofs (``on_dofs``) or as point forces
    (``load_forces``, spread once, when first asked for): the load's :attr:`load_dofs` and
    :attr:`load` either way. A mixin of frozen dataclasses that have both fields."""

    on_dofs: tuple[np.ndarray, FloatArray] | None
    load_forces: PointLoad | None

    @property
    def load_dofs(self) -> np.ndarray:
        """The dofs the load is on (sorted)."""
        return self._on_dofs()[0]

    @property
    def load(self) -> FloatArray:
        """The load's values on :attr:`load_dofs`, N/mm."""
        return self._on_dofs()[1]

    def _on_dofs(self) -> tuple[np.ndarray, FloatArray]:
        """The load on its dofs, or none (new empty arrays: a caller may write into what
        it is given)."""
        if self.load_forces is not None:
            return self.load_forces.on_dofs
        if self.on_dofs is None:
            return np.zeros(0, dtype=np.int64), np.zeros(0)
        return self.on_dofs
