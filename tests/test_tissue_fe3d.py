"""The 3D FE core (tetrahedra) against independent references: a patch test, a manufactured
solution's convergence rates, felupe on the same mesh and loads, scikit-fem's probes, and
the condensed real-time solve against the full Lagrange-multiplier system; and the 3D
meshers (symmetry, determinism, coverage, files)."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
from skfem import Functional, LinearForm, MeshTet, asm
from skfem.helpers import dot

from needlesteer.tissue import (
    Compliance,
    ConstraintSet,
    ElasticModel,
    lame_parameters_mpa,
    solve_condensed,
    solve_direct,
)
from needlesteer.tissue.fe import FACES
from needlesteer.tissue.mesh import MeshError, element_measures, read_mesh
from needlesteer.tissue.mesh3d import block_mesh_3d, corridor_mesh_3d

LAM, MU = lame_parameters_mpa(30.0, 0.45)


@pytest.mark.parametrize("order", [1, 2])
def test_a_3d_patch_test_reproduces_a_linear_field(order: int) -> None:
    mesh = block_mesh_3d((6.0, 5.0, 4.0), 1.0, (3.0, 2.0, 1.0, 0.5))
    model = ElasticModel(mesh, LAM, MU, fixed_edges=FACES, order=order)
    A = np.array([[0.01, -0.02, 0.005], [0.03, 0.015, -0.01], [-0.02, 0.01, 0.02]])
    b = np.array([0.1, -0.2, 0.05])
    exact = model.basis.project(lambda x: np.einsum("ij,j...->i...", A, x) + b[:, None, None])
    u = model.solve(np.zeros(model.n_dofs), u_fixed=exact)
    assert model.dim == 3 and len(model.free) > 0
    np.testing.assert_allclose(u, exact, atol=1e-12)


def _mms_errors(order: int, cells: int) -> tuple[float, float, float]:
    """L2 and energy errors for u = (sin pi x sin pi y sin pi z, 0, 0) on the unit cube."""
    lam, mu = 1.0, 1.0
    g = np.linspace(0.0, 1.0, cells + 1)
    model = ElasticModel(MeshTet.init_tensor(g, g, g), lam, mu, fixed_edges=FACES, order=order)
    pi = np.pi

    @LinearForm
    def body(v, w):  # type: ignore[no-untyped-def]
        x, y, z = w.x
        s, c = np.sin, np.cos
        f = np.array(
            [
                (lam + 4 * mu) * pi**2 * s(pi * x) * s(pi * y) * s(pi * z),
                -(lam + mu) * pi**2 * c(pi * x) * c(pi * y) * s(pi * z),
                -(lam + mu) * pi**2 * c(pi * x) * s(pi * y) * c(pi * z),
            ]
        )
        return dot(f, v)

    u = model.solve(asm(body, model.basis))
    uh = model.basis.interpolate(u)

    @Functional
    def l2(w):  # type: ignore[no-untyped-def]
        x, y, z = w.x
        ex = np.sin(pi * x) * np.sin(pi * y) * np.sin(pi * z)
        return (w.uh[0] - ex) ** 2 + w.uh[1] ** 2 + w.uh[2] ** 2

    @Functional
    def energy(w):  # type: ignore[no-untyped-def]
        x, y, z = w.x
        s, c = np.sin, np.cos
        e = w.uh.grad.copy()
        e[0, 0] -= pi * c(pi * x) * s(pi * y) * s(pi * z)
        e[0, 1] -= pi * s(pi * x) * c(pi * y) * s(pi * z)
        e[0, 2] -= pi * s(pi * x) * s(pi * y) * c(pi * z)
        eps = 0.5 * (e + e.transpose(1, 0, 2, 3))
        tr = eps[0, 0] + eps[1, 1] + eps[2, 2]
        return lam * tr**2 + 2 * mu * np.einsum("ij...,ij...->...", eps, eps)

    return (
        np.sqrt(l2.assemble(model.basis, uh=uh)),
        np.sqrt(energy.assemble(model.basis, uh=uh)),
        1.0 / cells,
    )


@pytest.mark.parametrize(
    ("order", "cells", "l2_rate", "energy_rate"),
    [(1, (4, 8, 16), 2.0, 1.0), (2, (2, 4, 8), 3.0, 2.0)],
)
def test_a_3d_manufactured_solution_converges_at_the_expected_rates(
    order: int, cells: tuple[int, ...], l2_rate: float, energy_rate: float
) -> None:
    errors = [_mms_errors(order, n) for n in cells]
    (l2a, ena, ha), (l2b, enb, hb) = errors[-2], errors[-1]
    # the finest pair is in the asymptotic range; every halving reduces both errors
    assert np.log(l2a / l2b) / np.log(ha / hb) == pytest.approx(l2_rate, abs=0.3)
    assert np.log(ena / enb) / np.log(ha / hb) == pytest.approx(energy_rate, abs=0.3)
    for (l2x, enx, _), (l2y, eny, _) in itertools.pairwise(errors):
        assert l2y < l2x and eny < enx


def test_agrees_with_felupe_in_3d_on_the_same_tetrahedra_and_loads() -> None:
    felupe = pytest.importorskip(
        "felupe", reason="felupe is a test dependency: pip install '.[test]'"
    )
    mesh = block_mesh_3d((10.0, 12.0, 8.0), 2.0, (5.0, 4.0, 2.0, 1.0))
    model = ElasticModel(mesh, LAM, MU, fixed_edges=("x_min", "x_max", "y_max"), order=1)
    node = int(np.argmin(np.linalg.norm(mesh.p.T - [5.0, 0.0, 4.0], axis=1)))
    f = np.zeros(model.n_dofs)
    f[model.basis.nodal_dofs[:, node]] = [0.002, 0.01, -0.003]
    u = model.solve(f)

    p = mesh.p.T.copy()
    fm = felupe.Mesh(p, mesh.t.T.copy(), "tetra")
    region = felupe.RegionTetra(fm)
    field = felupe.FieldContainer([felupe.Field(region, dim=3)])
    solid = felupe.SolidBody(felupe.LinearElastic(E=30e-3, nu=0.45), field)
    x, y = fm.points[:, 0], fm.points[:, 1]
    bounds = {
        "left": felupe.Boundary(field[0], mask=np.isclose(x, 0.0)),
        "right": felupe.Boundary(field[0], mask=np.isclose(x, 10.0)),
        "bottom": felupe.Boundary(field[0], mask=np.isclose(y, 12.0)),
    }
    load = np.zeros_like(fm.points)
    load[node] = [0.002, 0.01, -0.003]
    solid.assemble.vector()
    K = solid.assemble.matrix()
    dof0, dof1 = felupe.dof.partition(field, bounds)
    system = felupe.solve.partition(field, K, dof1, dof0, -load.reshape(-1, 1))
    u_felupe = felupe.solve.solve(*system).reshape(-1, 3)
    u_ours = u[model.basis.nodal_dofs].T
    assert np.abs(u_ours).max() > 1e-3  # a real deformation, mm
    np.testing.assert_allclose(u_ours, u_felupe, rtol=1e-6, atol=1e-9 * np.abs(u_ours).max())


@pytest.mark.parametrize("order", [1, 2])
def test_fast_3d_probes_equal_scikit_fem_probes(order: int) -> None:
    mesh = block_mesh_3d((6.0, 5.0, 4.0), 1.0, (3.0, 2.0, 1.0, 0.5))
    model = ElasticModel(mesh, LAM, MU, order=order)
    pts = np.random.default_rng(order).uniform([0.0, 0.0, 0.0], [6.0, 5.0, 4.0], size=(25, 3))
    ours = model.probes(pts).toarray()
    reference = sp.csr_matrix(model.basis.probes(pts.T)).toarray()
    np.testing.assert_allclose(ours, reference, atol=1e-13)
    if order == 2:  # a quadratic field is interpolated exactly
        u = model.basis.project(lambda x: np.array([x[0] ** 2, x[1] * x[2], x[0] * x[2]]))
        want = np.concatenate([pts[:, 0] ** 2, pts[:, 1] * pts[:, 2], pts[:, 0] * pts[:, 2]])
        np.testing.assert_allclose(ours @ u, want, atol=1e-12)
    with pytest.raises(ValueError, match="outside the mesh"):
        model.locate(np.array([[7.0, 1.0, 1.0]]))


@pytest.mark.parametrize("seed", [0, 1])
def test_the_condensed_3d_solve_equals_the_direct_lagrange_solve(seed: int) -> None:
    rng = np.random.default_rng(seed)
    mesh = block_mesh_3d((12.0, 16.0, 10.0), 3.0, (6.0, 5.0, 2.0, 1.5))
    model = ElasticModel(mesh, LAM, MU, fixed_edges=("x_min", "x_max", "y_max"))
    lo, hi = mesh.p.min(axis=1) + 1.0, mesh.p.max(axis=1) - 1.0
    markers = model.probes(rng.uniform(lo, hi, size=(3, 3)))
    watch = np.unique(markers.indices)
    comp = Compliance(model, watch)
    m = 12
    P = model.probes(rng.uniform(lo, hi, size=(m, 3)))
    rows = []
    for i in range(m):  # two normal directions at each point, a third at every third
        Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        for k in range(2 if i % 3 else 3):
            rows.append(sum(Q[c, k] * P[c * m + i] for c in range(3)))
    G = sp.vstack(rows).tocsr()
    forces = rng.normal(scale=0.01, size=9)
    f = np.asarray(model.probes(rng.uniform(lo, hi, size=(3, 3))).T @ forces).ravel()
    cs = ConstraintSet(G, rng.normal(scale=0.3, size=G.shape[0]), f)
    lam_c, u_watch = solve_condensed(comp, cs, watch)
    lam_d, u_full = solve_direct(model, cs)
    np.testing.assert_allclose(lam_c, lam_d, rtol=1e-8, atol=1e-8 * np.abs(lam_d).max())
    np.testing.assert_allclose(u_watch, u_full[watch], rtol=1e-8, atol=1e-8 * np.abs(u_full).max())
    np.testing.assert_allclose(cs.G @ u_full, cs.g, atol=1e-9)


def test_the_structured_3d_block_is_mirror_symmetric_about_the_needle_planes() -> None:
    mesh = block_mesh_3d((20.0, 10.0, 10.0), 2.0, (10.0, 5.0, 2.0, 0.5))
    assert np.all(element_measures(mesh.p, mesh.t) > 0)
    assert element_measures(mesh.p, mesh.t).sum() == pytest.approx(2000.0, rel=1e-12)
    centroids = mesh.p[:, mesh.t].mean(axis=1).T
    for axis, centre in ((0, 10.0), (2, 5.0)):
        mirrored = centroids.copy()
        mirrored[:, axis] = 2 * centre - mirrored[:, axis]
        # every element's mirror image is an element: the same set of centroids
        a = np.lexsort(np.round(centroids, 9).T)
        b = np.lexsort(np.round(mirrored, 9).T)
        np.testing.assert_allclose(centroids[a], mirrored[b], atol=1e-9)
    # conforming: every interior face is shared by exactly two tetrahedra
    faces = np.sort(np.hstack([mesh.t[list(f)] for f in itertools.combinations(range(4), 3)]), 0)
    _, counts = np.unique(faces, axis=1, return_counts=True)
    assert set(counts.tolist()) == {1, 2}


def test_the_gmsh_corridor_mesh_is_fine_near_the_path_and_the_same_every_time() -> None:
    pytest.importorskip("gmsh", reason="gmsh is a dependency: pip install .")
    line = np.array([[20.0, 0.0, 5.0], [20.0, 30.0, 5.0]])
    a = corridor_mesh_3d((40.0, 40.0, 10.0), line, 6.0, 1.0, 2.0)
    b = corridor_mesh_3d((40.0, 40.0, 10.0), line, 6.0, 1.0, 2.0)
    np.testing.assert_array_equal(a.p, b.p)
    np.testing.assert_array_equal(a.t, b.t)
    vol = element_measures(a.p, a.t)
    assert np.all(vol > 0) and vol.sum() == pytest.approx(16000.0, rel=1e-9)
    edges = np.hstack(
        [a.p[:, a.t[i]] - a.p[:, a.t[j]] for i, j in itertools.combinations(range(4), 2)]
    )
    size = np.linalg.norm(edges, axis=0).reshape(6, -1).mean(axis=0)  # gmsh's edge length
    c = a.p[:, a.t].mean(axis=1)
    r = np.hypot(c[0] - 20.0, c[2] - 5.0)
    near = (r < 1.5) & (c[1] > 2.0) & (c[1] < 28.0)
    far = r > 15.0
    assert near.sum() > 100
    assert np.median(size[near]) < 1.5 and np.median(size[far]) > 3.0


def test_a_tetrahedral_mesh_file_is_read_and_a_degenerate_one_refused(tmp_path: Path) -> None:
    import meshio

    mesh = block_mesh_3d((4.0, 3.0, 2.0), 1.0)
    good = tmp_path / "block.vtu"
    meshio.write(str(good), meshio.Mesh(mesh.p.T, [("tetra", mesh.t.T)]))
    back = read_mesh(good, 3)
    np.testing.assert_allclose(back.p, mesh.p)
    assert element_measures(back.p, back.t).sum() == pytest.approx(24.0)
    flat = mesh.p.T.copy()
    flat[mesh.t[3, 0]] = flat[mesh.t[0, 0]]  # the first tetrahedron collapses
    bad = tmp_path / "flat.vtu"
    meshio.write(str(bad), meshio.Mesh(flat, [("tetra", mesh.t.T)]))
    with pytest.raises(MeshError, match="tetrahedron 0 is degenerate"):
        read_mesh(bad, 3)
    with pytest.raises(MeshError, match="holds no triangles"):
        read_mesh(good, 2)
