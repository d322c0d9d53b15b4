"""The needle's loads spread over its physical size: patches, and what the mesh cannot see.

A load at a point of a continuum is singular (the displacement under it grows like
log(1/r) in 2D and 1/r in 3D), so a finite element model that puts the needle's loads on
single material points changes with its mesh without bound: the entry indentation grows
softer at every refinement, and the tissue slips between isolated constraint points.
With ``InteractionParameters.loads = "distributed"`` every needle-tissue load is instead
the mean over a patch:

- the entry indentation and the tip's cut and hold: the needle's cross-section, a disc
  normal to the needle (a segment across it in 2D);
- a constraint point on the shaft: the length of shaft it stands for, one constraint
  spacing: a cylinder round the needle over it (the segment of the axis in 2D, where the
  shaft's contact, a line, needs no width to be finite).

The needle (22G: 0.29 mm radius) is much thinner than the elements a real-time model can
afford (1 mm in 2D, 1.5 to 2.5 mm in 3D), so a patch of its own size would still be a
point to the mesh. A patch is therefore as large as the mesh resolves, ``size = max(r,
h)`` for the needle's radius r and the size h of the elements along the needle (half
widths in 2D), and the local compliance between the needle's own size and the patch's,
which the mesh cannot represent, is added to the patch's constraint rows in closed form:
the difference of the elastic near field's mean displacement over the two sizes (a
sub-grid model, as a well model adds the unresolved flow near a well to a reservoir grid).
In an infinite medium (or a half-space, for the entry), with E, nu, mu the tissue's
moduli, and the self-averages <1/rho> = 16 / (3 pi a) over a disc of radius a, <ln rho> =
ln a over a circle and ln w - 3/2 over a segment of length w:

- entry, 3D (Boussinesq, uniform pressure on a disc): normal rows
  16 (1 - nu^2) / (3 pi^2 E) (1/r - 1/size), tangential rows that times
  (2 - nu) / (2 (1 - nu)) (Cerruti);
- entry, 2D (Flamant): 2 / (pi E') ln(size / r) on every row, E' = E / (1 - nu^2) in
  plane strain, E in plane stress;
- the cut's hold, 3D (Kelvin, a disc normal to the force): (3 - 4 nu) / (3 pi^2 mu
  (1 - nu)) (1/r - 1/size); 2D (plane Kelvin): (3 - 4 nu') / (8 pi mu (1 - nu'))
  ln(size / r), nu' = nu in plane strain, nu / (1 + nu) in plane stress;
- the shaft, 3D (the needle's near field is plane: a line load q = F / L for a spacing
  L): normal rows (3 - 4 nu) / (8 pi mu (1 - nu) L) ln(size / r), the tangential row
  (anti-plane) ln(size / r) / (2 pi mu L); 2D: none.

So the model's response converges to the needle's own as the mesh is refined, and on a
coarse mesh it is what the needle's own size gives, to the accuracy of the near field's
closed form (the tissue's modulus at the needle is the block's: regions of another
modulus are taken to lie off the needle's path). ``benchmarks/convergence.py`` measures
it.

A patch's probe is the weighted mean of the shape functions over the patch, sampled by a
product Gauss rule (Gauss-Legendre along lines and radii, equal steps round a circle) with
at least two samples per element along each of the patch's directions, and merged onto
the distinct dofs the samples touch: its row in the contact problem is the mean
displacement over the patch, to quadrature accuracy.

Cost: one point location per sample (O(Q log n_elements) for Q samples, Q at most 16 in
2D and 64 in 3D) and a sort of the Q nb dofs touched, per patch.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import numpy as np

from needlesteer.se3 import FloatArray
from needlesteer.tissue.contact import normal_frames
from needlesteer.tissue.probes import PointProbes

__all__ = [
    "PatchKind",
    "SubgridCompliance",
    "element_sizes_mm",
    "merged",
    "patch_offsets",
    "patch_samples",
    "subgrid_compliance",
]

PatchKind = Literal["section", "shaft"]
"""The needle's cross-section at a point, or one constraint spacing of its shaft."""


