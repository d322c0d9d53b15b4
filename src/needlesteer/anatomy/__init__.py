"""Structures of real shape, to avoid or to reach: tubes, closed surfaces, labels of an image.

Every structure answers one question, its distance from points (a surface distance: 0 on the
surface, negative inside where the structure knows its inside), and states how exact that
answer is (``bound_mm``). The needle's clearance ``d_on`` of the paper's eq. 9 becomes,
for a structure, that distance from the needle inserted so far: the cost's repulsion
(eq. 12) uses it with the structure's own safety margin, and a collision is the needle's
radius or less.

- :class:`~needlesteer.anatomy.tube.Tube`: exact, on the chords between the needle's
  samples too (:mod:`needlesteer.anatomy.tube`);
- :class:`~needlesteer.anatomy.images.LabelStructure`: a label of a label map, its
  distance field interpolated (:mod:`needlesteer.anatomy.field`);
- :class:`~needlesteer.anatomy.surface.Surface`: a closed triangle surface, exact where it
  matters and a field for the planner (:mod:`needlesteer.anatomy.surface`).

Structures that move with the tissue are :mod:`needlesteer.anatomy.moving`.

:func:`prefix_distances` gives the planner the distances of many needles at once at their
samples, the running minimum along each; :func:`polyline_clearance` a lower bound over a
whole polyline, chords included, which is what a plan reports.

Cost: :func:`prefix_distances`, one query per structure of the U N samples (tubes: U N C
chord-cone pairs for C cones); :func:`polyline_clearance`, the chords sampled every
``resolution_mm``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from needlesteer.anatomy.images import AnatomyError, LabelImage, LabelStructure
from needlesteer.anatomy.moving import Deformed, chord_points
from needlesteer.anatomy.surface import Surface
from needlesteer.anatomy.tube import Tube
from needlesteer.se3 import FloatArray

__all__ = [
    "AnatomyError",
    "LabelImage",
    "LabelStructure",
    "Structure",
    "Surface",
    "Tube",
    "polyline_clearance",
    "prefix_distances",
]

Structure = Tube | LabelStructure | Surface


def prefix_distances(structures: Sequence[Structure], points: ArrayLike) -> FloatArray:
    """Distances (U, N, S) from the needles ``points`` (U, N, 3) inserted up to each sample
    to each structure: tubes on the chords (exact), the others at the samples; a running
    minimum along N.

    >>> t = Tube("v", np.array([[0.0, -5, 0], [0.0, 5, 0]]), np.array([1.0, 1.0]))
    >>> line = np.array([[[-4.0, 0, 2], [4.0, 0, 2]]])
    >>> prefix_distances([t], line)[0, :, 0].tolist()
    [3.4721359549995796, 1.0]
    """
    p = np.asarray(points, dtype=np.float64)
    u, n = p.shape[:2]
    out = np.empty((u, n, len(structures)))
    for i, s in enumerate(structures):
        if isinstance(s, Tube):
            d = s.point_distances(p[:, :1])
            if n > 1:
                d = np.concatenate([d, s.chord_distances(p[:, :-1], p[:, 1:])], axis=1)
        else:
            d = s.point_distances(p)
        out[:, :, i] = np.minimum.accumulate(d, axis=1)
    return out


def polyline_clearance(structure: Structure | Deformed, points: ArrayLike) -> float:
    """A lower bound of the distance from the polyline ``points`` (N, 3) to ``structure``,
    its chords included: exact for a tube; otherwise the least value at points every
    ``resolution_mm`` along the chords, less half that spacing (the distance changes by at
    most the distance moved) and the structure's ``bound_mm``.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if isinstance(structure, Tube):
        if len(p) == 1:
            return float(structure.point_distances(p).min())
        return float(structure.chord_distances(p[:-1], p[1:]).min())
    step = structure.resolution_mm
    dense, _ = chord_points(p, step)
    least = float(structure.point_distances(dense).min())
    return least - 0.5 * step - structure.bound_mm
