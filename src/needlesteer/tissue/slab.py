"""The 3D model against the 2D one: a slab that approaches plane strain and plane stress.

A block ``[0, 20] x [0, 30]`` mm in the plane, held on its sides and far edge, under a
uniform body force in the plane, solved three ways on meshes of the same element size h:

- 2D, P2 triangles, plane strain and plane stress;
- 3D, P2 tetrahedra, the slab ``t`` thick with its two faces on rollers (u_z = 0): every
  section is in plane strain, so the 3D solution equals the plane-strain one up to the
  two meshes' discretisation errors;
- 3D, the same slab thin (t = h / 2) with its faces free: plane stress in the limit
  t -> 0, the difference O((t / L)^2) plus the discretisation errors.

:func:`slab_differences` gives the largest difference of the in-plane displacement on the
mid-plane, relative to the largest displacement, for each h: the rows of the table in
``docs/explanation/tissue-model.md`` (``benchmarks/slab.py``). Cost: the 3D solves, about
h^-3 dofs each.
"""

from __future__ import annotations

import numpy as np

from needlesteer.se3 import FloatArray
from needlesteer.tissue.fe import ElasticModel
from needlesteer.tissue.material import lame_parameters_mpa
from needlesteer.tissue.mesh import block_mesh
from needlesteer.tissue.mesh3d import block_mesh_3d

__all__ = ["slab_differences"]

_SIZE = (20.0, 30.0)
_HELD = ("x_min", "x_max", "y_max")
_FORCE = np.array([4e-4, 1e-3])  # N/mm^3


def _body_load(model: ElasticModel) -> FloatArray:
    """The uniform body force as a load vector: the consistent nodal forces."""
    from skfem import LinearForm, asm

    force = np.zeros(model.dim)
    force[:2] = _FORCE

    @LinearForm
    def body(v, w):  # type: ignore[no-untyped-def]
        return sum(force[c] * v[c] for c in range(model.dim))

    return np.asarray(asm(body, model.basis))


def _mid_plane_points(thickness: float | None) -> FloatArray:
    g = np.linspace(1.0, 19.0, 7)
    h = np.linspace(1.0, 29.0, 9)
    X, Y = np.meshgrid(g, h, indexing="ij")
    xy = np.column_stack([X.ravel(), Y.ravel()])
    if thickness is None:
        return xy
    return np.column_stack([xy, np.full(len(xy), 0.5 * thickness)])


def _solve(model: ElasticModel, thickness: float | None) -> FloatArray:
    """In-plane displacement (P, 2) at the mid-plane points."""
    u = model.solve(_body_load(model))
    return model.locate(_mid_plane_points(thickness)).interpolate(u)[:, :2]


def slab_differences(
    element_sizes_mm: tuple[float, ...] = (4.0, 2.0, 1.0),
    youngs_modulus_kpa: float = 30.0,
    poisson_ratio: float = 0.45,
) -> list[dict[str, float]]:
    """For each element size h: the 3D slab on rollers against 2D plane strain, and the
    thin free slab against 2D plane stress, as the largest in-plane difference on the
    mid-plane over the largest 2D displacement.

    Examples
    --------
    >>> row = slab_differences((4.0,))[0]
    >>> bool(row["strain_difference"] < 0.05 and row["stress_difference"] < 0.05)
    True
    """
    rows = []
    for h in element_sizes_mm:
        lam_e, mu = lame_parameters_mpa(youngs_modulus_kpa, poisson_ratio, "strain")
        lam_s, _ = lame_parameters_mpa(youngs_modulus_kpa, poisson_ratio, "stress")
        mesh2 = block_mesh(*_SIZE, h)
        strain2 = _solve(ElasticModel(mesh2, lam_e, mu, _HELD), None)
        stress2 = _solve(ElasticModel(mesh2, lam_s, mu, _HELD), None)
        t_strain = 2.0 * h
        slab = ElasticModel(
            block_mesh_3d((*_SIZE, t_strain), h), lam_e, mu, _HELD, roller_faces=("z_min", "z_max")
        )
        strain3 = _solve(slab, t_strain)
        t_thin = 0.5 * h
        thin = ElasticModel(block_mesh_3d((*_SIZE, t_thin), h), lam_e, mu, _HELD)
        stress3 = _solve(thin, t_thin)
        rows.append(
            {
                "element_mm": h,
                "strain_difference": float(np.abs(strain3 - strain2).max() / np.abs(strain2).max()),
                "stress_difference": float(np.abs(stress3 - stress2).max() / np.abs(stress2).max()),
                # the slab on rollers against the other 2D model: what the 3D model tells apart
                "strain_against_stress": float(
                    np.abs(strain3 - stress2).max() / np.abs(stress2).max()
                ),
                "stress_thickness_mm": t_thin,
                "stress_over_strain": float(np.abs(stress2).max() / np.abs(strain2).max()),
            }
        )
    return rows
