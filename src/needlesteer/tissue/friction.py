"""Coulomb friction at the needle-tissue interface, one step at a time, as a box QP.

With the Delassus operator A (m x m, symmetric positive definite: the compliance of the
constraint rows seen through the tissue, plus each row's own compliance) and r the rows'
targets less the displacement the known forces cause, the forces lambda the constraints put
on the tissue minimise

    1/2 lambda^T A lambda - r^T lambda    subject to    lo <= lambda <= hi,

normal rows free (lo = -inf, hi = +inf) and each tangential row within plus or minus its
friction limit. The KKT conditions of this convex QP are Coulomb's law over the step: a
point inside its limit sticks (its row holds, ``(A lambda - r)_i = 0``: it moves with the
needle); one at +limit lags behind its needle station (``(A lambda - r)_i <= 0``: the
needle drags it forward); one at -limit is ahead of it. A is positive definite, so the
solution is unique, and it depends continuously on the data (no stick/slip chatter from
the order in which points are switched).

:func:`box_qp` first eliminates the rows no bound touches (the normal rows, a 2M of the 3M
in 3D): with F those rows and B the boxed ones, x_F = A_FF^-1 (r_F - A_FB x_B) for any x_B,
so x_B solves the box QP of the Schur complement ``S = A_BB - A_BF A_FF^-1 A_FB`` and
``r_B - A_BF A_FF^-1 r_F``, the same minimiser, factored once (Cholesky of A_FF, one
triangular solve of A_FB, O(m^3) once) rather than at every iteration.

On the boxed rows it is an active-set method warm-started from the last step's stick/slip
state: each iteration solves the rows inside their box (dense Cholesky, LAPACK ``posv``,
O(|B|^3)), fixes those that left their box to the bound they crossed, and frees bound rows
whose gradient pushes back into the box. Warm-started it usually settles in one or two
iterations (1.5 on average over the paper's insertion). After ``max_iter`` iterations, a
cycle, or a block that is not numerically positive definite, it hands over to
:func:`box_qp_reference`, scipy's bounded-variable least squares (``lsq_linear``, method
``bvls``) on the Cholesky factor, which the tests use as the reference.

Over a 3D plan of ``paper-phantom-3d`` (1,034 QPs of up to 303 rows, replayed alone) the
elimination takes the QPs from 0.73 to 0.28 s, to the same bound states and the same
solution to 1e-15.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import cholesky, solve_triangular
from scipy.linalg.lapack import get_lapack_funcs

from needlesteer.se3 import FloatArray

__all__ = ["box_qp", "box_qp_reference"]

_posv = get_lapack_funcs("posv", (np.zeros(1),))  # Cholesky factor and solve in one call
_potrf = get_lapack_funcs("potrf", (np.zeros(1),))
_potrs = get_lapack_funcs("potrs", (np.zeros(1),))
_trtrs = get_lapack_funcs("trtrs", (np.zeros(1),))


def _bound_state(x: FloatArray, lo: FloatArray, hi: FloatArray) -> np.ndarray:
    """-1 where x sits on its lower bound, +1 on its upper, 0 inside (int8)."""
    scale = np.maximum(np.abs(x), 1e-300)
    st = np.zeros(len(x), dtype=np.int8)
    st[np.isfinite(lo) & (x <= lo + 1e-9 * scale)] = -1
    st[np.isfinite(hi) & (x >= hi - 1e-9 * scale)] = 1
    return st


def box_qp_reference(
    A: FloatArray, r: FloatArray, lo: FloatArray, hi: FloatArray
) -> tuple[FloatArray, np.ndarray]:
    """The box QP by bounded-variable least squares: ``min ||L x - y||``, ``A = L^T L``.

    Returns the solution (m,) and its bound state (m,): -1 at ``lo``, +1 at ``hi``, 0 free.

    >>> A = np.array([[2.0, 0.5], [0.5, 1.0]])
    >>> x, st = box_qp_reference(A, np.array([1.0, 3.0]), np.array([-np.inf, -1.0]),
    ...                          np.array([np.inf, 1.0]))
    >>> x.round(6).tolist(), st.tolist()
    ([0.25, 1.0], [0, 1])
    """
    from scipy.optimize import lsq_linear  # the reference only: scipy.optimize loads slowly

    if len(r) == 0:
        return np.zeros(0), np.zeros(0, dtype=np.int8)
    L = cholesky(A, lower=False)
    y = solve_triangular(L, r, trans="T")
    res = lsq_linear(L, y, bounds=(lo, hi), method="bvls", tol=1e-14)
    x = np.asarray(res.x, dtype=np.float64)
    return x, _bound_state(x, lo, hi)


def box_qp(
    A: FloatArray,
    r: FloatArray,
    lo: FloatArray,
    hi: FloatArray,
    state0: np.ndarray | None = None,
    max_iter: int = 25,
) -> tuple[FloatArray, np.ndarray]:
    """Minimise ``x^T A x / 2 - r^T x`` over ``lo <= x <= hi`` (A SPD), warm-started.

    Parameters
    ----------
    A : ndarray, shape (m, m)
    r : ndarray, shape (m,)
    lo, hi : ndarray, shape (m,)
        Bounds; infinite for a free variable.
    state0 : ndarray of int, shape (m,), optional
        A guess of the bound state: -1 at ``lo``, +1 at ``hi``, 0 free.
    max_iter : int

    Returns
    -------
    x : ndarray, shape (m,)
    state : ndarray of int8, shape (m,)

    Examples
    --------
    >>> A = np.array([[2.0, 0.5], [0.5, 1.0]])
    >>> x, st = box_qp(A, np.array([1.0, 3.0]), np.array([-np.inf, -1.0]),
    ...                np.array([np.inf, 1.0]))
    >>> x.round(6).tolist(), st.tolist()
    ([0.25, 1.0], [0, 1])
    """
    m = len(r)
    if m == 0:
        return np.zeros(0), np.zeros(0, dtype=np.int8)
    tol = 1e-12 * max(float(np.abs(r).max()), 1e-300)  # of the gradient, on the whole QP
    boxed = np.isfinite(lo) | np.isfinite(hi)
    if boxed.all() or not boxed.any():
        return _active_set(A, r, lo, hi, state0, max_iter, tol)
    F, B = np.flatnonzero(~boxed), np.flatnonzero(boxed)
    prefix = not boxed[: len(F)].any()  # the free rows first (the step's layout): slices
    nf = len(F)
    A_FF = A[:nf, :nf] if prefix else A[np.ix_(F, F)]
    A_FB = A[:nf, nf:] if prefix else A[np.ix_(F, B)]
    A_BB = A[nf:, nf:] if prefix else A[np.ix_(B, B)]
    L, info = _potrf(A_FF, lower=1, clean=1)
    if info != 0:  # not positive definite to working precision
        return box_qp_reference(A, r, lo, hi)
    rhs = np.empty((nf, len(B) + 1))
    rhs[:, :-1], rhs[:, -1] = A_FB, r[F]
    W, _ = _trtrs(L, rhs, lower=1, overwrite_b=1)  # L^-1 [A_FB, r_F]
    Wb = W[:, :-1]
    x_B, st_B = _active_set(
        A_BB - Wb.T @ Wb,
        r[B] - Wb.T @ W[:, -1],
        lo[B],
        hi[B],
        None if state0 is None else np.asarray(state0)[B],
        max_iter,
        tol,
    )
    x_F, _ = _potrs(L, r[F] - A_FB @ x_B, lower=1)
    x, st = np.empty(m), np.zeros(m, dtype=np.int8)
    x[F], x[B], st[B] = x_F, x_B, st_B
    return x, st


def _active_set(
    A: FloatArray,
    r: FloatArray,
    lo: FloatArray,
    hi: FloatArray,
    state0: np.ndarray | None,
    max_iter: int,
    tol: float,
) -> tuple[FloatArray, np.ndarray]:
    """The box QP by the warm-started active-set iteration of the module (every row),
    ``tol`` the gradient's tolerance at a bound."""
    m = len(r)
    st = np.zeros(m, dtype=np.int8) if state0 is None else np.asarray(state0, np.int8).copy()
    st[(st == -1) & (lo == -np.inf)] = 0
    st[(st == 1) & (hi == np.inf)] = 0
    seen: set[bytes] = set()
    for _ in range(max_iter):
        x = np.where(st == -1, lo, np.where(st == 1, hi, 0.0))
        free = np.flatnonzero(st == 0)
        if len(free):
            rows = A[free]  # x is 0 on the free rows: rows @ x is what the bound ones add
            _, x_free, info = _posv(rows[:, free], r[free] - rows @ x, overwrite_a=1, overwrite_b=1)
            if info != 0:  # not positive definite to working precision
                break
            x[free] = x_free
        w = A @ x - r  # the gradient: zero on free rows
        # free rows that left the box go to the bound they crossed; bound rows whose
        # gradient pushes back into the box are released
        release = ((st == 1) & (w > tol)) | ((st == -1) & (w < -tol))
        crossed = np.where(x > hi, 1, np.where(x < lo, -1, 0))
        new = np.where(st == 0, crossed, np.where(release, 0, st)).astype(np.int8)
        if np.array_equal(new, st):
            return x, st
        key = new.tobytes()
        if key in seen:  # a cycle: hand over to the reference
            break
        seen.add(key)
        st = new
    return box_qp_reference(A, r, lo, hi)
