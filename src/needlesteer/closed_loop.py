"""Closed loop: steer from noisy observations, re-planning at every rotation point.

The open-loop plan of the paper (and of :func:`~needlesteer.planning.rolling.plan_dynamic`)
trusts the kinematics and the tissue model to the end. Here the needle is driven by a
:class:`ClosedLoop` controller that sees the tip and the markers in every imaging frame
and decides each command (rotate by phi, insert by l) when it is due:

1. **The world** (:class:`World`) is the plant: a tissue model of the world's parameters
   (curvature, modulus, friction, axial loss: :mod:`needlesteer.world`), a needle whose
   tip turns less than the base (torsion lag: the tip turns ``(1 - lag) phi``) and whose
   bevel is off by a constant angle. :class:`Camera` reports the tip and markers at its
   rate with Gaussian noise (sigma per coordinate), dropped frames and a latency.
2. **The estimator.** *The needle*: a MAP least-squares fit of five parameters (curvature,
   bevel offset, torsion lag, axial loss, puncture travel) to every tip observation so
   far (:class:`NeedleFit`), with the planner's values as a prior. The kinematics is
   known up to these few numbers, so a fit over the whole track averages the noise over
   hundreds of frames and gives the full tip pose (its heading and bevel orientation,
   which a filter on positions alone cannot see). *The markers*: the planner's tissue
   model along the executed commands predicts each marker; the filter
   (:class:`MarkerFilter`) fits one scale ``alpha`` of the predicted displacements (a
   softer or slipperier world moves the markers more) over all frames and the remaining
   offset over a sliding window (24 frames): ``x = x0 + alpha (model - x0) + offset``.
3. **Re-planning.** At each rotation point the next turn is chosen by one step of the
   rolling planner (:func:`~needlesteer.planning.fan.fan_step`: M candidates, inverse
   kinematics, eq. 17 cost) from the *estimated* tip frame, with the fitted curvature,
   aiming where the corrected tissue model puts the target: the estimate now plus
   ``alpha`` times the model's further motion for each candidate. The tissue model's
   work for that step (the executed prefix and the two basis simulations of
   :class:`~needlesteer.planning.rolling.RollingTissuePredictor`) is done while the
   needle inserts the segment before, a few model steps per frame. The fan itself runs
   while the base rests at the segment's end, ``decision_steps`` of its stages per frame
   (the M candidates are solved together, a round of re-aiming at a time, and scored
   together: about 20 ms in all on the paper phantom, so one frame). The protocol's 10 s
   pause is spent there: the rotation is made when the decision is done, and the command
   says how much of the pause is left. The commanded turn is the
   planned tip turn divided by ``1 - lag``. In the last segment, every frame checks
   whether the estimated tip has reached the estimated target along its heading (less the
   travel of the latency); the insertion stops there, so the depth is closed-loop too.

BLAS runs on one thread inside the loop (``threadpoolctl``): on this 2-core machine a
multi-threaded OpenBLAS Cholesky of the friction problem (a few hundred rows) sometimes
took 25 ms instead of under 1, and the worst frame 150 ms instead of 25.

Cost per frame: the needle fit every ``fit_every`` frames (a few ms: five parameters,
three residuals per frame seen), the marker filter (microseconds), up to
``precompute_steps`` tissue-model steps (about 1 ms each), and while a decision is
pending ``decision_steps`` stages of its fan (the rounds of M inverse-kinematics solves
and the M cost evaluations, about 20 ms in all). The shares are counts, not times, so
that the same input gives the same run on any machine.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Generator, Iterable, Iterator
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy.optimize import least_squares
from threadpoolctl import threadpool_limits

from needlesteer.kinematics import pose_at_depth, positions_at_depths
from needlesteer.planning.fan import PlanningProblem, fan_step_steps
from needlesteer.planning.predictor import MarkerTrack
from needlesteer.planning.result import PlanResult
from needlesteer.planning.rolling import RollingTissuePredictor, plan_dynamic
from needlesteer.planning.tissue_predictor import base_for_tip_arc
from needlesteer.scenario import Scenario
from needlesteer.se3 import FloatArray
from needlesteer.tissue.model import TissueModel, initial_state, step, tip_arc_for_base
from needlesteer.tissue.path import NeedlePath

__all__ = [
    "Camera",
    "ClosedLoop",
    "ClosedLoopRun",
    "Command",
    "Frame",
    "MarkerFilter",
    "NeedleErrors",
    "NeedleFit",
    "ObservationSettings",
    "World",
    "run_closed_loop",
    "run_open_loop",
]

_PAUSE_SAMPLE_S = 0.5  # the world's tissue steps during a pause (frames in between hold)
_WAIT_S = 5.0  # a world at a segment's end waits this long for a command, then stops
_DONE = object()


@dataclass(frozen=True)
class NeedleErrors:
    """How the world's needle differs from the commanded one.

    Attributes
    ----------
    torsion_lag : float
        Fraction of every commanded turn the tip misses (the tip turns ``(1 - lag) phi``).
    bevel_error_deg : float
        Constant offset of the tip's bevel angle from the base's, degrees.
    """

    torsion_lag: float = 0.0
    bevel_error_deg: float = 0.0


@dataclass(frozen=True)
class ObservationSettings:
    """The imaging: frame rate, noise, dropped frames, latency."""

    rate_hz: float = 12.0
    noise_mm: float = 0.2
    drop_fraction: float = 0.0
    latency_frames: int = 0


@dataclass(frozen=True)
class Frame:
    """One observation: the tip and the markers (target first), with the base travel.

    ``base_mm`` is what the robot's encoder read when the frame was taken, ``moving``
    whether the base was inserting then. ``tip_mm`` is None and marker rows are NaN where
    the tracker did not see them.
    """

    t_s: float
    base_mm: float
    tip_mm: FloatArray | None
    markers_mm: FloatArray
    moving: bool = True


@dataclass(frozen=True)
class Command:
    """Rotate the base by ``rotate_rad`` (relative), rest ``pause_s``, then insert ``insert_mm``
    of base travel.

    ``kind``: "segment" (a new segment), or "stop" (stop the insertion at ``at_base_mm``).
    ``pause_s`` is what is left of the protocol's pause after the rotation: the base has
    rested at the segment's end while the decision was made. ``replan_s``: the computing
    time the decision took, spread over its frames.
    """

    kind: str
    t_s: float
    rotate_rad: float = 0.0
    insert_mm: float = 0.0
    at_base_mm: float = 0.0
    replan_s: float = 0.0
    pause_s: float = 0.0


class World:
    """The plant: the world's tissue and needle, advanced by base travel and time."""

    def __init__(
        self,
        scenario: Scenario,
        model: TissueModel | None = None,
        errors: NeedleErrors = NeedleErrors(),
    ):
        self.scenario = scenario
        self.model = model if model is not None else TissueModel.from_scenario(scenario)
        self.errors = errors
        self.T0 = scenario.entry.pose()
        self.kappa = scenario.needle.curvature_per_mm
        self.state = initial_state(self.model)
        self.base_mm = 0.0
        self._turns: list[float] = []  # the tip's turns
        self._starts: list[float] = []  # tip arc where each segment starts
        self._path: NeedlePath | None = None

    def turn(self, commanded_rad: float) -> None:
        """Turn the base; the tip turns by less, and its bevel is off by a constant."""
        actual = (1.0 - self.errors.torsion_lag) * commanded_rad
        if not self._turns:
            actual += np.radians(self.errors.bevel_error_deg)
        self._turns.append(float(actual))
        self._starts.append(self.state.tip_arc_mm)
        self._path = None

    def _segments(self) -> tuple[FloatArray, FloatArray]:
        starts = np.asarray(self._starts)
        ends = np.append(starts[1:], self.scenario.needle.length_mm)
        return np.asarray(self._turns), np.maximum(ends - starts, 1e-9)

    def path(self) -> NeedlePath:
        """The needle's path: executed segments, the current one open to the needle's end."""
        if self._path is None:
            turns, arcs = self._segments()
            self._path = NeedlePath.from_plan(self.T0, turns, arcs, self.kappa)
        return self._path

    def advance(self, base_mm: float, dt_s: float = 0.0) -> None:
        """Move the base to ``base_mm`` (or rest ``dt_s`` when it does not move)."""
        self.state = step(self.model, self.path(), self.state, float(base_mm), float(dt_s))
        self.base_mm = float(base_mm)

    def tip_mm(self) -> FloatArray:
        """The tip's position now (true)."""
        turns, arcs = self._segments()
        s = min(self.state.tip_arc_mm, float(arcs.sum()))
        return positions_at_depths(self.T0, turns, arcs, self.kappa, np.array([s]))[0]

    def markers_mm(self) -> FloatArray:
        """The markers now (true), target first."""
        return np.asarray(self.state.markers_mm, dtype=np.float64).copy()


