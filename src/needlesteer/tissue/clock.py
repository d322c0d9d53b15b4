"""The insertion protocol's clock: the samples of one motion, of one rest, and of a plan.

The protocol (:mod:`needlesteer.tissue.schedule`) is made of two pieces, each sampled on
the camera clock at ``rate_hz``: a motion (the base advances ``travel_mm`` at
``speed_mm_s``: :func:`motion_frames`) and a rest (the base holds for ``rest_s``, the
tissue stepped every ``sample_s``: :func:`rest_frames`; the pause after a rotation, the
hold at a segment's end). :func:`camera_samples` chains them for a plan (a pause and a
motion per segment); the ``"camera"`` schedule and the closed loop's plant are built from
these same pieces. A piece is :class:`Frames`: per sample its time, base travel and the
time the tissue-model step there covers.

The pieces count time on one of two clocks (:data:`Clock`):

- ``"absolute"``: every sample's time is computed from an origin, not summed. A motion is
  sampled at the camera frames ``k / rate_hz`` from t = 0 that fall in ``[start, end)``,
  and at its start; its base travel is ``start + speed (t - t0)``; its end is where the
  next piece (or the plan's last sample) begins. A rest is sampled at ``k sample_s`` from
  its start and at its end, and at its start when asked (the previous motion's end). Only
  the tissue's steps are samples (the kinematic timeline, the ``"camera"`` schedule).
- ``"accumulated"``: a frame every ``1 / rate_hz`` after the last, with the time, the base
  travel and the rest summed frame by frame (``t += 1 / rate``, ``b += speed / rate``):
  a stage and a camera stepped one frame at a time, which a command can interrupt at any
  frame (the closed loop's plant consumes the frames one by one). A motion's frames are
  ``(start, end]``, the last one's base clipped to the end (its step still a full frame);
  a rest's frames are every frame of it, the tissue stepping (by the time summed since its
  last step) once ``sample_s`` has gathered, and at the rest's end; a rest may start
  ``rested_s`` in (the rest already spent waiting for the command).

The two clocks give the same samples to rounding, not bit for bit (``k / rate`` and
``k`` additions of ``1 / rate`` differ in the last bits), so each keeps its own arithmetic.
:func:`arrival_frames` is the plant's travel to a stop ahead in one quasi-static step.

Cost: O(F) for F samples, numpy only (no FE import).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from needlesteer.se3 import FloatArray

__all__ = [
    "REST_SAMPLE_S",
    "Clock",
    "Frames",
    "arrival_frames",
    "camera_samples",
    "motion_frames",
    "rest_frames",
]

Clock = Literal["absolute", "accumulated"]
"""How a piece counts time: each sample's time computed from an origin, or summed frame by
frame (the module docstring)."""

REST_SAMPLE_S = 0.5
"""The tissue's sampling of a rest, s, in the tissue simulation and the closed loop's plant
(the relaxation is exact at any sampling; the frames in between hold)."""

_EPS = 1e-9  # s or mm: a sample this close to a piece's end is its end


@dataclass(frozen=True)
class Frames:
    """The samples of one piece of the protocol (a motion or a rest), or of several.

    Attributes
    ----------
    t_s : ndarray, shape (F,)
        Time of each sample, s.
    base_mm : ndarray, shape (F,)
        Base travel at each sample, mm.
    dt_s : ndarray, shape (F,)
        The time the tissue-model step at the sample covers, s, as the clock counts it
        (``"absolute"``: since the piece's previous sample or its start); NaN: the tissue
        holds through the frame (a rest's frame between two of its steps).
    rest_s : ndarray, shape (F,)
        Time into the rest at each sample, s (0 in a motion).
    moving : ndarray of bool, shape (F,)
        The base moves (a motion's samples).
    end_s, end_mm : float
        Where the piece leaves the clock and the base: the next piece starts there.
    """

    t_s: FloatArray
    base_mm: FloatArray
    dt_s: FloatArray
    rest_s: FloatArray
    moving: np.ndarray
    end_s: float
    end_mm: float

    def __len__(self) -> int:
        return len(self.t_s)

    @property
    def steps(self) -> np.ndarray:
        """The samples at which the tissue model steps, (F,) bool."""
        return ~np.isnan(self.dt_s)

    @classmethod
    def join(cls, pieces: list[Frames]) -> Frames:
        """The pieces one after the other (ending where the last ends)."""
        return cls(
            np.concatenate([p.t_s for p in pieces]),
            np.concatenate([p.base_mm for p in pieces]),
            np.concatenate([p.dt_s for p in pieces]),
            np.concatenate([p.rest_s for p in pieces]),
            np.concatenate([p.moving for p in pieces]),
            pieces[-1].end_s,
            pieces[-1].end_mm,
        )


def _frames(
    t: list[float],
    base: list[float],
    dt: list[float],
    rest: list[float],
    moving: bool,
    end: tuple[float, float],
) -> Frames:
    return Frames(
        np.asarray(t, dtype=np.float64),
        np.asarray(base, dtype=np.float64),
        np.asarray(dt, dtype=np.float64),
        np.asarray(rest, dtype=np.float64),
        np.full(len(t), moving, dtype=bool),
        end[0],
        end[1],
    )


def motion_frames(
    t_s: float,
    base_mm: float,
    travel_mm: float,
    speed_mm_s: float,
    rate_hz: float,
    clock: Clock = "absolute",
    limit_mm: float = math.inf,
) -> Frames:
    """The samples of the base advancing ``travel_mm`` (mm) at ``speed_mm_s`` from
    ``base_mm`` (mm) at time ``t_s`` (s), on the camera clock at ``rate_hz``.

    ``limit_mm`` is a base travel the motion stops at should it come first (the needle's
    length; ``"accumulated"``). ``"absolute"``: samples in ``[start, end)``;
    ``"accumulated"``: frames in ``(start, end]`` (the module docstring).

    >>> f = motion_frames(0.2, 1.0, 0.7, 1.0, 2.0)
    >>> f.t_s.round(6).tolist(), f.base_mm.round(6).tolist(), round(f.end_s, 6)
    ([0.2, 0.5], [1.0, 1.3], 0.9)
    >>> f = motion_frames(0.2, 1.0, 0.7, 1.0, 2.0, "accumulated")
    >>> f.t_s.round(6).tolist(), f.base_mm.round(6).tolist(), f.dt_s.tolist()
    ([0.7, 1.2], [1.5, 1.7], [0.5, 0.5])
    """
    if clock == "absolute":
        return _motion_on_clock(
            t_s, base_mm, min(travel_mm, limit_mm - base_mm), speed_mm_s, rate_hz
        )
    dt = 1.0 / rate_hz
    end = min(base_mm + travel_mm, limit_mm)
    t, b = t_s, base_mm
    ts: list[float] = []
    bs: list[float] = []
    while b < end - _EPS:
        t += dt
        b = min(end, b + speed_mm_s * dt)
        ts.append(t)
        bs.append(b)
    return _frames(ts, bs, [dt] * len(ts), [0.0] * len(ts), True, (t, b))


def _motion_on_clock(
    t0: float, d0: float, length: float, speed_mm_s: float, rate_hz: float
) -> Frames:
    """The ``"absolute"`` motion: the camera frames k / rate_hz from t = 0 in the motion,
    and its start."""
    duration = length / speed_mm_s
    k0 = int(np.ceil(t0 * rate_hz - _EPS))
    frames = np.arange(k0, int(np.ceil((t0 + duration) * rate_hz - _EPS))) / rate_hz
    tm = np.unique(np.concatenate([[0.0], frames - t0]))
    tm = tm[(tm >= 0.0) & (tm < duration - _EPS)]
    t = t0 + tm
    return Frames(
        t,
        d0 + speed_mm_s * tm,
        np.diff(t, prepend=t0),
        np.zeros(len(t)),
        np.ones(len(t), dtype=bool),
        t0 + duration,
        d0 + length,
    )


def rest_frames(
    t_s: float,
    base_mm: float,
    rest_s: float,
    sample_s: float,
    clock: Clock = "absolute",
    rate_hz: float = 12.0,
    rested_s: float = 0.0,
    with_start: bool = False,
) -> Frames:
    """The samples of the base holding at ``base_mm`` (mm) for ``rest_s`` (s) from ``t_s``
    (s), the tissue stepped every ``sample_s`` (s) and at the rest's end.

    ``"absolute"``: at ``k sample_s`` into the rest (from 0 ``with_start``, else from
    ``sample_s``) and at its end; ``"accumulated"``: every frame at ``rate_hz`` after
    ``t_s`` until ``rest_s`` has passed, ``rested_s`` of it already spent (a step where
    ``sample_s`` has gathered since the last, and at the end; a step each frame when
    ``sample_s`` is the frame's ``1 / rate_hz``). Empty once the rest has passed.

    >>> f = rest_frames(3.0, 2.0, 1.2, 0.5, with_start=True)
    >>> f.t_s.tolist(), f.dt_s.tolist()
    ([3.0, 3.5, 4.0, 4.2], [0.0, 0.5, 0.5, 0.20000000000000018])
    >>> f = rest_frames(0.0, 2.0, 1.0, 0.5, "accumulated", rate_hz=4.0, rested_s=0.25)
    >>> f.t_s.tolist(), f.dt_s.tolist()
    ([0.25, 0.5, 0.75], [nan, 0.5, 0.25])
    """
    if clock == "absolute":
        tp = np.append(np.arange(0.0 if with_start else sample_s, rest_s, sample_s), rest_s)
        times = t_s + tp
        return Frames(
            times,
            np.full(len(times), base_mm),
            np.diff(times, prepend=t_s),
            tp,
            np.zeros(len(times), dtype=bool),
            t_s + rest_s,
            base_mm,
        )
    dt = 1.0 / rate_hz
    t, rest, gathered = t_s, rested_s, 0.0
    ts: list[float] = []
    dts: list[float] = []
    rests: list[float] = []
    while rest < rest_s - _EPS:
        t += dt
        rest += dt
        gathered += dt
        ts.append(t)
        rests.append(rest)
        if gathered >= sample_s - _EPS or rest >= rest_s - _EPS:
            dts.append(gathered)
            gathered = 0.0
        else:
            dts.append(math.nan)
    return _frames(ts, [base_mm] * len(ts), dts, rests, False, (t, base_mm))


def arrival_frames(
    t_s: float, base_mm: float, to_mm: float, speed_mm_s: float, limit_mm: float = math.inf
) -> Frames:
    """The base's travel to ``to_mm`` (mm; at most ``limit_mm``) from ``base_mm`` at time
    ``t_s`` in one frame, when it arrives at ``speed_mm_s``: one quasi-static tissue step
    (dt 0, the interface does not relax). No frame when ``to_mm`` is not ahead.

    >>> arrival_frames(1.0, 2.0, 3.0, 4.0).t_s.tolist(), len(arrival_frames(1.0, 2.0, 2.0, 4.0))
    ([1.25], 0)
    """
    if not to_mm > base_mm + _EPS:
        return _frames([], [], [], [], True, (t_s, base_mm))
    t = t_s + (to_mm - base_mm) / speed_mm_s
    b = min(to_mm, limit_mm)
    return _frames([t], [b], [0.0], [0.0], True, (t, b))


def camera_samples(
    lengths_mm: FloatArray,
    speed_mm_s: float,
    pause_s: float,
    rate_hz: float = 12.0,
    pause_sample_s: float = 2.0,
) -> tuple[FloatArray, FloatArray, np.ndarray]:
    """Times (T,), travel (T,) and motion flags (T,) of segments driven on the camera clock.

    Before each segment a pause (:func:`rest_frames` with its start, every
    ``pause_sample_s``); then the motion (:func:`motion_frames`), both on the
    ``"absolute"`` clock, so that no frame is skipped at a segment boundary; the end last.

    >>> t, d, moving = camera_samples(np.array([1.0, 0.7]), 1.0, 0.0, rate_hz=2.0)
    >>> t.tolist(), d.tolist()
    ([0.0, 0.5, 1.0, 1.5, 1.7], [0.0, 0.5, 1.0, 1.5, 1.7])
    """
    pieces: list[Frames] = []
    t0, d0 = 0.0, 0.0
    for length in lengths_mm:
        if pause_s > 0.0:
            pieces.append(rest_frames(t0, d0, pause_s, pause_sample_s, with_start=True))
            t0 = pieces[-1].end_s
        pieces.append(motion_frames(t0, d0, float(length), speed_mm_s, rate_hz))
        t0, d0 = pieces[-1].end_s, pieces[-1].end_mm
    pieces.append(_frames([t0], [d0], [0.0], [0.0], False, (t0, d0)))
    joined = Frames.join(pieces)
    t, d, f = joined.t_s, joined.base_mm, joined.moving
    keep = np.ones(len(t), dtype=bool)
    keep[1:] = np.diff(t) > _EPS  # a pause's end and the motion's start are one sample
    return t[keep], d[keep], f[keep]
