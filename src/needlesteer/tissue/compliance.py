"""The compliance: a lazily computed, cached block of K^-1 over the dofs the needle touches.

:class:`Compliance` holds ``K^-1[S, S]`` for a growing set S (the markers' dofs and every
dof a constraint or force has touched), one batched column solve per new dof, and gives
the real-time step its dense blocks ``P_a K^-1 P_b^T`` between probe sets. Cost of a
block: O(Pa nb Pb nb) for point probes of nb dofs; a patch probe's rows are weighed over
the block's width first, O(Pa nb |S| + Pa Pb nb). Memory: |S|^2 floats, independent of
the mesh.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from needlesteer.se3 import FloatArray
from needlesteer.tissue.probes import PointProbes

if TYPE_CHECKING:
    from needlesteer.tissue.fe import ElasticModel

__all__ = ["BATCH_BYTES", "Compliance"]

BATCH_BYTES = 64 * 2**20
"""The memory a batch of full columns may take (N x batch floats)."""


class Compliance:
    """Lazily computed, cached block of K^-1 over a growing set of dofs.

    The set holds the watched dofs (markers) and every dof a constraint or force has
    touched. Adding a dof costs one column solve; because K^-1 is symmetric that column
    is also the new dof's row against every cached dof, so the cached block is always the
    full square ``K^-1[S, S]``. Memory: |S|^2 floats (up to 2.25 |S|^2 with the room it
    grows into), independent of the mesh size.

    Parameters
    ----------
    model : ElasticModel
    watch_dofs : array of int
        Dofs whose displacement is always wanted (the markers' dofs).
    """

    def __init__(self, model: ElasticModel, watch_dofs: np.ndarray):
        self.model = model
        self._pos = np.full(model.n_dofs, -1, dtype=np.int64)  # dof -> place in the block
        self._dofs = np.zeros(0, dtype=np.int64)
        self._buf = np.zeros((0, 0))  # capacity grows by half; the block is its corner
        self.n_solves = 0
        self._element_nodes = model.basis.element_dofs.shape[0] // model.dim
        self.ensure(np.asarray(watch_dofs, dtype=np.int64))

    @property
    def size(self) -> int:
        """Number of dofs in the cached block."""
        return len(self._dofs)

    @property
    def _block(self) -> FloatArray:
        """The cached block ``K^-1[S, S]``: the used corner of the buffer (a view)."""
        n = len(self._dofs)
        return self._buf[:n, :n]

    def ensure(self, dofs: np.ndarray) -> None:
        """Add the dofs that are not cached yet (one batched column solve)."""
        dofs = np.asarray(dofs, dtype=np.int64)
        missing = self._pos[dofs] < 0
        if not missing.any():
            return
        new = np.unique(dofs[missing])
        self.n_solves += len(new)
        n0, k = len(self._dofs), len(new)
        dofs_all = np.concatenate([self._dofs, new])
        if n0 + k > len(self._buf):  # amortised growth: a step adding a few dofs copies nothing
            buf = np.empty((max(n0 + k, 3 * len(self._buf) // 2),) * 2)
            buf[:n0, :n0] = self._block
            self._buf = buf
        C = self._buf[: n0 + k, : n0 + k]
        # full columns only a batch at a time (N x batch floats), keeping the rows we need
        batch = max(1, BATCH_BYTES // (8 * self.model.n_dofs))
        for start in range(0, k, batch):
            part = new[start : start + batch]
            C[:, n0 + start : n0 + start + len(part)] = self.model.free_solve_columns(part)[
                dofs_all
            ]
        C[n0:, :n0] = C[:n0, n0:].T
        self._dofs = dofs_all
        self._pos[new] = n0 + np.arange(k)

    def copy(self) -> Compliance:
        """A compliance of the same model holding a copy of this block: what either
        computes next is its own. Cost: one copy of the |S|^2 block."""
        new = Compliance.__new__(Compliance)
        new.model = self.model
        new._pos = self._pos.copy()
        new._dofs = self._dofs.copy()
        new._buf = self._block.copy()
        new.n_solves = 0
        new._element_nodes = self._element_nodes
        return new

    def export(self) -> tuple[np.ndarray, FloatArray]:
        """The cached dofs (S,) and block (S, S), to save."""
        return self._dofs.copy(), self._block.copy()

    def restore(self, dofs: np.ndarray, block: FloatArray) -> None:
        """Replace the cache by a saved one (of the same model: the caller checks that)."""
        self._dofs = np.asarray(dofs, dtype=np.int64).copy()
        self._buf = np.asarray(block, dtype=np.float64).copy()
        self._pos[:] = -1
        self._pos[self._dofs] = np.arange(len(self._dofs))

    def _rows(self, a: PointProbes, cols: np.ndarray) -> FloatArray:
        """``P_a K^-1`` at the block's columns ``cols`` (places), (d Pa, len(cols)), rows x0,
        y0, (z0,) x1, ...: only those columns are gathered, whatever the cache holds."""
        self.ensure(a.dofs.ravel())
        n, nb = a.weights.shape
        d = a.dim
        places = self._pos[a.dofs.ravel()]
        if nb > self._element_nodes:
            # a's probes are patches (wider than one element) and b's columns repeated:
            # weigh a's rows over the block's whole width first, then gather (half the time
            # of a 3D step; point probes keep the order below, as fast for them). Only the
            # probes decide the order, never the cache's size: the same step gives the
            # same bits whatever was cached before it (each column's sum is over nb alone)
            # (rows of the used corner only: a take of the buffer's rows copies its spare
            # room too, and the slice of them is copied again by the reshape)
            full = self._block[places].reshape(n, d, nb, -1)
            weighed = np.matmul(a.weights[:, None, None, :], full).reshape(d * n, -1)
            return np.take(weighed, cols, axis=1)
        # rows, then columns: two takes cost a third of one np.ix_ gather
        rows = np.take(np.take(self._buf, places, axis=0), cols, axis=1)
        rows = rows.reshape(n, d, nb, -1)
        return np.einsum("pcjs,pj->pcs", rows, a.weights).reshape(d * n, -1)

    def cross_points(self, a: PointProbes, *bs: PointProbes) -> FloatArray:
        """Dense ``P_a K^-1 P_b^T`` (d Pa, d Pb) for each b, side by side, rows and columns
        x0, y0, (z0,) x1, ...; a's rows gathered once for all. Cost: O(Pa nb Pb nb)."""
        r = a.dim * len(a)
        flat = np.concatenate([b.dofs.ravel() for b in bs]) if bs else np.zeros(0, np.int64)
        if not r or not len(flat):
            return np.zeros((r, sum(a.dim * len(b) for b in bs)))
        self.ensure(flat)
        at = np.cumsum([b.dofs.size for b in bs])[:-1]
        rows = np.split(self._rows(a, self._pos[flat]), at, axis=1)
        return np.hstack(
            [
                np.einsum("rqcj,qj->rqc", g.reshape(r, *b.dofs.shape), b.weights).reshape(r, -1)
                for g, b in zip(rows, bs, strict=True)
            ]
        )

    def displacement(self, a: PointProbes, dofs: np.ndarray, load: FloatArray) -> FloatArray:
        """Displacement (Pa, d) at points under a load (dofs, values) on cached dofs."""
        if not len(dofs):
            return np.zeros((len(a), a.dim))
        self.ensure(dofs)
        return (self._rows(a, self._pos[dofs]) @ load).reshape(-1, a.dim)

    def block(self, rows: np.ndarray, cols: np.ndarray) -> FloatArray:
        """Dense ``K^-1[rows, cols]`` (fixed dofs give zeros)."""
        rows = np.asarray(rows, dtype=np.int64)
        cols = np.asarray(cols, dtype=np.int64)
        self.ensure(np.concatenate([rows, cols]))
        return self._block[np.ix_(self._pos[rows], self._pos[cols])]