class Camera:
    """Frames of a world: Gaussian noise, dropped frames and a latency (in frames)."""

    def __init__(self, settings: ObservationSettings, rng: np.random.Generator):
        self.settings = settings
        self.rng = rng
        self._queue: deque[Frame | None] = deque()

    def look(self, world: World, t_s: float, moving: bool) -> Frame | None:
        """The frame the tracker delivers now (taken ``latency_frames`` ago), or None."""
        st = self.settings
        truth = world.markers_mm()
        tip = world.tip_mm() + self.rng.normal(0.0, st.noise_mm, 3)
        markers = truth + self.rng.normal(0.0, st.noise_mm, truth.shape)
        dropped = self.rng.uniform() < st.drop_fraction
        frame = Frame(t_s, world.base_mm, tip, markers, moving)
        self._queue.append(None if dropped else frame)
        if len(self._queue) <= st.latency_frames:
            return None
        return self._queue.popleft()


@dataclass
class NeedleFit:
    """MAP fit of the needle's parameters to the tip observations (see the module docstring).

    Parameters ``x``: curvature (1/mm), bevel offset (rad), torsion lag, axial loss,
    puncture travel (mm of base travel before the tip cuts in).
    """

    T0: FloatArray
    prior: FloatArray
    prior_sigma: FloatArray
    noise_mm: float
    x: FloatArray = field(init=False)
    _bases: list[float] = field(default_factory=list)
    _tips: list[FloatArray] = field(default_factory=list)
    _turns: list[float] = field(default_factory=list)  # commanded
    _turn_bases: list[float] = field(default_factory=list)

    NAMES = ("curvature_per_mm", "bevel_offset_rad", "torsion_lag", "axial_loss", "puncture_mm")

    def __post_init__(self) -> None:
        self.x = self.prior.copy()

    @classmethod
    def for_scenario(cls, s: Scenario, model: TissueModel, noise_mm: float) -> NeedleFit:
        """Prior: the planner's values; spreads wide enough for a +-30 % world."""
        k, a = s.needle.curvature_per_mm, s.interaction.axial_loss
        prior = np.array([k, 0.0, 0.0, a, model.puncture_base_mm])
        sigma = np.array([0.3 * k, np.radians(5.0), 0.2, 0.5 * a + 0.005, 1.0])
        return cls(s.entry.pose(), prior, sigma, max(noise_mm, 0.02))

    def turned(self, commanded_rad: float, base_mm: float) -> None:
        """The base turned by ``commanded_rad`` at base travel ``base_mm``."""
        self._turns.append(float(commanded_rad))
        self._turn_bases.append(float(base_mm))

    def add(self, base_mm: float, tip_mm: FloatArray) -> None:
        """One tip observation at base travel ``base_mm``."""
        self._bases.append(float(base_mm))
        self._tips.append(np.asarray(tip_mm, dtype=np.float64))

    @property
    def n_frames(self) -> int:
        """Tip observations so far."""
        return len(self._tips)

    def _arc(self, x: FloatArray, base: FloatArray) -> FloatArray:
        return np.maximum(0.0, (base - x[4]) * (1.0 - x[3]))

    def segments(self, x: FloatArray | None = None) -> tuple[FloatArray, FloatArray]:
        """The tip's turns and segment arcs under parameters ``x`` (the last one open)."""
        x = self.x if x is None else x
        turns = (1.0 - x[2]) * np.asarray(self._turns)
        if len(turns):
            turns[0] += x[1]
        starts = self._arc(x, np.asarray(self._turn_bases))
        ends = np.append(starts[1:], starts[-1] + 1000.0) if len(starts) else np.zeros(0)
        return turns, np.maximum(ends - starts, 1e-9)

    def _predict(self, x: FloatArray, bases: FloatArray) -> FloatArray:
        turns, arcs = self.segments(x)
        return positions_at_depths(self.T0, turns, arcs, x[0], self._arc(x, bases))

    def fit(self) -> FloatArray:
        """Refit to every observation so far (warm-started); returns the parameters."""
        if not self._tips or not self._turns:
            return self.x
        bases = np.asarray(self._bases)
        tips = np.asarray(self._tips)
        scale = self.prior_sigma

        seen = np.isfinite(tips)  # a tracker may see only some coordinates
        tips = np.where(seen, tips, 0.0)

        def residual(z: FloatArray) -> FloatArray:
            x = self.prior + z * scale
            r = np.where(seen, self._predict(x, bases) - tips, 0.0).ravel() / self.noise_mm
            return np.concatenate([r, z])

        z0 = (self.x - self.prior) / scale
        sol = least_squares(residual, z0, method="trf", x_scale=1.0, max_nfev=50)
        x = self.prior + sol.x * scale
        x[2] = float(np.clip(x[2], -0.9, 0.9))
        x[3] = float(np.clip(x[3], 0.0, 0.5))
        self.x = x if np.all(np.isfinite(x)) else self.x
        return self.x

    def tip_arc(self, base_mm: float) -> float:
        """Estimated tip arc at a base travel."""
        return float(self._arc(self.x, np.array([base_mm]))[0])

    def pose(self, base_mm: float) -> FloatArray:
        """Estimated tip frame (4, 4) at a base travel."""
        turns, arcs = self.segments()
        s = float(np.clip(self.tip_arc(base_mm), 0.0, arcs.sum()))
        return pose_at_depth(self.T0, turns, arcs, float(self.x[0]), s)

    def base_for_arc(self, arc_mm: float) -> float:
        """Base travel that puts the tip at arc ``arc_mm`` under the estimates."""
        return float(self.x[4] + arc_mm / (1.0 - self.x[3]))


