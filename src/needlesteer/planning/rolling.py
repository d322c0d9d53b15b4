"""The dynamic planner's marker predictor: the tissue model, one segment ahead, fast.

The rolling planner (:mod:`needlesteer.planning.fan`, paper 3.4.1, Figures 7 and 8) asks,
at step k, where the markers go while each of M candidates inserts its next segment from
the tip's current state. All candidates share the executed prefix (segments 1..k-1 and
their rests), so its tissue state is computed once, when the step begins
(:meth:`RollingTissuePredictor.begin_step`). They differ in the next segment's absolute
bevel angle theta (and, on the last segment, its length). In the 2D model the bend of the
next segment moves the path sideways by about kappa l^2 / 2 (0.25 mm for 33 mm at a radius
of 2 m) in proportion to the in-plane component of the bevel direction, and the markers
respond, to first order, linearly in that deviation. So along the next segment

    markers(theta, d) = a(d) + b(d) cos(theta) + c(d) sin(theta),

fitted exactly from three simulations of the segment at theta = 0, 120 and 240 degrees,
stepped every ``step_mm`` of base travel, and read at every candidate's depths (linear in
depth between the steps). Beyond the next segment the markers are held where the segment
leaves them: the planner re-plans at the next step, and the last segment is predicted in
full. Before it, they follow the executed prefix. A plan that does not extend the current
prefix (a final evaluation, another caller) is simulated in full from the entry by
:class:`~needlesteer.planning.tissue_predictor.TissuePredictor`.

Cost per rolling step: three simulations of one segment plus one to execute the chosen
segment (and its rest), each ``l / step_mm`` model steps (about 1 ms each on the paper
phantom): about 130 steps for a 33 mm segment at 1 mm, whatever M is. The tests check the
three-angle, coarse-step prediction against a direct fine simulation of each candidate.
"""

from __future__ import annotations

from collections.abc import Generator, Iterator

import numpy as np

from needlesteer.planning.fan import PlanningProblem, plan_fan
from needlesteer.planning.predictor import MarkerTrack, interpolate_rows
from needlesteer.planning.result import PlanResult
from needlesteer.planning.tissue_predictor import TissuePredictor, base_for_tip_arc
from needlesteer.scenario import Scenario
from needlesteer.se3 import FloatArray
from needlesteer.tissue.model import TissueModel, TissueState, initial_state, step
from needlesteer.tissue.path import NeedlePath

__all__ = ["RollingTissuePredictor", "plan_dynamic"]

_BASIS_ANGLES = np.radians([0.0, 120.0, 240.0])
_SIZING_STEP_MM = 5.0


