"""Executing a plan in time: the 12 Hz timeline of tip, target, obstacles and insertion error.

The insertion follows the paper's protocol: before each segment the base turns by phi_k
and the needle rests for ``pause_after_rotation_s`` (10 s in the paper), then the base
advances the segment's length at ``speed_mm_s``. Motion is sampled at the camera rate
(12 Hz: about 250 samples for the paper's 20 s of motion); each pause is kept in the time
axis but sampled sparsely (every ``pause_sample_s``, both ends included). Marker positions
come from a :class:`~needlesteer.planning.MarkerPredictor` (the identity for a static plan).
The sampling is the insertion protocol's camera clock (:mod:`needlesteer.tissue.clock`).

The insertion error at a sample uses the needle inserted up to that sample's depth, with
the body sampled on its exact arcs (every ``sample_spacing_mm`` and at every turning point),
not just the timeline's tip positions.

:func:`simulate_in_tissue` executes a plan in the tissue model instead: the base travel of
each segment is what the stage is commanded; the tip's arc length in the tissue is less
(puncture, axial loss); the markers move with the tissue, rest samples every 0.5 s (the
relaxation is exact at any sampling), and a hold follows the last segment: the protocol's
:func:`~needlesteer.tissue.schedule.insertion_schedule`, one model step per row. Cost: one
model step per row (about 12 per second of motion and 2 per second of rest), after the
compliance of the path's elements is computed in one batch (``prefetch``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from needlesteer.anatomy import Structure, prefix_distances
from needlesteer.anatomy.moving import moving_prefix_distances
from needlesteer.cost import CostParameters, epsilon, prefix_clearance
from needlesteer.kinematics import Curvature, positions_at_depths
from needlesteer.planning.predictor import MarkerPredictor, MarkerTrack
from needlesteer.scenario import Scenario
from needlesteer.se3 import FloatArray
from needlesteer.tissue.clock import REST_SAMPLE_S, camera_samples
from needlesteer.tissue.schedule import InsertionProtocol, Segments, insertion_schedule

if TYPE_CHECKING:  # the tissue model imports scikit-fem: only when a run needs it
    from needlesteer.tissue.model import TissueModel

__all__ = [
    "Timeline",
    "TissueRun",
    "insertion_samples",
    "protocol_of",
    "simulate_in_tissue",
    "timeline",
]


@dataclass(frozen=True)
class Timeline:
    """Samples of an executed insertion.

    Attributes
    ----------
    t_s : ndarray, shape (T,)
        Time from the first rotation, s.
    depth_mm : ndarray, shape (T,)
        Insertion depth (arc length of the tip), mm.
    moving : ndarray of bool, shape (T,)
        True while the base advances, False during a pause.
    tip_mm, target_mm : ndarray, shape (T, 3)
    obstacles_mm : ndarray, shape (T, K, 3)
    epsilon : ndarray, shape (T,)
        General insertion error (eq. 13); inf at a collision.
    """

    t_s: FloatArray
    depth_mm: FloatArray
    moving: np.ndarray
    tip_mm: FloatArray
    target_mm: FloatArray
    obstacles_mm: FloatArray
    epsilon: FloatArray


def _structures_on(
    structures: Sequence[Structure],
    tracking_mm: Sequence[FloatArray],
    points: FloatArray,
    track: MarkerTrack,
    k: int,
) -> FloatArray:
    """``d_on`` (N, S) of the structures along a plan's samples: where the track moves
    their tracking points (its columns after the k markers), still where it does not."""
    obstacles = track.obstacles_mm
    if obstacles.ndim != 3 or obstacles.shape[1] == k:
        return prefix_distances(structures, points[None])[0]
    out, start = [], k
    for s, rest in zip(structures, tracking_mm, strict=True):
        cols = obstacles[None, :, start : start + len(rest)]
        out.append(moving_prefix_distances(s, points[None], cols, rest)[0])
        start += len(rest)
    return np.stack(out, axis=-1)


def timeline(
    T_world_start: FloatArray,
    rotations_rad: FloatArray,
    lengths_mm: FloatArray,
    kappa: Curvature,
    predictor: MarkerPredictor,
    cost: CostParameters,
    needle_radius_mm: float,
    obstacle_radii_mm: FloatArray,
    *,
    speed_mm_s: float,
    pause_s: float,
    rate_hz: float = 12.0,
    pause_sample_s: float = 2.0,
    obstacle_margins_mm: FloatArray | None = None,
    structures: Sequence[Structure] = (),
    tracking_mm: Sequence[FloatArray] = (),
) -> Timeline:
    """The timeline of a plan executed at ``speed_mm_s`` with pauses after each rotation
    (``obstacle_margins_mm``: each obstacle's d0, the cost's by default; ``structures``:
    obstacles of real shape, the last of ``obstacle_radii_mm``, in the cost: moved where
    the predictor moves their tracking points ``tracking_mm``, still otherwise)."""
    t, depth, moving = camera_samples(lengths_mm, speed_mm_s, pause_s, rate_hz, pause_sample_s)
    total = float(lengths_mm.sum())
    dense = np.unique(
        np.concatenate(
            [
                depth,
                np.cumsum(lengths_mm),
                np.arange(0.0, total, cost.sample_spacing_mm),
                [total],
            ]
        )
    )
    points = positions_at_depths(T_world_start, rotations_rad, lengths_mm, kappa, dense)
    track = predictor.predict(rotations_rad, lengths_mm, dense)
    k = len(obstacle_radii_mm) - len(structures)
    d_on = prefix_clearance(points, track.obstacles_mm[..., :k, :])
    if structures:
        d_on = np.concatenate([d_on, _structures_on(structures, tracking_mm, points, track, k)], 1)
    eps = epsilon(
        points, track.target_mm, d_on, cost, needle_radius_mm, obstacle_radii_mm,
        obstacle_margins_mm,
    )  # fmt: skip
    idx = np.searchsorted(dense, depth)
    target = np.broadcast_to(track.target_mm, (len(dense), 3))
    obstacles = np.broadcast_to(track.obstacles_mm[..., :k, :], (len(dense), k, 3))
    return Timeline(
        t_s=t,
        depth_mm=depth,
        moving=moving,
        tip_mm=points[idx],
        target_mm=np.array(target[idx]),
        obstacles_mm=np.array(obstacles[idx]),
        epsilon=eps[idx],
    )


@dataclass(frozen=True)
class TissueRun:
    """A plan executed in the tissue model.

    Attributes
    ----------
    t_s, base_mm, tip_arc_mm : ndarray, shape (T,)
        Time, base travel and the tip's arc length in the tissue.
    moving : ndarray of bool, shape (T,)
    tip_mm : ndarray, shape (T, 3)
        Tip position (the kinematics at the tip's arc length).
    markers_mm : ndarray, shape (T, K, 3)
    marker_names : tuple of str
    base_lengths_mm, arc_lengths_mm : ndarray, shape (n,)
        Base travel of each segment, and its arc length in the tissue (less the losses).
    load_dofs, load : ndarray
        The final load on the tissue, for the full displacement field.
    """

    t_s: FloatArray
    base_mm: FloatArray
    tip_arc_mm: FloatArray
    moving: np.ndarray
    tip_mm: FloatArray
    markers_mm: FloatArray
    marker_names: tuple[str, ...]
    base_lengths_mm: FloatArray
    arc_lengths_mm: FloatArray
    load_dofs: np.ndarray
    load: FloatArray


def protocol_of(scenario: Scenario, retract: bool = False) -> InsertionProtocol:
    """The scenario's insertion protocol as :func:`simulate_in_tissue` runs it: the camera
    clock while the base moves, every ``REST_SAMPLE_S`` (0.5 s) at rest (the pauses, the
    hold at the end), and the retraction with ``retract``."""
    ins = scenario.insertion
    return InsertionProtocol(
        "camera",
        speed_mm_s=ins.speed_mm_s,
        pause_s=ins.pause_after_rotation_s,
        rate_hz=ins.camera_rate_hz,
        rest_sample_s=REST_SAMPLE_S,
        hold_s=ins.hold_at_end_s,
        retract=retract,
    )


def insertion_samples(
    scenario: Scenario, base_lengths_mm: FloatArray, retract: bool = False
) -> tuple[FloatArray, FloatArray, np.ndarray]:
    """The times (S,), base travel (S,) and moving flags (S,) :func:`simulate_in_tissue`
    steps the tissue model at (:func:`protocol_of`). ``S`` is the number of model steps the
    simulation costs.

    >>> from needlesteer.scenario import load_scenario
    >>> t, base, moving = insertion_samples(load_scenario("paper-phantom"), [34.0, 33.0, 33.0])
    >>> len(t), float(base[-1])
    (323, 100.0)
    """
    sc = insertion_schedule(Segments.from_lengths(base_lengths_mm), protocol_of(scenario, retract))
    return sc.t_s, sc.base_mm, sc.moving


def simulate_in_tissue(
    scenario: Scenario,
    rotations_rad: FloatArray,
    base_lengths_mm: FloatArray,
    model: TissueModel | None = None,
    progress: Callable[[int, int], None] | None = None,
    retract: bool = False,
    duty_cycle: FloatArray | None = None,
    protocol: InsertionProtocol | None = None,
) -> TissueRun:
    """Insert a plan into the tissue model at the scenario's speed, with its pauses and hold.

    With ``retract`` the needle is then drawn back out at the same speed (the fourth phase:
    the points are released as the tip withdraws and the friction reverses).

    Parameters
    ----------
    scenario : Scenario
    rotations_rad : ndarray, shape (n,)
        Relative base turns before each segment.
    base_lengths_mm : ndarray, shape (n,)
        Base travel of each segment, mm (what the linear stage is commanded).
    model : TissueModel, optional
        A model already built for this scenario (building is the expensive part).
    progress : callable(done, total), optional
        Called after every step.
    duty_cycle : ndarray, shape (n,), optional
        Each segment's spinning share (:mod:`needlesteer.duty_cycle`): its curvature is
        the needle's times ``1 - duty``.
    protocol : InsertionProtocol, optional
        How the insertion is sampled, in place of :func:`protocol_of` (coarser steps for a
        quick estimate: :mod:`needlesteer.robust`).
    """
    from needlesteer.tissue.model import TissueModel as _TissueModel
    from needlesteer.tissue.schedule import run_from

    tm = model if model is not None else _TissueModel.from_scenario(scenario)
    segments = Segments.from_lengths(base_lengths_mm)
    schedule = insertion_schedule(segments, protocol or protocol_of(scenario, retract))
    ends = np.array([tm.tip_arc_for_base(float(b)) for b in segments.ends_mm])
    arcs = np.diff(ends, prepend=0.0)
    arcs = np.maximum(arcs, 1e-9)
    T0 = scenario.entry.pose()
    kappa: Curvature = scenario.needle.curvature_per_mm
    if duty_cycle is not None:
        kappa = scenario.needle.curvature_per_mm * (1.0 - np.asarray(duty_cycle, dtype=float))
    turns = scenario.needle.tip_turns(rotations_rad)  # the world's needle's (its errors)
    path = tm.needle_path(T0, turns, arcs, kappa)
    tm.prefetch(path)
    traj = run_from(tm, path, tm.initial_state(), schedule, progress)
    markers, tips, state = traj.markers_mm, traj.tip_arc_mm, traj.final
    tip_xyz = positions_at_depths(T0, turns, arcs, kappa, np.minimum(tips, arcs.sum()))
    return TissueRun(
        schedule.t_s,
        schedule.base_mm,
        tips,
        schedule.moving,
        tip_xyz,
        markers,
        tm.marker_names,
        segments.lengths_mm,
        arcs,
        state.load_dofs,
        state.load,
    )