class MarkerFilter:
    """Markers from noisy frames and the tissue model: scale fit plus windowed offset."""

    def __init__(
        self, rest_mm: FloatArray, noise_mm: float, window: int = 24, alpha_sigma: float = 0.3
    ):
        self.x0 = np.asarray(rest_mm, dtype=np.float64)
        self.var = max(noise_mm, 0.02) ** 2
        self.window = window
        self._num = 1.0 / alpha_sigma**2  # prior alpha = 1
        self._den = 1.0 / alpha_sigma**2
        self._recent: deque[tuple[FloatArray, FloatArray]] = deque(maxlen=window)

    @property
    def alpha(self) -> float:
        """Scale of the model's displacements that fits the frames seen."""
        return self._num / self._den

    def add(self, observed_mm: FloatArray, model_mm: FloatArray) -> None:
        """One frame: observed markers (NaN rows unseen) and the model's markers then."""
        seen = np.all(np.isfinite(observed_mm[:, :2]), axis=1)
        if not seen.any():
            return
        d_obs = (observed_mm[seen] - self.x0[seen])[:, :2]
        d_mod = (model_mm[seen] - self.x0[seen])[:, :2]
        self._num += float(np.sum(d_obs * d_mod)) / self.var
        self._den += float(np.sum(d_mod * d_mod)) / self.var
        self._recent.append((np.asarray(observed_mm, dtype=np.float64), model_mm.copy()))

    def offset(self) -> FloatArray:
        """Mean of observed - scaled model over the window, per marker (0 when unseen)."""
        if not self._recent:
            return np.zeros_like(self.x0)
        a = self.alpha
        diffs = np.stack([o - (self.x0 + a * (m - self.x0)) for o, m in self._recent])
        seen = np.isfinite(diffs)
        count = seen.sum(axis=0)
        total = np.where(seen, diffs, 0.0).sum(axis=0)
        return np.where(count > 0, total / np.maximum(count, 1), 0.0)

    def estimate(self, model_mm: FloatArray) -> FloatArray:
        """The markers now, given the model's markers now."""
        return self.x0 + self.alpha * (model_mm - self.x0) + self.offset()


