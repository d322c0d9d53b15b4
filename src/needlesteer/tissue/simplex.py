"""Triangles and tetrahedra: the Lagrange shape functions at a point, and the affine maps.

What the point locator of :class:`needlesteer.tissue.fe.ElasticModel` needs of a simplex,
written out for speed and in scikit-fem's local order (its vertices, then its edges'
midpoints for P2), which the tests check against scikit-fem's own ``Basis.probes``.
O(P) for P points; O(E) for the maps of E elements.
"""

from __future__ import annotations

import numpy as np

from needlesteer.se3 import FloatArray

__all__ = ["EDGE_PAIRS", "first_barycentric", "inverse_maps", "lagrange_weights", "shape_count"]

EDGE_PAIRS = {
    2: ((0, 1), (1, 2), (0, 2)),
    3: ((0, 1), (1, 2), (0, 2), (0, 3), (1, 3), (2, 3)),
}
"""The edges of a triangle and a tetrahedron in scikit-fem's local order (P2's edge dofs)."""

_EDGE_ENDS = {
    d: (np.array([i for i, _ in pairs]), np.array([j for _, j in pairs]))
    for d, pairs in EDGE_PAIRS.items()
}


def shape_count(dim: int, order: int) -> int:
    """Shape functions of a P1 or P2 simplex: its vertices, and for P2 its edges.

    >>> shape_count(2, 2), shape_count(3, 1), shape_count(3, 2)
    (6, 4, 10)
    """
    return dim + 1 + (len(EDGE_PAIRS[dim]) if order == 2 else 0)


def first_barycentric(xi: FloatArray) -> FloatArray:
    """The first barycentric coordinate ``1 - xi_0 - xi_1 (- xi_2)`` of reference
    coordinates ``xi`` (d, ...), subtracted in that order (the order the 2D model always
    used, so that its results do not move by a rounding).

    >>> first_barycentric(np.array([[0.25], [0.5]]))
    array([0.25])
    """
    out = 1.0 - xi[0]
    for k in range(1, xi.shape[0]):
        out = out - xi[k]
    return np.asarray(out)


def lagrange_weights(xi: FloatArray, order: int) -> FloatArray:
    """The P1 or P2 shape functions (P, nb) at reference coordinates ``xi`` (d, P).

    With barycentric coordinates l = (1 - sum xi, xi): P1 is l; P2 is l_i (2 l_i - 1) at
    the vertices and 4 l_i l_j at the edges.

    >>> lagrange_weights(np.array([[0.5], [0.5]]), 2).round(12).tolist()
    [[0.0, 0.0, 0.0, 0.0, 1.0, 0.0]]
    """
    d = xi.shape[0]
    lam = np.vstack([first_barycentric(xi), xi])  # (d + 1, P)
    if order == 1:
        return np.ascontiguousarray(lam.T)
    w = np.empty((xi.shape[1], shape_count(d, 2)))
    w[:, : d + 1] = (lam * (2 * lam - 1)).T
    i, j = _EDGE_ENDS[d]
    w[:, d + 1 :] = (4 * lam[i] * lam[j]).T
    return w


def inverse_maps(p: FloatArray, t: np.ndarray) -> FloatArray:
    """The inverses (d, d, E) of the elements' affine maps ``x = A xi + p[t[0]]``.

    Triangles by the written-out 2 x 2 inverse, tetrahedra by numpy's batched inverse.

    >>> inverse_maps(np.array([[0.0, 2, 0], [0, 0, 4]]), np.array([[0], [1], [2]]))[:, :, 0] + 0.0
    array([[0.5 , 0.  ],
           [0.  , 0.25]])
    """
    if p.shape[0] == 2:
        e1, e2 = p[:, t[1]] - p[:, t[0]], p[:, t[2]] - p[:, t[0]]
        det = e1[0] * e2[1] - e1[1] * e2[0]
        return np.stack([[e2[1], -e2[0]], [-e1[1], e1[0]]]) / det
    A = np.stack([p[:, t[k]] - p[:, t[0]] for k in range(1, 4)], axis=-1)  # (3, E, 3)
    return np.ascontiguousarray(np.linalg.inv(A.transpose(1, 0, 2)).transpose(1, 2, 0))
