"""The structures of real shape as models for 3D Slicer and ParaView, where the plan leaves them.

``needlesteer plan`` writes one ``structure-NAME.vtp`` per structure (the name with every
character other than a letter, a digit, ``-`` or ``_`` turned into ``_``, and a number
added where two names would give one file): a triangle
surface as VTK XML PolyData (:func:`~needlesteer.io.slicer_files.polydata_text`, its
``SPACE`` field saying the scenario's ``frame``, which 3D Slicer reads; meshio writes no
PolyData and no such field), in world coordinates (mm), where the
plan's insertion leaves the structure (the dynamic planner's tissue model moves it; the
static planner holds it still):

- a tube: rings of 16 points about its centre line, every millimetre or closer along each
  cone, the radius interpolated between the ends (open at its two ends);
- a label: the faces of its voxels that border voxels outside it (a closed surface of
  squares, each two triangles), each point moved by the displacement of the label's box
  there (:class:`~needlesteer.anatomy.moving.Deformed`);
- a surface: its own triangles, moved likewise.

Cost: O(L) for a tube of centre line length L, O(F) for a label's F border faces or a
surface's F triangles.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from needlesteer.anatomy import LabelStructure, Structure, Surface, Tube
from needlesteer.anatomy.moving import box_displacement, moved
from needlesteer.io.slicer_files import polydata_text
from needlesteer.output import write_text_atomic
from needlesteer.se3 import FloatArray

__all__ = ["model_file_names", "structure_mesh", "write_structure_models"]

_RING = 16


def model_file_names(names: Sequence[str]) -> list[str]:
    """The files the structures' models are written to (a number added where two names
    would give one file).

    >>> model_file_names(["portal vein (left)", "a b", "a_b"])
    ['structure-portal_vein__left_.vtp', 'structure-a_b.vtp', 'structure-a_b-3.vtp']
    """
    out: list[str] = []
    for k, name in enumerate(names):
        stem = "structure-" + re.sub(r"[^A-Za-z0-9_-]", "_", name)
        out.append(f"{stem}.vtp" if f"{stem}.vtp" not in out else f"{stem}-{k + 1}.vtp")
    return out


def _tube_mesh(tube: Tube) -> tuple[FloatArray, np.ndarray]:
    points: list[FloatArray] = []
    triangles: list[np.ndarray] = []
    angle = np.linspace(0.0, 2.0 * np.pi, _RING, endpoint=False)
    for i in range(len(tube.points_mm) - 1):
        a, b = tube.points_mm[i], tube.points_mm[i + 1]
        axis = b - a
        length = float(np.linalg.norm(axis))
        if length == 0.0:
            continue
        axis = axis / length
        helper = np.eye(3)[int(np.argmin(np.abs(axis)))]
        u = np.cross(axis, helper)
        u /= np.linalg.norm(u)
        v = np.cross(axis, u)
        t = np.linspace(0.0, 1.0, max(2, int(np.ceil(length)) + 1))
        r = tube.radii_mm[i] + t * (tube.radii_mm[i + 1] - tube.radii_mm[i])
        centre = a + t[:, None] * (b - a)
        ring = np.cos(angle)[None, :, None] * u + np.sin(angle)[None, :, None] * v
        base = int(sum(len(p) for p in points))
        points.append((centre[:, None] + r[:, None, None] * ring).reshape(-1, 3))
        k = np.arange(len(t) - 1)[:, None] * _RING
        j = np.arange(_RING)[None, :]
        p00, p01 = base + k + j, base + k + (j + 1) % _RING
        p10, p11 = p00 + _RING, p01 + _RING
        triangles += [
            np.stack([p00, p10, p11], -1).reshape(-1, 3),
            np.stack([p00, p11, p01], -1).reshape(-1, 3),
        ]
    return np.vstack(points), np.vstack(triangles)


def _label_mesh(label: LabelStructure) -> tuple[FloatArray, np.ndarray]:
    inside = np.pad(label.field.values < 0.0, 1)
    corners, quads = [], 0
    for axis in range(3):
        for step in (-1, 1):
            neighbour = np.roll(inside, -step, axis=axis)
            ijk = np.argwhere(inside & ~neighbour).astype(np.float64) - 1.0  # unpadded
            if not len(ijk):
                continue
            others = [a for a in range(3) if a != axis]
            square = np.zeros((4, 3))
            square[:, axis] = 0.5 * step
            square[:, others[0]] = [-0.5, 0.5, 0.5, -0.5]
            square[:, others[1]] = [-0.5, -0.5, 0.5, 0.5]
            corners.append((ijk[:, None, :] + square[None]).reshape(-1, 3))
            quads += len(ijk)
    ijk_corners = np.vstack(corners)
    a = label.field.ijk_to_world
    world = ijk_corners @ a[:3, :3].T + a[:3, 3]
    q = 4 * np.arange(quads)[:, None]
    triangles = np.vstack([q + np.array([0, 1, 2]), q + np.array([0, 2, 3])])
    return world, triangles


def structure_mesh(structure: Structure) -> tuple[FloatArray, np.ndarray]:
    """A structure's triangle surface: points (P, 3), mm, and triangles (T, 3)."""
    if isinstance(structure, Tube):
        return _tube_mesh(structure)
    if isinstance(structure, LabelStructure):
        return _label_mesh(structure)
    assert isinstance(structure, Surface)
    return np.asarray(structure.vertices_mm), np.asarray(structure.faces)


def write_structure_models(
    out: Path,
    structures: Sequence[Structure],
    tracking_now: Sequence[FloatArray],
    tracking_rest: Sequence[FloatArray],
    frame: str = "RAS",
) -> list[str]:
    """Write each structure's model, its tracking points at ``tracking_now`` (their rest
    positions ``tracking_rest``), atomically into ``out``, in ``frame``; the paths."""
    written = []
    files = model_file_names([s.name for s in structures])
    for s, now, rest, file in zip(structures, tracking_now, tracking_rest, files, strict=True):
        if isinstance(s, Tube):
            bent = moved(s, now, rest)
            assert isinstance(bent, Tube)
            points, triangles = structure_mesh(bent)
        else:  # each point moved by the box's displacement there
            points, triangles = structure_mesh(s)
            points = points + box_displacement(points, rest, now)
        path = out / file
        write_text_atomic(path, polydata_text(points, triangles=triangles, frame=frame))
        written.append(str(path))
    return written
