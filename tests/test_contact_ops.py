"""The small dense operations of a contact step: their fast forms give the same bits as
the plain ones."""

from __future__ import annotations

import numpy as np
import pytest

from needlesteer.tissue.contact import directional_block, normal_frames


def _gathered(B: np.ndarray, pts: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """``D^T B D`` by gathering B's columns and rows point by point (the plain form)."""
    d = dirs.shape[1]
    cols = [d * pts + c for c in range(d)]
    BD = B[:, cols[0]] * dirs[:, 0]
    for c in range(1, d):
        BD = BD + B[:, cols[c]] * dirs[:, c]
    A = BD[cols[0]] * dirs[:, 0:1]
    for c in range(1, d):
        A = A + BD[cols[c]] * dirs[:, c : c + 1]
    return np.asarray(A)


@pytest.mark.parametrize("d", [2, 3])
def test_the_tiled_directional_block_is_the_gathered_one_to_the_bit(d: int) -> None:
    rng = np.random.default_rng(d)
    for _ in range(100):
        M = int(rng.integers(1, 25))
        N = M + int(rng.integers(0, 2))  # a cutting point as one more body, or none
        groups = int(rng.integers(1, d + 1))
        tail = rng.integers(0, N, size=int(rng.integers(0, 5)))
        pts = np.concatenate([np.tile(np.arange(M), groups), tail])
        B = rng.normal(size=(d * N, d * N))
        dirs = rng.normal(size=(len(pts), d))
        want = _gathered(B, pts, dirs)
        np.testing.assert_array_equal(directional_block(B, pts, dirs, (M, groups)), want)
        np.testing.assert_array_equal(directional_block(B, pts, dirs), want)
        D = np.zeros((d * N, len(pts)))  # the rows' directions as a matrix
        for a, (p, v) in enumerate(zip(pts, dirs, strict=True)):
            D[d * p : d * p + d, a] += v
        np.testing.assert_allclose(want, D.T @ B @ D, rtol=1e-10, atol=1e-10)


def test_a_directional_block_refuses_tiles_its_points_are_not() -> None:
    B = np.eye(6)
    with pytest.raises(ValueError, match="runs"):
        directional_block(B, np.array([1, 0]), np.ones((2, 3)), (2, 1))


def test_normal_frames_in_3d_are_orthonormal_and_the_cross_product_of_the_first() -> None:
    rng = np.random.default_rng(4)
    t = rng.normal(size=(500, 3))
    t[:100, rng.integers(3)] = 0.0  # tangents in a coordinate plane
    t[100:110] = np.eye(3)[rng.integers(3, size=10)]  # along an axis
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    f = normal_frames(t)
    frame = np.concatenate([t[:, None], f], axis=1)  # (M, 3, 3): t, n1, n2
    np.testing.assert_allclose(frame @ frame.transpose(0, 2, 1), np.tile(np.eye(3), (500, 1, 1)),
                               atol=1e-14)  # fmt: skip
    np.testing.assert_array_equal(f[:, 1], np.cross(t, f[:, 0]))
    assert np.all(np.linalg.det(frame) > 0)  # right-handed: t, n1, t x n1
