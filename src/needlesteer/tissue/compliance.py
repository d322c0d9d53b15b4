"""The compliance: a lazily computed, cached block of K^-1 over the dofs the needle touches.

:class:`Compliance` holds ``K^-1[S, S]`` for a growing set S (the markers' dofs and every
dof a constraint or force has touched), one batched column solve per new dof, and gives
the real-time step its dense blocks ``P_a K^-1 P_b^T`` between probe sets. Memory: |S|^2
floats, independent of the mesh.

A block between probe sets is read from the kept rows of its column probes: each probe
b's row ``P_b K^-1`` over the cached dofs, weighed once (O(d nb |S|)) and kept by the
probe's content, so that a step asks only for the new probes' rows. The block is then
the kept rows gathered at a's dofs and weighed, O(Pa Pb d^2 nb). A step of the needle
lays at most one or two shaft points and cuts at one new point: its block against the M
points on the shaft costs O(M d^2 nb) and the new shaft points' rows, where the cut's own
row (O(d nb |S|), the step's largest cost before) is never formed. The rows of a probe
are the same bits however large the block was when they were weighed.

History. An entry ``K^-1[i, j]`` of the block comes from the solve of whichever of i and j
joined the set later, and a column's bits depend on the batch it was solved in: solves of
the same matrix agree to rounding, not to the bit (K^-1 is symmetric, its computed
columns are not quite). So the block is a function of the order and the batches the dofs
joined in, its *history* (:attr:`Compliance.history`), and a run gives the same bits as
another only where both built the block by the same history. A block restored from a
cache (:meth:`Compliance.restore`) therefore holds its batches *ahead* of the run: each
is revealed when the run asks for exactly that batch next, as the run that computed it
did; the first batch asked for that is not the next one ends the replay, and the run
computes from there as a cold run would (what followed in the restored history belongs
to another run). A run then gives the same bits from a cold start, from its own cache
and from a cache another command left, which is what makes its output files the same.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from needlesteer.se3 import FloatArray
from needlesteer.tissue.probes import PointLoad, PointProbes

if TYPE_CHECKING:
    from needlesteer.tissue.fe import ElasticModel

__all__ = ["BATCH_BYTES", "CHUNK", "ROWS_BYTES", "Compliance"]

BATCH_BYTES = 64 * 2**20
"""The memory a batch of full columns may take (N x batch floats)."""

GROWTH_ROOM = 64
"""The fewest spare dofs the block's buffer keeps when it grows (it keeps an eighth of its
size where that is more)."""

CHUNK = 256
"""The columns a probe's rows are weighed in at a time (:meth:`Compliance._weighed`)."""

ROWS_BYTES = 256 * 2**20
"""The memory the kept probe rows may take; past it they are dropped (and weighed again
when asked for: the same bits)."""

_RECENT = 4
"""Probe sets whose slots the kept rows remember (a step asks for the same few again)."""


