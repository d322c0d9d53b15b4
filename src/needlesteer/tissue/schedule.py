"""The insertion protocol, written once: when the tissue model steps, to which base travel.

A plan is inserted segment by segment: before each segment the base turns and the needle
rests for the pause after the rotation; then the base advances the segment's base travel
(at ``speed_mm_s``); a hold may follow the last segment, and a retraction. Before the
puncture the base indents the surface; the puncture point is a knot of the schedule so
that no step straddles it (:mod:`needlesteer.tissue.travel`).

A :class:`Schedule` is the table of the model steps this costs (rows of base travel, the
rest time a row adds, and whether the row is a look-ahead off the insertion), built by
:func:`insertion_schedule` from the segments' base-travel knots and an
:class:`InsertionProtocol`; :func:`run_schedule` steps a model through it. The protocol's
parameters say how motion is sampled (:data:`Travel`):

- ``"camera"``: on the camera clock (frames at k / rate), the start and end of every
  motion added; rests sampled every ``rest_sample_s`` (both ends), the hold likewise
  (:func:`~needlesteer.tissue.clock.camera_samples`,
  :func:`~needlesteer.tissue.clock.rest_frames`) and the retraction at the camera rate.
  This is the timeline of ``needlesteer simulate``.
- ``"grid"``: base travel every ``step_mm`` from the entry, merged with the puncture and
  the rotation knots (the full-plan marker predictor).
- ``"even"``: each segment in equal steps of at most ``step_mm`` (the rolling planner's
  segments).

A rest is either sampled on the clock (``rest_sample_s``) or one step for the whole
pause (``rest_sample_s=None``), optionally preceded by a look-ahead row
``rest_start_s`` into it (:data:`REST_START_S`: the interface held by static friction,
its relaxation not yet begun), whose state is recorded and not carried on.

The pieces of the ``"camera"`` travel, one motion and one rest on the camera clock, are
:mod:`needlesteer.tissue.clock`'s; the closed loop's plant
(:mod:`needlesteer.closed_loop.runners`) consumes the same pieces one frame at a time on
their ``"accumulated"`` clock, since its commands arrive one segment at a time and may stop
the insertion at any frame.

Cost: building a schedule is O(S log S) for S rows (a sort of the knots), numpy only (no
FE import: the kinematic timeline of :mod:`needlesteer.simulate` uses its camera clock);
running it costs S model steps.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from functools import cache
from itertools import pairwise
from typing import TYPE_CHECKING, Literal

import numpy as np
from numpy.typing import ArrayLike
from threadpoolctl import ThreadpoolController

from needlesteer.se3 import FloatArray
from needlesteer.tissue.clock import REST_SAMPLE_S, camera_samples, rest_frames

if TYPE_CHECKING:  # the FE side (scikit-fem) only when a schedule is run
    from needlesteer.tissue.contact import Solver
    from needlesteer.tissue.model import TissueModel
    from needlesteer.tissue.path import NeedlePath
    from needlesteer.tissue.protocol import PathT, StateT, TissueSimulator
    from needlesteer.tissue.state import TissueState

__all__ = [
    "REST_START_S",
    "InsertionProtocol",
    "Schedule",
    "Segments",
    "Trajectory",
    "Travel",
    "insertion_schedule",
    "rest_schedule",
    "run",
    "run_from",
    "run_schedule",
]

Travel = Literal["camera", "grid", "even"]
"""How the base's motion is sampled: on the camera clock, on a base-travel grid from the
entry, or in equal steps within each segment."""

REST_START_S = 1e-9
"""How long into a rest its look-ahead row is, s: the state once the base has stopped and
the interface holds by static friction, the relaxation not yet begun (the model's rest
states from there lie on one line, to rounding; a rest of no time would be the friction
solve's own state, which its tolerance puts some 1e-6 mm off that line)."""


@dataclass(frozen=True)
class InsertionProtocol:
    """The parameters of an insertion's schedule.

    Attributes
    ----------
    travel : {"camera", "grid", "even"}
        How the motion is sampled (:data:`Travel`).
    speed_mm_s : float
        Base speed, mm/s.
    pause_s : float
        Rest after each rotation, s (0: none).
    rate_hz : float
        Camera rate, Hz (``"camera"``).
    step_mm : float
        Base travel per step, mm (``"grid"``, ``"even"``).
    rest_sample_s : float or None
        A rest's sampling, s; None: one step for the whole rest.
    rest_start_s : float or None
        A look-ahead row this far into each rest (not carried on), s; None: none.
    rest_at_start : bool
        A rest at the first knot (the rotation before the first segment).
    rest_at_end : bool
        A rest at the last knot (the rotation after the last segment).
    hold_s : float
        The hold after the last segment, s, sampled every ``rest_sample_s``.
    retract : bool
        Then draw the needle back out at the camera rate (``"camera"``).
    puncture_knot : bool
        The puncture point is a row, so that no step straddles it.
    """

    travel: Travel = "camera"
    speed_mm_s: float = 5.0
    pause_s: float = 0.0
    rate_hz: float = 12.0
    step_mm: float = 5.0 / 12.0
    rest_sample_s: float | None = None
    rest_start_s: float | None = None
    rest_at_start: bool = False
    rest_at_end: bool = False
    hold_s: float = 0.0
    retract: bool = False
    puncture_knot: bool = True


@dataclass(frozen=True)
class Schedule:
    """The model steps of an insertion, one row each.

    Attributes
    ----------
    t_s : ndarray, shape (S,)
        Time of each row from the start, s (for ``"grid"`` and ``"even"`` the motion at
        the protocol's speed and the rests' full pauses).
    base_mm : ndarray, shape (S,)
        Base travel the row steps to, mm.
    dt_s : ndarray, shape (S,)
        Time since the last carried row, s (what a rest adds to the pause's clock).
    moving : ndarray of bool, shape (S,)
        The base moves during the row.
    lookahead : ndarray of bool, shape (S,)
        The row's state is recorded and not carried on (a rest's start).
    """

    t_s: FloatArray
    base_mm: FloatArray
    dt_s: FloatArray
    moving: np.ndarray
    lookahead: np.ndarray

    def __len__(self) -> int:
        return len(self.base_mm)


@dataclass(frozen=True)
class Segments:
    """The base travel of a plan's segments.

    Attributes
    ----------
    start_mm : float
        Base travel where the insertion starts, mm (0: at the first contact).
    ends_mm : ndarray, shape (n,)
        Base travel at the end of each segment, mm (the rotations lie at all but the last).
    lengths_mm : ndarray, shape (n,)
        Each segment's base travel, mm (what the stage is commanded).
    """

    start_mm: float
    ends_mm: FloatArray
    lengths_mm: FloatArray

    @classmethod
    def from_lengths(cls, lengths_mm: ArrayLike, start_mm: float = 0.0) -> Segments:
        """Segments of these base-travel lengths (n,), mm, one after the other."""
        lengths = np.asarray(lengths_mm, dtype=np.float64)
        return cls(start_mm, start_mm + np.cumsum(lengths), lengths)

    @classmethod
    def from_ends(cls, ends_mm: ArrayLike, start_mm: float = 0.0) -> Segments:
        """Segments ending at these base travels (n,), mm, from ``start_mm``."""
        ends = np.asarray(ends_mm, dtype=np.float64)
        return cls(start_mm, ends, np.diff(ends, prepend=start_mm))

    @property
    def knots_mm(self) -> FloatArray:
        """The start and the segments' ends, (n + 1,), mm."""
        return np.concatenate([[self.start_mm], self.ends_mm])


def insertion_schedule(
    segments: Segments, protocol: InsertionProtocol, puncture_base_mm: float = 0.0
) -> Schedule:
    """The schedule of an insertion of ``segments`` by ``protocol``.

    ``puncture_base_mm`` is the puncture point, mm (a row when ``protocol.puncture_knot``).

    >>> p = InsertionProtocol("even", step_mm=1.0, pause_s=10.0, rest_at_end=True,
    ...     rest_start_s=REST_START_S)
    >>> sc = insertion_schedule(Segments.from_ends([2.5]), p, puncture_base_mm=0.8)
    >>> sc.base_mm.round(3).tolist(), sc.lookahead.tolist()
    ([0.8, 0.833, 1.667, 2.5, 2.5, 2.5], [False, False, False, False, True, False])
    >>> sc.dt_s[-2:].tolist()
    [1e-09, 10.0]
    """
    if protocol.travel == "camera":
        return _camera_schedule(segments, protocol)
    knots = segments.knots_mm
    if protocol.travel == "grid":
        motion, rests = _grid_travel(knots, protocol, puncture_base_mm)
    else:
        motion, rests = _even_travel(knots, protocol, puncture_base_mm)
    base: list[float] = []
    dt: list[float] = []
    lookahead: list[bool] = []
    moving: list[bool] = []
    if protocol.rest_at_start:
        _rest_rows(float(knots[0]), protocol, base, dt, lookahead, moving)
    previous = float(knots[0])
    for b, rest in zip(motion, rests, strict=True):
        base.append(float(b))
        dt.append((float(b) - previous) / protocol.speed_mm_s)
        lookahead.append(False)
        moving.append(True)
        previous = float(b)
        if rest:
            _rest_rows(float(b), protocol, base, dt, lookahead, moving)
    return _table(base, dt, lookahead, moving)


def rest_schedule(base_mm: float, protocol: InsertionProtocol) -> Schedule:
    """The rows of one rest at base travel ``base_mm`` (mm): the look-ahead row at its
    start (``protocol.rest_start_s``), then the pause sampled every
    ``protocol.rest_sample_s`` (or in one row). Empty without a pause.

    >>> sc = rest_schedule(3.0, InsertionProtocol(pause_s=2.0, rest_sample_s=0.5))
    >>> sc.t_s.tolist(), sc.dt_s.tolist()
    ([0.5, 1.0, 1.5, 2.0], [0.5, 0.5, 0.5, 0.5])
    """
    base: list[float] = []
    dt: list[float] = []
    lookahead: list[bool] = []
    moving: list[bool] = []
    _rest_rows(base_mm, protocol, base, dt, lookahead, moving)
    return _table(base, dt, lookahead, moving)


def _table(
    base: list[float], dt: list[float], lookahead: list[bool], moving: list[bool]
) -> Schedule:
    """A schedule of rows, each row's time the carried rows' time before it plus its own."""
    dt_arr = np.asarray(dt, dtype=np.float64)
    carried = ~np.asarray(lookahead, dtype=bool)
    t = np.cumsum(np.where(carried, dt_arr, 0.0)) + np.where(carried, 0.0, dt_arr)
    return Schedule(
        t, np.asarray(base, dtype=np.float64), dt_arr, np.asarray(moving, dtype=bool), ~carried
    )


def _rest_rows(
    base_mm: float,
    protocol: InsertionProtocol,
    base: list[float],
    dt: list[float],
    lookahead: list[bool],
    moving: list[bool],
) -> None:
    """Append the rows of one rest at ``base_mm`` (the ``"grid"``/``"even"`` travels)."""
    if protocol.pause_s <= 0:
        return
    if protocol.rest_start_s is not None:
        base.append(base_mm)
        dt.append(protocol.rest_start_s)
        lookahead.append(True)
        moving.append(False)
    sample = protocol.rest_sample_s
    ends = (
        np.array([protocol.pause_s])
        if sample is None
        else np.append(np.arange(sample, protocol.pause_s, sample), protocol.pause_s)
    )
    dt.extend(np.diff(ends, prepend=0.0).tolist())
    base.extend([base_mm] * len(ends))
    lookahead.extend([False] * len(ends))
    moving.extend([False] * len(ends))


def _grid_travel(
    knots: FloatArray, protocol: InsertionProtocol, puncture_base_mm: float
) -> tuple[FloatArray, np.ndarray]:
    """Base travel every ``step_mm`` from the first knot merged with the knots, and which
    rows a rest follows (the inner knots, and the last with ``rest_at_end``)."""
    b_end = float(knots[-1])
    inner = knots[1:-1]
    extra = [puncture_base_mm] if protocol.puncture_knot else []
    grid = np.unique(
        np.concatenate([np.arange(float(knots[0]), b_end, protocol.step_mm), extra, inner, [b_end]])
    )[1:]
    rests = np.array([bool(np.any(np.isclose(b, inner))) for b in grid], dtype=bool)
    if protocol.rest_at_end and len(rests):
        rests[-1] = True
    return grid, rests


def _even_travel(
    knots: FloatArray, protocol: InsertionProtocol, puncture_base_mm: float
) -> tuple[FloatArray, np.ndarray]:
    """Each segment in equal steps of at most ``step_mm``; the puncture point a row of the
    segment it falls in (after the first knot); a rest after every inner knot, and after
    the last with ``rest_at_end``."""
    rows: list[FloatArray] = []
    rests: list[np.ndarray] = []
    for k, (b0, b1) in enumerate(pairwise(knots)):
        b0, b1 = float(b0), float(b1)
        n = max(1, int(np.ceil((b1 - b0) / protocol.step_mm - 1e-9)))
        grid = np.linspace(b0, b1, n + 1)[1:]
        if protocol.puncture_knot and b0 < puncture_base_mm <= b1:
            grid = np.unique(np.append(grid, puncture_base_mm))
        rest = np.zeros(len(grid), dtype=bool)
        rest[-1] = k < len(knots) - 2 or protocol.rest_at_end
        rows.append(grid)
        rests.append(rest)
    return np.concatenate(rows), np.concatenate(rests)


def _camera_schedule(segments: Segments, protocol: InsertionProtocol) -> Schedule:
    """The ``"camera"`` travel: :func:`camera_samples` of the segments' lengths (a rest
    before each: ``rest_at_start`` is implied), the hold, the retraction."""
    rest_sample = REST_SAMPLE_S if protocol.rest_sample_s is None else protocol.rest_sample_s
    t, base, moving = camera_samples(
        segments.lengths_mm, protocol.speed_mm_s, protocol.pause_s, protocol.rate_hz, rest_sample
    )
    if segments.start_mm != 0.0:
        base = base + segments.start_mm
    if protocol.hold_s > 0:
        hold = rest_frames(float(t[-1]), float(base[-1]), protocol.hold_s, rest_sample)
        t = np.concatenate([t, hold.t_s])
        base = np.concatenate([base, hold.base_mm])
        moving = np.concatenate([moving, hold.moving])
    if protocol.retract:
        total = float(base[-1])
        rate, speed = protocol.rate_hz, protocol.speed_mm_s
        back = np.append(np.arange(1.0, total * rate / speed, 1.0) / rate, total / speed)
        t = np.concatenate([t, t[-1] + back])
        base = np.concatenate([base, np.maximum(0.0, total - speed * back)])
        moving = np.concatenate([moving, np.ones(len(back), dtype=bool)])
    dt = np.diff(t, prepend=t[0])
    return Schedule(t, base, dt, moving, np.zeros(len(t), dtype=bool))


def run_schedule(
    model: TissueSimulator[StateT, PathT],
    path: PathT,
    state: StateT,
    schedule: Schedule,
    solver: Solver = "fast",
) -> Iterator[StateT]:
    """Step a simulator through a schedule from ``state``: one state per row.

    A look-ahead row's state is yielded and dropped (the next row steps from the last
    carried state). Any :class:`~needlesteer.tissue.protocol.TissueSimulator` will do.

    Each step runs on one BLAS thread: its dense algebra is small (a few hundred rows),
    where a second thread costs more than it gives (synthetic-liver's 3D dynamic plan
    about 10 % faster, measured), and a step's bits then do not depend on the machine's
    cores.
    """
    blas = _threads()
    for b, dt, ahead in zip(schedule.base_mm, schedule.dt_s, schedule.lookahead, strict=True):
        with blas.limit(limits=1, user_api="blas"):
            new = model.step(path, state, float(b), float(dt), solver)
        if not ahead:
            state = new
        yield new


@cache
def _threads() -> ThreadpoolController:
    """The process's thread pools (found once: a limit through it costs microseconds),
    scipy's BLAS among them (the friction QP's, loaded with ``scipy.linalg``)."""
    import scipy.linalg  # noqa: F401  (its BLAS loaded before the pools are found)

    return ThreadpoolController()


@dataclass(frozen=True)
class Trajectory:
    """Marker positions and tip progress over a sequence of base positions.

    Attributes
    ----------
    t_s, base_mm, tip_arc_mm : ndarray, shape (T,)
    markers_mm : ndarray, shape (T, K, 3)
    final : TissueState
    """

    t_s: FloatArray
    base_mm: FloatArray
    tip_arc_mm: FloatArray
    markers_mm: FloatArray
    final: TissueState


def run(
    model: TissueModel,
    path: NeedlePath,
    t_s: FloatArray,
    base_mm: FloatArray,
    progress: Callable[[int, int], None] | None = None,
    solver: Solver = "fast",
) -> Trajectory:
    """Step the model from rest through base positions ``base_mm`` (T,) at times ``t_s`` (T,).

    ``progress(done, total)`` is called after every step when given.
    """
    t = np.asarray(t_s, dtype=np.float64)
    base = np.asarray(base_mm, dtype=np.float64)
    schedule = Schedule(
        t, base, np.diff(t, prepend=t[0]), np.diff(base, prepend=0.0) != 0, np.zeros(len(t), bool)
    )
    return run_from(model, path, model.initial_state(), schedule, progress, solver)


def run_from(
    model: TissueModel,
    path: NeedlePath,
    state: TissueState,
    schedule: Schedule,
    progress: Callable[[int, int], None] | None = None,
    solver: Solver = "fast",
) -> Trajectory:
    """:func:`run_schedule` collected: the markers and tip arc of every row, and the last
    carried state."""
    markers = np.empty((len(schedule), len(model.markers_mm), 3))
    tips = np.empty(len(schedule))
    for i, new in enumerate(run_schedule(model, path, state, schedule, solver)):
        if not schedule.lookahead[i]:
            state = new
        markers[i] = new.markers_mm
        tips[i] = new.tip_arc_mm
        if progress is not None:
            progress(i + 1, len(schedule))
    return Trajectory(schedule.t_s, schedule.base_mm, tips, markers, state)
