"""Closed- and open-loop experiments in a simulated world: the insertion protocol, the outcome.

:func:`run_closed_loop` drives a :class:`~needlesteer.closed_loop.plant.World` under the
commands of a :class:`~needlesteer.closed_loop.controller.ClosedLoop` that sees the world
only through a :class:`~needlesteer.closed_loop.plant.Camera`; :func:`run_open_loop`
executes a plan in the same world without feedback (the baseline). Both run the insertion
protocol in :func:`_drive` (turn, pause, insert at speed, a frame every ``1 / rate`` s; one
tissue-model step a frame while inserting, one per
:data:`~needlesteer.tissue.clock.REST_SAMPLE_S` during a pause), timed by the protocol's
pieces (:func:`~needlesteer.tissue.clock.rest_frames`,
:func:`~needlesteer.tissue.clock.motion_frames`) on their ``"accumulated"`` clock and
consumed a frame at a time, since a command may come at any frame. They measure the outcome
against the world's truth: the target error when the tip stops and each obstacle's
clearance over the insertion (exact between frames,
:func:`needlesteer.cost.interval_clearance`). The cost is the world's tissue-model steps
(one per frame while inserting) plus the controller's per frame
(:mod:`needlesteer.closed_loop.controller`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from threadpoolctl import threadpool_limits

from needlesteer.closed_loop.controller import ClosedLoop
from needlesteer.closed_loop.plant import Camera, NeedleErrors, ObservationSettings, World
from needlesteer.closed_loop.records import Command, FrameEstimate, Replan
from needlesteer.planning.result import PlanResult
from needlesteer.scenario import Scenario
from needlesteer.se3 import FloatArray
from needlesteer.tissue.clock import (
    REST_SAMPLE_S,
    Frames,
    arrival_frames,
    motion_frames,
    rest_frames,
)
from needlesteer.tissue.model import TissueModel
from needlesteer.tissue.travel import base_for_tip_arc

__all__ = ["ClosedLoopRun", "run_closed_loop", "run_open_loop"]

_WAIT_S = 5.0  # a world at a segment's end waits this long for a command, then stops

_DEFAULT_CAMERA = ObservationSettings()

Snapshot = tuple[int, np.ndarray, FloatArray]
"""(frame index, load dofs, load) of the world's tissue."""


@dataclass(frozen=True)
class ClosedLoopRun:
    """What a simulated closed (or open) loop did: truth, estimates, decisions, outcome.

    Per frame ``i``: ``t_s[i]`` (s), ``base_mm[i]`` (mm), the true ``tip_mm[i]`` (3,) and
    ``markers_mm[i]`` (m, 3) in mm, target first, named by ``marker_names``. The
    controller's ``estimates`` are one per frame it received (none in an open loop),
    ``frame_seconds`` its computing time for each.
    """

    t_s: FloatArray
    base_mm: FloatArray
    tip_mm: FloatArray
    markers_mm: FloatArray
    marker_names: tuple[str, ...]
    commands: tuple[Command, ...]
    replans: tuple[Replan, ...]
    estimates: tuple[FrameEstimate, ...]
    frame_seconds: FloatArray
    target_error_mm: float
    clearance_mm: dict[str, float]
    snapshots: tuple[Snapshot, ...] = ()
    """(frame index, load dofs, load) of the world's tissue about once a second."""


def _result(
    world: World,
    frames: _Recorder,
    commands: list[Command],
    replans: list[Replan],
    estimates: list[FrameEstimate],
    seconds: list[float],
    snapshots: list[Snapshot],
) -> ClosedLoopRun:
    """A run from what :func:`_drive` recorded: the target error when the tip stops (the
    last frame) and each obstacle's clearance over the insertion, against the truth (the
    structures of real shape, from their surfaces where the world moved them to the tip's
    track)."""
    from needlesteer.anatomy.moving import executed_clearances, is_tracking
    from needlesteer.cost import interval_clearance

    tip, mk = np.asarray(frames.tips), np.asarray(frames.marks)
    names = world.model.marker_names
    own = [k for k, n in enumerate(names) if k > 0 and not is_tracking(n)]
    # exact between the frames, the markers moving linearly from one to the next
    d_on = interval_clearance(tip, mk[:, own])[None, :]
    return ClosedLoopRun(
        np.asarray(frames.ts),
        np.asarray(frames.bs),
        tip,
        mk,
        names,
        tuple(commands),
        tuple(replans),
        tuple(estimates),
        np.asarray(seconds),
        float(np.linalg.norm(tip[-1] - mk[-1, 0])),
        {
            **{names[c]: float(d_on[:, k].min()) for k, c in enumerate(own)},
            **executed_clearances(world.scenario.anatomy, tip, names, mk),
        },
        tuple(snapshots),
    )