class Compliance:
    """Lazily computed, cached block of K^-1 over a growing set of dofs.

    The set holds the watched dofs (markers) and every dof a constraint or force has
    touched. Adding a dof costs one column solve; because K^-1 is symmetric that column
    is also the new dof's row against every cached dof, so the cached block is always the
    full square ``K^-1[S, S]``. Memory: |S|^2 floats (up to 1.27 |S|^2 with the room it
    grows into), independent of the mesh size.

    Parameters
    ----------
    model : ElasticModel
    watch_dofs : array of int
        Dofs whose displacement is always wanted (the markers' dofs).
    """

    cacheable = True
    """Its block is what a cold run of its model computes (by the same history), and so
    may be written to the model's cache entry."""

    def __init__(self, model: ElasticModel, watch_dofs: np.ndarray):
        self.model = model
        self._pos = np.full(model.n_dofs, -1, dtype=np.int64)  # dof -> place in the block
        self._dofs = np.zeros(0, dtype=np.int64)
        self._buf = np.zeros((0, 0))  # capacity grows by an eighth; the block is its corner
        self.n_solves = 0  # columns solved since the compliance was made
        self._kept = _KeptRows(model.dim)
        self._batches: list[int] = []  # the sizes of the batches S joined in, in order
        self._ahead: list[np.ndarray] = []  # restored batches not asked for yet
        self.ensure(np.asarray(watch_dofs, dtype=np.int64))

    @property
    def size(self) -> int:
        """Number of dofs in the cached block."""
        return len(self._dofs)

    @property
    def history(self) -> tuple[int, ...]:
        """The sizes of the batches the cached dofs joined in, in order (the block's
        order): two blocks of the same history hold the same bits."""
        return tuple(self._batches)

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
        n0, k = len(self._dofs), len(new)
        if self._ahead and self._replayed(new):
            return
        self.n_solves += k
        self._batches.append(k)
        dofs_all = np.concatenate([self._dofs, new])
        if n0 + k > len(self._buf):  # amortised growth: a step adding a few dofs copies nothing
            # room of an eighth (not a half: a 16k block grown by half took 4.8 GB more, for
            # the few columns a step adds after the prefetch), and at least a few steps' worth
            buf = np.empty((n0 + k + max(GROWTH_ROOM, (n0 + k) // 8),) * 2)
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

    def _replayed(self, new: np.ndarray) -> bool:
        """Reveal the next restored batch if it is ``new`` (its columns are already in
        the buffer, where a cold run would have put them); else end the replay."""
        if not np.array_equal(self._ahead[0], new):
            self._ahead = []  # another history from here: its columns are overwritten
            return False
        n0 = len(self._dofs)
        self._dofs = np.concatenate([self._dofs, new])
        self._pos[new] = n0 + np.arange(len(new))
        self._batches.append(len(new))
        self._ahead.pop(0)
        return True

    def _n_held(self) -> int:
        """The dofs the buffer holds columns of: the cached ones and those ahead."""
        return len(self._dofs) + sum(len(a) for a in self._ahead)

    def copy(self) -> Compliance:
        """A compliance of the same model holding a copy of this block and history
        (the batches ahead too): what either computes next is its own. Cost: one copy of
        the |S|^2 block."""
        new = Compliance.__new__(Compliance)
        new.model = self.model
        new._pos = self._pos.copy()
        new._dofs = self._dofs.copy()
        n = self._n_held()
        new._buf = self._buf[:n, :n].copy()
        new.n_solves = 0
        new._kept = _KeptRows(self.model.dim)
        new._batches = list(self._batches)
        new._ahead = [a.copy() for a in self._ahead]
        return new

    def held(self) -> tuple[np.ndarray, np.ndarray]:
        """The dofs and history :meth:`export` would give, without copying the block."""
        dofs = np.concatenate([self._dofs, *self._ahead])
        sizes = self._batches + [len(a) for a in self._ahead]
        return dofs, np.array(sizes, dtype=np.int64)

    def export(self) -> tuple[np.ndarray, FloatArray, np.ndarray]:
        """The dofs (S,), block (S, S) and history (batch sizes) to save: the cached
        ones and, after them, those still ahead of a replay."""
        n = self._n_held()
        dofs, sizes = self.held()
        return dofs, self._buf[:n, :n].copy(), sizes

    def restore(
        self, dofs: np.ndarray, block: FloatArray, history: np.ndarray, copy: bool = True
    ) -> bool:
        """Take a saved block (of the same model: the caller checks that) whose history
        begins with this one's: the batches that follow are ahead, each revealed when
        asked for in turn. False (nothing changed) if the histories part before this
        one's end (the saved bits are then not what this compliance would compute).
        ``history`` (the batch sizes) must add up to the dofs, each batch sorted;
        ``copy=False`` keeps ``block`` itself (a float64 array no one else holds: one just
        read from a file), not a copy of it."""
        saved = _split(np.asarray(dofs, dtype=np.int64), np.asarray(history, dtype=np.int64))
        mine = _split(self._dofs, np.asarray(self._batches, dtype=np.int64))
        if len(mine) > len(saved) or any(
            not np.array_equal(a, b) for a, b in zip(mine, saved, strict=False)
        ):
            return False
        self._ahead = [a.copy() for a in saved[len(mine) :]]
        self._buf = np.array(block, dtype=np.float64) if copy else np.asarray(block, np.float64)
        self._kept.clear()
        return True

    def _rows(self, a: PointProbes, cols: np.ndarray) -> FloatArray:
        """``P_a K^-1`` at the block's columns ``cols`` (places), (d Pa, len(cols)), rows x0,
        y0, (z0,) x1, ...: only those columns are gathered, whatever the cache holds."""
        self.ensure(a.dofs.ravel())
        n, nb = a.weights.shape
        d = a.dim
        places = self._pos[a.dofs.ravel()]
        rows = self._gathered(places, cols).reshape(n, d, nb, -1)
        return np.einsum("pcjs,pj->pcs", rows, a.weights).reshape(d * n, -1)

    def cross_points(self, a: PointProbes, *bs: PointProbes) -> FloatArray:
        """Dense ``P_a K^-1 P_b^T`` (d Pa, d Pb) for each b, side by side, rows and columns
        x0, y0, (z0,) x1, ...: b's kept rows (weighed for the probes that have none yet)
        gathered at a's dofs. Cost: O(Pa Pb d^2 nb), and O(d nb |S|) for each new b probe.
        """
        d, r = a.dim, a.dim * len(a)
        flat = np.concatenate([b.dofs.ravel() for b in bs]) if bs else np.zeros(0, np.int64)
        if not r or not len(flat):
            return np.zeros((r, sum(a.dim * len(b) for b in bs)))
        self.ensure(np.concatenate([a.dofs.ravel(), flat]))
        places = self._pos[a.dofs].ravel()  # (Pa d nb,)
        out = []
        for b in bs:
            if not len(b):
                out.append(np.zeros((r, 0)))
                continue
            rows = self._kept.rows(self, b)  # (d Pb,) rows of the kept block
            pool = self._kept.pool
            g = np.take(pool.ravel(), rows[:, None] * pool.shape[1] + places[None, :])
            g = g.reshape(len(b), d, len(a), d, -1)
            out.append(np.einsum("qepcj,pj->pcqe", g, a.weights).reshape(r, -1))
        return np.hstack(out)

    def self_block(self, a: PointProbes) -> FloatArray:
        """Dense ``P_a K^-1 P_a^T`` (d Pa, d Pa) from a's dofs alone (for probes asked for
        once, whose rows are not worth keeping). Cost: O((Pa d nb)^2)."""
        self.ensure(a.dofs.ravel())
        return self._gathered_block(a, a)

    def _gathered_block(self, a: PointProbes, b: PointProbes) -> FloatArray:
        """Dense ``P_a K^-1 P_b^T`` (d Pa, d Pb) gathered at both probes' (cached) dofs."""
        g = self._gathered(self._pos[a.dofs].ravel(), self._pos[b.dofs].ravel())
        (n, nb), (m, mb), d = a.weights.shape, b.weights.shape, a.dim
        g = g.reshape(n, d, nb, m, d, mb)
        return np.einsum("pcjqek,pj,qk->pcqe", g, a.weights, b.weights).reshape(d * n, d * m)

    def load_displacement(self, a: PointProbes, load: PointLoad) -> FloatArray:
        """Displacement (Pa, d) at points under a load of point forces: the load's points'
        kept rows gathered at a's dofs, and the extra probe's block with a. The same as
        :meth:`displacement` of the load spread on its dofs, to rounding. Cost:
        O(Pa d nb (d M + d nb_extra)) for M points, not O(Pa d nb |load dofs|)."""
        dofs = [load.points.dofs.ravel()] + (
            [] if load.extra is None else [load.extra.dofs.ravel()]
        )
        self.ensure(np.concatenate(dofs))  # as the load's dofs are, before a's
        self.ensure(a.dofs.ravel())
        u = self.cross_points(a, load.points) @ load.forces.ravel()
        if load.extra is not None and load.extra_force is not None:
            u = u + self._gathered_block(a, load.extra) @ load.extra_force
        return u.reshape(-1, a.dim)

    def _gathered(self, rows: np.ndarray, cols: np.ndarray) -> FloatArray:
        """The block's entries (len(rows), len(cols)) at places ``rows`` x ``cols``: one
        take of the buffer's flat entries (taking whole rows first copies the buffer's
        width, the block's and its spare room, for each row)."""
        flat = rows[:, None] * self._buf.shape[1] + cols[None, :]
        return np.take(self._buf.ravel(), flat)

    def _weighed(self, dofs: np.ndarray, weights: FloatArray, start: int) -> FloatArray:
        """One probe's rows ``P K^-1`` (d, |S| - start) at the block's columns from
        ``start`` (a multiple of :data:`CHUNK`) on: the probe's rows of the block weighed
        in chunks of :data:`CHUNK` columns, each chunk one product of the same shape, so
        that a column's bits never depend on the block's size."""
        n, (d, k) = self.size, dofs.shape
        g = self._block[self._pos[dofs].ravel(), start:]
        out = np.empty((d, n - start))
        chunk = np.zeros((d, k, CHUNK))
        for c0 in range(0, n - start, CHUNK):
            c1 = min(c0 + CHUNK, n - start)
            chunk[:, :, : c1 - c0] = g[:, c0:c1].reshape(d, k, -1)
            chunk[:, :, c1 - c0 :] = 0.0
            out[:, c0:c1] = np.matmul(weights[None, None, :], chunk)[:, 0, : c1 - c0]
        return out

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


def _split(dofs: np.ndarray, sizes: np.ndarray) -> list[np.ndarray]:
    """The batches (views of ``dofs``) of a history's batch ``sizes``."""
    return np.split(dofs, np.cumsum(sizes)[:-1]) if len(sizes) else []


class _KeptRows:
    """Probes' rows ``P K^-1`` over a compliance's cached dofs, found by the probe's content.

    A pool of rows, d per probe (x, y, (z)), each filled up to its own width and widened
    when the block has grown; a probe is its dofs and weights without the padding of
    :meth:`~needlesteer.tissue.probes.PointProbes.widened` (trailing zero weights), so
    the same probe padded to another width finds its rows. Past :data:`ROWS_BYTES` the
    pool is emptied and refilled as asked for.
    """

    def __init__(self, dim: int):
        self.dim = dim
        self.clear()

    def clear(self) -> None:
        """Drop every kept row (they are weighed again as asked for, to the same bits)."""
        self.slots: dict[bytes, int] = {}
        self.probes: list[tuple[np.ndarray, FloatArray]] = []  # each slot's dofs, weights
        self.pool = np.zeros((0, 0))
        self.filled = np.zeros(0, dtype=np.int64)  # each slot's columns weighed so far
        self._recent: list[tuple[PointProbes, np.ndarray]] = []  # probe sets met, their slots

    def rows(self, c: Compliance, b: PointProbes) -> np.ndarray:
        """The pool's rows (d Pb,) of b's probes, x0, y0, (z0,), x1, ...: weighed for the
        probes met for the first time, widened for those weighed on a smaller block."""
        d, n = self.dim, c.size
        if (len(self.probes) + len(b)) * d * max(n, self.pool.shape[1]) * 8 > ROWS_BYTES:
            self.clear()
        w = b.weights
        slots = np.empty(len(b), dtype=np.int64)
        known = self._known(b, slots)
        ends = w.shape[1] - np.argmax(w[known:, ::-1] != 0.0, axis=1)
        ends[~w[known:].any(axis=1)] = 0
        for i, k in enumerate(ends.tolist(), start=known):
            dofs, wk = b.dofs[i, :, :k], w[i, :k]
            key = dofs.tobytes() + wk.tobytes()
            slot = self.slots.get(key)
            if slot is None:
                slot = self.slots[key] = len(self.probes)
                self.probes.append((np.ascontiguousarray(dofs), wk.copy()))
            slots[i] = slot
        self._recent = [(b, slots), *self._recent[: _RECENT - 1]]
        self._fill(c, slots)
        return (d * slots[:, None] + np.arange(d)).ravel()

    def _known(self, b: PointProbes, slots: np.ndarray) -> int:
        """How many of b's first probes are those of a probe set met lately (the same
        object, or one b begins with: the last step's points, the markers), their slots
        written to ``slots``: the slots their content would find, without the look-up."""
        for seen, seen_slots in self._recent:
            n = len(seen)
            if seen is b or (
                n <= len(b)
                and seen.dofs.shape[1:] == b.dofs.shape[1:]
                and np.array_equal(seen.weights, b.weights[:n])
                and np.array_equal(seen.dofs, b.dofs[:n])
            ):
                slots[:n] = seen_slots
                return n
        return 0

    def _fill(self, c: Compliance, slots: np.ndarray) -> None:
        """Weigh the slots' rows up to the block's size (from the chunk each stopped in)."""
        d, n = self.dim, c.size
        (rows, cols), needed = self.pool.shape, d * len(self.probes)
        if needed > rows or n > cols:  # amortised growth, as the block's
            grown = np.zeros(
                (rows if needed <= rows else max(needed, 3 * rows // 2),
                 cols if n <= cols else max(n, 3 * cols // 2))
            )  # fmt: skip
            grown[:rows, :cols] = self.pool
            self.pool = grown
        if len(self.filled) < len(self.probes):
            new = np.zeros(len(self.probes) - len(self.filled), dtype=np.int64)
            self.filled = np.concatenate([self.filled, new])
        for slot in np.unique(slots[self.filled[slots] < n]).tolist():
            start = int(self.filled[slot]) // CHUNK * CHUNK
            dofs, w = self.probes[slot]
            self.pool[d * slot : d * slot + d, start:n] = c._weighed(dofs, w, start)
            self.filled[slot] = n
