"""Inverse kinematics of a bevel-tip needle: the turns and last length that reach a point.

:func:`inverse_kinematics` solves for the n relative turns and the length of the last
segment (equivalently, the total insertion depth) so that the tip stops on a target
point: a bounded nonlinear least-squares problem with the exact Jacobian, solved by
damped least squares (Levenberg-Marquardt with minimum-norm steps; scipy's trust-region
reflective method is the reference the tests compare it with). The columns are
``z_{i-1} x (p_tip - p_{i-1})`` for a turn about the axis of the frame before segment i,
and the tip tangent for the last length. Cost per evaluation: O(n) 4 x 4 products; a
solve takes tens of evaluations. :func:`inverse_kinematics_many` solves M problems from
one start frame together (the fan planner's M candidates): each follows its own
iteration, and the M share every numpy call, which is what a solve of this size costs.

Damped least squares can stall in a local minimum of |r| from every start (measured: 3 of
1,000 random reachable targets, curvature up to 0.05 /mm, up to 6 segments, from the fan's
21 starts). Before it gives up, :func:`inverse_kinematics_many` polishes the
``_FALLBACK_ROWS`` rows that ended nearest by scipy's trust-region reflective least squares
from where they stopped, and keeps the first that reaches the tolerance. That costs
nothing when a row reaches, and at most ``_FALLBACK_ROWS`` trust-region solves (up to 200
evaluations each) when none does.

All lengths are in mm, curvature in 1/mm, angles in radians.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from needlesteer.se3 import FloatArray
from needlesteer.segment import segment_transform, segment_transforms, wrap_angle

__all__ = ["IKSolution", "IKSolver", "inverse_kinematics", "inverse_kinematics_many"]

IKSolver = Literal["dls", "scipy"]
"""``dls``: damped least squares (:func:`_damped_least_squares`, the default); ``scipy``:
``scipy.optimize.least_squares`` (trust-region reflective), the reference."""


@dataclass(frozen=True)
class IKSolution:
    """Result of :func:`inverse_kinematics`.

    Attributes
    ----------
    rotations_rad : ndarray, shape (n,)
        Relative base turns, wrapped to [-pi, pi).
    lengths_mm : ndarray, shape (n,)
        Segment lengths; all but the last are the nominal ones.
    residual_mm : float
        Distance from the reached tip to the target.
    reachable : bool
        ``residual_mm <= tol_mm``.
    tip_mm : ndarray, shape (3,)
        The tip position the solution reaches.
    n_evaluations : int
        Residual evaluations used by the solver.
    """

    rotations_rad: FloatArray
    lengths_mm: FloatArray
    residual_mm: float
    reachable: bool
    tip_mm: FloatArray
    n_evaluations: int

    @property
    def depth_mm(self) -> float:
        """Total insertion depth (arc length), mm."""
        return float(self.lengths_mm.sum())


_PLANAR_NUDGE_RAD = 1e-3
_DLS_MAX_ITER = 100
_FALLBACK_ROWS = 3  # rows polished by the trust-region solve when no row reaches


def _damped_least_squares(
    tip_jac: Callable[[FloatArray], tuple[FloatArray, FloatArray]],
    targets: FloatArray,
    x0: FloatArray,
    lo: float,
    hi: float,
) -> tuple[FloatArray, FloatArray]:
    """Levenberg-Marquardt with minimum-norm steps for 3 equations in n + 1 unknowns, for
    M problems at once (rows of ``x0`` (M, n + 1) and ``targets`` (M, 3)).

    Step ``dx = -J^T (J J^T + lambda I)^-1 r`` (a 3 x 3 solve); the last unknown (the last
    segment's length) is clipped to ``[lo, hi]`` and its column dropped while it sits on a
    bound that the gradient pushes against. lambda shrinks after a step that lowers |r|
    and grows after one that does not. A problem stops at |r| < 1e-10 mm, on a step under
    1e-12 or a relative decrease of |r|^2 under 1e-6, or when lambda exceeds 1e8 (a local
    minimum: the target is not reachable from here). Each problem follows its own
    iteration: the batch only shares the numpy calls (``tip_jac`` evaluates the rows still
    running). Returns the solutions and each one's evaluation count.
    """
    x = x0.copy()
    tip, J = tip_jac(x)
    r = tip - targets
    f = np.einsum("mi,mi->m", r, r)
    lam = np.full(len(x), 1e-3)
    nfev = np.ones(len(x))
    running = f >= 1e-20
    eye = np.eye(3)
    for _ in range(_DLS_MAX_ITER):
        if not running.any():
            break
        g_len = np.einsum("mi,mi->m", J[:, :, -1], r)
        pinned = ((x[:, -1] <= lo) & (g_len > 0.0)) | ((x[:, -1] >= hi) & (g_len < 0.0))
        Jw = J.copy()
        Jw[:, :, -1] *= ~pinned[:, None]
        JT = Jw.transpose(0, 2, 1)
        A = np.where(running[:, None, None], Jw @ JT + lam[:, None, None] * eye, eye)
        x_new = x - (JT @ np.linalg.solve(A, r[:, :, None]))[:, :, 0]
        x_new[:, -1] = np.minimum(np.maximum(x_new[:, -1], lo), hi)
        tip_new, J_new = tip_jac(x_new)
        nfev += running
        r_new = tip_new - targets
        f_new = np.einsum("mi,mi->m", r_new, r_new)
        better = running & (f_new < f)
        worse = running & ~better
        step = np.abs(x_new - x).max(axis=1)
        stalled = f - f_new <= 1e-6 * f  # a local minimum with |r| > 0: no more to gain
        x = np.where(better[:, None], x_new, x)
        J = np.where(better[:, None, None], J_new, J)
        r = np.where(better[:, None], r_new, r)
        f = np.where(better, f_new, f)
        lam = np.where(better, np.maximum(lam / 3.0, 1e-12), np.where(worse, 4.0 * lam, lam))
        running &= ~(better & ((step < 1e-12) | stalled)) & ~(worse & (lam > 1e8))
        running &= f >= 1e-20
    return x, nfev


def _one_arc_guess(
    T0: FloatArray, target: FloatArray, kappa: float, x0: FloatArray, lo: float, hi: float
) -> FloatArray:
    """The closest point of one arc, nearly in closed form: the start the solver polishes.

    In the start frame the arc's tip lies at lateral offset ``(1 - cos kl) / k`` in the
    bend direction and depth ``sin(kl) / k``; the turn points the bend at the target's
    lateral direction, and the length meets its depth. (From an arbitrary turn the
    damped least squares crawls along the turn at a point it cannot reach exactly.)
    """
    q = (np.linalg.inv(T0) @ np.append(target, 1.0))[:3]
    bend = segment_transform(0.0, 1.0, kappa)[:2, 3]  # the bend direction at turn 0
    if float(np.hypot(q[0], q[1])) < 1e-9:
        return x0
    turn = math.atan2(q[1], q[0]) - math.atan2(bend[1], bend[0])
    turn = float(x0[0] + wrap_angle(turn - x0[0]))  # the same turn, nearest the guess
    depth = float(np.clip(kappa * q[2], -1.0, 1.0))
    length = float(np.clip(math.asin(depth) / kappa, lo, hi))
    return np.array([turn, length])


def _tips_and_jacobians(
    T_world_start: FloatArray, rotations: FloatArray, lengths: FloatArray, kappa: float | FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Tips (M, 3) and Jacobians (M, 3, n + 1) w.r.t. (rotations, last length) of M plans
    (rows of ``rotations`` and ``lengths``, (M, n))."""
    m, n = rotations.shape
    g = segment_transforms(rotations, lengths, kappa)  # (M, n, 4, 4)
    frames = np.empty((m, n + 1, 4, 4))
    frames[:, 0] = T_world_start
    for i in range(n):
        frames[:, i + 1] = frames[:, i] @ g[:, i]
    tip = frames[:, -1, :3, 3]
    ax = frames[:, :-1, :3, 2]  # z of the frame each turn happens about, (M, n, 3)
    lv = tip[:, None] - frames[:, :-1, :3, 3]  # the lever to the tip
    J = np.empty((m, 3, n + 1))
    J[:, 0, :-1] = ax[..., 1] * lv[..., 2] - ax[..., 2] * lv[..., 1]  # axes x lever, written
    J[:, 1, :-1] = ax[..., 2] * lv[..., 0] - ax[..., 0] * lv[..., 2]  # out: np.cross costs
    J[:, 2, :-1] = ax[..., 0] * lv[..., 1] - ax[..., 1] * lv[..., 0]  # more on small arrays
    J[:, :, -1] = frames[:, -1, :3, 2]
    return tip, J


def inverse_kinematics(
    T_world_start: ArrayLike,
    target_mm: ArrayLike,
    lengths_mm: ArrayLike,
    kappa: float | FloatArray,
    rotations0_rad: ArrayLike,
    *,
    last_length_bounds_mm: tuple[float, float] | None = None,
    tol_mm: float = 0.5,
    solver: IKSolver = "dls",
    fallback: bool = True,
) -> IKSolution:
    """Relative turns and last-segment length that put the tip on ``target_mm``.

    The first n - 1 segments keep their nominal lengths; the last is shortened or
    lengthened within ``last_length_bounds_mm`` so that the tip stops at the target.

    Parameters
    ----------
    T_world_start : array_like, shape (4, 4)
        Tip frame where the plan starts.
    target_mm : array_like, shape (3,)
        Point to reach, world frame, mm.
    lengths_mm : array_like, shape (n,)
        Nominal segment lengths, mm; the last one is the initial guess of its length.
    kappa : float or ndarray, shape (n,)
        Curvature, 1/mm, or each segment's (a duty-cycled plan's: :mod:`needlesteer.duty_cycle`).
    rotations0_rad : array_like, shape (n,)
        Initial guess of the relative turns.
    last_length_bounds_mm : (float, float), optional
        Allowed range of the last segment's length (default: 0 to 10 x its nominal).
    tol_mm : float
        Residual under which the target counts as reached.
    solver : {"dls", "scipy"}
        ``dls``: the damped least-squares iteration of :func:`_damped_least_squares` (fast,
        the default); ``scipy``: ``scipy.optimize.least_squares`` (trust-region reflective),
        the reference the tests compare it with.
    fallback : bool
        ``dls`` only: when it ends beyond ``tol_mm``, polish by the trust-region solve
        from where it stopped (module docstring).

    Returns
    -------
    IKSolution

    Notes
    -----
    A guess whose later turns are all 0 or pi describes a planar path, where the residual
    is stationary in the turns; such a guess is moved by 1e-3 rad before solving so the
    solver can leave the plane.

    Examples
    --------
    >>> sol = inverse_kinematics(np.eye(4), [0.0, 2.0, 50.0], [30.0, 30.0], 1 / 500,
    ...                          [0.0, 0.0])
    >>> sol.reachable, sol.residual_mm < 1e-6
    (True, True)
    """
    if solver == "dls":
        return inverse_kinematics_many(
            T_world_start,
            np.asarray(target_mm, dtype=np.float64)[None],
            lengths_mm,
            kappa,
            np.asarray(rotations0_rad, dtype=np.float64)[None],
            last_length_bounds_mm=last_length_bounds_mm,
            tol_mm=tol_mm,
            fallback=fallback,
        )[0]
    if solver != "scipy":
        raise ValueError(f"solver {solver!r} is not one of 'dls', 'scipy'")
    return _solve_with_scipy(
        T_world_start,
        target_mm,
        lengths_mm,
        kappa,
        rotations0_rad,
        last_length_bounds_mm=last_length_bounds_mm,
        tol_mm=tol_mm,
    )


def _solve_with_scipy(
    T_world_start: ArrayLike,
    target_mm: ArrayLike,
    lengths_mm: ArrayLike,
    kappa: float | FloatArray,
    rotations0_rad: ArrayLike,
    *,
    last_length_bounds_mm: tuple[float, float] | None,
    tol_mm: float,
) -> IKSolution:
    """:func:`inverse_kinematics` by ``scipy.optimize.least_squares`` (trust-region
    reflective) from the same start and with the same Jacobian: the reference solver."""
    T0 = np.asarray(T_world_start, dtype=np.float64)
    target = np.asarray(target_mm, dtype=np.float64)
    lengths = np.array(lengths_mm, dtype=np.float64)
    lo, hi = _length_bounds(lengths, last_length_bounds_mm)
    x0 = _start(T0, target, lengths, kappa, np.asarray(rotations0_rad), lo, hi)
    return _trust_region(T0, target, lengths, kappa, x0, lo, hi, tol_mm, 0)


def _trust_region(
    T0: FloatArray,
    target: FloatArray,
    lengths: FloatArray,
    kappa: float | FloatArray,
    x0: FloatArray,
    lo: float,
    hi: float,
    tol_mm: float,
    nfev0: int,
) -> IKSolution:
    """One solve by ``scipy.optimize.least_squares`` (trust-region reflective) from the
    unknowns ``x0`` (n + 1,); ``nfev0`` evaluations already spent on the row."""
    n = len(lengths)
    x0 = x0.copy()
    x0[-1] = np.clip(x0[-1], lo + 1e-6 * (hi - lo), hi - 1e-6 * (hi - lo))  # strictly inside

    def tip_jac(x: FloatArray) -> tuple[FloatArray, FloatArray]:
        tips, J = _tips_and_jacobians(T0, x[None, :n], _arcs(lengths, x[None]), kappa)
        return tips[0], J[0]

    from scipy.optimize import least_squares  # the reference solver only: a slow import

    res = least_squares(
        lambda x: tip_jac(x)[0] - target,
        x0,
        jac=lambda x: tip_jac(x)[1],
        bounds=(np.append(np.full(n, -np.inf), lo), np.append(np.full(n, np.inf), hi)),
        method="trf",
        xtol=1e-10,
        ftol=1e-10,
        gtol=1e-10,
        max_nfev=200,
    )
    [solution] = _solutions(
        T0, target[None], lengths, kappa, res.x[None], np.array([nfev0 + res.nfev]), tol_mm
    )
    return solution


def inverse_kinematics_many(
    T_world_start: ArrayLike,
    targets_mm: ArrayLike,
    lengths_mm: ArrayLike,
    kappa: float | FloatArray,
    rotations0_rad: ArrayLike,
    *,
    last_length_bounds_mm: tuple[float, float] | None = None,
    tol_mm: float = 0.5,
    fallback: bool = True,
) -> list[IKSolution]:
    """:func:`inverse_kinematics` (``dls``) from M initial guesses at once.

    ``targets_mm`` (M, 3) or (3,), ``rotations0_rad`` (M, n); one solution per row, each
    what it would be solved alone (the rows share the numpy calls, not the iteration).
    The fan planner solves its M candidates this way. When no row reaches ``tol_mm`` (and
    ``fallback``), the nearest ``_FALLBACK_ROWS`` rows are polished by the trust-region
    solve (module docstring), so a row's answer then depends on the batch it was solved in.

    >>> sols = inverse_kinematics_many(np.eye(4), [0.0, 2.0, 50.0], [30.0, 30.0], 1 / 500,
    ...                                [[0.0, 0.0], [3.0, 0.0]])
    >>> [bool(s.residual_mm < 1e-6) for s in sols]
    [True, True]
    """
    T0 = np.asarray(T_world_start, dtype=np.float64)
    lengths = np.array(lengths_mm, dtype=np.float64)
    n = len(lengths)
    if np.ndim(kappa) and np.shape(kappa) != (n,):
        raise ValueError(
            f"kappa must be one curvature or one per segment ({n}), not {np.shape(kappa)}"
        )
    rot0 = np.atleast_2d(np.asarray(rotations0_rad, dtype=np.float64))
    targets = np.broadcast_to(np.asarray(targets_mm, dtype=np.float64), (len(rot0), 3))
    lo, hi = _length_bounds(lengths, last_length_bounds_mm)
    x0 = np.array(
        [_start(T0, t, lengths, kappa, r, lo, hi) for t, r in zip(targets, rot0, strict=True)]
    )

    def tip_jac(x: FloatArray) -> tuple[FloatArray, FloatArray]:
        return _tips_and_jacobians(T0, x[:, :n], _arcs(lengths, x), kappa)

    x, nfev = _damped_least_squares(tip_jac, targets, x0, lo, hi)
    sols = _solutions(T0, targets, lengths, kappa, x, nfev, tol_mm)
    if not fallback or any(s.reachable for s in sols) or hi - lo < 1e-6:  # (fixed last length)
        return sols
    # no row reached: polish the nearest few by the trust-region solve before giving up
    for i in np.argsort([s.residual_mm for s in sols], kind="stable")[:_FALLBACK_ROWS]:
        with np.errstate(divide="ignore", invalid="ignore"):  # TRF's scaling at a bound
            polished = _trust_region(
                T0, targets[i], lengths, kappa, x[i], lo, hi, tol_mm, int(nfev[i])
            )
        if polished.residual_mm < sols[i].residual_mm:  # (False for a NaN: kept)
            sols[i] = polished
        if polished.reachable:
            break
    return sols


def _arcs(lengths: FloatArray, x: FloatArray) -> FloatArray:
    """The segment lengths (M, n) of the solver's rows ``x`` (M, n + 1): the nominal ones,
    the last one the row's last unknown."""
    ls = np.repeat(lengths[None], len(x), axis=0)
    ls[:, -1] = x[:, -1]
    return ls


def _length_bounds(lengths: FloatArray, bounds: tuple[float, float] | None) -> tuple[float, float]:
    """The last length's range (default 0 to 10 x its nominal)."""
    return bounds if bounds else (0.0, 10.0 * float(lengths[-1]))


def _start(
    T0: FloatArray,
    target: FloatArray,
    lengths: FloatArray,
    kappa: float | FloatArray,
    rotations0: FloatArray,
    lo: float,
    hi: float,
) -> FloatArray:
    """The solver's start (n + 1,): the guess off the plane, the last length inside its
    bounds, and for one arc the closest point nearly in closed form."""
    n = len(lengths)
    span = hi - lo
    rot0 = np.array(rotations0, dtype=np.float64)
    if n > 1 and np.all(np.abs(wrap_angle(2.0 * rot0[1:])) < 1e-6):
        # A planar guess (every later turn 0 or pi) is a stationary point: the turns'
        # derivatives are normal to the plane of the path. Nudge it off the plane.
        rot0[1:] += _PLANAR_NUDGE_RAD
    x0 = np.concatenate([rot0, [np.clip(lengths[-1], lo + 1e-6 * span, hi - 1e-6 * span)]])
    last = float(np.asarray(kappa, dtype=np.float64).reshape(-1)[-1])  # the last segment's
    if n == 1 and last > 0.0:
        x0 = _one_arc_guess(T0, target, last, x0, lo + 1e-6 * span, hi - 1e-6 * span)
    return x0


def _solutions(
    T0: FloatArray,
    targets: FloatArray,
    lengths: FloatArray,
    kappa: float | FloatArray,
    x: FloatArray,
    nfev: FloatArray,
    tol_mm: float,
) -> list[IKSolution]:
    """The solver's rows (M, n + 1) as solutions, turns wrapped, residuals recomputed."""
    n = len(lengths)
    rot = wrap_angle(x[:, :n])
    ls = _arcs(lengths, x)
    tips, _ = _tips_and_jacobians(T0, rot, ls, kappa)
    residual = np.linalg.norm(tips - targets, axis=1)
    return [
        IKSolution(
            rotations_rad=rot[i],
            lengths_mm=ls[i],
            residual_mm=float(residual[i]),
            reachable=bool(residual[i] <= tol_mm),
            tip_mm=tips[i],
            n_evaluations=int(nfev[i]),
        )
        for i in range(len(x))
    ]
