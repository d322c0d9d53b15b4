"""Coulomb friction over one step: the box QP of the contact rows, and its equilibrium.

The rows of the step's friction QP (:func:`needlesteer.tissue.friction.box_qp`) are built
from the Delassus operator of the points (:class:`~needlesteer.tissue.contact.Delassus`):
the normal row of every point (free), then its tangential row within plus or minus its
friction limit, aimed at the point's needle station; while the base rests, one more row
holds the tissue ahead of the tip (a force from 0 up to the cutting force). The QP is
warm-started from the last step's stick/slip state.

Cost: the 2M x 2M QP matrix is gathered from the operator in O(M^2), and the QP itself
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
    normals,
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

    Rows: the normal of every point (free), then its tangential row, within plus or minus
    its friction limit, whose target is the point's needle station. While the base rests,
    one more row: the tissue ahead of the tip (``tip_contact``: material point, where it
    is, tip direction) cannot pass through the tip, so the tip holds it where it is with a
    force from 0 up to the cutting force. Warm-started from the last stick/slip state.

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
    ip = model.interaction
    thick = ip.thickness_mm
    M = len(X)
    p, t = path.at(s)
    nrm = normals(t)
    fc = np.zeros(2) if cut is None else cut[1] / thick
    A, r, lo, hi, warm = _qp_rows(
        model, contact, p - X, nrm, t, fc, s, station, stick, tangential_n, limit_n,
        point_compliance, tip_contact,
    )  # fmt: skip
    lam, state = box_qp(A, r, lo, hi, warm.astype(np.int8))
    stuck = state[M : 2 * M] == 0
    lam_t = lam[M : 2 * M] * thick
    tip_n = 0.0
    if tip_contact is not None:
        tip_n = float(lam[-1]) * thick
        fc = lam[-1] * tip_contact[2]
        cut = (tip_contact[0], tip_n * tip_contact[2])
    if solver == "reference":
        P = points.csr()
        sol = reference_equilibrium(
            model,
            path,
            X,
            P[:M],
            P[M:],
            s,
            stuck,
            lam_t,
            cut,
            point_compliance=point_compliance,
            tangential_offset=station - s,
            solver=solver,
        )
    else:
        F = nrm * lam[:M, None] + t * lam[M : 2 * M, None]
        sol = response(contact, points, cut_probe if cut is not None else None, F, fc, lam)
    return lam_t, stuck, sol, tip_n


def _qp_rows(
    model: TissueModel,
    contact: Delassus,
    gap: FloatArray,
    nrm: FloatArray,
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
    thick = ip.thickness_mm
    M = len(gap)
    u0 = (contact.Bc @ fc).reshape(M, 2)
    pts = np.concatenate([np.arange(M), np.arange(M)])
    dirs = np.vstack([nrm, t])
    g = np.concatenate(
        [np.einsum("ij,ij->i", nrm, gap), np.einsum("ij,ij->i", t, gap) + (station - s)]
    )
    compliance = np.concatenate([point_compliance, point_compliance])
    bound = limit_n / thick
    lo = np.concatenate([np.full(M, -np.inf), -bound])
    hi = np.concatenate([np.full(M, np.inf), bound])
    warm = np.concatenate([np.zeros(M), np.where(stick, 0.0, np.sign(tangential_n))])
    B = contact.B
    if tip_contact is not None:
        # the cutting point is body M: its rows of the operator are Bc and Bcc
        B = np.block([[B, contact.Bc], [contact.Bc.T, contact.Bcc]])
        x_c, p_c, t_c = tip_contact
        pts = np.append(pts, M)
        dirs = np.vstack([dirs, t_c])
        g = np.append(g, t_c @ (p_c - x_c))
        u0 = np.vstack([u0, np.zeros(2)])
        compliance = np.append(compliance, model.constraint_compliance)
        lo, hi = np.append(lo, 0.0), np.append(hi, ip.cutting_force_n / thick)
        warm = np.append(warm, 1.0)
    cols = np.stack([2 * pts, 2 * pts + 1])
    BD = B[:, cols[0]] * dirs[:, 0] + B[:, cols[1]] * dirs[:, 1]
    A = BD[cols[0]] * dirs[:, 0:1] + BD[cols[1]] * dirs[:, 1:2]
    A.flat[:: len(A) + 1] += compliance
    r = g - np.einsum("ij,ij->i", dirs, u0[pts])
    return A, r, lo, hi, warm
