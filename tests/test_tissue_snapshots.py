"""The tissue at recorded snapshots: the fields the closed loop's animation draws.

Checked against what an elastic field must do, not against the function's own arithmetic:
Betti's reciprocity between two vertex loads (which also checks that each vertex reads its
own dofs), linearity in the load, fixed edges that stay put and a loaded vertex that moves
along its load.
"""

from __future__ import annotations

import numpy as np
import pytest
from shared_models import shared_model

from needlesteer.scenario import load_scenario
from needlesteer.tissue.model import TissueModel
from needlesteer.tissue.snapshots import SnapshotFields, snapshot_fields


@pytest.fixture(scope="module")
def model() -> TissueModel:
    return shared_model(load_scenario("paper-phantom"))


def vertex_nearest(model: TissueModel, xy: tuple[float, float]) -> int:
    return int(np.argmin(np.linalg.norm(model.mesh.p.T - np.asarray(xy), axis=1)))


def unit_load(model: TissueModel, vertex: int, axis: int) -> tuple[np.ndarray, np.ndarray]:
    """(load dofs, load): 1 N on one vertex along x (0) or y (1)."""
    dof = int(model.elastic.basis.nodal_dofs[axis, vertex])
    return np.array([dof]), np.array([1.0])


def test_one_field_per_snapshot_on_the_mesh_at_rest(model: TissueModel) -> None:
    a = vertex_nearest(model, (50.0, 60.0))
    snapshots = [(0, *unit_load(model, a, 1)), (7, np.zeros(0, dtype=int), np.zeros(0))]
    fields = snapshot_fields(model, snapshots)
    n_vertices = model.mesh.p.shape[1]
    assert len(fields) == 2
    assert fields.frame_index.tolist() == [0, 7]
    assert fields.displacements_mm.shape == (2, n_vertices, 2)
    assert np.array_equal(fields.points_mm, model.mesh.p.T)
    assert np.array_equal(fields.triangles, model.mesh.t.T)
    assert np.all(fields.displacements_mm[1] == 0.0)  # no load, no motion
    magnitude = np.linalg.norm(fields.displacements_mm[0], axis=1)
    assert fields.peak_mm == pytest.approx(magnitude.max()) and fields.peak_mm > 0.0


def test_the_fields_obey_reciprocity_and_linearity(model: TissueModel) -> None:
    a, b = vertex_nearest(model, (50.0, 60.0)), vertex_nearest(model, (30.0, 100.0))
    dofs_a, load_a = unit_load(model, a, 0)
    dofs_b, load_b = unit_load(model, b, 1)
    fields = snapshot_fields(
        model, [(0, dofs_a, load_a), (1, dofs_b, load_b), (2, dofs_a, 2.5 * load_a)]
    )
    u_a, u_b, u_a25 = fields.displacements_mm
    # Betti: x at a under a unit y load at b = y at b under a unit x load at a
    assert u_b[a, 0] == pytest.approx(u_a[b, 1], rel=1e-9)
    assert abs(u_a[b, 1]) > 1e-9 * np.abs(u_a).max()  # a coupling, not two zeros
    assert np.abs(u_a25 - 2.5 * u_a).max() <= 1e-10 * np.abs(u_a25).max()
    assert u_a[a, 0] > 0.0 and u_b[b, 1] > 0.0  # the loaded vertex moves along its load


def test_the_fixed_edges_stay_put(model: TissueModel) -> None:
    a = vertex_nearest(model, (50.0, 60.0))
    (u,) = snapshot_fields(model, [(0, *unit_load(model, a, 1))]).displacements_mm
    x, y = model.mesh.p
    fixed = (x <= x.min() + 1e-9) | (x >= x.max() - 1e-9) | (y >= y.max() - 1e-9)
    assert fixed.any() and np.all(u[fixed] == 0.0)
    assert np.any(u[~fixed] != 0.0)


def test_no_snapshots_give_an_empty_record_with_no_peak(model: TissueModel) -> None:
    fields = snapshot_fields(model, [])
    assert isinstance(fields, SnapshotFields)
    assert len(fields) == 0 and fields.displacements_mm.shape == (0, model.mesh.p.shape[1], 2)
    assert fields.peak_mm == 0.0
