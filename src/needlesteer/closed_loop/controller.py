"""The closed-loop controller: frames in, commands out, re-planning at every rotation point.

:class:`ClosedLoop` moves through explicit phases (:data:`Phase`)::

    ready --start()--> inserting --segment's end--> deciding --decision done--> inserting
                                                                 (or last_segment)
    last_segment --the stop rule--> stopped

- **inserting** (a segment other than the last): every frame feeds the estimators
  (:mod:`needlesteer.closed_loop.estimators`) and does ``precompute_steps`` tissue-model
  steps of the next decision's work (the executed prefix and the two basis simulations of
  :class:`~needlesteer.planning.rolling.RollingTissuePredictor`).
- **deciding** (the base rests at the segment's end): one step of the rolling planner
  (:func:`~needlesteer.planning.candidate_fan.fan_step_steps`: M candidates, inverse kinematics,
  eq. 17 cost) from the *estimated* tip frame, with the fitted curvature, aiming where the
  corrected tissue model puts the target
  (:class:`~needlesteer.closed_loop.estimated_predictor.EstimatedPredictor`), spread over
  frames at ``decision_steps`` of its stages a frame (the M candidates are solved together,
  a round of re-aiming at a time, and scored together). The protocol's pause is spent
  there: the rotation is made when the decision is done, and the command says how much of
  the pause is left. The commanded turn is the planned tip turn divided by ``1 - lag``.
- **last_segment**: every frame checks whether the estimated tip has reached the
  estimated target along its heading (less the travel of the latency); the insertion
  stops there, so the depth is closed-loop too.

Cost per frame: a needle refit every ``fit_every`` frames (O(n) for n tip frames seen),
the marker filter (O(m) for m markers), up to ``precompute_steps`` tissue-model steps, and
while a decision is pending ``decision_steps`` stages of its fan. The shares are counts,
not times, so that the same input gives the same run on any machine. BLAS is held to one
thread while the controller computes (``threadpoolctl``): the friction problem's Cholesky
is small (a few hundred rows), and a multi-threaded BLAS on shared cores makes its time,
and so a frame's, erratic (the measured frame times: ``benchmarks/RESULTS.md``).
"""

from __future__ import annotations

import time
from collections.abc import Generator, Iterable, Iterator
from dataclasses import replace
from typing import Literal

import numpy as np
from threadpoolctl import threadpool_limits

from needlesteer.closed_loop.estimated_predictor import EstimatedPredictor
from needlesteer.closed_loop.estimators import MarkerFilter, NeedleFit
from needlesteer.closed_loop.plant import Frame
from needlesteer.closed_loop.records import Command, FrameEstimate, Replan
from needlesteer.planning.candidate_fan import fan_step_steps
from needlesteer.planning.problem import PlanningProblem
from needlesteer.planning.result import PlanResult
from needlesteer.planning.rolling import RollingTissuePredictor, plan_dynamic
from needlesteer.scenario import Scenario
from needlesteer.se3 import FloatArray
from needlesteer.tissue.model import TissueModel, tip_arc_for_base

__all__ = ["ClosedLoop", "Phase"]

Phase = Literal["ready", "inserting", "deciding", "last_segment", "stopped"]
"""Where the controller is (see the module docstring)."""

_DONE = object()


