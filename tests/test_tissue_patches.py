"""The needle's distributed loads (:mod:`needlesteer.tissue.patches`): the patches' rules,
their probes against brute force, the real-time step against the full solve with them,
and the convergence that point loads lack: the entry's indentation stiffness independent
of the mesh, and in 3D equal to the closed form of a loaded disc."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from needlesteer.scenario import load_scenario
from needlesteer.tissue.model import TissueModel
from needlesteer.tissue.params import InteractionParameters, MeshSettings
from needlesteer.tissue.patches import (
    _merged_alike,
    _merged_each,
    merged,
    patch_samples,
    subgrid_compliance,
)
from needlesteer.tissue.probes import PointProbes


@pytest.mark.parametrize("kind", ["section", "shaft"])
@pytest.mark.parametrize("dim", [2, 3])
def test_a_patch_rule_has_the_patch_s_mean_moments(kind: str, dim: int) -> None:
    t = np.array([0.6, 0.8] if dim == 2 else [0.36, 0.48, 0.8])
    r, length = 0.4, 1.2
    off, w = patch_samples(kind, t, r, length, 0.3)  # type: ignore[arg-type]
    assert off.shape == (len(w), dim) and np.isclose(w.sum(), 1.0)
    np.testing.assert_allclose(w @ off, 0.0, atol=1e-14)  # centred
    along = off @ t
    across = np.linalg.norm(off - along[:, None] * t, axis=1)
    if kind == "shaft":
        assert np.isclose(w @ along**2, length**2 / 12.0)  # uniform over the spacing
        np.testing.assert_allclose(across, 0.0 if dim == 2 else r, atol=1e-14)
    else:
        np.testing.assert_allclose(along, 0.0, atol=1e-14)  # normal to the needle
        # a segment of half width r (2D), a disc of radius r (3D): E[rho^2] = r^2/3, r^2/2
        assert np.isclose(w @ across**2, r**2 / (3.0 if dim == 2 else 2.0))


def _block(
    dim: int, loads: str = "distributed", corridor: float = 1.0, length: float = 24.0
) -> TissueModel:
    size = (20.0, 30.0) if dim == 2 else (20.0, length, 16.0)
    entry = np.array([10.0, 0.0] if dim == 2 else [10.0, 0.0, 8.0])
    ms = MeshSettings(
        element_size_mm=4.0,
        corridor_half_width_mm=2.0,
        corridor_element_size_mm=corridor,
        mesher="structured",
        dimension=dim,
    )
    ip = InteractionParameters(
        friction_static_n_per_mm=0.004,
        friction_kinetic_n_per_mm=0.004,
        cutting_force_n=0.004,
        puncture_force_n=0.002,
        loads=loads,  # type: ignore[arg-type]
    )
    markers = np.array([[11.0, 5.0, 9.0], [9.0, 8.0, 6.5], [10.5, 10.0, 8.0]])
    direction = np.eye(dim)[1]
    return TissueModel(
        size, 30.0, 0.45, "strain", ("a", "b", "c"), markers, entry, direction, ip, ms
    )


@pytest.mark.parametrize("dim", [2, 3])
def test_a_patch_probe_is_the_weighted_mean_of_its_samples(dim: int) -> None:
    model = _block(dim)
    rng = np.random.default_rng(4)
    u = rng.normal(size=model.elastic.n_dofs)
    centres = model.entry_mm + np.array([[0.3, 4.0, 0.2][:dim], [-0.2, 7.5, 0.1][:dim]])
    t = np.tile(np.eye(dim)[1], (2, 1))
    probes = model.needle_loads.probes(centres, t, "shaft")
    for k in range(2):
        off, w = patch_samples(
            "shaft",
            t[k],
            model.needle_loads.patch_radius_mm,
            1.0,
            model.needle_loads.needle_element_mm,
        )
        brute = w @ model.locate(centres[k] + off).interpolate(u)
        np.testing.assert_allclose(probes.take(np.array([k])).interpolate(u)[0], brute, rtol=1e-12)
    # the sparse rows are the same weighted means
    np.testing.assert_allclose(probes.csr() @ u, probes.interpolate(u).T.ravel(), rtol=1e-12)


@pytest.mark.parametrize("dim", [2, pytest.param(3, marks=pytest.mark.slow)])
def test_patch_rows_are_the_same_bits_whatever_the_cache_held_before(dim: int) -> None:
    """A cold run and a run on a warm cache must give the same plan: the patches' rows of
    the compliance may not depend on how many dofs were cached when they were asked for."""
    model = _block(dim)
    centres = model.entry_mm + np.array([[0.1, 3.0 + 0.6 * k, 0.1][:dim] for k in range(3)])
    t = np.tile(np.eye(dim)[1], (3, 1))
    a = model.needle_loads.probes(centres, t, "shaft")
    b = model.needle_loads.probes(centres[:2], t[:2], "section")
    cold = model.compliance.cross_points(a, b, a)
    # cache many more dofs (what a prefetch or a saved cache holds), then ask again
    offsets = [(dx, y, dz) for dx in (-1.5, 0.0, 1.5) for dz in (-1.5, 1.5) for y in range(24)]
    grid = model.entry_mm + np.array(offsets)[:, :dim]
    model.compliance.ensure(model.elastic.locate(grid).dofs.ravel())
    assert model.compliance.size > 2 * (b.dofs.size + a.dofs.size)  # more than it gathers
    np.testing.assert_array_equal(model.compliance.cross_points(a, b, a), cold)


def test_merged_pads_patches_of_fewer_dofs_with_zero_weights() -> None:
    samples = PointProbes(
        np.array([[[0, 1]], [[2, 3]], [[4, 4]]]), np.array([[0.5, 0.5], [1.0, 0.0], [1.0, 0.0]]), 6
    )
    out = merged(samples, [np.array([0.5, 0.5]), np.array([1.0])])
    assert out.weights.shape == (2, 4)
    u = np.arange(6.0)
    np.testing.assert_allclose(out.interpolate(u)[:, 0], [0.5 * 0.5 + 0.5 * 2.0, 4.0])


@pytest.mark.parametrize(("d", "nb"), [(2, 6), (3, 10)])
def test_merged_patches_of_equal_rules_match_the_loop_bit_for_bit(d: int, nb: int) -> None:
    rng = np.random.default_rng(d)
    M, Q = 9, 12
    dofs = d * rng.integers(0, 30, (M * Q, 1, nb)) + np.arange(d)[None, :, None]
    samples = PointProbes(dofs, rng.random((M * Q, nb)), 90 * d)
    weights = [rng.random(Q) for _ in range(M)]
    fast, loop = _merged_alike(samples, np.stack(weights)), _merged_each(samples, weights)
    np.testing.assert_array_equal(fast.dofs, loop.dofs)
    np.testing.assert_array_equal(fast.weights, loop.weights)  # the same sums, in order
    assert len({fast.dofs.shape[2], *(np.count_nonzero(w) for w in loop.weights)}) > 2


def _insert(model: TissueModel, solver: str) -> list:
    T = np.eye(4)
    T[:3, :3] = (
        [[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]
        if model.dim == 3
        else [[0, -1, 0], [0, 0, 1], [-1, 0, 0]]
    )
    T[:3, 3] = [10.0, 0.0, 8.0 if model.dim == 3 else 0.0]
    path = model.needle_path(T, np.array([0.0, np.pi / 2]), np.array([4.0, 6.0]), 0.03)
    state, states = model.initial_state(), []
    b0 = model.puncture_base_mm
    schedule = [(0.5 * b0, 0.0), *((b0 + b, 0.0) for b in np.arange(1.0, 7.5, 1.0))]
    schedule += [(b0 + 7.0, 1.0), (b0 + 7.0, 1.0), (b0 + 5.5, 0.0), (b0 + 4.0, 0.0)]
    for base, dt in schedule:
        state = model.step(path, state, base, dt, solver=solver)  # type: ignore[arg-type]
        states.append(state)
    return states


@pytest.mark.parametrize("dim", [2, 3])
def test_with_distributed_loads_the_real_time_step_equals_the_full_sparse_solve(dim: int) -> None:
    fast = _insert(_block(dim, corridor=1.5, length=12.0), "fast")
    reference = _insert(_block(dim, corridor=1.5, length=12.0), "reference")
    rest = fast[0].markers_mm if dim == 3 else _block(dim).markers_mm
    scale = max(np.abs(s.markers_mm - rest).max() for s in fast)
    assert scale > 1e-4  # the tissue moves
    for a, b in zip(fast, reference, strict=True):
        np.testing.assert_allclose(a.markers_mm, b.markers_mm, rtol=0, atol=1e-8 * scale)
        np.testing.assert_allclose(a.tangential_n, b.tangential_n, atol=1e-9)
        np.testing.assert_array_equal(a.stick, b.stick)


def test_the_sub_grid_compliance_vanishes_when_the_mesh_resolves_the_needle() -> None:
    for dim in (2, 3):
        assert subgrid_compliance(dim, 0.03, 0.45, "strain", 0.3, 0.3, 1.0).cut == 0.0
        coarse = subgrid_compliance(dim, 0.03, 0.45, "strain", 0.3, 2.0, 1.0)
        finer = subgrid_compliance(dim, 0.03, 0.45, "strain", 0.3, 1.0, 1.0)
        assert coarse.entry_normal > finer.entry_normal > 0.0
        assert coarse.cut > finer.cut > 0.0


def _indentation(dim: int, loads: str, corridor: float) -> float:
    s = load_scenario("paper-phantom")
    ms = (
        replace(s.mesh, corridor_element_size_mm=corridor, corridor_half_width_mm=3.0)
        if dim == 2
        else MeshSettings(
            element_size_mm=10.0,
            corridor_half_width_mm=3.0,
            corridor_element_size_mm=corridor,
            dimension=3,
        )
    )
    sc = replace(s, mesh=ms, interaction=replace(s.interaction, loads=loads))  # type: ignore[arg-type]
    return TissueModel.from_scenario(sc).indent_stiffness_n_per_mm


def test_the_2d_indentation_converges_with_distributed_loads_and_not_with_point_loads() -> None:
    # corridor elements of 2 and 0.5 mm: 12.5k and 30k nodes
    dist = [_indentation(2, "distributed", h) for h in (2.0, 0.5)]
    point = [_indentation(2, "point", h) for h in (2.0, 0.5)]
    assert abs(dist[1] / dist[0] - 1.0) < 0.02  # measured 1.0 %
    assert point[1] / point[0] < 0.9  # measured 0.82: a point load softens without bound


@pytest.mark.slow
def test_the_3d_indentation_is_the_loaded_disc_s_on_coarse_meshes() -> None:
    # uniform pressure on a disc of the needle's radius a on a half-space: mean deflection
    # 16 (1 - nu^2) F / (3 pi^2 E a) (Boussinesq), so k = 3 pi^2 E a / (16 (1 - nu^2))
    s = load_scenario("paper-phantom")
    E, nu, a = 1e-3 * s.tissue.youngs_modulus_kpa, s.tissue.poisson_ratio, s.needle.radius_mm
    closed_form = 3.0 * np.pi**2 * E * a / (16.0 * (1.0 - nu**2))
    k = [_indentation(3, "distributed", h) for h in (4.0, 3.0)]
    for value in k:
        assert abs(value / closed_form - 1.0) < 0.05  # measured 2.7 %, 2.2 % (a finite block)
    assert abs(k[1] / k[0] - 1.0) < 0.01
    assert _indentation(3, "point", 3.0) > 3.0 * closed_form  # a point is no needle
