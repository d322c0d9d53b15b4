"""One step of the real-time tissue model: the base moves to a new travel, or rests.

:func:`step` is a short sequence of named phases, each passing a small frozen record on:

1. :func:`_indented` -- before the puncture, the surface is pushed in (one solve) and the
   step ends there.
2. :func:`_advanced` (the base moves) or :func:`_rested` (it rests): which constraint
   points stay on the shaft, where their needle stations are, the new points the tip has
   passed, the friction law (kinetic, or static at rest) and the pause's clock
   (:class:`_Shaft`).
3. :func:`_captured_points` -- the material points the step touches for the first time
   (the new points and the one the tip cuts or holds) are captured, X = p - u(X), and
   located in the mesh together (:class:`_Cutting`).
4. :func:`_delassus` -- the Delassus operator: the rows of the points kept from the last
   step, and the new rows in one product with the cached compliance.
5. :func:`_interface` -- Coulomb friction over the step as one box QP, or, while a rest
   goes on, the relaxation of the interface forces (:class:`_Interface`).
6. The new :class:`~needlesteer.tissue.state.TissueState`.

Cost: O(M^3 + M |D|) for M points touching |D| dofs, independent of the mesh, after the
compliance columns of the touched dofs are cached (see :mod:`needlesteer.tissue.model`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp

from needlesteer.se3 import FloatArray
from needlesteer.tissue.contact import Delassus, Solved, Solver, equilibrium, reference_equilibrium
from needlesteer.tissue.fe import PointProbes
from needlesteer.tissue.friction_step import friction_step
from needlesteer.tissue.path import NeedlePath
from needlesteer.tissue.probes import PointLoad
from needlesteer.tissue.state import TissueState
from needlesteer.tissue.travel import tip_arc_for_base

if TYPE_CHECKING:
    from needlesteer.tissue.model import TissueModel

__all__ = ["step"]


@dataclass(frozen=True)
class _Shaft:
    """The constraint points on the shaft for this step, before the equilibrium.

    ``X`` (M, d) are the kept points' material positions (the new ones are appended by
    :func:`_captured_points`); ``s``, ``born``, ``station``, ``stick``, ``tang`` (M',)
    include the new points already; ``kept_old`` indexes the last step's points kept;
    ``p_new`` (P, d) is where the new points are now.
    """

    X: FloatArray
    s: FloatArray
    born: FloatArray
    station: FloatArray
    stick: np.ndarray
    tang: FloatArray
    probes: PointProbes
    kept_old: np.ndarray
    p_new: FloatArray
    friction_n_per_mm: float
    pause_s: float
    pause_forces: FloatArray
    pause_tip: float


@dataclass(frozen=True)
class _Cutting:
    """The material point ahead of the tip: the cut while it advances, the hold at rest."""

    cut: tuple[FloatArray, FloatArray] | None  # (X (1, d), force (d,) N) while advancing
    tip_contact: tuple[FloatArray, FloatArray, FloatArray] | None  # (X, p, t) at rest
    probe: PointProbes | None


@dataclass(frozen=True)
class _Interface:
    """The equilibrium of the step and the interface it leaves."""

    solved: Solved
    s: FloatArray
    stick: np.ndarray
    tang: FloatArray
    pause_forces: FloatArray
    pause_tip: float


def step(
    model: TissueModel,
    path: NeedlePath,
    state: TissueState,
    base_mm: float,
    dt_s: float = 0.0,
    solver: Solver = "fast",
) -> TissueState:
    """Advance the base to ``base_mm`` (or rest for ``dt_s`` when it does not move).

    Parameters
    ----------
    model : TissueModel
    path : NeedlePath
        The path the needle follows (its plan, projected onto the plane).
    state : TissueState
    base_mm : float
        New base travel, mm. Equal to ``state.base_mm``: the base rests (pause, hold).
    dt_s : float
        Time since the previous step, s (used by the relaxation during rests).
    solver : {"fast", "reference"}
        The real-time solve, or the full sparse KKT solve (:data:`~.contact.Solver`).

    Returns
    -------
    TissueState

    Examples
    --------
    >>> from needlesteer.tissue.model import TissueModel, initial_state
    >>> from needlesteer.tissue.params import MeshSettings
    >>> model = TissueModel((20.0, 30.0), 30.0, 0.45, "strain", ("m",),
    ...     np.array([[12.0, 10.0, 0.0]]), np.array([10.0, 0.0]), np.array([0.0, 1.0]),
    ...     mesh=MeshSettings(element_size_mm=3.0, corridor_half_width_mm=0.0))
    >>> T = np.array([[0.0, -1, 0, 10], [0, 0, 1, 0], [-1, 0, 0, 0], [0, 0, 0, 1]])
    >>> path = NeedlePath.from_plan(T, np.zeros(1), np.array([20.0]), 0.0)
    >>> state = step(model, path, initial_state(model), model.puncture_base_mm + 5.0)
    >>> round(state.tip_arc_mm, 9), len(state.points_s), bool(state.markers_mm[0, 1] > 10.0)
    (4.9475, 5, True)
    """
    s_tip = tip_arc_for_base(model, base_mm)
    if s_tip <= 0.0 and not state.punctured:
        return _indented(model, path, state, base_mm, solver)
    moving = base_mm != state.base_mm
    shaft = (
        _advanced(model, path, state, s_tip)
        if moving
        else _rested(model, state, state.pause_s + dt_s)
    )
    shaft, cutting = _captured_points(model, path, state, shaft, s_tip, moving)
    contact = _delassus(model, state, shaft, cutting.probe)
    interface = _interface(model, path, contact, shaft, cutting, s_tip, moving, solver)
    return TissueState(
        base_mm=base_mm,
        tip_arc_mm=s_tip,
        points_xy0=shaft.X,
        points_s=interface.s,
        stick=interface.stick,
        tangential_n=interface.tang,
        markers_mm=_moved(model, interface.solved.u_markers),
        on_dofs=interface.solved.on_dofs,
        pause_s=shaft.pause_s,
        pause_forces_n=interface.pause_forces,
        points_born_mm=shaft.born,
        tip_contact_xy=None if cutting.tip_contact is None else cutting.tip_contact[0],
        pause_tip_n=interface.pause_tip,
        probes=shaft.probes,
        delassus_points=contact.B,
        delassus_markers=contact.Q,
        load_forces=interface.solved.load_forces,
    )


def _indented(
    model: TissueModel, path: NeedlePath, state: TissueState, base_mm: float, solver: Solver
) -> TissueState:
    """Phase 1: the surface is indented by the base travel, the tip has not cut in."""
    d = model.elastic.dim
    empty = tuple(sp.csr_matrix((0, model.elastic.n_dofs)) for _ in range(d))
    sol = reference_equilibrium(
        model,
        path,
        np.zeros((0, d)),
        empty,
        np.zeros(0),
        np.zeros(0, bool),
        np.zeros(0),
        None,
        indent_mm=base_mm,
        solver=solver,
    )
    return replace(
        state,
        base_mm=base_mm,
        markers_mm=_moved(model, sol.u_markers),
        on_dofs=(sol.load_dofs, sol.load),
        load_forces=None,
    )


def _probes_of(model: TissueModel, state: TissueState) -> PointProbes:
    if state.probes is not None:
        return state.probes
    e = model.elastic
    return PointProbes.empty(e.n_dofs, e.element_dofs.shape[0] // e.dim, e.dim)


def _advanced(model: TissueModel, path: NeedlePath, state: TissueState, s_tip: float) -> _Shaft:
    """Phase 2, the base moving: stuck points ride with the needle, points ahead of the tip
    leave the shaft, and the tip lays new points every spacing it passes."""
    h = model.interaction.constraint_spacing_mm
    d_tip = s_tip - state.tip_arc_mm
    X, s = state.points_xy0.copy(), state.points_s.copy()
    born = state.points_born_mm.copy()
    stick = state.stick.copy()
    tang = state.tangential_n.copy()
    if state.pause_s > 0:
        stick[:] = True  # the base starts again: points at rest on the shaft stick first
    # each point's needle station (the shaft point it touched) moves with the needle
    station = s + d_tip
    s = np.where(stick, station, s)
    # points ahead of the tip are off the needle: a retracting tip withdraws from them,
    # and tissue the cutting force pushed past the tip has left the shaft
    keep = (s <= s_tip + 1e-9) & (s >= 0.0)
    X, s, stick, tang, born = X[keep], s[keep], stick[keep], tang[keep], born[keep]
    station = station[keep]
    kept = np.flatnonzero(keep)
    pp = _probes_of(model, state).take(kept)
    # new constraint points under the advancing tip, at rest where the tissue is now
    # points sit at s_k = (k + 1/2) h; add those the tip has passed in this step
    k0 = int(np.ceil(state.tip_arc_mm / h - 0.5 + 1e-9)) if state.tip_arc_mm > 0 else 0
    k1 = int(np.floor(s_tip / h - 0.5 + 1e-9))
    new_s: FloatArray = ((np.arange(k0, k1 + 1) + 0.5) * h if d_tip > 0 else np.zeros(0)).astype(
        np.float64
    )
    p_new = np.zeros((0, model.elastic.dim))
    if len(new_s):
        p_new, _ = path.at(new_s)
        inside = model.inside(p_new)
        new_s, p_new = new_s[inside], p_new[inside]  # past the far face: out of the tissue
    if len(new_s):
        s = np.concatenate([s, new_s])
        born = np.concatenate([born, new_s])
        station = np.concatenate([station, new_s])
        stick = np.concatenate([stick, np.ones(len(new_s), dtype=bool)])
        tang = np.concatenate([tang, np.zeros(len(new_s))])
    return _Shaft(
        X, s, born, station, stick, tang, pp, kept, p_new,
        model.interaction.friction_kinetic_n_per_mm, 0.0, np.zeros(0), 0.0,
    )  # fmt: skip


def _rested(model: TissueModel, state: TissueState, pause_s: float) -> _Shaft:
    """Phase 2, the base at rest: every point sticks at its place under static friction;
    the pause's clock runs on (``pause_s``, s since the base stopped)."""
    X = state.points_xy0.copy()
    return _Shaft(
        X,
        state.points_s.copy(),
        state.points_born_mm.copy(),
        state.points_s.copy(),
        np.ones(len(X), dtype=bool),
        state.tangential_n.copy(),
        _probes_of(model, state),
        np.arange(len(X)),
        np.zeros((0, model.elastic.dim)),
        model.interaction.friction_static_n_per_mm,
        pause_s,
        state.pause_forces_n,
        state.pause_tip_n,
    )


def _captured_points(
    model: TissueModel,
    path: NeedlePath,
    state: TissueState,
    shaft: _Shaft,
    s_tip: float,
    moving: bool,
) -> tuple[_Shaft, _Cutting]:
    """Phase 3: the material points the step touches for the first time, where they are now
    (p): the new points under the tip (their rest position X = p - u(X), two fixed-point
    iterations) and the cutting point ahead of it (one); at rest, the point the tip holds.
    """
    ip = model.interaction
    h = ip.constraint_spacing_mm
    d_tip = s_tip - state.tip_arc_mm
    # the indentation springs back when the tip cuts in: the first cut sees the tissue at rest
    load: PointLoad | tuple[np.ndarray, FloatArray] = (
        (state.load_dofs, state.load) if state.load_forces is None else state.load_forces
    )
    if not state.punctured:
        load = (np.zeros(0, dtype=np.int64), np.zeros(0))
    p_new = shaft.p_new
    at_mm, iterations = [p_new], [np.full(len(p_new), 2 if ip.capture_deformed else 0)]
    cut_point = False
    if (d_tip > 0 or not moving) and s_tip > 0 and ip.cutting_force_n > 0:
        p_tip, t_tip = path.at(np.array([s_tip + 0.5 * h]))
        cut_point = bool(model.inside(p_tip)[0])  # the tip at the far face cuts no more
        if cut_point:
            holding = state.tip_contact_xy if not moving else None
            at_mm.append(p_tip if holding is None else holding[None, :])
            iterations.append(np.array([1 if holding is None and ip.capture_deformed else 0]))
    X_touched = _captured(model, np.vstack(at_mm), np.concatenate(iterations), load)
    n_new_points = len(p_new)
    if ip.loads == "point":
        touched = model.locate(X_touched)
    else:  # the loads over the needle's size: each point's patch
        _, t_new = path.at(shaft.s[len(shaft.s) - n_new_points :])
        touched = model.needle_loads.probes(X_touched[:n_new_points], t_new, "shaft")
        if cut_point:
            touched = touched.concat(
                model.needle_loads.probes(X_touched[n_new_points:], t_tip, "section")
            )
    if n_new_points:
        shaft = replace(
            shaft,
            X=np.vstack([shaft.X, X_touched[:n_new_points]]),
            probes=shaft.probes.concat(touched.take(np.arange(n_new_points))),
        )
    if not cut_point:
        return shaft, _Cutting(None, None, None)
    x_cut = X_touched[n_new_points:]
    cut_probe = touched.take(np.arange(n_new_points, n_new_points + 1))
    if moving:  # the cutting force, a known force while the tip advances
        return shaft, _Cutting((x_cut, ip.cutting_force_n * t_tip[0]), None, cut_probe)
    # at rest: the tissue ahead of the tip, held by contact
    return shaft, _Cutting(None, (x_cut[0], p_tip[0], t_tip[0]), cut_probe)


def _delassus(
    model: TissueModel, state: TissueState, shaft: _Shaft, cut_probe: PointProbes | None
) -> Delassus:
    """Phase 4: the Delassus operator, the kept rows of the last one and new rows for the
    new points and the cutting point (one product with the cached compliance)."""
    X, pp, kept_old = shaft.X, shaft.probes, shaft.kept_old
    d = model.elastic.dim
    B_old, Q_old = state.delassus_points, state.delassus_markers
    n_old = 0 if B_old is None else len(kept_old)
    K2 = d * len(model.markers_mm)
    B = np.zeros((d * len(X), d * len(X)))
    Q = np.zeros((K2, d * len(X)))
    o = d * n_old
    if n_old and B_old is not None and Q_old is not None:
        if o == len(B_old):  # every point kept (kept_old is 0, 1, ...): no gather
            B[:o, :o] = B_old
            Q[:, :o] = Q_old
        else:
            k2 = np.ravel(np.column_stack([d * kept_old + c for c in range(d)]))
            B[:o, :o] = B_old[np.ix_(k2, k2)]
            Q[:, :o] = Q_old[:, k2]
    # the new rows (new points, the cutting point) against the points and the markers, read
    # from their kept rows (the cutting point's own row, asked for once, is never formed)
    n_new = d * (len(X) - n_old)
    Bc, Qc, Bcc = np.zeros((d * len(X), d)), np.zeros((K2, d)), np.zeros((d, d))
    if n_new or cut_probe is not None:
        rows = pp.take(np.arange(n_old, len(X)))
        if cut_probe is not None:
            rows = rows.concat(cut_probe)
        # the markers apart: patches (distributed loads) would pad their probes to theirs
        W = model.compliance.cross_points(rows, pp, model.marker_points)
        m2 = d * len(X)
        if n_new:
            B[o:, :] = W[:n_new, :m2]
            B[:o, o:] = B[o:, :o].T
            Q[:, o:] = W[:n_new, m2:].T
        if cut_probe is not None:
            Bc, Qc = W[n_new:, :m2].T, W[n_new:, m2:].T
            Bcc = model.compliance.self_block(cut_probe)
    return Delassus(B, Q, Bc, Qc, Bcc)


def _interface(
    model: TissueModel,
    path: NeedlePath,
    contact: Delassus,
    shaft: _Shaft,
    cutting: _Cutting,
    s_tip: float,
    moving: bool,
    solver: Solver,
) -> _Interface:
    """Phase 5: friction over the step (the box QP), then, while a rest goes on, the
    relaxation of the interface forces it holds."""
    ip = model.interaction
    h = ip.constraint_spacing_mm
    X, pp = shaft.X, shaft.probes
    # each point stands for one spacing of shaft, its contact grown by w (0..1)
    grown = np.minimum(np.maximum((s_tip - shaft.born) / h, 1e-6), 1.0)
    c_pts = model.constraint_compliance + model.new_contact_compliance * (1.0 - grown) / grown
    limit = shaft.friction_n_per_mm * h * grown  # N through the thickness
    pause_forces, pause_tip = shaft.pause_forces, shaft.pause_tip
    relaxing = not moving and len(pause_forces) == len(X) and shaft.pause_s > 0
    s, stick, tang = shaft.s, shaft.stick, shaft.tang
    if not relaxing:
        if len(X):
            tang, stick, sol, tip_n = friction_step(
                model, contact, path, X, pp, cutting.probe, s, shaft.station, stick, tang,
                limit, cutting.cut, c_pts, cutting.tip_contact, solver,
            )  # fmt: skip
            s = np.where(stick, shaft.station, path.project(X + sol.u_points, s))
        else:  # no points yet: the cut alone
            sol = equilibrium(
                model, contact, path, X, pp, cutting.probe, s, stick, np.zeros(0),
                cutting.cut, point_compliance=c_pts, solver=solver,
            )  # fmt: skip
            tang, tip_n = np.zeros(0), 0.0
        if not moving and len(pause_forces) != len(X):
            # the pause begins: the forces the interface holds now are where it relaxes from
            pause_forces, pause_tip = tang.copy(), tip_n
            relaxing = shaft.pause_s > 0
    if not relaxing:
        return _Interface(sol, s, stick, tang, pause_forces, pause_tip)
    decay = 1.0 - ip.relaxation_fraction * (1.0 - np.exp(-shaft.pause_s / ip.relaxation_time_s))
    forces = pause_forces * decay
    held = None  # the tip's hold on the tissue ahead relaxes with the interface
    tip_contact = cutting.tip_contact
    if tip_contact is not None and pause_tip > 0:
        held = (tip_contact[0][None, :], pause_tip * decay * tip_contact[2])
    sol = equilibrium(
        model, contact, path, X, pp, cutting.probe if held is not None else None, s,
        np.zeros(len(X), bool), forces, held, point_compliance=c_pts, solver=solver,
    )  # fmt: skip
    return _Interface(sol, s, np.zeros(len(X), dtype=bool), forces, pause_forces, pause_tip)


def _captured(
    model: TissueModel,
    p: FloatArray,
    iterations: np.ndarray,
    load: PointLoad | tuple[np.ndarray, FloatArray],
) -> FloatArray:
    """Material points X (P, d) now displaced to ``p`` (P, d) under the load (as point
    forces, or on dofs).

    X = p - u(X), by ``iterations`` (P,) fixed-point iterations per point (0: X = p), all
    points of an iteration located and interpolated together.
    """
    X = p.copy()
    for k in range(int(iterations.max(initial=0))):
        active = np.flatnonzero(iterations > k)
        if isinstance(load, PointLoad):
            u = model.compliance.load_displacement(model.locate(X[active]), load)
        else:
            u = model.displacement_at(X[active], *load)
        X[active] = model.clamp(p[active] - u)
    return X


def _moved(model: TissueModel, u_markers: FloatArray) -> FloatArray:
    """The markers (K, 3) displaced by ``u_markers`` (K, d), mm (in the plane, in 2D)."""
    out = model.markers_mm.copy()
    out[:, : u_markers.shape[1]] += u_markers
    return out