def element_sizes_mm(p: FloatArray, t: np.ndarray) -> FloatArray:
    """Each element's longest edge between vertices, mm (``p`` (d, n) vertices, ``t``
    (k, n_elements) elements, vertices first): the size that sets a patch's samples."""
    d = p.shape[0]
    corners = p[:, t[: d + 1]]  # (d, d+1, n_elements)
    longest = np.zeros(t.shape[1])
    for i in range(d + 1):
        for j in range(i + 1, d + 1):
            longest = np.maximum(longest, np.linalg.norm(corners[:, i] - corners[:, j], axis=0))
    return longest


def _counts(length_mm: float, h_mm: float, lo: int, hi: int) -> int:
    """Samples along a length: two per element of size ``h_mm``, within [lo, hi]."""
    return int(np.clip(np.ceil(2.0 * length_mm / h_mm), lo, hi))


def _line(n: int) -> tuple[FloatArray, FloatArray]:
    """Gauss-Legendre abscissae on [-1/2, 1/2] and weights summing to 1."""
    x, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * x, 0.5 * w


def _circle(n: int) -> FloatArray:
    """An even number (n, or n + 1) of angles in equal steps, none on the frame's axes
    (exact for trigonometric polynomials of degree < n; symmetric about both axes, so that a
    problem symmetric about the needle's planes keeps its symmetry)."""
    n += n % 2
    return np.asarray((np.arange(n) + 0.5) * (2.0 * np.pi / n), dtype=np.float64)


def patch_samples(
    kind: PatchKind,
    t: FloatArray,
    radius_mm: float,
    length_mm: float,
    h_mm: float,
) -> tuple[FloatArray, FloatArray]:
    """A patch's sample offsets from its centre (Q, d) and their weights (Q,), summing to 1.

    ``t`` (d,): the needle's unit tangent there; ``radius_mm``: the patch's radius (half
    its width across the needle in 2D); ``length_mm``: the shaft a ``"shaft"`` patch
    stands for; ``h_mm``: the size of the mesh's elements there (sets the sample counts).

    >>> off, w = patch_samples("section", np.array([0.0, 0.0, 1.0]), 0.5, 1.0, 0.5)
    >>> off.shape, round(float(w.sum()), 12), round(float(np.linalg.norm(off, axis=1).max()), 3)
    ((28, 3), 1.0, 0.394)
    """
    t = np.asarray(t, dtype=np.float64)
    offsets, w = patch_offsets(kind, t[None, :], radius_mm, length_mm, h_mm)
    return offsets[0], w


def patch_offsets(
    kind: PatchKind,
    t: FloatArray,
    radius_mm: float,
    length_mm: float,
    h_mm: float,
) -> tuple[FloatArray, FloatArray]:
    """:func:`patch_samples` for M tangents ``t`` (M, d) at once: offsets (M, Q, d) and
    the weights (Q,) they share (a patch's rule depends on the tangent only through its
    frame, so it is made once per kind and sizes and turned into each point's frame)."""
    d = t.shape[1]
    coefs, w = _rule(kind, d, float(radius_mm), float(length_mm), float(h_mm))
    frames = np.concatenate([t[:, None, :], normal_frames(t)], axis=1)  # (M, d, d): t, n...
    return np.einsum("qk,mkc->mqc", coefs, frames), w


