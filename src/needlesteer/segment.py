"""One segment of a bevel-tip needle: turn the base, then insert along an arc (paper eq. 5).

The needle follows the unicycle model of Webster et al. (2006) with SPEC.md's sign of the
bend: in the tip body frame, z is the insertion direction and the bevel at angle 0 makes
the tip curve toward body +y. Per unit insertion length the tip frame follows the body
twist ``xi = (omega, v) = (-kappa, 0, 0, 0, 0, 1)``. A segment is "turn the base by phi
about body z, then insert l along the arc" (paper eq. 5, Figure 4)::

    g(phi, l) = Rz(phi) @ Arc(kappa, l) = expm(phi * zhat) @ expm(l * xi^)

``Arc`` is a rotation about body x by ``-kappa * l`` with translation
``[0, 2 sin^2(kappa l / 2) / kappa, sin(kappa l) / kappa]``, evaluated here as
``[0, l sin(kl/2) sinc(kl/2), l sinc(kl)]`` so that a straight needle (kappa = 0) is the
same formula and a curvature of 1e-10 /mm loses no digits.

Cost: O(1) per segment, in closed form (no matrix exponential);
:func:`segment_transforms` evaluates any array of segments in one set of numpy calls.
Forward kinematics (:mod:`needlesteer.kinematics`) and inverse kinematics
(:mod:`needlesteer.inverse_kinematics`) are built on these.

All lengths are in mm, curvature in 1/mm, angles in radians.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from needlesteer.se3 import FloatArray, make_pose, rot_x

__all__ = [
    "arc_position",
    "arc_transform",
    "segment_transform",
    "segment_transforms",
    "wrap_angle",
]


def _sinc(x: FloatArray | float) -> FloatArray:
    """sin(x) / x, exact at 0, elementwise."""
    return np.asarray(np.sinc(np.asarray(x) / np.pi), dtype=np.float64)


def arc_position(kappa: float | FloatArray, s: FloatArray | float) -> FloatArray:
    """Position (..., 3) in the segment frame after an arc of length ``s`` mm (``kappa``
    one curvature, or one per arc, broadcast with ``s``)."""
    s = np.asarray(s, dtype=np.float64)
    half = 0.5 * kappa * s
    y = s * np.sin(half) * _sinc(half)
    z = s * _sinc(kappa * s)
    return np.stack([np.zeros_like(s), y, z], axis=-1)


def arc_transform(kappa: float, length_mm: float) -> FloatArray:
    """(4, 4) transform of an arc of curvature ``kappa`` (1/mm) and length ``length_mm``.

    Examples
    --------
    A quarter circle of radius 10 mm ends 10 mm ahead and 10 mm to the side (body +y),
    pointing along +y:

    >>> T = arc_transform(0.1, 10 * np.pi / 2)
    >>> np.round(T[:3, 3], 9), np.round(T[:3, 2], 9)
    (array([ 0., 10., 10.]), array([0., 1., 0.]))
    """
    return make_pose(rot_x(-kappa * length_mm), arc_position(kappa, length_mm))


def segment_transform(phi_rad: float, length_mm: float, kappa: float) -> FloatArray:
    """``g(phi, l) = Rz(phi) @ Arc(kappa, l)``: turn about body z, then insert along the arc.

    Written out in closed form (this is the inner loop of inverse kinematics); the tests
    check it against the product of exponentials.

    A half turn, then 10 mm of a 100 mm-radius arc: the tip bends toward body -y.

    >>> T = segment_transform(np.pi, 10.0, 0.01)
    >>> np.round(T[1:3, 3], 6)
    array([-0.499583,  9.983342])
    """
    theta = kappa * length_mm
    half = 0.5 * theta
    c, s = math.cos(phi_rad), math.sin(phi_rad)
    ct, st = math.cos(theta), math.sin(theta)
    sinc_half = math.sin(half) / half if half != 0.0 else 1.0
    sinc = st / theta if theta != 0.0 else 1.0
    y = length_mm * math.sin(half) * sinc_half
    z = length_mm * sinc
    return np.array(
        [
            [c, -s * ct, -s * st, -s * y],
            [s, c * ct, c * st, c * y],
            [0.0, -st, ct, z],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def wrap_angle(angle_rad: ArrayLike) -> FloatArray:
    """Wrap angles to [-pi, pi).

    >>> wrap_angle([np.pi, 3 * np.pi / 2]) / np.pi
    array([-1. , -0.5])
    """
    a = np.asarray(angle_rad, dtype=np.float64)
    return np.asarray((a + np.pi) % (2.0 * np.pi) - np.pi, dtype=np.float64)


def segment_transforms(
    phi: FloatArray, length: FloatArray, kappa: float | FloatArray
) -> FloatArray:
    """:func:`segment_transform` of turns and lengths of one shape (...) at once, at one
    curvature or one each (broadcast): (..., 4, 4)."""
    theta = kappa * length
    half = 0.5 * theta
    c, s = np.cos(phi), np.sin(phi)
    ct, st = np.cos(theta), np.sin(theta)
    sh = np.sin(half)
    # l sin(h) sinc(h) and l sinc(theta), as segment_transform: each quotient guarded by
    # its own divisor (a subnormal theta halves to 0) and taken before the product with l
    # (st / kappa loses l's digits where theta is subnormal)
    bent, half_bent = theta != 0.0, half != 0.0
    y = length * sh * np.where(half_bent, sh / np.where(half_bent, half, 1.0), 1.0)
    z = length * np.where(bent, st / np.where(bent, theta, 1.0), 1.0)
    zero, one = np.zeros_like(theta), np.ones_like(theta)
    rows = [c, -s * ct, -s * st, -s * y, s, c * ct, c * st, c * y]
    rows += [zero, -st, ct, z, zero, zero, zero, one]
    return np.stack(rows, axis=-1).reshape(*theta.shape, 4, 4)