class ClosedLoop:
    """The controller: takes frames, emits commands (see the module docstring).

    Drive it with :meth:`start` (the first command) and :meth:`observe` (one frame; a new
    command or None), or with :meth:`run` over an iterable of frames.

    Parameters
    ----------
    scenario : Scenario
        What the planner believes (its parameters, target and obstacles at rest).
    model : TissueModel, optional
        The planner's tissue model (built when not given).
    plan : PlanResult, optional
        The open-loop plan to start from (planned when not given).
    noise_mm : float
        The tracker's noise, mm per coordinate, for the estimators' weights.
    rate_hz : float
        The frame rate (the stop rule's lead and the latency's travel).
    latency_frames : int
    fit_every : int
        Frames between refits of the needle.
    precompute_steps : int
        Tissue-model steps of the next decision's work per frame.
    decision_steps : int
        Pieces of a pending decision a frame computes (a tissue-model step, or one stage
        of the fan: a round of its inverse kinematics or its scoring); it resumes in the
        next frames.
    """

    def __init__(
        self,
        scenario: Scenario,
        model: TissueModel | None = None,
        plan: PlanResult | None = None,
        *,
        noise_mm: float = 0.2,
        rate_hz: float = 12.0,
        latency_frames: int = 0,
        fit_every: int = 6,
        precompute_steps: int = 4,
        decision_steps: int = 6,
    ):
        self.s = scenario
        self.model = model if model is not None else TissueModel.from_scenario(scenario)
        # the planner's own plan, not re-aimed by its full insertion: the loop re-plans each
        # segment from what it sees, its last arc bounded by the plan's, and a re-aim that
        # shortens that arc left the docstring example of run_closed_loop 0.67-1.01 mm off
        # (seeds 0-3) against 0.33-0.53 mm from the planner's plan
        self.plan = (
            plan
            if plan is not None
            else plan_dynamic(scenario, model=self.model, full_insertion_clearance=False)
        )
        # a duty-cycled plan keeps each segment's spinning share: its turns and last arc
        # are re-planned at those segments' curvatures (the fitted curvature, less the spin)
        self._spins = self.plan.duty_cycles.copy()
        self._spun = self.plan.duty_cycle is not None
        self.rate_hz = rate_hz
        self.latency_s = latency_frames / rate_hz
        self.fit_every = fit_every
        self.precompute_steps = precompute_steps
        self.decision_steps = decision_steps
        self.problem = PlanningProblem.from_scenario(scenario)
        self.rolling = RollingTissuePredictor(scenario, self.model, duty_cycle=self.plan.duty_cycle)
        self.needle = NeedleFit.for_scenario(scenario, self.model, noise_mm)
        self.markers = MarkerFilter(self.model.markers_mm, noise_mm)
        self.n_segments = self.plan.n_segments
        self.phase: Phase = "ready"
        # the plan ahead: tip turns and arcs (estimated-arc space), from the open-loop plan
        self._turns = np.asarray(self.plan.rotations_rad, dtype=np.float64).copy()
        self._arcs = np.asarray(self.plan.lengths_mm, dtype=np.float64).copy()
        self._k = 0  # the segment being inserted
        self._segment_end_base = 0.0
        self._model_rot: list[float] = []  # commanded turns (the model has no lag)
        self._model_len: list[float] = []  # the model's arcs of the executed segments
        self._pending_arc = 0.0  # the model's arc of the segment being inserted
        self._track: tuple[FloatArray, FloatArray] | None = None  # model arcs, markers
        self._post_rest: FloatArray | None = None
        self._pre_rest: FloatArray | None = None
        self._rest_start_t = 0.0
        self._work: Iterator[None] | None = None
        self._frames = 0
        self._now_t = 0.0
        self._deciding: Generator[None, None, Command] | None = None
        self._decision_s = 0.0
        self.replans: list[Replan] = []
        self.estimates: list[FrameEstimate] = []
        self.commands: list[Command] = []

    # -- phase transitions ----------------------------------------------------------------
    def _enter_segment(self) -> None:
        """A segment's command is given: insert it (the last one under the stop rule)."""
        self.phase = "last_segment" if self._k == self.n_segments - 1 else "inserting"

    def _begin_decision(self, frame: Frame, model: FloatArray | None) -> None:
        """The segment is done: the base rests, the model relaxes from here."""
        self._pre_rest, self._post_rest = model, None
        self._rest_start_t = frame.t_s
        self._deciding = self._decide_steps(frame.t_s, frame.base_mm)
        self._decision_s = 0.0
        self.phase = "deciding"

    def _end_decision(self, cmd: Command) -> Command:
        """The decision is done: its command, with the computing time it took."""
        self._deciding = None
        cmd = replace(cmd, replan_s=self._decision_s)
        self.commands[-1] = cmd
        self.replans[-1] = replace(self.replans[-1], seconds=self._decision_s)
        self._enter_segment()
        return cmd

    def _stop(self, frame: Frame, at_base_mm: float) -> Command:
        """The insertion ends at base travel ``at_base_mm``."""
        self.phase = "stopped"
        cmd = Command("stop", frame.t_s, at_base_mm=at_base_mm)
        self.commands.append(cmd)
        return cmd

    # -- the model's markers along the executed commands ---------------------------------
    def _model_markers(self, t_s: float, base_mm: float, moving: bool) -> FloatArray | None:
        if self._track is None:
            return None
        if not moving and self.phase == "deciding" and self._post_rest is None:
            return None  # resting, and the model's rest is still being computed
        if not moving and self._pre_rest is not None and self._post_rest is not None:
            tau = max(self.s.interaction.relaxation_time_s, 1e-6)
            w = 1.0 - np.exp(-max(0.0, t_s - self._rest_start_t) / tau)
            return self._pre_rest + w * (self._post_rest - self._pre_rest)
        arcs, marks = self._track
        a = tip_arc_for_base(self.model, base_mm)
        flat = marks.reshape(len(arcs), -1)
        at = np.array([np.interp(a, arcs, flat[:, j]) for j in range(flat.shape[1])])
        return at.reshape(-1, 3)

    # -- decisions --------------------------------------------------------------------------
    def start(self) -> Command:
        """The first command: the open-loop plan's first turn and segment.

        Before it, the compliance of the elements along the planned path is computed in one
        batch, so that no frame meets a step that first computes many columns.
        """
        arcs = self._arcs.copy()
        arcs[-1] += 5.0
        kappa = self.s.needle.curvature_per_mm
        bends = kappa * (1.0 - self._spins) if self._spun else kappa
        self.model.prefetch(self.model.needle_path(self.s.entry.pose(), self._turns, arcs, bends))
        self.rolling.begin_step(np.zeros(0), np.zeros(0), self._horizon(0))
        turn = float(self._turns[0])
        cmd = self._command(0.0, 0.0, turn, turn)
        self._enter_segment()
        return cmd

    def _horizon(self, k: int) -> float:
        """How far segment k's prediction reaches: the last one may run 5 mm long."""
        return float(self._arcs[k]) + (5.0 if k == self.n_segments - 1 else 0.0)

    def _command(
        self,
        t_s: float,
        base_mm: float,
        tip_turn: float,
        model_turn: float,
        rested_s: float = 0.0,
    ) -> Command:
        k = self._k
        commanded = tip_turn / (1.0 - self.needle.estimate.torsion_lag)
        # base travel of the segment from the estimated losses; the last one is stopped by
        # the stop rule and may run 5 mm past its plan
        start = self.needle.tip_arc(base_mm) if k > 0 else 0.0
        insert = self.needle.base_for_arc(start + float(self._arcs[k])) - base_mm
        if k == self.n_segments - 1:
            insert += 5.0
        self._segment_end_base = base_mm + insert
        spin = float(self._spins[k])
        self.needle.turned(commanded, base_mm, spin)
        self._model_rot.append(model_turn)
        # the model's marker track through this segment (for the marker filter)
        length = min(self._horizon(k), max(self.rolling.basis_length_mm, float(self._arcs[k])))
        model_len = np.append(self._model_len, length)
        end = float(model_len.sum())
        depths = np.linspace(0.0, end, int(end / 0.25) + 2)
        track = self.rolling.predict(np.asarray(self._model_rot), model_len, depths)
        self._track = (depths, np.concatenate([track.target_mm[:, None], track.obstacles_mm], 1))
        pause = max(0.0, self.s.insertion.pause_after_rotation_s - rested_s)
        cmd = Command("segment", t_s, commanded, insert, base_mm, pause_s=pause, spin=spin)
        self.commands.append(cmd)
        return cmd

    def _precompute(self) -> Iterator[None]:
        """The next decision's tissue work: the prefix through this segment, the basis."""
        k = self._k
        arc = tip_arc_for_base(self.model, self._segment_end_base) - float(sum(self._model_len))
        self._pending_arc = arc
        lens = np.append(self._model_len, arc)
        yield from self.rolling.begin_step_steps(
            np.asarray(self._model_rot), lens, self._horizon(k + 1)
        )
        yield from self.rolling.prepare_steps(self._horizon(k + 1))

    def _replan_problem(
        self, base_mm: float, T: FloatArray, target_mm: FloatArray, remaining: FloatArray
    ) -> PlanningProblem:
        """The planning problem of the remainder, from the estimated tip frame ``T``."""
        return replace(
            self.problem,
            T_world_start=T,
            kappa=self.needle.estimate.curvature_per_mm,
            target_mm=target_mm,
            nominal_lengths_mm=remaining,
            needle_length_mm=self.problem.needle_length_mm - self.needle.tip_arc(base_mm),
        )

    def _decide_steps(self, t_s: float, base_mm: float) -> Generator[None, None, Command]:
        """A rotation point: one rolling step from the estimated state, spread over frames.

        The base rests at the segment's end while it runs (the protocol's pause after the
        rotation is spent there, the rotation made when the decision is done). Yields
        between tissue-model steps and between candidates.
        """
        if self._work is None:
            self._work = self._precompute()
        yield from self._work  # what the frames have not done yet
        self._work = None
        self._model_len.append(self._pending_arc)
        self._post_rest = self.rolling.prefix_markers_mm
        self._k += 1
        k = self._k
        model_now = self._model_markers(self._now_t, base_mm, False)
        assert model_now is not None
        now = self.markers.estimate(model_now)
        T = self.needle.pose(base_mm)
        turns_est, _ = self.needle.segments()
        # the model's bevel direction follows the estimated tip's
        turn_offset = float(np.sum(turns_est)) - float(np.sum(self._model_rot))
        predictor = EstimatedPredictor(
            self.rolling,
            np.asarray(self._model_rot),
            np.asarray(self._model_len),
            turn_offset,
            now,
            model_now,
            self.markers.alpha,
        )
        remaining = self._arcs[k:].copy()
        upper = self._horizon(k) if len(remaining) == 1 else float(remaining[-1])
        problem = self._replan_problem(base_mm, T, now[0], remaining)
        zero = np.zeros(len(remaining))
        aim = predictor.predict(zero, remaining, np.array([remaining.sum()])).final_target_mm
        bends = problem.kappa * (1.0 - self._spins[k:]) if self._spun else None
        scored = yield from fan_step_steps(
            problem, predictor, T, [], [], remaining, upper, aim, bends
        )
        feasible = [it for it in scored if it[0].feasible]
        if feasible:
            cand, ev = min(feasible, key=lambda it: it[0].cost)
        else:
            cand, ev = min(scored, key=lambda it: (it[0].residual_mm, it[0].cost))
        self._turns[k:] = cand.rotations_rad
        self._arcs[k:] = cand.lengths_mm
        tip_turn = float(cand.rotations_rad[0])
        rested = self._now_t - self._rest_start_t
        cmd = self._command(self._now_t, base_mm, tip_turn, tip_turn + turn_offset, rested)
        self.replans.append(
            Replan(
                self._now_t,
                base_mm,
                k,
                T[:3, 3].copy(),
                now[0].copy(),
                cmd.rotate_rad,
                cand.rotations_rad.copy(),
                cand.lengths_mm.copy(),
                float(ev.residual_mm),
                0.0,
                t_s,
            )
        )
        return cmd

    # -- frames -----------------------------------------------------------------------------
    def _take(self, frame: Frame) -> FloatArray | None:
        """Feed a frame to the estimators; the model's markers then (None: no track yet)."""
        self._frames += 1
        self._now_t = frame.t_s
        if frame.tip_mm is not None and np.any(np.isfinite(frame.tip_mm)):
            self.needle.add(frame.base_mm, frame.tip_mm)
        model = self._model_markers(frame.t_s, frame.base_mm, frame.moving)
        if model is not None:
            self.markers.add(frame.markers_mm, model)
        if self._frames % self.fit_every == 0:
            self.needle.fit()
        return model

    def _precompute_some(self) -> None:
        """The next decision's tissue work, a few model steps a frame."""
        if self._work is None:
            self._work = self._precompute()
        # a fixed number of steps a frame (a time budget would make the decisions'
        # frames, and so the results, depend on the machine)
        for _ in range(self.precompute_steps):
            if next(self._work, _DONE) is _DONE:
                break

    def _decide_some(self, t0: float) -> Command | None:
        """A pending decision's share of this frame; its command when it is done."""
        assert self._deciding is not None
        t1 = time.perf_counter()
        cmd: Command | None = None
        # a fixed share of the work a frame (not a time budget: the same input must
        # give the same decisions at the same frames on any machine)
        for _ in range(self.decision_steps):
            try:
                next(self._deciding)
            except StopIteration as done:
                self._decision_s += time.perf_counter() - t1
                cmd = self._end_decision(done.value)
                break
        else:
            self._decision_s += time.perf_counter() - t1
        self.estimates[-1] = replace(self.estimates[-1], seconds=time.perf_counter() - t0)
        return cmd

    def _stop_rule(
        self, frame: Frame, tip: FloatArray, target_mm: FloatArray, at_end: bool
    ) -> Command | None:
        """Stop where the estimated tip meets the estimated target along its heading.

        Once that is nearer than the travel until the next frame can act (one frame and
        the latency), command the stop at that base travel.
        """
        speed = self.s.insertion.speed_mm_s
        ahead = float((target_mm - tip[:3, 3]) @ tip[:3, 2])
        reach = speed * (self.latency_s + 1.0 / self.rate_hz)
        if ahead <= reach or at_end:
            stop = frame.base_mm + max(0.0, ahead) / (1.0 - self.needle.estimate.axial_loss)
            return self._stop(frame, min(stop, self._segment_end_base))
        return None

    def observe(self, frame: Frame) -> Command | None:
        """Take one frame; return a command when one is due (a new segment, or stop)."""
        if self.phase == "stopped":
            return None
        if self.phase == "ready":
            raise RuntimeError("ClosedLoop.observe before start(): take the first command")
        t0 = time.perf_counter()
        model = self._take(frame)
        if self.phase == "inserting":
            self._precompute_some()
        estimate = self.markers.estimate(model) if model is not None else None
        tip = self.needle.pose(frame.base_mm)
        self.estimates.append(
            FrameEstimate(
                t_s=frame.t_s,
                base_mm=frame.base_mm,
                tip_mm=tip[:3, 3].copy(),
                target_mm=None if estimate is None else estimate[0].copy(),
                needle=self.needle.estimate,
                alpha=self.markers.alpha,
                seconds=time.perf_counter() - t0,
            )
        )
        at_end = frame.base_mm >= self._segment_end_base - 1e-9
        if self.phase == "inserting" and at_end:
            self._begin_decision(frame, model)
        if self.phase == "deciding":
            return self._decide_some(t0)
        if self.phase == "last_segment" and frame.moving and estimate is not None:
            return self._stop_rule(frame, tip, estimate[0], at_end)
        return None

    def run(self, frames: Iterable[Frame]) -> Iterator[Command]:
        """Commands as they are decided, for a stream of frames (a tracker's feed).

        BLAS is held to one thread while the controller computes (see the module
        docstring); a caller of :meth:`observe` directly may do the same with
        ``threadpoolctl.threadpool_limits(1, "blas")``.
        """
        with threadpool_limits(1, "blas"):
            first = self.start()
        yield first
        for frame in frames:
            with threadpool_limits(1, "blas"):
                cmd = self.observe(frame)
            if cmd is not None:
                yield cmd
            if self.phase == "stopped":
                return