class _Corrected:
    """The rolling tissue predictor, seen from the estimated tip, corrected by the frames.

    A remainder plan (turns relative to the estimated tip frame, arcs) is mapped onto the
    model's executed prefix; the model's further motion is scaled by alpha and added to
    the markers' estimate now.
    """

    def __init__(
        self,
        rolling: RollingTissuePredictor,
        prefix_rot: FloatArray,
        prefix_len: FloatArray,
        turn_offset: float,
        now_mm: FloatArray,
        model_now_mm: FloatArray,
        alpha: float,
    ):
        self.rolling = rolling
        self.prefix_rot, self.prefix_len = prefix_rot, prefix_len
        self.turn_offset = turn_offset
        self.now, self.model_now, self.alpha = now_mm, model_now_mm, alpha

    def predict(
        self, rotations_rad: FloatArray, lengths_mm: FloatArray, depths_mm: FloatArray
    ) -> MarkerTrack:
        rot = np.asarray(rotations_rad, dtype=np.float64).copy()
        rot[0] += self.turn_offset
        full = self.rolling.predict(
            np.concatenate([self.prefix_rot, rot]),
            np.concatenate([self.prefix_len, lengths_mm]),
            float(self.prefix_len.sum()) + np.asarray(depths_mm, dtype=np.float64),
        )
        marks = np.concatenate([full.target_mm[:, None], full.obstacles_mm], axis=1)
        out = self.now[None] + self.alpha * (marks - self.model_now[None])
        return MarkerTrack(target_mm=out[:, 0], obstacles_mm=out[:, 1:])


