"""SE(3) helpers against scipy: expm of twists, rotation matrices, inverse and validity."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from needlesteer.se3 import exp6, hat3, hat6, inv, is_se3, make_pose, rot_x, rot_z, vee3

finite = st.floats(-3.0, 3.0, allow_nan=False)
twists = st.lists(st.floats(-5.0, 5.0, allow_nan=False), min_size=6, max_size=6)


@given(twists)
def test_exp6_matches_scipy_expm(xi: list[float]) -> None:
    np.testing.assert_allclose(exp6(xi), expm(hat6(xi)), atol=1e-9)


@given(st.floats(-1e-6, 1e-6, allow_nan=False), finite)
def test_exp6_keeps_digits_for_tiny_rotations(w: float, v: float) -> None:
    xi = [w, 0.0, 0.0, 0.0, 0.0, v]
    np.testing.assert_allclose(exp6(xi), expm(hat6(xi)), rtol=1e-12, atol=1e-15)


@given(finite)
def test_rotations_match_scipy(angle: float) -> None:
    np.testing.assert_allclose(
        rot_x(angle), Rotation.from_euler("x", angle).as_matrix(), atol=1e-12
    )
    np.testing.assert_allclose(
        rot_z(angle), Rotation.from_euler("z", angle).as_matrix(), atol=1e-12
    )


@given(st.lists(finite, min_size=3, max_size=3), st.lists(finite, min_size=3, max_size=3))
def test_hat_vee_and_cross(w: list[float], v: list[float]) -> None:
    np.testing.assert_allclose(hat3(w) @ v, np.cross(w, v), atol=1e-12)
    np.testing.assert_allclose(vee3(hat3(w)), w)


@settings(max_examples=50)
@given(
    st.lists(finite, min_size=3, max_size=3),
    st.lists(finite, min_size=3, max_size=3),
    st.lists(finite, min_size=3, max_size=3),
)
def test_inverse_compose_and_validity(rv: list[float], p: list[float], rv2: list[float]) -> None:
    A = make_pose(Rotation.from_rotvec(rv).as_matrix(), p)
    B = make_pose(Rotation.from_rotvec(rv2).as_matrix(), rv)
    assert is_se3(A) and is_se3(B) and is_se3(A @ B)
    np.testing.assert_allclose(inv(A), np.linalg.inv(A), atol=1e-9)
    np.testing.assert_allclose(inv(A @ B), inv(B) @ inv(A), atol=1e-9)
    np.testing.assert_allclose(A @ inv(A), np.eye(4), atol=1e-12)


def test_is_se3_rejects_non_rigid() -> None:
    assert not is_se3(np.diag([1.0, 1.0, -1.0, 1.0]))  # a reflection
    assert not is_se3(np.diag([2.0, 1.0, 1.0, 1.0]))  # a scaling
    bad = np.eye(4)
    bad[3, 0] = 1.0
    assert not is_se3(bad)
    assert not is_se3(np.full((4, 4), np.nan))
    assert not is_se3(np.eye(3))