@lru_cache(maxsize=64)
def _rule(
    kind: PatchKind, d: int, radius_mm: float, length_mm: float, h_mm: float
) -> tuple[FloatArray, FloatArray]:
    """A patch's samples (Q, d) in the needle's frame (along t, then the normals of
    :func:`~needlesteer.tissue.contact.normal_frames`) and their weights (Q,)."""
    if kind == "shaft":
        x, w = _line(_counts(length_mm, h_mm, 2, 8 if d == 3 else 16))
        along = np.zeros((len(x), d))
        along[:, 0] = x * length_mm
        if d == 2:  # the axis over the spacing
            return along, w
        angles = _circle(_counts(2.0 * np.pi * radius_mm, h_mm, 6, 8))
        ring = np.zeros((len(angles), d))
        ring[:, 1], ring[:, 2] = radius_mm * np.cos(angles), radius_mm * np.sin(angles)
        coefs = (along[:, None, :] + ring[None, :, :]).reshape(-1, d)
        return coefs, np.repeat(w, len(angles)) / len(angles)
    if d == 2:  # the diameter across the needle
        x, w = _line(_counts(2.0 * radius_mm, h_mm, 2, 12))
        return np.stack([np.zeros_like(x), x * (2.0 * radius_mm)], axis=1), w
    # the disc: Gauss-Legendre in the radius (weight rho), equal steps round it
    n_r = _counts(radius_mm, h_mm, 2, 4)
    x, w = _line(n_r)
    rho = (x + 0.5) * radius_mm
    w_rho = w * rho / float(np.sum(w * rho))
    angles = _circle(_counts(2.0 * np.pi * radius_mm, h_mm, 6, 16))
    ring = np.stack([np.zeros_like(angles), np.cos(angles), np.sin(angles)], axis=1)
    coefs = (rho[:, None, None] * ring[None, :, :]).reshape(-1, d)
    return coefs, np.repeat(w_rho, len(angles)) / len(angles)


def merged(samples: PointProbes, weights: list[FloatArray]) -> PointProbes:
    """The probes of patches from their samples' probes, in order, ``len(weights[k])``
    samples for patch k: each the weighted sum of its samples' shape functions on the
    distinct dofs they touch.

    Patches touching fewer dofs than the most are padded with their first dof at weight 0.
    """
    if weights and all(len(w) == len(weights[0]) for w in weights):
        return _merged_alike(samples, np.stack(weights))
    return _merged_each(samples, weights)


def _merged_each(samples: PointProbes, weights: list[FloatArray]) -> PointProbes:
    """:func:`merged`, one patch at a time."""
    d = samples.dim
    rows_d, rows_w = [], []
    start = 0
    for w in weights:
        q = slice(start, start + len(w))
        start += len(w)
        dofs = samples.dofs[q].transpose(1, 0, 2).reshape(d, -1)  # (d, Q nb)
        keys, first, where = np.unique(dofs[0], return_index=True, return_inverse=True)
        rows_d.append(dofs[:, first])
        rows_w.append(
            np.bincount(
                where, weights=(samples.weights[q] * w[:, None]).ravel(), minlength=len(keys)
            )
        )
    n = len(weights)
    width = max((len(r) for r in rows_w), default=samples.weights.shape[1])
    out_d = np.zeros((n, d, width), dtype=np.int64)
    out_w = np.zeros((n, width))
    for k, (rd, rw) in enumerate(zip(rows_d, rows_w, strict=True)):
        out_d[k, :, : len(rw)] = rd
        out_d[k, :, len(rw) :] = rd[:, :1]
        out_w[k, : len(rw)] = rw
    return PointProbes(out_d, out_w, samples.n_dofs)