@dataclass(frozen=True)
class Replan:
    """One decision: when, from which estimated tip, the turn chosen, how long it took."""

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
        The tracker's noise, for the estimators' weights.
    rate_hz : float
        The frame rate (the stop rule's lead and the latency's travel).
    latency_frames : int
    fit_every : int
        Frames between refits of the needle.
    precompute_steps : int
        Tissue-model steps of the next decision's work per frame.
    decision_steps : int
        Pieces of a pending decision a frame computes (a tissue-model step, or one stage
        of the fan: a round of its inverse kinematics or its scoring, a few ms each); it
        resumes in the next frames.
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
        self.plan = plan if plan is not None else plan_dynamic(scenario, model=self.model)
        self.rate_hz = rate_hz
        self.latency_s = latency_frames / rate_hz
        self.fit_every = fit_every
        self.precompute_steps = precompute_steps
        self.problem = PlanningProblem.from_scenario(scenario)
        self.rolling = RollingTissuePredictor(scenario, self.model)
        self.needle = NeedleFit.for_scenario(scenario, self.model, noise_mm)
        self.markers = MarkerFilter(self.model.markers_mm, noise_mm)
        self.n_segments = self.plan.n_segments
        # the plan ahead: tip turns and arcs (estimated-arc space), from the open-loop plan
        self._turns = np.asarray(self.plan.rotations_rad, dtype=np.float64).copy()
        self._arcs = np.asarray(self.plan.lengths_mm, dtype=np.float64).copy()
        self._k = 0  # the segment being inserted
        self._segment_end_base = 0.0
        self._model_rot: list[float] = []  # commanded turns (the model has no lag)
        self._model_len: list[float] = []  # the model's arcs of the executed segments
        self._seg_start_base = 0.0
        self._track: tuple[FloatArray, FloatArray] | None = None  # model arcs, markers
        self._post_rest: FloatArray | None = None
        self._pre_rest: FloatArray | None = None
        self._rest_start_t = 0.0
        self._work: Iterator[None] | None = None
        self._frames = 0
        self._stopped = False
        self._now_t = 0.0
        self._deciding: Generator[None, None, Command] | None = None
        self._decision_s = 0.0
        self.decision_steps = decision_steps
        self.replans: list[Replan] = []
        self.estimates: list[dict[str, Any]] = []
        self.commands: list[Command] = []

    # -- the model's markers along the executed commands ---------------------------------
    def _model_markers(self, t_s: float, base_mm: float, moving: bool) -> FloatArray | None:
        if self._track is None:
            return None
        if not moving and self._deciding is not None and self._post_rest is None:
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

    def _snapshot(self, model_rot: FloatArray, model_len: FloatArray) -> None:
        """The model's marker track of the plan through the segment just decided."""
        end = float(model_len.sum()) + 5.0
        depths = np.linspace(0.0, end, int(end / 0.25) + 2)
        track = self.rolling.predict(model_rot, model_len, depths)
        marks = np.concatenate([track.target_mm[:, None], track.obstacles_mm], axis=1)
        self._track = (depths, marks)

    # -- decisions --------------------------------------------------------------------------
    def start(self) -> Command:
        """The first command: the open-loop plan's first turn and segment.

        Before it, the compliance of the elements along the planned path is computed in one
        batch, so that no frame meets a step that first computes many columns.
        """
        arcs = self._arcs.copy()
        arcs[-1] += 5.0
        self.model.prefetch(
            NeedlePath.from_plan(
                self.s.entry.pose(), self._turns, arcs, self.s.needle.curvature_per_mm
            )
        )
        self.rolling.begin_step(np.zeros(0), np.zeros(0), self._horizon(0))
        turn = float(self._turns[0])
        return self._command(0.0, 0.0, turn, turn)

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
        commanded = tip_turn / (1.0 - float(self.needle.x[2]))
        # base travel of the segment from the estimated losses; the last one is stopped by
        # the stop rule and may run 5 mm past its plan
        start = self.needle.tip_arc(base_mm) if k > 0 else 0.0
        insert = self.needle.base_for_arc(start + float(self._arcs[k])) - base_mm
        if k == self.n_segments - 1:
            insert += 5.0
        self._segment_end_base = base_mm + insert
        self.needle.turned(commanded, base_mm)
        self._model_rot.append(model_turn)
        # the model's marker track through this segment (for the marker filter)
        length = min(self._horizon(k), max(self.rolling.basis_length_mm, float(self._arcs[k])))
        model_len = np.append(self._model_len, length)
        end = float(model_len.sum())
        depths = np.linspace(0.0, end, int(end / 0.25) + 2)
        track = self.rolling.predict(np.asarray(self._model_rot), model_len, depths)
        self._track = (depths, np.concatenate([track.target_mm[:, None], track.obstacles_mm], 1))
        pause = max(0.0, self.s.insertion.pause_after_rotation_s - rested_s)
        cmd = Command("segment", t_s, commanded, insert, base_mm, pause_s=pause)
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
        predictor = _Corrected(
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
        problem = replace(
            self.problem,
            T_world_start=T,
            kappa=float(self.needle.x[0]),
            target_mm=now[0],
            nominal_lengths_mm=remaining,
            needle_length_mm=self.problem.needle_length_mm - self.needle.tip_arc(base_mm),
        )
        zero = np.zeros(len(remaining))
        aim = predictor.predict(zero, remaining, np.array([remaining.sum()])).final_target_mm
        scored = yield from fan_step_steps(problem, predictor, T, [], [], remaining, upper, aim)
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

    def observe(self, frame: Frame) -> Command | None:
        """Take one frame; return a command when one is due (a new segment, or stop)."""
        if self._stopped:
            return None
        t0 = time.perf_counter()
        self._frames += 1
        self._now_t = frame.t_s
        if frame.tip_mm is not None and np.any(np.isfinite(frame.tip_mm)):
            self.needle.add(frame.base_mm, frame.tip_mm)
        model = self._model_markers(frame.t_s, frame.base_mm, frame.moving)
        if model is not None:
            self.markers.add(frame.markers_mm, model)
        if self._frames % self.fit_every == 0:
            self.needle.fit()
        # the next decision's tissue work, a few model steps a frame
        last = self._k == self.n_segments - 1
        if not last and self._work is None and self._deciding is None:
            self._work = self._precompute()
        if self._work is not None and self._deciding is None:
            # a fixed number of steps a frame (a time budget would make the decisions'
            # frames, and so the results, depend on the machine)
            for _ in range(self.precompute_steps):
                if next(self._work, _DONE) is _DONE:
                    break
        estimate = self.markers.estimate(model) if model is not None else None
        tip = self.needle.pose(frame.base_mm)
        self.estimates.append(
            {
                "t_s": frame.t_s,
                "base_mm": frame.base_mm,
                "tip_mm": tip[:3, 3].copy(),
                "target_mm": None if estimate is None else estimate[0].copy(),
                "params": self.needle.x.copy(),
                "alpha": self.markers.alpha,
                "seconds": time.perf_counter() - t0,
            }
        )
        at_end = frame.base_mm >= self._segment_end_base - 1e-9
        if not last and at_end and self._deciding is None:
            # the segment is done: the base rests, the model relaxes from here
            self._pre_rest, self._post_rest = model, None
            self._rest_start_t = frame.t_s
            self._deciding = self._decide_steps(frame.t_s, frame.base_mm)
            self._decision_s = 0.0
        if self._deciding is not None:
            t1 = time.perf_counter()
            # a fixed share of the work a frame (not a time budget: the same input must
            # give the same decisions at the same frames on any machine)
            for _ in range(self.decision_steps):
                try:
                    next(self._deciding)
                except StopIteration as done:
                    self._deciding = None
                    self._decision_s += time.perf_counter() - t1
                    cmd = replace(done.value, replan_s=self._decision_s)
                    self.commands[-1] = cmd
                    self.replans[-1] = replace(self.replans[-1], seconds=self._decision_s)
                    self.estimates[-1]["seconds"] = time.perf_counter() - t0
                    return cmd
            self._decision_s += time.perf_counter() - t1
            self.estimates[-1]["seconds"] = time.perf_counter() - t0
            return None
        if last and frame.moving and estimate is not None:
            # stop where the estimated tip meets the estimated target along its heading:
            # once that is nearer than the travel until the next frame can act (one frame
            # and the latency), command the stop at that base travel
            speed = self.s.insertion.speed_mm_s
            ahead = float((estimate[0] - tip[:3, 3]) @ tip[:3, 2])
            reach = speed * (self.latency_s + 1.0 / self.rate_hz)
            if ahead <= reach or at_end:
                self._stopped = True
                stop = frame.base_mm + max(0.0, ahead) / (1.0 - float(self.needle.x[3]))
                cmd = Command("stop", frame.t_s, at_base_mm=min(stop, self._segment_end_base))
                self.commands.append(cmd)
                return cmd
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
            if self._stopped:
                return


@dataclass(frozen=True)
class ClosedLoopRun:
    """What a simulated closed (or open) loop did: truth, estimates, decisions, outcome."""

    t_s: FloatArray
    base_mm: FloatArray
    tip_mm: FloatArray
    markers_mm: FloatArray
    marker_names: tuple[str, ...]
    commands: tuple[Command, ...]
    replans: tuple[Replan, ...]
    estimates: tuple[dict[str, Any], ...]
    frame_seconds: FloatArray
    target_error_mm: float
    clearance_mm: dict[str, float]
    snapshots: tuple[tuple[int, np.ndarray, FloatArray], ...] = ()
    """(frame index, load dofs, load) of the world's tissue about once a second."""


def _result(
    world: World,
    frames: tuple[list[float], list[float], list[FloatArray], list[FloatArray]],
    commands: list[Command],
    replans: list[Replan],
    estimates: list[dict[str, Any]],
    seconds: list[float],
    snapshots: list[tuple[int, np.ndarray, FloatArray]],
) -> ClosedLoopRun:
    """A run from what :func:`_drive` recorded: the target error when the tip stops (the
    last frame) and each obstacle's clearance over the insertion, against the truth."""
    from needlesteer.cost import interval_clearance

    ts, bs, tips, marks = frames
    tip, mk = np.asarray(tips), np.asarray(marks)
    names = world.model.marker_names
    # exact between the frames, the markers moving linearly from one to the next
    d_on = interval_clearance(tip, mk[:, 1:])[None, :]
    return ClosedLoopRun(
        np.asarray(ts),
        np.asarray(bs),
        tip,
        mk,
        names,
        tuple(commands),
        tuple(replans),
        tuple(estimates),
        np.asarray(seconds),
        float(np.linalg.norm(tip[-1] - mk[-1, 0])),
        {n: float(d_on[:, k].min()) for k, n in enumerate(names[1:])},
        tuple(snapshots),
    )


def _drive(
    world: World,
    first: Command,
    decide: Callable[[float, bool], Command | None],
    rate_hz: float,
    max_base_mm: float,
    snapshots: list[tuple[int, np.ndarray, FloatArray]] | None = None,
) -> tuple[list[float], list[float], list[FloatArray], list[FloatArray], list[Command]]:
    """Run the world under commands: turn, pause, insert at speed; a frame every 1/rate s.

    ``decide(t, moving)`` sees each frame and may return the next command; a world that
    reaches a segment's end before it does rests there (at most ``_WAIT_S``).
    """
    ins = world.scenario.insertion
    speed, pause = ins.speed_mm_s, ins.pause_after_rotation_s
    dt = 1.0 / rate_hz
    t = 0.0
    ts: list[float] = []
    bs: list[float] = []
    tips: list[FloatArray] = []
    marks: list[FloatArray] = []
    done: list[Command] = []
    snaps = snapshots if snapshots is not None else []

    def frame(moving: bool) -> Command | None:
        if len(ts) % max(1, round(rate_hz)) == 0:
            snaps.append((len(ts), world.state.load_dofs.copy(), world.state.load.copy()))
        ts.append(t)
        bs.append(world.base_mm)
        tips.append(world.tip_mm())
        marks.append(world.markers_mm())
        return decide(t, moving)

    cmd: Command | None = first
    waited = 0.0
    while cmd is not None and cmd.kind == "segment":
        done.append(cmd)
        world.turn(cmd.rotate_rad)
        target = min(world.base_mm + cmd.insert_mm, max_base_mm)
        nxt: Command | None = None
        rest, acc = waited, 0.0  # the rest while the command was decided counts
        while rest < pause - 1e-9 and nxt is None:  # the pause after the rotation
            t += dt
            rest += dt
            acc += dt
            if acc >= _PAUSE_SAMPLE_S - 1e-9 or rest >= pause - 1e-9:
                world.advance(world.base_mm, acc)
                acc = 0.0
            nxt = frame(False)
        while world.base_mm < target - 1e-9 and nxt is None:
            t += dt
            world.advance(min(target, world.base_mm + speed * dt), dt)
            nxt = frame(True)
        waited = 0.0
        while nxt is None and waited < _WAIT_S - 1e-9:  # at the end, the command is pending
            t += dt
            waited += dt
            world.advance(world.base_mm, dt)
            nxt = frame(False)
        cmd = nxt
    if cmd is not None:
        done.append(cmd)
        if cmd.at_base_mm > world.base_mm + 1e-9:  # the stop lies ahead: go there, then stop
            t += (cmd.at_base_mm - world.base_mm) / speed
            world.advance(min(cmd.at_base_mm, max_base_mm), 0.0)
            frame(True)
    return ts, bs, tips, marks, done


def run_closed_loop(
    scenario: Scenario,
    world_scenario: Scenario,
    *,
    model: TissueModel | None = None,
    world_model: TissueModel | None = None,
    plan: PlanResult | None = None,
    errors: NeedleErrors = NeedleErrors(),
    observation: ObservationSettings = ObservationSettings(),
    seed: int = 0,
    on_command: Callable[[Command], None] | None = None,
) -> ClosedLoopRun:
    """Steer in a simulated world from its camera's frames; see the module docstring.

    ``on_command`` is called with each command as it is decided (a robot's driver).
    """
    emit = on_command if on_command is not None else (lambda _: None)
    rng = np.random.default_rng(seed)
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

    def decide(t: float, moving: bool) -> Command | None:
        frame = camera.look(world, t, moving)
        if frame is None:
            return None
        t0 = time.perf_counter()
        cmd = loop.observe(frame)
        seconds.append(time.perf_counter() - t0)
        if cmd is not None:
            emit(cmd)
        return cmd

    snaps: list[tuple[int, np.ndarray, FloatArray]] = []
    with threadpool_limits(1, "blas"):
        first = loop.start()
        emit(first)
        ts, bs, tips, marks, _ = _drive(
            world, first, decide, observation.rate_hz, scenario.needle.length_mm, snaps
        )
    return _result(
        world,
        (ts, bs, tips, marks),
        loop.commands,
        loop.replans,
        loop.estimates,
        seconds,
        snaps,
    )


def run_open_loop(
    plan: PlanResult,
    model: TissueModel,
    world_scenario: Scenario,
    *,
    world_model: TissueModel | None = None,
    errors: NeedleErrors = NeedleErrors(),
    rate_hz: float = 12.0,
) -> ClosedLoopRun:
    """The plan executed without feedback in the same world (the baseline)."""
    world = World(world_scenario, world_model, errors)
    bases = np.diff(base_for_tip_arc(model, plan.insertion_depths_mm), prepend=0.0)
    cmds = [
        Command("segment", 0.0, float(r), float(b))
        for r, b in zip(plan.rotations_rad, bases, strict=True)
    ]
    queue = iter(cmds[1:])
    ends = np.cumsum(bases)
    state = {"k": 0}

    def decide(t: float, moving: bool) -> Command | None:
        if moving and world.base_mm >= ends[state["k"]] - 1e-9:
            state["k"] += 1
            return next(queue, Command("stop", t, at_base_mm=world.base_mm))
        return None

    ts, bs, tips, marks, done = _drive(world, cmds[0], decide, rate_hz, float(ends[-1]))
    return _result(world, (ts, bs, tips, marks), done, [], [], [], [])
