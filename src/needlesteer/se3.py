"""Pure functions on rigid transforms: (3, 3) rotations, (4, 4) poses, (6,) twists.

Twists are ordered ``(omega, v)`` as in Lynch and Park, *Modern Robotics*; a pose
``T_a_b`` maps coordinates in frame ``b`` to frame ``a`` so that
``T_world_tip = T_world_base @ T_base_tip``. Lengths are in millimetres, angles in
radians. Every function takes and returns float64 numpy arrays and never mutates
its input.

The exponential of a twist uses the closed form (Rodrigues for the rotation and the
matching left Jacobian for the translation), written with ``sin(x)/x``-type
factors that keep their digits for small angles.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

__all__ = [
    "FloatArray",
    "exp6",
    "hat3",
    "hat6",
    "inv",
    "is_se3",
    "make_pose",
    "rot_x",
    "rot_z",
    "vee3",
]


def hat3(w: ArrayLike) -> FloatArray:
    """Skew-symmetric (3, 3) matrix of a 3-vector, so that ``hat3(w) @ v == cross(w, v)``.

    >>> hat3([1.0, 2.0, 3.0]) @ np.array([4.0, 5.0, 6.0])
    array([-3.,  6., -3.])
    """
    x, y, z = np.asarray(w, dtype=np.float64)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def vee3(W: ArrayLike) -> FloatArray:
    """Inverse of :func:`hat3`: the 3-vector of a skew-symmetric (3, 3) matrix.

    >>> vee3(hat3([1.0, 2.0, 3.0]))
    array([1., 2., 3.])
    """
    W = np.asarray(W, dtype=np.float64)
    return np.array([W[2, 1], W[0, 2], W[1, 0]])


def hat6(xi: ArrayLike) -> FloatArray:
    """The (4, 4) matrix in se(3) of a twist ``xi = (omega, v)``.

    >>> hat6([0.0, 0.0, 1.0, 1.0, 0.0, 0.0])[:3, 3]
    array([1., 0., 0.])
    """
    xi = np.asarray(xi, dtype=np.float64)
    out = np.zeros((4, 4))
    out[:3, :3] = hat3(xi[:3])
    out[:3, 3] = xi[3:]
    return out


def _sinc(x: float) -> float:
    """sin(x) / x, exact at 0."""
    return float(np.sinc(x / np.pi))


def _one_minus_cos_over_sq(x: float) -> float:
    """(1 - cos x) / x**2 = sinc(x/2)**2 / 2, with no cancellation for small x."""
    s = _sinc(0.5 * x)
    return 0.5 * s * s


def _x_minus_sin_over_cube(x: float) -> float:
    """(x - sin x) / x**3, by its series for small x."""
    if abs(x) < 1e-2:
        x2 = x * x
        return 1.0 / 6.0 - x2 / 120.0 + x2 * x2 / 5040.0
    return float((x - np.sin(x)) / x**3)


def exp6(xi: ArrayLike) -> FloatArray:
    """Exponential of a twist ``xi = (omega, v)``: the pose reached after unit time.

    Parameters
    ----------
    xi : array_like, shape (6,)
        Twist, rotation part first (rad) then translation part (mm).

    Returns
    -------
    T : ndarray, shape (4, 4)

    Examples
    --------
    A quarter turn about z:

    >>> np.round(exp6([0, 0, np.pi / 2, 0, 0, 0])[:2, :2], 12)
    array([[ 0., -1.],
           [ 1.,  0.]])
    """
    xi = np.asarray(xi, dtype=np.float64)
    w, v = xi[:3], xi[3:]
    theta = float(np.linalg.norm(w))
    W = hat3(w)
    W2 = W @ W
    a = _sinc(theta)
    b = _one_minus_cos_over_sq(theta)
    c = _x_minus_sin_over_cube(theta)
    T = np.eye(4)
    T[:3, :3] = np.eye(3) + a * W + b * W2
    T[:3, 3] = (np.eye(3) + b * W + c * W2) @ v
    return T


def rot_x(angle_rad: float) -> FloatArray:
    """(3, 3) rotation about x by ``angle_rad``.

    >>> np.round(rot_x(np.pi / 2) @ [0.0, 1.0, 0.0], 12)
    array([0., 0., 1.])
    """
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_z(angle_rad: float) -> FloatArray:
    """(3, 3) rotation about z by ``angle_rad``.

    >>> np.round(rot_z(np.pi / 2) @ [1.0, 0.0, 0.0], 12)
    array([0., 1., 0.])
    """
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def make_pose(R: ArrayLike, p: ArrayLike) -> FloatArray:
    """(4, 4) pose from a (3, 3) rotation and a (3,) position in mm.

    >>> make_pose(np.eye(3), [1.0, 2.0, 3.0])[:, 3]
    array([1., 2., 3., 1.])
    """
    T = np.eye(4)
    T[:3, :3] = np.asarray(R, dtype=np.float64)
    T[:3, 3] = np.asarray(p, dtype=np.float64)
    return T


def inv(T: ArrayLike) -> FloatArray:
    """Inverse of a (4, 4) pose, using R^T rather than a general matrix inverse.

    >>> T = make_pose(rot_z(0.3), [1.0, 2.0, 3.0])
    >>> bool(np.allclose(inv(T) @ T, np.eye(4)))
    True
    """
    T = np.asarray(T, dtype=np.float64)
    R, p = T[:3, :3], T[:3, 3]
    return make_pose(R.T, -R.T @ p)


def is_se3(T: ArrayLike, atol: float = 1e-9) -> bool:
    """True when ``T`` is a (4, 4) rigid transform: orthonormal R, det(R) = +1, last row 0 0 0 1.

    >>> is_se3(np.eye(4)), is_se3(np.diag([1.0, 1.0, -1.0, 1.0]))
    (True, False)
    """
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return False
    R = T[:3, :3]
    return bool(
        np.allclose(R.T @ R, np.eye(3), atol=atol)
        and abs(np.linalg.det(R) - 1.0) < atol
        and np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=atol)
    )