class RollingTissuePredictor:
    """A :class:`~needlesteer.planning.MarkerPredictor` for the rolling loop.

    Parameters
    ----------
    scenario : Scenario
    model : TissueModel, optional
        Built from the scenario when not given (share it: building is the expensive part).
    step_mm : float
        Base travel per model step of the predictions, mm.
    """

    def __init__(self, scenario: Scenario, model: TissueModel | None = None, step_mm: float = 1.0):
        self.scenario = scenario
        self.model = model if model is not None else TissueModel.from_scenario(scenario)
        self.step_mm = step_mm
        self.full = TissuePredictor(scenario, self.model, step_mm=step_mm)
        self.n_steps = 0
        self._pause = scenario.insertion.pause_after_rotation_s
        self._rot: FloatArray = np.zeros(0)
        self._len: FloatArray = np.zeros(0)
        self._state = initial_state(self.model)
        self._arcs: list[float] = [0.0]
        self._marks: list[FloatArray] = [self.model.markers_mm.copy()]
        self._basis: tuple[float, FloatArray, FloatArray] | None = None  # (length, arcs, coef)
        self._horizon = 0.0

    def begin_step(
        self,
        prefix_rotations_rad: FloatArray,
        prefix_lengths_mm: FloatArray,
        next_length_mm: float = 0.0,
    ) -> None:
        """The planner starts step k with this executed prefix (k turns and arc lengths).

        A prefix one segment longer than the last one is executed from the cached state
        (the segment, then the rest after the next rotation); the same prefix again costs
        nothing; any other prefix is executed from the entry. ``next_length_mm`` is the
        longest next segment the candidates may have: the prediction is simulated that far
        once, for all of them.
        """
        for _ in self.begin_step_steps(prefix_rotations_rad, prefix_lengths_mm, next_length_mm):
            pass

    def begin_step_steps(
        self,
        prefix_rotations_rad: FloatArray,
        prefix_lengths_mm: FloatArray,
        next_length_mm: float = 0.0,
    ) -> Iterator[None]:
        """:meth:`begin_step`, one model step per ``next()``: a real-time caller spreads
        the work over its frames (the closed loop does it while the needle moves)."""
        rot = np.asarray(prefix_rotations_rad, dtype=np.float64)
        lens = np.asarray(prefix_lengths_mm, dtype=np.float64)
        if np.array_equal(rot, self._rot) and np.array_equal(lens, self._len):
            if next_length_mm > self._horizon:
                self._horizon = next_length_mm
            return
        extends = (
            len(rot) >= 1
            and len(rot) == len(self._rot) + 1
            and np.array_equal(rot[:-1], self._rot)
            and np.array_equal(lens[:-1], self._len)
        )
        if extends:
            state, arcs_all, marks_all = self._state, list(self._arcs), list(self._marks)
            start = len(rot) - 1
        else:
            state = initial_state(self.model)
            arcs_all, marks_all = [0.0], [self.model.markers_mm.copy()]
            start = 0
        for k in range(start, len(rot)):
            path = self._path(rot[: k + 1], lens[: k + 1])
            d0 = float(lens[:k].sum())
            state, arcs, marks = yield from self._insert_steps(state, path, d0, d0 + float(lens[k]))
            if self._pause > 0:  # the rest after the next rotation: the interface relaxes
                state = step(self.model, path, state, state.base_mm, self._pause)
                self.n_steps += 1
                yield
                arcs.append(state.tip_arc_mm)
                marks.append(state.markers_mm)
            arcs_all += arcs
            marks_all += marks
        # the new prefix takes effect only once it is complete
        self._state, self._arcs, self._marks = state, arcs_all, marks_all
        self._rot, self._len = rot.copy(), lens.copy()
        self._basis = None
        self._horizon = next_length_mm

    @property
    def prefix_markers_mm(self) -> FloatArray:
        """The markers where the executed prefix (and its rest) leaves them, (K, 3)."""
        return np.asarray(self._marks[-1], dtype=np.float64).copy()

    @property
    def basis_length_mm(self) -> float:
        """How far the next segment's prediction is simulated (0 before it is)."""
        return 0.0 if self._basis is None else float(self._basis[0])

    def _path(self, rotations: FloatArray, lengths: FloatArray) -> NeedlePath:
        return NeedlePath.from_plan(
            self.scenario.entry.pose(), rotations, lengths, self.scenario.needle.curvature_per_mm
        )

    def _insert_steps(
        self, state: TissueState, path: NeedlePath, d0: float, d1: float
    ) -> Generator[None, None, tuple[TissueState, list[float], list[FloatArray]]]:
        """Advance the tip from arc d0 to d1 in base steps of ``step_mm``."""
        b0, b1 = (float(b) for b in base_for_tip_arc(self.model, np.array([d0, d1])))
        if d0 == 0.0:
            b0 = 0.0
        n = max(1, int(np.ceil((b1 - b0) / self.step_mm - 1e-9)))
        grid = np.linspace(b0, b1, n + 1)[1:]
        if d0 == 0.0:  # the puncture is a knot: no step straddles it
            grid = np.unique(np.append(grid, self.model.puncture_base_mm))
        arcs, marks = [], []
        for b in grid:
            state = step(self.model, path, state, float(b))
            self.n_steps += 1
            arcs.append(state.tip_arc_mm)
            marks.append(state.markers_mm)
            yield
        return state, arcs, marks

    def prepare_steps(self, length_mm: float) -> Iterator[None]:
        """Simulate the next segment's three basis angles up to ``length_mm``, one model step
        per ``next()`` (what the first :meth:`predict` of the step would do at once)."""
        if self._basis is not None and self._basis[0] >= length_mm - 1e-9:
            return
        length = max(length_mm, self._horizon)
        d0 = float(self._len.sum())
        tracks = []
        arcs: FloatArray = np.zeros(0)
        for theta in _BASIS_ANGLES:
            turn = theta - float(self._rot.sum())
            path = self._path(np.append(self._rot, turn), np.append(self._len, length))
            _, a, m = yield from self._insert_steps(self._state, path, d0, d0 + length)
            arcs = np.asarray(a)
            tracks.append(np.asarray(m))
        X = np.stack([np.ones(3), np.cos(_BASIS_ANGLES), np.sin(_BASIS_ANGLES)], axis=1)
        Y = np.stack(tracks, axis=1)  # (S, 3 angles, K, 3)
        coef = np.einsum("ij,sjkc->sikc", np.linalg.inv(X), Y)
        self._basis = (length, arcs, coef)

    def _basis_for(self, length: float) -> tuple[FloatArray, FloatArray]:
        """Arcs (S,) and coefficients (S, 3, K, 3) of the next segment's prediction."""
        for _ in self.prepare_steps(length):
            pass
        assert self._basis is not None
        return self._basis[1], self._basis[2]

    def predict(
        self, rotations_rad: FloatArray, lengths_mm: FloatArray, depths_mm: FloatArray
    ) -> MarkerTrack:
        """Target (N, 3) and obstacles (N, K, 3) at tip arc lengths ``depths_mm`` (N,)."""
        rot = np.asarray(rotations_rad, dtype=np.float64)
        lens = np.asarray(lengths_mm, dtype=np.float64)
        depths = np.asarray(depths_mm, dtype=np.float64)
        k = len(self._rot)
        if (
            len(rot) <= k
            or not np.array_equal(rot[:k], self._rot)
            or not np.array_equal(lens[:k], self._len)
        ):
            return self.full.predict(rot, lens, depths)  # not a candidate of this step
        d0 = float(self._len.sum())
        length = float(lens[k])
        arcs, coef = self._basis_for(length)
        theta = float(rot[: k + 1].sum())
        ahead = coef[:, 0] + coef[:, 1] * np.cos(theta) + coef[:, 2] * np.sin(theta)  # (S, K, 3)
        # the executed prefix, then the next segment; held beyond it
        arc = np.concatenate([np.asarray(self._arcs), arcs])
        marks = np.concatenate([np.asarray(self._marks), ahead])
        last = np.append(np.diff(arc) > 1e-12, True)  # a rest: its last sample wins
        arc, marks = arc[last], marks[last]
        end = d0 + length
        inside = arc <= end + 1e-9
        arc, marks = arc[inside], marks[inside]
        at_end = interpolate_rows(np.array([end]), arc, marks)
        arc = np.append(arc, end)
        marks = np.concatenate([marks, at_end])
        at = interpolate_rows(np.minimum(depths, end), arc, marks)
        return MarkerTrack(target_mm=at[:, 0], obstacles_mm=at[:, 1:])