@dataclass
class _Recorder:
    """The world's truth frame by frame, and the clock; each frame is shown to ``decide``."""

    world: World
    decide: Callable[[float, bool], Command | None]
    rate_hz: float
    t: float = 0.0
    ts: list[float] = field(default_factory=list)
    bs: list[float] = field(default_factory=list)
    tips: list[FloatArray] = field(default_factory=list)
    marks: list[FloatArray] = field(default_factory=list)
    snapshots: list[Snapshot] = field(default_factory=list)

    def frame(self, moving: bool) -> Command | None:
        """Record the world now (a snapshot about once a second); the command it prompts."""
        world = self.world
        if len(self.ts) % max(1, round(self.rate_hz)) == 0:
            self.snapshots.append(
                (len(self.ts), world.state.load_dofs.copy(), world.state.load.copy())
            )
        self.ts.append(self.t)
        self.bs.append(world.base_mm)
        self.tips.append(world.tip_mm())
        self.marks.append(world.markers_mm())
        return self.decide(self.t, moving)


def _follow(rec: _Recorder, frames: Frames) -> tuple[Command | None, float]:
    """Step the world through ``frames`` (a tissue step where they take one), showing each
    frame to ``decide``, until a command: it (None: the frames ran out) and the time into
    the rest at its frame."""
    world = rec.world
    rested = 0.0
    for t, b, dt, rested, moving in zip(
        frames.t_s.tolist(),
        frames.base_mm.tolist(),
        frames.dt_s.tolist(),
        frames.rest_s.tolist(),
        frames.moving.tolist(),
        strict=True,
    ):
        rec.t = t
        if not math.isnan(dt):
            world.advance(b, dt)
        nxt = rec.frame(moving)
        if nxt is not None:
            return nxt, rested
    return None, rested


def _segment(
    rec: _Recorder, cmd: Command, rested: float, max_base_mm: float
) -> tuple[Command | None, float]:
    """One segment command, frame by frame on the protocol's accumulated clock: the pause
    after the rotation (``rested`` s of it already spent), the insertion at speed, the rest
    at its end until a command (at most ``_WAIT_S``). The next command and the rest it
    came after (0 unless it came during that last rest)."""
    world, rate = rec.world, rec.rate_hz
    ins = world.scenario.insertion
    world.turn(cmd.rotate_rad, cmd.spin)
    pause = ins.pause_after_rotation_s
    frames = rest_frames(rec.t, world.base_mm, pause, REST_SAMPLE_S, "accumulated", rate, rested)
    nxt, _ = _follow(rec, frames)
    if nxt is None:
        motion = motion_frames(
            rec.t, world.base_mm, cmd.insert_mm, ins.speed_mm_s, rate, "accumulated", max_base_mm
        )
        nxt, _ = _follow(rec, motion)
    if nxt is not None:
        return nxt, 0.0
    # the wait for a command: a tissue step each frame
    return _follow(rec, rest_frames(rec.t, world.base_mm, _WAIT_S, 1.0 / rate, "accumulated", rate))


def _drive(
    world: World,
    first: Command,
    decide: Callable[[float, bool], Command | None],
    rate_hz: float,
    max_base_mm: float,
) -> tuple[_Recorder, list[Command]]:
    """Run the world under commands: turn, pause, insert at speed; a frame every 1/rate s.

    The plant's stepping: the protocol's pieces (:mod:`needlesteer.tissue.clock`) on its
    ``"accumulated"`` clock, consumed frame by frame. ``decide(t, moving)`` sees each frame
    and may return the next command; a world that reaches a segment's end before it does
    rests there (at most ``_WAIT_S``). Returns the recording and the commands executed.
    """
    rec = _Recorder(world, decide, rate_hz)
    done: list[Command] = []
    cmd: Command | None = first
    waited = 0.0  # the rest while the command was decided counts toward the pause
    while cmd is not None and cmd.kind == "segment":
        done.append(cmd)
        cmd, waited = _segment(rec, cmd, waited, max_base_mm)
    if cmd is not None:
        done.append(cmd)
        # a stop ahead: go there, then stop
        speed = world.scenario.insertion.speed_mm_s
        _follow(rec, arrival_frames(rec.t, world.base_mm, cmd.at_base_mm, speed, max_base_mm))
    return rec, done


def _camera_feed(
    world: World,
    camera: Camera,
    loop: ClosedLoop,
    emit: Callable[[Command], None],
    seconds: list[float],
    on_frame: Callable[[ClosedLoop], None] | None = None,
) -> Callable[[float, bool], Command | None]:
    """The ``decide`` of :func:`_drive` for a controller that sees the world by a camera.

    Each frame the camera delivers goes to the controller (its computing time appended to
    ``seconds``); each command it gives is emitted and returned.
    """

    def decide(t: float, moving: bool) -> Command | None:
        frame = camera.look(world, t, moving)
        if frame is None:
            return None
        t0 = time.perf_counter()
        cmd = loop.observe(frame)
        seconds.append(time.perf_counter() - t0)
        if on_frame is not None:
            on_frame(loop)
        if cmd is not None:
            emit(cmd)
        return cmd

    return decide


