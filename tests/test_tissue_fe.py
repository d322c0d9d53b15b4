"""The FE core against independent references: patch test, manufactured solution, felupe,
and the condensed real-time solve against the full Lagrange-multiplier system."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import scipy.sparse as sp
from skfem import Functional, LinearForm, MeshTri, asm
from skfem.helpers import dot

from needlesteer.tissue import (
    Compliance,
    ConstraintSet,
    ElasticModel,
    block_mesh,
    lame_parameters_mpa,
    solve_condensed,
    solve_direct,
)

LAM, MU = lame_parameters_mpa(30.0, 0.45)


@pytest.mark.parametrize("order", [1, 2])
def test_patch_test_reproduces_a_linear_field(order: int) -> None:
    mesh = block_mesh(10.0, 8.0, 1.0, (4.0, 2.0, 0.5))
    model = ElasticModel(
        mesh, LAM, MU, fixed_edges=("x_min", "x_max", "y_min", "y_max"), order=order
    )
    A = np.array([[0.01, -0.02], [0.03, 0.015]])
    b = np.array([0.1, -0.2])
    exact = model.basis.project(lambda x: np.einsum("ij,j...->i...", A, x) + b[:, None, None])
    u = model.solve(np.zeros(model.n_dofs), u_fixed=exact)
    np.testing.assert_allclose(u, exact, atol=1e-12)


def _mms_errors(order: int, n: int) -> tuple[float, float, float]:
    """L2 and energy errors for u = (sin(pi x) sin(pi y), 0) on the unit square."""
    lam, mu = 1.0, 1.0
    mesh = MeshTri.init_sqsymmetric().refined(n)
    model = ElasticModel(
        mesh, lam, mu, fixed_edges=("x_min", "x_max", "y_min", "y_max"), order=order
    )
    pi = np.pi

    @LinearForm
    def body(v, w):  # type: ignore[no-untyped-def]
        x, y = w.x
        f = np.array(
            [
                (lam + 3 * mu) * pi**2 * np.sin(pi * x) * np.sin(pi * y),
                -(lam + mu) * pi**2 * np.cos(pi * x) * np.cos(pi * y),
            ]
        )
        return dot(f, v)

    u = model.solve(asm(body, model.basis))
    uh = model.basis.interpolate(u)

    @Functional
    def l2(w):  # type: ignore[no-untyped-def]
        x, y = w.x
        ex = np.sin(pi * x) * np.sin(pi * y)
        return (w.uh[0] - ex) ** 2 + w.uh[1] ** 2

    @Functional
    def energy(w):  # type: ignore[no-untyped-def]
        x, y = w.x
        G = w.uh.grad
        gx = np.array([pi * np.cos(pi * x) * np.sin(pi * y), pi * np.sin(pi * x) * np.cos(pi * y)])
        e = G.copy()
        e[0] = G[0] - gx
        exx, eyy = e[0, 0], e[1, 1]
        exy = 0.5 * (e[0, 1] + e[1, 0])
        return lam * (exx + eyy) ** 2 + 2 * mu * (exx**2 + eyy**2 + 2 * exy**2)

    h = 1.0 / 2 ** (n + 1)
    return (
        np.sqrt(l2.assemble(model.basis, uh=uh)),
        np.sqrt(energy.assemble(model.basis, uh=uh)),
        h,
    )


@pytest.mark.parametrize(("order", "l2_rate", "energy_rate"), [(1, 2.0, 1.0), (2, 3.0, 2.0)])
def test_manufactured_solution_converges_at_the_expected_rates(
    order: int, l2_rate: float, energy_rate: float
) -> None:
    errors = [_mms_errors(order, n) for n in (2, 3, 4)]
    for (l2a, ena, ha), (l2b, enb, hb) in itertools.pairwise(errors):
        assert np.log(l2a / l2b) / np.log(ha / hb) == pytest.approx(l2_rate, abs=0.25)
        assert np.log(ena / enb) / np.log(ha / hb) == pytest.approx(energy_rate, abs=0.25)


def test_agrees_with_felupe_on_the_same_mesh_and_loads() -> None:
    felupe = pytest.importorskip(
        "felupe", reason="felupe is a test dependency: pip install '.[test]'"
    )
    mesh = block_mesh(20.0, 30.0, 2.0, (10.0, 3.0, 1.0))
    model = ElasticModel(mesh, LAM, MU, fixed_edges=("x_min", "x_max", "y_max"), order=1)
    # a point load on the free edge y = 0 at the node nearest x = 10
    node = int(np.argmin(np.hypot(mesh.p[0] - 10.0, mesh.p[1])))
    f = np.zeros(model.n_dofs)
    f[model.basis.nodal_dofs[:, node]] = [0.002, 0.01]
    u = model.solve(f)

    t = mesh.t.T.copy()
    p = mesh.p.T
    e1, e2 = p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]]
    signed = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    t[signed < 0] = t[signed < 0][:, [0, 2, 1]]  # felupe wants counter-clockwise triangles
    fm = felupe.Mesh(p.copy(), t, "triangle")
    region = felupe.RegionTriangle(fm)
    field = felupe.FieldContainer([felupe.FieldPlaneStrain(region, dim=2)])
    E, nu = 30e-3, 0.45
    solid = felupe.SolidBody(felupe.LinearElastic(E=E, nu=nu), field)
    x, y = fm.points[:, 0], fm.points[:, 1]
    bounds = {
        "left": felupe.Boundary(field[0], mask=np.isclose(x, 0.0)),
        "right": felupe.Boundary(field[0], mask=np.isclose(x, 20.0)),
        "bottom": felupe.Boundary(field[0], mask=np.isclose(y, 30.0)),
    }
    load = np.zeros_like(fm.points)
    load[node] = [0.002, 0.01]
    solid.assemble.vector()
    K = solid.assemble.matrix()
    dof0, dof1 = felupe.dof.partition(field, bounds)
    ext = load.ravel()
    system = felupe.solve.partition(field, K, dof1, dof0, -ext.reshape(-1, 1))
    du = felupe.solve.solve(*system)
    u_felupe = du.reshape(-1, 2)
    u_ours = u[model.basis.nodal_dofs].T
    assert np.abs(u_ours).max() > 1e-3  # a real deformation, mm
    np.testing.assert_allclose(u_ours, u_felupe, rtol=1e-6, atol=1e-9 * np.abs(u_ours).max())


def _random_constraints(
    model: ElasticModel, rng: np.random.Generator, m_points: int
) -> ConstraintSet:
    """Constraints on random interior points (one or two directions each) and point forces."""
    lo, hi = model.mesh.p.min(axis=1), model.mesh.p.max(axis=1)
    pts = rng.uniform(lo + 1.0, hi - 1.0, size=(m_points, 2))
    P = model.probes(pts)  # rows: x of all points, then y
    rows = []
    for i in range(m_points):
        n = rng.normal(size=2)
        n /= np.linalg.norm(n)
        rows.append(n[0] * P[i] + n[1] * P[m_points + i])
        if i % 3 == 0:
            rows.append(-n[1] * P[i] + n[0] * P[m_points + i])
    G = sp.vstack(rows).tocsr()
    g = rng.normal(scale=0.5, size=G.shape[0])
    fpts = rng.uniform(lo + 1.0, hi - 1.0, size=(3, 2))
    Pf = model.probes(fpts)
    forces = rng.normal(scale=0.01, size=6)
    f = np.asarray(Pf.T @ forces).ravel()
    return ConstraintSet(G, g, f)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_condensed_step_equals_the_direct_lagrange_solve(seed: int) -> None:
    rng = np.random.default_rng(seed)
    mesh = block_mesh(40.0, 60.0, 2.0, (20.0, 5.0, 0.5))
    model = ElasticModel(mesh, LAM, MU)
    markers = rng.uniform([1.0, 1.0], [39.0, 59.0], size=(4, 2))
    Pm = model.probes(markers)
    watch = np.unique(Pm.indices)
    comp = Compliance(model, watch)
    for m_points in (5, 20):
        cs = _random_constraints(model, rng, m_points)
        lam_c, u_watch = solve_condensed(comp, cs, watch)
        lam_d, u_full = solve_direct(model, cs)
        np.testing.assert_allclose(lam_c, lam_d, rtol=1e-8, atol=1e-8 * np.abs(lam_d).max())
        np.testing.assert_allclose(
            u_watch, u_full[watch], rtol=1e-8, atol=1e-8 * np.abs(u_full).max()
        )
        # the constraints hold, and the marker displacements follow by interpolation
        np.testing.assert_allclose(cs.G @ u_full, cs.g, atol=1e-9)
        u_markers = Pm[:, watch] @ u_watch
        np.testing.assert_allclose(
            u_markers, Pm @ u_full, rtol=1e-8, atol=1e-8 * np.abs(u_full).max()
        )


def test_compliance_cache_grows_and_stays_symmetric() -> None:
    model = ElasticModel(block_mesh(10.0, 10.0, 1.0), LAM, MU)
    comp = Compliance(model, np.array([5, 7]))
    assert comp.size == 2 and comp.n_solves == 2
    B = comp.block(np.array([5, 7, 40, 41]), np.array([40, 41, 5]))
    assert comp.size == 4 and comp.n_solves == 4
    full = model.free_solve_columns(np.array([40, 41, 5]))
    np.testing.assert_allclose(B, full[[5, 7, 40, 41]], rtol=1e-12, atol=1e-15)
    comp.block(np.array([5]), np.array([40]))
    assert comp.n_solves == 4  # cached
    fixed = int(model.fixed[0])
    assert np.all(comp.block(np.array([fixed]), np.array([5, 40])) == 0.0)


@pytest.mark.parametrize("order", [1, 2])
def test_fast_probes_equal_scikit_fem_probes(order: int) -> None:
    model = ElasticModel(block_mesh(10.0, 8.0, 1.0, (4.0, 2.0, 0.5)), LAM, MU, order=order)
    pts = np.random.default_rng(order).uniform([0.0, 0.0], [10.0, 8.0], size=(25, 2))
    ours = model.probes(pts).toarray()
    reference = sp.csr_matrix(model.basis.probes(pts.T)).toarray()
    np.testing.assert_allclose(ours, reference, atol=1e-14)
    u = model.basis.project(lambda x: np.array([x[0] ** 2, x[0] * x[1]]))
    if order == 2:  # a quadratic field is interpolated exactly
        np.testing.assert_allclose(
            ours @ u, np.concatenate([pts[:, 0] ** 2, pts[:, 0] * pts[:, 1]]), atol=1e-12
        )


def test_dense_point_probes_give_the_sparse_products() -> None:
    model = ElasticModel(block_mesh(20.0, 30.0, 2.0, (10.0, 3.0, 0.5)), LAM, MU)
    rng = np.random.default_rng(7)
    a = model.locate(rng.uniform([0.0, 0.0], [20.0, 30.0], size=(4, 2)))
    b = model.locate(rng.uniform([0.0, 0.0], [20.0, 30.0], size=(9, 2)))
    comp = Compliance(model, np.zeros(0, dtype=np.int64))
    Ka = a.csr().toarray()
    Kb = b.csr().toarray()
    cols = model.free_solve_columns(np.arange(model.n_dofs))
    # sparse rows are x-all then y-all; the dense products interleave x0, y0, x1, ...
    ia = np.ravel(np.column_stack([np.arange(4), 4 + np.arange(4)]))
    ib = np.ravel(np.column_stack([np.arange(9), 9 + np.arange(9)]))
    reference = (Ka @ cols @ Kb.T)[np.ix_(ia, ib)]
    np.testing.assert_allclose(comp.cross_points(a, b), reference, rtol=1e-10, atol=1e-14)
    forces = rng.normal(size=(9, 2))
    dofs, load = b.spread(forces)
    f = np.zeros(model.n_dofs)
    f[dofs] = load
    np.testing.assert_allclose(f, Kb.T @ np.concatenate([forces[:, 0], forces[:, 1]]))
    u = model.solve(f)
    np.testing.assert_allclose(comp.displacement(a, dofs, load), a.interpolate(u), rtol=1e-10)
    np.testing.assert_allclose(a.interpolate(u), (Ka @ u).reshape(2, 4).T, rtol=1e-12)


def test_the_locator_finds_points_in_stretched_elements_and_refuses_outside_ones() -> None:
    # elements 40:1: the nearest centroids are often not the element holding the point
    mesh = MeshTri.init_tensor(np.linspace(0.0, 40.0, 5), np.linspace(0.0, 1.0, 41))
    model = ElasticModel(mesh, LAM, MU, fixed_edges=("y_min",))
    pts = np.random.default_rng(3).uniform([0.0, 0.0], [40.0, 1.0], size=(60, 2))
    ours = model.probes(pts).toarray()
    reference = sp.csr_matrix(model.basis.probes(pts.T)).toarray()
    np.testing.assert_allclose(ours, reference, atol=1e-12)
    with pytest.raises(ValueError, match="outside the mesh"):
        model.locate(np.array([[41.0, 0.5]]))


@pytest.mark.parametrize("seed", range(6))
def test_the_warm_started_friction_qp_equals_bounded_least_squares(seed: int) -> None:
    from needlesteer.tissue.friction import box_qp, box_qp_reference

    rng = np.random.default_rng(seed)
    m = 30
    R = rng.normal(size=(m, m))
    A = R @ R.T + 0.1 * np.eye(m)
    r = rng.normal(size=m) * 3.0
    # half the rows free (normal), half boxed (tangential friction)
    limit = rng.uniform(0.1, 1.0, m)
    lo = np.where(np.arange(m) < m // 2, -np.inf, -limit)
    hi = np.where(np.arange(m) < m // 2, np.inf, limit)
    warm = rng.integers(-1, 2, m).astype(np.int8)
    x, st = box_qp(A, r, lo, hi, warm)
    x_ref, st_ref = box_qp_reference(A, r, lo, hi)
    np.testing.assert_allclose(x, x_ref, rtol=1e-8, atol=1e-9)
    np.testing.assert_array_equal(st, st_ref)
    # Coulomb's law: inside the box the row holds; on a bound the gradient points out
    w = A @ x - r
    assert np.all((x >= lo - 1e-12) & (x <= hi + 1e-12))
    np.testing.assert_allclose(w[st == 0], 0.0, atol=1e-9)
    assert np.all(w[st == 1] <= 1e-9) and np.all(w[st == -1] >= -1e-9)
    assert (st != 0).any() and (st == 0).any()  # a real mix of stick and slip


@pytest.mark.parametrize("layout", ["prefix", "interleaved", "one-sided", "all-boxed", "all-free"])
def test_the_friction_qp_eliminating_its_free_rows_equals_the_plain_active_set(
    layout: str,
) -> None:
    from needlesteer.tissue.friction import _active_set, box_qp, box_qp_reference

    rng = np.random.default_rng(11)
    m = 24
    R = rng.normal(size=(m, m))
    A = R @ R.T + 0.1 * np.eye(m)
    r = rng.normal(size=m) * 3.0
    limit = rng.uniform(0.1, 1.0, m)
    free = {
        "prefix": np.arange(m) < 16,
        "interleaved": np.arange(m) % 3 != 2,
        "one-sided": np.arange(m) % 2 == 0,
        "all-boxed": np.zeros(m, bool),
        "all-free": np.ones(m, bool),
    }[layout]
    lo = np.where(free, -np.inf, -limit)
    hi = np.where(free, np.inf, np.inf if layout == "one-sided" else limit)
    warm = np.where(free, 0, rng.integers(-1, 2, m)).astype(np.int8)
    x, st = box_qp(A, r, lo, hi, warm)
    tol = 1e-12 * float(np.abs(r).max())
    x_plain, st_plain = _active_set(A, r, lo, hi, warm, 25, tol)
    x_ref, st_ref = box_qp_reference(A, r, lo, hi)
    np.testing.assert_array_equal(st, st_plain)
    np.testing.assert_array_equal(st, st_ref)
    np.testing.assert_allclose(x, x_plain, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(x, x_ref, rtol=1e-8, atol=1e-9)
    if layout in ("prefix", "interleaved"):
        assert (st != 0).any() and (st[~free] == 0).any()  # a real mix of stick and slip
