"""Closed loop: steer from noisy observations, re-planning at every rotation point.

The open-loop plan of the paper (and of :func:`~needlesteer.planning.rolling.plan_dynamic`)
trusts the kinematics and the tissue model to the end. Here the needle is driven by a
:class:`ClosedLoop` controller that sees the tip and the markers in every imaging frame
and decides each command (rotate by phi, insert by l) when it is due. The package, low to
high:

- :mod:`~needlesteer.closed_loop.plant`: the simulated world (:class:`World`: its tissue,
  a needle with a torsion lag and a bevel error) and its :class:`Camera` (noise, dropped
  frames, latency);
- :mod:`~needlesteer.closed_loop.estimators`: the needle's parameters fitted to the tip
  track (:class:`NeedleFit`, giving a :class:`NeedleEstimate`) and the markers from the
  tissue model and the frames (:class:`MarkerFilter`);
- :mod:`~needlesteer.closed_loop.records`: what the controller hands out
  (:class:`Command`, :class:`Replan`, :class:`FrameEstimate`);
- :mod:`~needlesteer.closed_loop.estimated_predictor`: the planner's tissue predictor
  seen from the estimated tip and corrected by the frames;
- :mod:`~needlesteer.closed_loop.controller`: :class:`ClosedLoop`, its phases
  (:data:`Phase`) and the cost per frame;
- :mod:`~needlesteer.closed_loop.runners`: experiments in a simulated world
  (:func:`run_closed_loop`, :func:`run_open_loop`, :class:`ClosedLoopRun`).
"""

from needlesteer.closed_loop.controller import ClosedLoop, Phase
from needlesteer.closed_loop.estimators import MarkerFilter, NeedleEstimate, NeedleFit
from needlesteer.closed_loop.plant import (
    Camera,
    Frame,
    NeedleErrors,
    ObservationSettings,
    World,
)
from needlesteer.closed_loop.records import Command, CommandKind, FrameEstimate, Replan
from needlesteer.closed_loop.runners import ClosedLoopRun, run_closed_loop, run_open_loop

__all__ = [
    "Camera",
    "ClosedLoop",
    "ClosedLoopRun",
    "Command",
    "CommandKind",
    "Frame",
    "FrameEstimate",
    "MarkerFilter",
    "NeedleErrors",
    "NeedleEstimate",
    "NeedleFit",
    "ObservationSettings",
    "Phase",
    "Replan",
    "World",
    "run_closed_loop",
    "run_open_loop",
]
