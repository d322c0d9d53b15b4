"""Where a tissue model's needle loads act: on points, or on patches of the needle's size.

:class:`NeedleLoads` is the part of :class:`~needlesteer.tissue.model.TissueModel` that
knows ``InteractionParameters.loads``: the probes of the shaft's constraint points and of
the tip's cut, the entry's indentation rows, and the closed-form compliances added to the
rows of distributed loads (:mod:`needlesteer.tissue.patches` has the rules and the
formulas). With point loads it hands out the points' own probes and zero compliances, so
the model is the paper's to the last bit.

Cost: the element size along the needle once per model (one point location every 0.25 mm
of the straight insertion line); then per patch, its samples' location and merge (see
:mod:`needlesteer.tissue.patches`).
"""

from __future__ import annotations

from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp

from needlesteer.se3 import FloatArray
from needlesteer.tissue.contact import normal_frames
from needlesteer.tissue.patches import (
    PatchKind,
    SubgridCompliance,
    element_sizes_mm,
    merged,
    patch_offsets,
    subgrid_compliance,
)
from needlesteer.tissue.probes import PointProbes

if TYPE_CHECKING:
    from needlesteer.tissue.model import TissueModel

__all__ = ["NeedleLoads"]


class NeedleLoads:
    """A model's needle loads (see the module).

    Parameters
    ----------
    model : TissueModel
        Its mesh, entry, material and interaction are read (at first use).
    radius_mm : float
        The needle's radius, mm.
    """

    def __init__(self, model: TissueModel, radius_mm: float):
        self._model = model
        self.radius_mm = float(radius_mm)
        self.distributed = model.interaction.loads != "point"

    @cached_property
    def needle_element_mm(self) -> float:
        """The size of the elements along the straight insertion line, mm: the median of
        the longest edges (:func:`~needlesteer.tissue.patches.element_sizes_mm`) of the
        elements it crosses every 0.25 mm."""
        m = self._model
        span = float(np.linalg.norm(m.mesh.p.max(axis=1) - m.mesh.p.min(axis=1)))
        line = m.entry_mm + np.arange(0.0, span, 0.25)[:, None] * m.entry_direction
        line = line[m.inside(line)]
        sizes = element_sizes_mm(m.mesh.p, m.mesh.t)
        return float(np.median(sizes[m.elastic.cells(m.clamp(line))]))

    def prefetch_rings(self, radius_mm: float) -> list[tuple[float, float]]:
        """(radius, angle) of the points round the path that the model's ``prefetch``
        locates: in 2D the two sides at ``radius_mm``; in 3D six rays, and with distributed
        loads rings every half element out to ``radius_mm``, points every half element
        round each (a tube wider than the elements, sampled at its rim only, skips some:
        on ``paper-phantom-3d`` 102 columns were left to the steps, now none)."""
        if radius_mm <= 0:
            return []
        if self._model.dim == 2:
            return [(radius_mm, 0.0), (radius_mm, np.pi)]
        if not self.distributed:
            return [(radius_mm, a) for a in np.linspace(0.0, 2.0 * np.pi, 7)[:-1]]
        half = 0.5 * self.needle_element_mm
        radii = np.linspace(0.0, radius_mm, int(np.ceil(radius_mm / half)) + 1)[1:]
        return [
            (float(r), float(a))
            for r in radii
            for a in np.linspace(0.0, 2.0 * np.pi, max(6, int(np.ceil(2 * np.pi * r / half))) + 1)[
                :-1
            ]
        ]

    @cached_property
    def patch_radius_mm(self) -> float:
        """The radius of the needle's load patches (half their width across the needle in
        2D), mm: the needle's own, or half the elements' size along it where the mesh
        cannot resolve the needle (:mod:`~needlesteer.tissue.patches`)."""
        return max(self.radius_mm, 0.5 * self.needle_element_mm)

    @cached_property
    def subgrid(self) -> SubgridCompliance:
        """The closed-form compliances of the needle's near field between its radius and
        the patches' (zero with point loads,
        :func:`~needlesteer.tissue.patches.subgrid_compliance`)."""
        if not self.distributed:
            return SubgridCompliance()
        m = self._model
        return subgrid_compliance(
            m.dim,
            1e-3 * m.youngs_modulus_kpa,
            m.poisson_ratio,
            m.plane,
            self.radius_mm,
            self.patch_radius_mm,
            m.interaction.constraint_spacing_mm,
        )

    @cached_property
    def entry_rows(self) -> tuple[sp.csr_matrix, FloatArray, FloatArray]:
        """The entry's indentation rows (d, N), their values per mm of indentation (d,)
        and their compliances (d,): the entry point's components with point loads; with
        distributed loads its patch's mean displacement along the needle and across it,
        with the sub-grid compliance of each (:attr:`subgrid`)."""
        m = self._model
        P, n, d = m.entry_probe, m.entry_direction, m.dim
        c0 = m.constraint_compliance
        if not self.distributed:
            return sp.vstack([P[c] for c in range(d)]).tocsr(), n.copy(), np.full(d, c0)
        dirs = np.vstack([n[None, :], normal_frames(n[None, :])[0]])  # (d, d), rows
        G = sp.csr_matrix(sp.csr_matrix(dirs) @ sp.vstack([P[c] for c in range(d)]))
        sub = self.subgrid
        c = np.array([sub.entry_normal] + [sub.entry_tangential] * (d - 1)) + c0
        return G, np.eye(d)[0], c

    def probes(self, X: FloatArray, t: FloatArray, kind: PatchKind) -> PointProbes:
        """The probes of the needle's loads at material points X (M, d), the needle's unit
        tangents there t (M, d): at the points themselves with ``loads = "point"``, else
        the mean over each point's patch, the needle's cross-section (``"section"``) or one
        constraint spacing of its shaft (``"shaft"``), :mod:`~needlesteer.tissue.patches`."""
        m = self._model
        X = np.asarray(X, dtype=np.float64).reshape(-1, m.dim)
        if not self.distributed or not len(X):
            return m.locate(X)
        h, r = self.needle_element_mm, self.patch_radius_mm
        spacing = m.interaction.constraint_spacing_mm
        t = np.asarray(t, dtype=np.float64).reshape(-1, m.dim)
        offsets, w = patch_offsets(kind, t, r, spacing, h)
        samples = (X[:, None, :] + offsets).reshape(-1, m.dim)
        return merged(m.locate(m.clamp(samples)), [w] * len(X))
