"""What the closed-loop controller hands out: its commands, its re-plans, its estimates.

Frozen records, one per event: a :class:`Command` for the robot, a :class:`Replan` for each
decision at a rotation point, a :class:`FrameEstimate` for each frame the controller took.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from needlesteer.closed_loop.estimators import NeedleEstimate
from needlesteer.se3 import FloatArray

__all__ = ["Command", "CommandKind", "FrameEstimate", "Replan"]

CommandKind = Literal["segment", "stop"]
"""A new segment (rotate, rest, insert), or the end of the insertion."""


@dataclass(frozen=True)
class Command:
    """Rotate the base by ``rotate_rad`` (relative), rest ``pause_s``, then insert ``insert_mm``
    of base travel.

    ``kind``: "segment" (a new segment), or "stop" (stop the insertion at ``at_base_mm``).
    ``pause_s`` is what is left of the protocol's pause after the rotation: the base has
    rested at the segment's end while the decision was made. ``replan_s``: the computing
    time the decision took, spread over its frames. ``spin``: the share of the segment
    inserted spinning (duty-cycled: :mod:`needlesteer.duty_cycle`; the robot's spin
    schedule is :func:`~needlesteer.duty_cycle.robot_schedule`'s), 0 for none.
    """

    kind: CommandKind
    t_s: float
    rotate_rad: float = 0.0
    insert_mm: float = 0.0
    at_base_mm: float = 0.0
    replan_s: float = 0.0
    pause_s: float = 0.0
    spin: float = 0.0


@dataclass(frozen=True)
class Replan:
    """One decision: when, from which estimated tip, the turn chosen, how long it took.

    Positions in mm, (3,); ``planned_rotations_rad`` and ``planned_arcs_mm`` are the plan of
    the remaining segments, ``segment`` the index (from 0) of the segment it starts.
    """

    t_s: float
    base_mm: float
    segment: int
    tip_estimate_mm: FloatArray
    target_estimate_mm: FloatArray
    commanded_turn_rad: float
    planned_rotations_rad: FloatArray
    planned_arcs_mm: FloatArray
    predicted_error_mm: float
    seconds: float
    started_t_s: float = 0.0


@dataclass(frozen=True)
class FrameEstimate:
    """What the controller believed after one frame.

    Attributes
    ----------
    t_s : float
        The frame's time, s.
    base_mm : float
        The base travel the frame reports, mm.
    tip_mm : FloatArray
        The estimated tip position, (3,) in mm.
    target_mm : FloatArray or None
        The estimated target, (3,) in mm; None before the tissue model's track exists or
        while the model's rest is being computed.
    needle : NeedleEstimate
        The needle's fitted parameters.
    alpha : float
        The marker filter's scale of the model's displacements.
    seconds : float
        The controller's computing time for the frame.
    """

    t_s: float
    base_mm: float
    tip_mm: FloatArray
    target_mm: FloatArray | None
    needle: NeedleEstimate
    alpha: float
    seconds: float
