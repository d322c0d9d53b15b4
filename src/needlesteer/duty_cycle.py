"""Duty-cycled spinning: any curvature between 0 and the needle's own, from a bevel tip.

A bevel tip bends at one curvature kappa. Spinning the needle while it is inserted over a
share ``duty`` of a segment's length (Minhas et al. 2007; Engh et al. 2010) averages the
bend out over that share, so the segment bends at the effective curvature
``(1 - duty) kappa`` toward the bevel's angle of the segment. Patil and Alterovitz plan with
this model; :func:`effective_curvature` is it, and the effective segment is an ordinary arc
(:func:`~needlesteer.segment.segment_transform`), in closed form.

The spin's own motion is an assumption, stated here and checked by :func:`spun_transform`.
The segment is inserted in cycles of ``cycle_mm``. Each cycle:

1. turns the needle one full turn forward while inserting ``duty * cycle / 2``;
2. inserts ``(1 - duty) * cycle`` with the bevel still, at the segment's angle;
3. turns it one full turn back while inserting ``duty * cycle / 2``.

Within each phase the tip's body twist is constant, ``(-kappa, 0, w, 0, 0, 1)`` per mm with
the spin ``w`` (rad/mm) of that phase, so a cycle is three twist exponentials, exactly.
Turning forward and back cancels the sideways drift a spin in one direction leaves. Over
30 mm at kappa = 0.02 /mm, duty 0.8 and 1 mm cycles, the one-way spin ends 0.031 mm beside
the effective arc, and the forward-and-back spin 1e-4 mm (``tests/test_duty_cycle.py``).
The robot's commands, :func:`spin_schedule`: the insertion speed throughout, and a spin rate
of ``4 pi v / (duty * cycle)`` rad/s during the turns.

Any curvature up to kappa also means one segment reaches any point inside the needle's
reachable cone: :func:`arc_to_point` gives the one arc from a tip frame through a point, in
closed form, as Patil and Alterovitz's planner connects its tree (in the frame, a point at
distance ``r`` from the axis and ``z`` along it lies on the circle tangent to the axis of
curvature ``2 r / (r^2 + z^2)``, after a turn of ``2 atan2(r, z)``).

Cost: :func:`effective_curvature` and :func:`arc_to_point` O(1); :func:`spun_transform`
three 4 x 4 exponentials and products per cycle. Lengths in mm, curvature in 1/mm, angles in
radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from needlesteer.se3 import FloatArray, exp6
from needlesteer.segment import segment_transform

__all__ = [
    "CYCLE_MM",
    "MAX_SPIN_RATE_RAD_S",
    "Arc",
    "SpinSchedule",
    "arc_to_point",
    "cycle_for",
    "effective_curvature",
    "robot_schedule",
    "spin_error_mm",
    "spin_schedule",
    "spin_shares",
    "spun_transform",
]


CYCLE_MM = 1.0
"""The shortest cycle a plan file's spin commands use: the length the effective arc is
checked at (``tests/test_duty_cycle.py``)."""

MAX_SPIN_RATE_RAD_S = 10.0 * math.pi
"""The fastest turn a plan file commands (5 turns a second): a small spinning share at a
given speed takes longer cycles instead (:func:`cycle_for`)."""


def _check_duty(duty: float) -> float:
    duty = float(duty)
    if not 0.0 <= duty <= 1.0:
        raise ValueError(f"duty_cycle = {duty!r} is not allowed: must be within 0..1")
    return duty


def effective_curvature(kappa: float, duty: float) -> float:
    """The curvature (1/mm) of a segment inserted with the spinning share ``duty`` (0..1).

    >>> effective_curvature(0.02, 0.25)
    0.015
    """
    return float(kappa) * (1.0 - _check_duty(duty))


@dataclass(frozen=True)
class SpinSchedule:
    """What the robot does over one segment inserted with a duty cycle.

    Attributes
    ----------
    cycles : int
        Number of cycles (the segment's length over the requested cycle, rounded up).
    cycle_mm : float
        The cycle's length: the segment's length over ``cycles``.
    spin_mm : float
        Insertion during each of the cycle's two turns (forward, then back).
    still_mm : float
        Insertion with the bevel still between them.
    speed_mm_s : float
        Insertion speed, throughout.
    spin_rate_rad_s : float
        The turns' rate (0 without spinning).
    duration_s : float
        Time the segment's insertion takes.
    """

    cycles: int
    cycle_mm: float
    spin_mm: float
    still_mm: float
    speed_mm_s: float
    spin_rate_rad_s: float
    duration_s: float


def spin_schedule(
    length_mm: float, duty: float, cycle_mm: float, speed_mm_s: float
) -> SpinSchedule:
    """The robot's commands for a segment of ``length_mm`` at the spinning share ``duty``.

    >>> s = spin_schedule(30.0, 0.5, 1.0, 5.0)
    >>> s.cycles, s.spin_mm, s.still_mm, round(s.spin_rate_rad_s, 3)
    (30, 0.25, 0.5, 125.664)
    """
    duty = _check_duty(duty)
    for name, value in (("length_mm", length_mm), ("cycle_mm", cycle_mm)):
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"{name} = {value!r} is not allowed: must be > 0 mm")
    if not (math.isfinite(speed_mm_s) and speed_mm_s > 0.0):
        raise ValueError(f"speed_mm_s = {speed_mm_s!r} is not allowed: must be > 0 mm/s")
    cycles = max(1, math.ceil(length_mm / cycle_mm - 1e-9))
    cycle = length_mm / cycles
    spin = 0.5 * duty * cycle
    rate = 2.0 * math.pi * speed_mm_s / spin if spin > 0.0 else 0.0
    return SpinSchedule(
        cycles, cycle, spin, (1.0 - duty) * cycle, speed_mm_s, rate, length_mm / speed_mm_s
    )


def cycle_for(duty: float, speed_mm_s: float, max_rate_rad_s: float = MAX_SPIN_RATE_RAD_S) -> float:
    """The shortest cycle (mm, at least :data:`CYCLE_MM`) whose turns at ``speed_mm_s``
    stay within ``max_rate_rad_s``: each turn inserts ``duty * cycle / 2`` in one revolution.

    >>> round(cycle_for(0.5, 5.0), 9), round(cycle_for(0.05, 5.0), 9)
    (4.0, 40.0)
    """
    if duty <= 0.0:
        return CYCLE_MM
    return max(CYCLE_MM, 4.0 * math.pi * speed_mm_s / (duty * max_rate_rad_s))


def robot_schedule(
    length_mm: float, duty: float, speed_mm_s: float, max_rate_rad_s: float = MAX_SPIN_RATE_RAD_S
) -> SpinSchedule:
    """The commands a robot turning at most ``max_rate_rad_s`` gets for a segment: whole
    cycles no shorter than :func:`cycle_for` asks (so the rate stays within the cap), and,
    where the segment is shorter than one such cycle, one cycle inserted more slowly than
    ``speed_mm_s`` so that its turns still keep the cap.

    >>> s = robot_schedule(2.0, 0.05, 5.0)
    >>> s.cycles, round(s.speed_mm_s, 4), round(s.spin_rate_rad_s, 4)
    (1, 0.25, 31.4159)
    """
    cycles = max(1, math.floor(length_mm / cycle_for(duty, speed_mm_s, max_rate_rad_s) + 1e-9))
    spin = 0.5 * _check_duty(duty) * length_mm / cycles
    speed = speed_mm_s if spin <= 0.0 else min(speed_mm_s, max_rate_rad_s * spin / (2 * math.pi))
    return spin_schedule(length_mm, duty, length_mm / cycles, speed)


def spin_error_mm(length_mm: float, kappa: float, duty: float, cycle_mm: float) -> float:
    """How far the spun segment (:func:`spun_transform`) ends from its effective arc, mm."""
    spun = spun_transform(0.0, length_mm, kappa, duty, cycle_mm)
    arc = segment_transform(0.0, length_mm, effective_curvature(kappa, duty))
    return float(np.linalg.norm(spun[:3, 3] - arc[:3, 3]))


def spun_transform(
    phi_rad: float, length_mm: float, kappa: float, duty: float, cycle_mm: float
) -> FloatArray:
    """(4, 4) transform of a segment (turn ``phi_rad``, then insert) spun as the module
    docstring states: the cycles' twist exponentials multiplied out, no averaging."""
    s = spin_schedule(length_mm, duty, cycle_mm, 1.0)
    still = exp6(s.still_mm * np.array([-kappa, 0.0, 0.0, 0.0, 0.0, 1.0]))
    if s.spin_mm > 0.0:
        w = 2.0 * math.pi / s.spin_mm
        forward = exp6(s.spin_mm * np.array([-kappa, 0.0, w, 0.0, 0.0, 1.0]))
        back = exp6(s.spin_mm * np.array([-kappa, 0.0, -w, 0.0, 0.0, 1.0]))
        cycle = forward @ still @ back
    else:
        cycle = still
    turn = exp6([0.0, 0.0, float(phi_rad), 0.0, 0.0, 0.0])
    return np.asarray(turn @ np.linalg.matrix_power(cycle, s.cycles))


@dataclass(frozen=True)
class Arc:
    """One segment from a tip frame: the bevel's angle (rad, about the frame's z from its
    bevel-0 direction +y), the segment's curvature (1/mm) and its length (mm)."""

    phi_rad: float
    curvature_per_mm: float
    length_mm: float

    def duty(self, kappa: float) -> float:
        """The spinning share that gives this arc's curvature on a needle of ``kappa``."""
        if kappa <= 0.0:
            return 0.0
        return min(max(1.0 - self.curvature_per_mm / kappa, 0.0), 1.0)


def spin_shares(curvatures: FloatArray, kappa: float) -> FloatArray:
    """The spinning share (0..1) of each segment at ``curvatures`` on a needle of ``kappa``.

    >>> spin_shares(np.array([0.02, 0.005]), 0.02).tolist()
    [0.0, 0.75]
    """
    return np.asarray(np.clip(1.0 - np.asarray(curvatures) / kappa, 0.0, 1.0))


def arc_to_point(
    T_world_tip: FloatArray, point_mm: FloatArray, kappa: float, max_turn_rad: float = math.pi
) -> Arc | None:
    """The arc of curvature at most ``kappa`` that takes the tip frame ``T_world_tip``
    through ``point_mm`` (a turn of the bevel, then the arc; module docstring), or None
    when the point is outside the cone it reaches, or the arc would turn the tip by more
    than ``max_turn_rad``.

    A point 2 mm beside the axis and 20 mm ahead, on a needle of radius 50 mm:

    >>> a = arc_to_point(np.eye(4), np.array([0.0, 2.0, 20.0]), 0.02)
    >>> round(a.phi_rad, 9), round(a.curvature_per_mm, 6), round(a.duty(0.02), 4)
    (0.0, 0.009901, 0.505)
    """
    R, t = T_world_tip[:3, :3], T_world_tip[:3, 3]
    x, y, z = (R.T @ (np.asarray(point_mm, dtype=np.float64) - t)).tolist()
    r = math.hypot(x, y)
    if r <= 1e-12 * max(abs(z), 1.0):
        return Arc(0.0, 0.0, z) if z > 0.0 else None
    curvature = 2.0 * r / (r * r + z * z)
    turn = 2.0 * math.atan2(r, z)
    if curvature > kappa * (1.0 + 1e-12) or turn > max_turn_rad:
        return None
    return Arc(math.atan2(-x, y), min(curvature, kappa), turn / curvature)