def _merged_alike(samples: PointProbes, w: FloatArray) -> PointProbes:
    """:func:`merged` for M patches of Q samples each, ``w`` (M, Q), without a loop: the
    same dofs, order and sums (each row's dofs sorted, the sums in the samples' order)."""
    d, (M, Q) = samples.dim, w.shape
    nb = samples.weights.shape[1]
    dofs = samples.dofs.reshape(M, Q, d, nb).transpose(0, 2, 1, 3).reshape(M, d, Q * nb)
    vals = (samples.weights.reshape(M, Q, nb) * w[:, :, None]).reshape(M, Q * nb)
    order = np.argsort(dofs[:, 0], axis=1, kind="stable")
    keys = np.take_along_axis(dofs[:, 0], order, axis=1)
    first = np.ones(keys.shape, dtype=bool)
    first[:, 1:] = keys[:, 1:] != keys[:, :-1]
    rank = np.cumsum(first, axis=1) - 1  # each sorted sample's place among its row's dofs
    place = np.empty_like(rank)
    np.put_along_axis(place, order, rank, axis=1)
    counts = first.sum(axis=1)
    width = int(counts.max())
    rows = np.arange(M)[:, None]
    bins = (rows * width + place).ravel()
    sums = np.bincount(bins, weights=vals.ravel(), minlength=M * width)
    out_w = np.asarray(sums, dtype=np.float64).reshape(M, width)
    m, j = np.nonzero(first)
    out_d = np.empty((M, d, width), dtype=np.int64)
    out_d[:] = dofs[rows, :, order[:, :1]].reshape(M, d, 1)  # padding: the first dof
    out_d[m, :, rank[m, j]] = dofs[m, :, order[m, j]]
    return PointProbes(out_d, out_w, samples.n_dofs)


@dataclass(frozen=True)
class SubgridCompliance:
    """The closed-form compliances the mesh cannot see, added to the rows of the patches
    (see the module), each in the FE model's units (mm/N in 3D, mm^2/N in 2D).

    Attributes
    ----------
    entry_normal, entry_tangential : float
        The entry's row along the needle and its rows across it.
    cut : float
        The tip's hold on the tissue ahead, along the needle.
    shaft_normal, shaft_tangential : float
        A shaft point's rows across the needle and along it.
    """

    entry_normal: float = 0.0
    entry_tangential: float = 0.0
    cut: float = 0.0
    shaft_normal: float = 0.0
    shaft_tangential: float = 0.0


def subgrid_compliance(
    dim: int,
    youngs_modulus_mpa: float,
    poisson_ratio: float,
    plane: str,
    radius_mm: float,
    size_mm: float,
    spacing_mm: float,
) -> SubgridCompliance:
    """The compliances between the needle's radius and the patches' ``size_mm`` (module).

    >>> c = subgrid_compliance(3, 0.03, 0.45, "strain", 0.29, 0.29, 1.0)
    >>> c == SubgridCompliance()  # a patch of the needle's own size: nothing unresolved
    True
    >>> c = subgrid_compliance(3, 0.03, 0.45, "strain", 0.29, 2.0, 1.0)
    >>> round(c.entry_normal * 0.03 * 0.29, 4)  # 16 (1 - nu^2) / (3 pi^2) (1 - 0.29 / 2)
    0.3685
    """
    E, nu = youngs_modulus_mpa, poisson_ratio
    mu = E / (2.0 * (1.0 + nu))
    if size_mm <= radius_mm:
        return SubgridCompliance()
    if dim == 3:
        inv = 1.0 / radius_mm - 1.0 / size_mm
        log = float(np.log(size_mm / radius_mm))
        normal = 16.0 * (1.0 - nu**2) / (3.0 * np.pi**2 * E) * inv
        return SubgridCompliance(
            entry_normal=normal,
            entry_tangential=normal * (2.0 - nu) / (2.0 * (1.0 - nu)),
            cut=(3.0 - 4.0 * nu) / (3.0 * np.pi**2 * mu * (1.0 - nu)) * inv,
            shaft_normal=(3.0 - 4.0 * nu) / (8.0 * np.pi * mu * (1.0 - nu) * spacing_mm) * log,
            shaft_tangential=log / (2.0 * np.pi * mu * spacing_mm),
        )
    log = float(np.log(size_mm / radius_mm))
    e_eff = E / (1.0 - nu**2) if plane == "strain" else E
    nu_eff = nu if plane == "strain" else nu / (1.0 + nu)
    entry = 2.0 / (np.pi * e_eff) * log
    cut = (3.0 - 4.0 * nu_eff) / (8.0 * np.pi * mu * (1.0 - nu_eff)) * log
    return SubgridCompliance(entry_normal=entry, entry_tangential=entry, cut=cut)
