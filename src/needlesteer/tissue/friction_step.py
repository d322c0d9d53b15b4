"""Coulomb friction over one step: the box QP of the contact rows, and its equilibrium.

The rows of the step's friction QP (:func:`needlesteer.tissue.friction.box_qp`) are built
from the Delassus operator of the points (:class:`~needlesteer.tissue.contact.Delassus`):
the normal row of every point (free), then its tangential row within plus or minus its
friction limit, aimed at the point's needle station; while the base rests, one more row
holds the tissue ahead of the tip (a force from 0 up to the cutting force). The QP is
warm-started from the last step's stick/slip state.

Cost: the dM x dM QP matrix (d = 2 or 3) is gathered from the operator in O(M^2), and the QP itself
is usually one or two dense Cholesky solves, O(M^3).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from needlesteer.se3 import FloatArray
from needlesteer.tissue.contact import (
    Delassus,
    Solved,
    Solver,
    directional_block,
    normal_frames,
    point_rows,
    reference_equilibrium,
    response,
)
from needlesteer.tissue.fe import PointProbes
from needlesteer.tissue.friction import box_qp
from needlesteer.tissue.path import NeedlePath

if TYPE_CHECKING:
    from needlesteer.tissue.model import TissueModel

__all__ = ["friction_step"]


def friction_step(
    model: TissueModel,
    contact: Delassus,
    path: NeedlePath,
    X: FloatArray,
    points: PointProbes,
    cut_probe: PointProbes | None,
    s: FloatArray,
    station: FloatArray,
    stick: np.ndarray,
    tangential_n: FloatArray,
    limit_n: FloatArray,
    cut: tuple[FloatArray, FloatArray] | None,
    point_compliance: FloatArray,
    tip_contact: tuple[FloatArray, FloatArray, FloatArray] | None = None,
    solver: Solver = "fast",
) -> tuple[FloatArray, np.ndarray, Solved, float]:
    """Coulomb friction over a step as a box QP (:mod:`needlesteer.tissue.friction`).

    Rows: the normals of every point (free; one in 2D, two in 3D), then its tangential
    row, within plus or minus its friction limit, whose target is the point's needle
    station. While the base rests, one more row: the tissue ahead of the tip
    (``tip_contact``: material point, where it is, tip direction) cannot pass through the
    tip, so the tip holds it where it is with a force from 0 up to the cutting force.
    Warm-started from the last stick/slip state.

    Returns
    -------
    tangential : ndarray, shape (M,)
        The tangential forces, N.
    stick : ndarray of bool, shape (M,)
    solved : Solved
        The equilibrium (the reference ``solver`` re-solves the same active set by the
        full KKT system).
    tip_n : float
        The tip's contact force, N.
    """
    thick = model.load_scale
    M = len(X)
    p, t = path.at(s)
    d = t.shape[1]
    frames = normal_frames(t)
    fc = np.zeros(d) if cut is None else cut[1] / thick
    A, r, lo, hi, warm = _qp_rows(
        model, contact, p - X, frames, t, fc, s, station, stick, tangential_n, limit_n,
        point_compliance, tip_contact,
    )  # fmt: skip
    lam, state = box_qp(A, r, lo, hi, warm.astype(np.int8))
    nn = (d - 1) * M  # the normal rows come first
    stuck = state[nn : nn + M] == 0
    lam_t = lam[nn : nn + M] * thick
    tip_n = 0.0
    if tip_contact is not None:
        tip_n = float(lam[-1]) * thick
        fc = lam[-1] * tip_contact[2]
        cut = (tip_contact[0], tip_n * tip_contact[2])
    if solver == "reference":
        sol = reference_equilibrium(
            model,
            path,
            X,
            point_rows(points),
            s,
            stuck,
            lam_t,
            cut,
            point_compliance=point_compliance,
            tangential_offset=station - s,
            solver=solver,
            extra_probe=cut_probe,
        )
    else:
        F = frames[:, 0] * lam[:M, None]
        for k in range(1, d - 1):
            F += frames[:, k] * lam[k * M : (k + 1) * M, None]
        F = F + t * lam[nn : nn + M, None]
        sol = response(contact, points, cut_probe if cut is not None else None, F, fc, lam)
    return lam_t, stuck, sol, tip_n


def _qp_rows(
    model: TissueModel,
    contact: Delassus,
    gap: FloatArray,
    frames: FloatArray,
    t: FloatArray,
    fc: FloatArray,
    s: FloatArray,
    station: FloatArray,
    stick: np.ndarray,
    tangential_n: FloatArray,
    limit_n: FloatArray,
    point_compliance: FloatArray,
    tip_contact: tuple[FloatArray, FloatArray, FloatArray] | None,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """The box QP of the step: its matrix A (m, m), target r (m,), bounds lo, hi (m,) and
    warm start (m,) over the normal rows, the tangential rows and the tip's hold."""
    ip = model.interaction
    thick = model.load_scale
    M, d = gap.shape
    nn = (d - 1) * M
    u0 = (contact.Bc @ fc).reshape(M, d)
    pts = np.concatenate([np.arange(M) for _ in range(d)])
    dirs = np.vstack([*(frames[:, k] for k in range(d - 1)), t])
    g = np.concatenate(
        [
            *(np.einsum("ij,ij->i", frames[:, k], gap) for k in range(d - 1)),
            np.einsum("ij,ij->i", t, gap) + (station - s),
        ]
    )
    sub = (
        model.needle_loads.subgrid
    )  # the needle's near field the mesh cannot see (zero: point loads)
    compliance = np.concatenate(
        [
            *(point_compliance + sub.shaft_normal for _ in range(d - 1)),
            point_compliance + sub.shaft_tangential,
        ]
    )
    bound = limit_n / thick
    lo = np.concatenate([np.full(nn, -np.inf), -bound])
    hi = np.concatenate([np.full(nn, np.inf), bound])
    warm = np.concatenate([np.zeros(nn), np.where(stick, 0.0, np.sign(tangential_n))])
    B = contact.B
    if tip_contact is not None:
        # the cutting point is body M: its rows of the operator are Bc and Bcc
        B = np.block([[B, contact.Bc], [contact.Bc.T, contact.Bcc]])
        x_c, p_c, t_c = tip_contact
        pts = np.append(pts, M)
        dirs = np.vstack([dirs, t_c])
        g = np.append(g, t_c @ (p_c - x_c))
        u0 = np.vstack([u0, np.zeros(d)])
        compliance = np.append(compliance, model.constraint_compliance + sub.cut)
        lo, hi = np.append(lo, 0.0), np.append(hi, ip.cutting_force_n / thick)
        warm = np.append(warm, 1.0)
    A = directional_block(B, pts, dirs, (M, d))
    A.flat[:: len(A) + 1] += compliance
    r = g - np.einsum("ij,ij->i", dirs, u0[pts])
    return A, r, lo, hi, warm