def run_closed_loop(
    scenario: Scenario,
    world_scenario: Scenario,
    *,
    rng: np.random.Generator,
    model: TissueModel | None = None,
    world_model: TissueModel | None = None,
    plan: PlanResult | None = None,
    errors: NeedleErrors | None = None,
    observation: ObservationSettings = _DEFAULT_CAMERA,
    on_command: Callable[[Command], None] | None = None,
    on_frame: Callable[[ClosedLoop], None] | None = None,
) -> ClosedLoopRun:
    """Steer in a simulated world from its camera's frames.

    Parameters
    ----------
    scenario : Scenario
        What the controller believes.
    world_scenario : Scenario
        The world's truth (its parameters, markers).
    rng : numpy.random.Generator
        The camera's noise and dropped frames.
    model, world_model : TissueModel, optional
        The controller's and the world's tissue models (built when not given).
    plan : PlanResult, optional
        The open-loop plan to start from (planned when not given).
    errors : NeedleErrors, optional
        How the world's needle differs from the commanded one (default: its own).
    observation : ObservationSettings
        The camera.
    on_command : callable, optional
        Called with each command as it is decided (a robot's driver).
    on_frame : callable, optional
        Called with the controller after each frame it processes (a display's feed, such
        as :class:`~needlesteer.closed_loop.igtl.IgtlStream`).

    Returns
    -------
    ClosedLoopRun

    Examples
    --------
    A short insertion (two segments to a target 40 mm deep), coarse mesh, point loads:

    >>> from dataclasses import replace
    >>> from needlesteer.scenario import load_scenario
    >>> s = load_scenario("paper-phantom")
    >>> s = replace(
    ...     s,
    ...     mesh=replace(s.mesh, element_size_mm=8.0, corridor_element_size_mm=2.0, order=1),
    ...     interaction=replace(s.interaction, loads="point"),
    ...     target=replace(s.target, position_mm=(52.66, 40.0, 5.08)),
    ...     obstacles=(),
    ...     insertion=replace(s.insertion, segment_lengths_mm=(20.0, 20.0)),
    ... )
    >>> run = run_closed_loop(s, s, rng=np.random.default_rng(0))
    >>> [c.kind for c in run.commands], len(run.replans)
    (['segment', 'segment', 'stop'], 1)
    >>> print(f"target error {run.target_error_mm:.1f} mm")
    target error 0.1 mm
    """
    emit = on_command if on_command is not None else (lambda _: None)
    world = World(world_scenario, world_model, errors)
    camera = Camera(observation, rng)
    loop = ClosedLoop(
        scenario,
        model,
        plan,
        noise_mm=observation.noise_mm,
        rate_hz=observation.rate_hz,
        latency_frames=observation.latency_frames,
    )
    seconds: list[float] = []
    decide = _camera_feed(world, camera, loop, emit, seconds, on_frame)
    with threadpool_limits(1, "blas"):
        first = loop.start()
        emit(first)
        rec, _ = _drive(world, first, decide, observation.rate_hz, scenario.needle.length_mm)
    return _result(world, rec, loop.commands, loop.replans, loop.estimates, seconds, rec.snapshots)


def run_open_loop(
    plan: PlanResult,
    model: TissueModel,
    world_scenario: Scenario,
    *,
    world_model: TissueModel | None = None,
    errors: NeedleErrors | None = None,
    rate_hz: float = 12.0,
) -> ClosedLoopRun:
    """The plan executed without feedback in the same world (the baseline).

    Each segment's base travel is the planner's model's (``model``): the base moves on at
    its end, whatever the world did. A duty-cycled plan's segments are spun as it says.
    """
    world = World(world_scenario, world_model, errors)
    bases = np.diff(base_for_tip_arc(model, plan.insertion_depths_mm), prepend=0.0)
    cmds = [
        Command("segment", 0.0, float(r), float(b), spin=float(d))
        for r, b, d in zip(plan.rotations_rad, bases, plan.duty_cycles, strict=True)
    ]
    queue = iter(cmds[1:])
    ends = np.cumsum(bases)
    k = 0

    def decide(t: float, moving: bool) -> Command | None:
        nonlocal k
        if moving and world.base_mm >= ends[k] - 1e-9:
            k += 1
            return next(queue, Command("stop", t, at_base_mm=world.base_mm))
        return None

    rec, done = _drive(world, cmds[0], decide, rate_hz, float(ends[-1]))
    return _result(world, rec, done, [], [], [], [])  # an open loop keeps no snapshots
