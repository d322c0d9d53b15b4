"""The 3D tissue model: the same real-time step as in 2D on tetrahedra, checked against the
full sparse KKT solve, the mirror symmetry of a straight insertion, and the motion out of
the needle's plane that the 2D model cannot show."""

from __future__ import annotations

import numpy as np
import pytest

from needlesteer.tissue.model import TissueModel
from needlesteer.tissue.params import InteractionParameters, MeshSettings
from needlesteer.tissue.state import TissueState

SIZE = (20.0, 30.0, 16.0)
ENTRY = np.array([10.0, 0.0, 8.0])
#: needle frame at the entry: body z = world +y, body y = world -z (bevel 0 bends toward -z)
T_ENTRY = np.array([[1.0, 0, 0, 10], [0, 0, 1, 0], [0, -1, 0, 8], [0, 0, 0, 1]])


def _model(markers: np.ndarray, **interaction: float) -> TissueModel:
    ms = MeshSettings(
        element_size_mm=4.0,
        corridor_half_width_mm=2.0,
        corridor_element_size_mm=1.0,
        mesher="structured",
        dimension=3,
    )
    ip = InteractionParameters(
        friction_static_n_per_mm=0.004,
        friction_kinetic_n_per_mm=0.004,
        cutting_force_n=0.004,
        puncture_force_n=0.01,
        **interaction,
    )
    names = tuple(f"m{i}" for i in range(len(markers)))
    return TissueModel(
        SIZE, 30.0, 0.45, "strain", names, markers, ENTRY, np.array([0.0, 1.0, 0.0]), ip, ms
    )


def _insert(
    model: TissueModel, rotations: np.ndarray, lengths: np.ndarray, kappa: float, **kw: str
) -> list[TissueState]:
    """Insert 12 mm, rest 2 s, retract 3 mm: every kind of step."""
    path = model.needle_path(T_ENTRY, rotations, lengths, kappa)
    state = model.initial_state()
    states = []
    b0 = model.puncture_base_mm
    schedule = [(b0 * 0.5, 0.0), *((b0 + b, 0.0) for b in np.arange(1.0, 12.5, 1.0))]
    schedule += [(b0 + 12.0, 1.0), (b0 + 12.0, 1.0), (b0 + 10.5, 0.0), (b0 + 9.0, 0.0)]
    for base, dt in schedule:
        state = model.step(path, state, base, dt, **kw)  # type: ignore[arg-type]
        states.append(state)
    return states


def test_the_3d_real_time_step_equals_the_full_sparse_solve_on_an_out_of_plane_plan() -> None:
    markers = np.array([[11.0, 8.0, 9.0], [9.0, 14.0, 6.5], [12.0, 20.0, 8.0]])
    model = _model(markers)
    # bevel turned a quarter at 6 mm: the needle bends toward -z, then toward +x
    args = (np.array([0.0, np.pi / 2]), np.array([6.0, 10.0]), 0.02)
    fast = _insert(model, *args)
    reference = _insert(model, *args, solver="reference")
    scale = max(np.abs(s.markers_mm - markers).max() for s in fast)
    assert scale > 1e-3  # the tissue really moves
    for a, b in zip(fast, reference, strict=True):
        np.testing.assert_allclose(a.markers_mm, b.markers_mm, rtol=0, atol=1e-8 * scale)
        np.testing.assert_allclose(a.tangential_n, b.tangential_n, atol=1e-8)
        np.testing.assert_array_equal(a.stick, b.stick)
    assert len(fast[-5].points_s) >= 10 and fast[-1].tip_arc_mm < fast[-5].tip_arc_mm


def test_a_straight_insertion_on_the_symmetry_planes_gives_a_mirror_symmetric_field() -> None:
    # markers in mirror pairs about x = 10 and about z = 8
    base = np.array([[12.5, 6.0, 9.5], [11.0, 12.0, 10.5], [13.0, 18.0, 8.5]])
    mx, mz = base.copy(), base.copy()
    mx[:, 0] = 20.0 - mx[:, 0]
    mz[:, 2] = 16.0 - mz[:, 2]
    model = _model(np.vstack([base, mx, mz]))
    final = _insert(model, np.zeros(1), np.array([20.0]), 0.0)[-5]
    u = final.markers_mm - model.markers_mm
    ub, ux, uz = u[:3], u[3:6], u[6:]
    assert np.abs(ub).max() > 1e-3
    np.testing.assert_allclose(ux, ub * [-1.0, 1.0, 1.0], atol=1e-10)
    np.testing.assert_allclose(uz, ub * [1.0, 1.0, -1.0], atol=1e-10)


def test_the_tissue_moves_out_of_the_needle_plane_in_3d() -> None:
    markers = np.array([[10.0, 10.0, 10.0], [10.0, 10.0, 6.0]])  # above and below the needle
    model = _model(markers)
    straight = _insert(model, np.zeros(1), np.array([20.0]), 0.0)[-5]
    bent = _insert(model, np.zeros(1), np.array([20.0]), 0.03)[-5]  # bends toward -z
    u_straight = straight.markers_mm - markers
    u_bent = bent.markers_mm - markers
    # a straight needle pushes the two markers apart symmetrically in z ...
    assert u_straight[0, 2] == pytest.approx(-u_straight[1, 2], abs=1e-10)
    # ... a needle bending toward -z carries both toward -z: motion out of the plane z = 8
    assert u_bent[0, 2] - u_straight[0, 2] < -1e-3
    assert u_bent[1, 2] - u_straight[1, 2] < -1e-3
