"""The tissue's displacement field at recorded snapshots, for drawing its motion.

A run of the tissue records, about once a second, a snapshot ``(frame index, load dofs,
load)``: the needle's load on the mesh at that frame, which is all that is needed to
recover the whole field. :func:`snapshot_fields` solves for each snapshot's field (one
sparse solve of the factorised stiffness per snapshot, :meth:`TissueModel.field`) and keeps
its displacement at the mesh vertices. Cost: S sparse solves for S snapshots, memory
O(S V) for V vertices. The figures draw the result; they compute nothing.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from needlesteer.se3 import FloatArray

if TYPE_CHECKING:
    from needlesteer.tissue.model import TissueModel

__all__ = ["Snapshot", "SnapshotFields", "snapshot_fields"]

Snapshot = tuple[int, np.ndarray, FloatArray]
"""(frame index, load dofs (L,) int, load (L,) N) of one recorded tissue state."""


@dataclass(frozen=True)
class SnapshotFields:
    """The mesh and its vertex displacements at each snapshot of a run.

    Attributes
    ----------
    points_mm : ndarray, shape (V, 2)
        The mesh vertices at rest, mm.
    triangles : ndarray of int, shape (E, 3)
        The mesh's triangles, by vertex index.
    frame_index : ndarray of int, shape (S,)
        The run's frame of each snapshot.
    displacements_mm : ndarray, shape (S, V, 2)
        Each vertex's displacement at each snapshot, mm.
    """

    points_mm: FloatArray
    triangles: np.ndarray
    frame_index: np.ndarray
    displacements_mm: FloatArray

    def __len__(self) -> int:
        return len(self.frame_index)

    @property
    def peak_mm(self) -> float:
        """The largest vertex displacement magnitude over all snapshots, mm; 0 without any.

        Examples
        --------
        >>> u = np.array([[[3.0, 4.0]], [[0.0, 1.0]]])
        >>> SnapshotFields(np.zeros((1, 2)), np.zeros((0, 3), int), np.arange(2), u).peak_mm
        5.0
        """
        return max(
            (float(np.linalg.norm(u, axis=1).max()) for u in self.displacements_mm), default=0.0
        )


def snapshot_fields(model: TissueModel, snapshots: Sequence[Snapshot]) -> SnapshotFields:
    """The model's vertex displacements under each snapshot's load.

    Parameters
    ----------
    model : TissueModel
        The tissue the snapshots were recorded in (the world's model, for a closed loop).
    snapshots : sequence of (int, ndarray, ndarray)
        ``(frame index, load dofs, load)`` each, as :class:`ClosedLoopRun.snapshots` holds.

    Returns
    -------
    SnapshotFields
        One field per snapshot, in their order.
    """
    points = np.asarray(model.mesh.p.T)
    fields = [model.vertex_displacements(model.field(dofs, load)) for _, dofs, load in snapshots]
    return SnapshotFields(
        points_mm=points,
        triangles=np.asarray(model.mesh.t.T),
        frame_index=np.array([index for index, _, _ in snapshots], dtype=int),
        displacements_mm=np.array(fields, dtype=np.float64).reshape(len(fields), len(points), 2),
    )
