"""The stiffness's two sparse factorisations (tissue/factor.py): CHOLMOD and MKL PARDISO
give the same columns and the same steps, each bit for bit the same on a second
factorisation; ``auto`` picks PARDISO in 3D only where it is installed; a scenario that
asks for a factorisation it cannot have is refused by name; the cache keeps the two apart."""

from __future__ import annotations

import sys
from dataclasses import replace

import numpy as np
import pytest

from needlesteer.scenario import ScenarioError, load_scenario
from needlesteer.scenario.read import scenario_from_dict
from needlesteer.scenario.store import scenario_to_dict
from needlesteer.tissue import ElasticModel, lame_parameters_mpa
from needlesteer.tissue import factor as factor_module
from needlesteer.tissue.fe import FACES
from needlesteer.tissue.mesh import block_mesh
from needlesteer.tissue.mesh3d import block_mesh_3d
from needlesteer.tissue.model import TissueModel

needs_pardiso = pytest.mark.skipif(
    not factor_module.pardiso_installed(),
    reason="MKL PARDISO has wheels for x86-64 Linux and Windows only",
)

LAM, MU = lame_parameters_mpa(30.0, 0.45)


def _block(solver: str) -> ElasticModel:
    mesh = block_mesh_3d((12.0, 10.0, 8.0), 2.0, (6.0, 4.0, 2.0, 1.0))
    return ElasticModel(mesh, LAM, MU, fixed_edges=FACES[:5], sparse_solver=solver)


@needs_pardiso
def test_pardiso_and_cholmod_give_the_same_columns_and_fields() -> None:
    chol, pard = _block("cholmod"), _block("pardiso")
    assert (chol.sparse_solver, pard.sparse_solver) == ("cholmod", "pardiso")
    rng = np.random.default_rng(3)
    n = len(chol.free)
    rhs = np.zeros((n, 7))
    rhs[rng.choice(n, 7, replace=False), np.arange(7)] = 1.0
    a, b = chol._solve_free(rhs), pard._solve_free(rhs)
    assert np.abs(a - b).max() <= 1e-10 * np.abs(a).max()
    f = rng.normal(size=chol.n_dofs)
    ua, ub = chol.solve(f), pard.solve(f)
    assert np.abs(ua - ub).max() <= 1e-10 * np.abs(ua).max()
    # the residual of PARDISO's own solve, against the stiffness itself
    K = pard.K[pard.free][:, pard.free]
    assert np.linalg.norm(K @ b - rhs) <= 1e-10 * np.linalg.norm(rhs)


@needs_pardiso
def test_a_second_pardiso_factorisation_gives_the_same_bits() -> None:
    first, second = _block("pardiso"), _block("pardiso")
    rhs = np.eye(len(first.free))[:, ::37].copy()
    np.testing.assert_array_equal(first._solve_free(rhs), second._solve_free(rhs))


def test_auto_is_pardiso_in_3d_where_installed_and_cholmod_otherwise(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    installed = factor_module.pardiso_installed()
    assert factor_module.resolve_solver("auto", 3) == ("pardiso" if installed else "cholmod")
    assert factor_module.resolve_solver("auto", 2) == "cholmod"
    assert factor_module.resolve_solver("cholmod", 3) == "cholmod"
    monkeypatch.setattr(factor_module, "pardiso_installed", lambda: False)
    assert factor_module.resolve_solver("auto", 3) == "cholmod"
    with pytest.raises(ValueError, match=r"mesh.sparse_solver = 'pardiso' needs pypardiso"):
        factor_module.resolve_solver("pardiso", 3)
    with pytest.raises(ValueError, match=r"must be one of auto, cholmod, pardiso"):
        factor_module.resolve_solver("superlu", 3)


def test_a_pypardiso_that_does_not_import_counts_as_not_installed(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # None in sys.modules makes `import pypardiso` raise ImportError, as a pypardiso whose
    # MKL cannot be loaded does (OSError from ctypes)
    factor_module.pardiso_installed.cache_clear()
    monkeypatch.setitem(sys.modules, "pypardiso", None)
    try:
        assert not factor_module.pardiso_installed()
        assert factor_module.resolve_solver("auto", 3) == "cholmod"
    finally:
        factor_module.pardiso_installed.cache_clear()


def test_the_2d_model_keeps_cholmod_and_its_key() -> None:
    mesh = block_mesh(20.0, 10.0, 2.0)
    assert ElasticModel(mesh, LAM, MU).sparse_solver == "cholmod"
    s = load_scenario("paper-phantom")
    keys = {
        solver: TissueModel.from_scenario(
            replace(s, mesh=replace(s.mesh, sparse_solver=solver))
        ).fingerprint
        for solver in ("auto", "cholmod")
    }
    assert keys["auto"] == keys["cholmod"]


def _scenario_3d(**mesh: object) -> dict:
    table = scenario_to_dict(load_scenario("paper-phantom-3d"))
    table["mesh"].update(mesh)
    return table


def test_a_scenario_names_its_factorisation_and_a_bad_one_is_refused(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    s = scenario_from_dict(_scenario_3d(sparse_solver="cholmod"))
    assert s.mesh.sparse_solver == "cholmod"
    assert scenario_to_dict(s)["mesh"]["sparse_solver"] == "cholmod"
    assert "sparse_solver" not in scenario_to_dict(load_scenario("paper-phantom-3d"))["mesh"]
    with pytest.raises(
        ScenarioError, match=r"mesh.sparse_solver = 'superlu' .*one of auto, cholmod"
    ):
        scenario_from_dict(_scenario_3d(sparse_solver="superlu"))
    monkeypatch.setattr("needlesteer.scenario.read_tissue.pardiso_installed", lambda: False)
    with pytest.raises(ScenarioError, match=r"mesh.sparse_solver = 'pardiso' .*needs pypardiso"):
        scenario_from_dict(_scenario_3d(sparse_solver="pardiso"))


@needs_pardiso
def test_the_two_factorisations_have_their_own_cache_keys_and_the_same_steps() -> None:
    s = load_scenario("paper-phantom-3d")
    s = replace(s, mesh=replace(s.mesh, element_size_mm=8.0, corridor_element_size_mm=4.0))
    models = {
        solver: TissueModel.from_scenario(replace(s, mesh=replace(s.mesh, sparse_solver=solver)))
        for solver in ("auto", "cholmod", "pardiso")
    }
    assert models["auto"].fingerprint == models["pardiso"].fingerprint
    assert models["cholmod"].fingerprint != models["pardiso"].fingerprint
    tips = {}
    for solver in ("cholmod", "pardiso"):
        m = models[solver]
        path = m.needle_path(s.entry.pose(), np.array([0.0, np.pi]), np.array([20.0, 20.0]), 0.002)
        state = m.initial_state()
        for base in np.linspace(1.0, 40.0, 14):
            state = m.step(path, state, base)
        tips[solver] = (state.markers_mm - m.markers_mm, state.tip_arc_mm)
    a, b = tips["cholmod"], tips["pardiso"]
    assert np.abs(a[0]).max() > 0.01  # the markers moved
    assert np.abs(a[0] - b[0]).max() <= 1e-9 * np.abs(a[0]).max()
    assert a[1] == pytest.approx(b[1], rel=1e-12)