def plan_dynamic(
    scenario: Scenario,
    *,
    model: TissueModel | None = None,
    n_segments: int | None = None,
    candidates: int | None = None,
    step_mm: float = 1.0,
) -> PlanResult:
    """The dynamic planner: the fan planner aiming where the tissue model moves the markers.

    Examples
    --------
    >>> from needlesteer.scenario import load_scenario
    >>> result = plan_dynamic(load_scenario("paper-phantom"))
    >>> result.planner, result.status
    ('dynamic', 'reached')
    """
    problem = PlanningProblem.from_scenario(scenario, candidates)
    predictor = RollingTissuePredictor(scenario, model, step_mm=step_mm)
    # where a straight insertion to the target's depth leaves the target: the segments are
    # fitted to reach it (the last one may only be shortened). Coarse steps do: the fit
    # has a margin of 1 % of the depth, and a step of 5 mm moves the target 0.1-0.3 mm.
    depth = float(np.linalg.norm(problem.target_mm - scenario.entry.pose()[:3, 3]))
    sizing = TissuePredictor(scenario, predictor.model, step_mm=_SIZING_STEP_MM)
    straight = sizing.predict(np.zeros(1), np.array([depth]), np.array([depth]))
    return plan_fan(
        problem,
        predictor,
        planner="dynamic",
        n_segments=n_segments,
        length_target_mm=straight.final_target_mm,
    )
