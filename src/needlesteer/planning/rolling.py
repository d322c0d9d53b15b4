"""The dynamic planner's marker predictor: the tissue model, one segment ahead, fast.

The rolling planner (:mod:`needlesteer.planning.fan`, paper 3.4.1, Figures 7 and 8) asks,
at step k, where the markers go while each of M candidates inserts its next segment from
the tip's current state. All candidates share the executed prefix (segments 1..k-1 and
their rests), so its tissue state is computed once, when the step begins
(:meth:`RollingTissuePredictor.begin_step`). They differ in the next segment's turn phi
(and, on the last segment, its length). The tissue model is 2D (its XOY plane): it sees
the next segment's bend only through its in-plane component A cos(phi - phi_p), where
phi_p is the turn that bends the needle within the plane (A is 1 for a heading in the
plane). The bend moves the path sideways by about kappa l^2 / 2 (0.25 mm for 33 mm at a
radius of 2 m), and the markers respond, to first order, linearly in it. So along the
next segment

    markers(phi, d) = a(d) + b(d) cos(phi - phi_p),

fitted exactly from two simulations of the segment, at phi_p and phi_p + pi, stepped
every ``basis_step_mm`` of base travel, and read at every candidate's depths (linear in
depth between the steps). On the paper phantom the turn moves the markers by under
0.01 mm over a segment; the step size matters more (the tests bound both). Beyond the
next segment the markers are held where the segment leaves them: the planner re-plans
at the next step, and the last segment is predicted in full. Before it, they follow the
executed prefix. A plan that does not extend the current prefix (a final evaluation,
another caller) is simulated in full from the entry by
:class:`~needlesteer.planning.tissue_predictor.TissuePredictor`.

The knots of a candidate's prediction (:meth:`RollingTissuePredictor.knots`) are all its
states, those of the executed prefix's rests included (the markers when the base stops,
when the rest begins and after it), so that the chosen plan's clearance is bounded
between them (:func:`~needlesteer.planning.objective.plan_clearance`); :func:`plan_dynamic`
bounds it over the plan inserted in full as well.

Cost per rolling step: two simulations of one segment, each ``l / basis_step_mm`` model
steps, whatever M is, plus, once the turn is
chosen, the segment and its rest executed at ``step_mm`` (and the rest's start, one step
for the knots). The tests check the two-turn, coarse-step prediction against a direct
fine simulation of each candidate.
"""

from __future__ import annotations

from collections.abc import Generator, Iterator
from dataclasses import replace

import numpy as np

from needlesteer.kinematics import forward_kinematics
from needlesteer.planning.fan import plan_fan
from needlesteer.planning.predictor import MarkerKnots, MarkerTrack, interpolate_rows
from needlesteer.planning.problem import PlanningProblem
from needlesteer.planning.result import PlanResult
from needlesteer.planning.tissue_predictor import TissuePredictor
from needlesteer.planning.verify import verified_by_insertion
from needlesteer.scenario import Scenario
from needlesteer.se3 import FloatArray
from needlesteer.tissue.model import TissueModel, TissueState, initial_state
from needlesteer.tissue.path import NeedlePath
from needlesteer.tissue.schedule import (
    REST_START_S,
    InsertionProtocol,
    Segments,
    insertion_schedule,
    rest_schedule,
    run_schedule,
)
from needlesteer.tissue.travel import base_for_tip_arc

__all__ = ["RollingTissuePredictor", "plan_dynamic"]

_SIZING_STEP_MM = 5.0


class RollingTissuePredictor:
    """A :class:`~needlesteer.planning.MarkerPredictor` for the rolling loop.

    Parameters
    ----------
    scenario : Scenario
    model : TissueModel, optional
        Built from the scenario when not given (share it: building is the expensive part).
    step_mm : float
        Base travel per model step of the executed prefix, mm.
    basis_step_mm : float, optional
        Base travel per model step of the next segment's two simulations, mm (default:
        ``step_mm``).
    duty_cycle : ndarray, shape (n,), optional
        The spinning share of each segment of the plans it predicts (a duty-cycled plan
        steered in closed loop: :mod:`needlesteer.duty_cycle`): the executed prefix and the
        next segment's two simulations are inserted at their segments' curvatures; none by
        default.
    """

    def __init__(
        self,
        scenario: Scenario,
        model: TissueModel | None = None,
        step_mm: float = 1.0,
        basis_step_mm: float | None = None,
        duty_cycle: FloatArray | None = None,
    ):
        self.scenario = scenario
        self.model = model if model is not None else TissueModel.from_scenario(scenario)
        self.step_mm = step_mm
        self.basis_step_mm = step_mm if basis_step_mm is None else basis_step_mm
        self.duty_cycle = None if duty_cycle is None else np.asarray(duty_cycle, dtype=np.float64)
        self.full = TissuePredictor(
            scenario, self.model, step_mm=step_mm, duty_cycle=self.duty_cycle
        )
        self.n_steps = 0
        self._pause = scenario.insertion.pause_after_rotation_s
        # the rest after a rotation: one look-ahead row at its start, then the whole pause
        self._rest_protocol = InsertionProtocol(
            "even", pause_s=self._pause, rest_start_s=REST_START_S
        )
        self._rot: FloatArray = np.zeros(0)
        self._len: FloatArray = np.zeros(0)
        self._state = initial_state(self.model)
        self._arcs: list[float] = [0.0]
        self._marks: list[FloatArray] = [self.model.markers_mm.copy()]
        # (length, arcs, coefficients, in-plane turn) of the next segment's prediction
        self._basis: tuple[float, FloatArray, FloatArray, float] | None = None
        self._tables: dict[float, tuple[FloatArray, FloatArray]] = {}  # by segment length
        self._tables_of: object = None  # the basis they were built from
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
            state, arcs, marks = yield from self._insert_steps(
                state, path, d0, d0 + float(lens[k]), self.step_mm
            )
            if self._pause > 0:  # the rest after the next rotation: the interface relaxes
                # first, for the knots, the rest's start (REST_START_S into it), off the
                # insertion's states; both rows in one next()
                rest = rest_schedule(state.base_mm, self._rest_protocol)
                for row in run_schedule(self.model, path, state, rest):
                    self.n_steps += 1
                    arcs.append(row.tip_arc_mm)
                    marks.append(row.markers_mm)
                state = row
                yield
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

    def _bends(self, n: int) -> float | FloatArray:
        """The curvature of the first n segments (the needle's, or each spun one's)."""
        kappa = self.scenario.needle.curvature_per_mm
        if self.duty_cycle is None:
            return kappa
        duty = np.zeros(n)
        duty[: min(n, len(self.duty_cycle))] = self.duty_cycle[:n]
        return kappa * (1.0 - duty)

    def _path(self, rotations: FloatArray, lengths: FloatArray) -> NeedlePath:
        # the model's own view of the needle: its plane's projection in 2D, the curve in 3D
        return self.model.needle_path(
            self.scenario.entry.pose(), rotations, lengths, self._bends(len(rotations))
        )

    def _insert_steps(
        self, state: TissueState, path: NeedlePath, d0: float, d1: float, step_mm: float
    ) -> Generator[None, None, tuple[TissueState, list[float], list[FloatArray]]]:
        """Advance the tip from arc d0 to d1 in base steps of at most ``step_mm``: the
        insertion protocol's ``"even"`` schedule of one segment (from the entry, the
        puncture a knot), one model step per ``next()``."""
        b0, b1 = (float(b) for b in base_for_tip_arc(self.model, np.array([d0, d1])))
        if d0 == 0.0:
            b0 = 0.0
        protocol = InsertionProtocol("even", step_mm=step_mm, puncture_knot=d0 == 0.0)
        schedule = insertion_schedule(
            Segments.from_ends([b1], b0), protocol, self.model.puncture_base_mm
        )
        arcs, marks = [], []
        for new in run_schedule(self.model, path, state, schedule):
            state = new
            self.n_steps += 1
            arcs.append(state.tip_arc_mm)
            marks.append(state.markers_mm)
            yield
        return state, arcs, marks

    def prepare_steps(self, length_mm: float) -> Iterator[None]:
        """Simulate the next segment's two basis turns up to ``length_mm``, one model step
        per ``next()`` (what the first :meth:`predict` of the step would do at once)."""
        if self._basis is not None and self._basis[0] >= length_mm - 1e-9:
            return
        length = max(length_mm, self._horizon)
        d0 = float(self._len.sum())
        turn = self._in_plane_turn()
        tracks = []
        arcs: FloatArray = np.zeros(0)
        for phi in (turn, turn + np.pi):
            path = self._path(np.append(self._rot, phi), np.append(self._len, length))
            _, a, m = yield from self._insert_steps(
                self._state, path, d0, d0 + length, self.basis_step_mm
            )
            arcs = np.asarray(a)
            tracks.append(np.asarray(m))
        mean = 0.5 * (tracks[0] + tracks[1])  # (S, K, 3)
        half = 0.5 * (tracks[0] - tracks[1])
        self._basis = (length, arcs, np.stack([mean, half], axis=1), turn)

    def _in_plane_turn(self) -> float:
        """The next segment's turn that bends the needle within the model's plane (to its
        left of the heading); the turn half a turn from it bends it the other way."""
        T_k = forward_kinematics(
            self.scenario.entry.pose(), self._rot, self._len, self._bends(len(self._rot))
        )[-1]
        heading = T_k[:3, 2]
        left = np.array([-heading[1], heading[0], 0.0])
        # the bend after a turn phi is R_k (-sin phi, cos phi, 0): its component on `left`
        # is A cos(phi - turn)
        return float(np.arctan2(-(left @ T_k[:3, 0]), left @ T_k[:3, 1]))

    def _basis_for(self, length: float) -> tuple[FloatArray, FloatArray, float]:
        """Arcs (S,), coefficients (S, 2, K, 3) and in-plane turn of the next segment's
        prediction."""
        for _ in self.prepare_steps(length):
            pass
        assert self._basis is not None
        return self._basis[1], self._basis[2], self._basis[3]

    def predict(
        self, rotations_rad: FloatArray, lengths_mm: FloatArray, depths_mm: FloatArray
    ) -> MarkerTrack:
        """Target (N, 3) and obstacles (N, K, 3) at tip arc lengths ``depths_mm`` (N,)."""
        rot = np.asarray(rotations_rad, dtype=np.float64)
        lens = np.asarray(lengths_mm, dtype=np.float64)
        depths = np.asarray(depths_mm, dtype=np.float64)
        k = len(self._rot)
        if not self._is_candidate(rot, lens):
            return self.full.predict(rot, lens, depths)  # not a candidate of this step
        length = float(lens[k])
        arc, coef, turn = self._table(length)
        at = interpolate_rows(np.minimum(depths, arc[-1]), arc, coef)  # (N, 2, K, 3)
        marks = at[:, 0] + at[:, 1] * np.cos(rot[k] - turn)
        return MarkerTrack(target_mm=marks[:, 0], obstacles_mm=marks[:, 1:])

    def knots(self, rotations_rad: FloatArray, lengths_mm: FloatArray) -> MarkerKnots:
        """Every state of the prediction :meth:`predict` reads for this plan: the executed
        prefix's (the indentation, the model steps, and at each rotation the markers when
        the base stops, when the rest begins and after it), then the next segment's model
        steps, and its end (held from the last step before it). A plan that is not a
        candidate of this step: the full simulation's
        (:meth:`~needlesteer.planning.tissue_predictor.TissuePredictor.knots`)."""
        rot = np.asarray(rotations_rad, dtype=np.float64)
        lens = np.asarray(lengths_mm, dtype=np.float64)
        if not self._is_candidate(rot, lens):
            return self.full.knots(rot, lens)
        k = len(self._rot)
        arc, table, turn = self._table(float(lens[k]))  # its last row: the segment's end
        assert self._basis is not None
        every = np.concatenate([np.asarray(self._arcs), self._basis[1]])
        prefix = np.asarray(self._marks)
        rows = np.concatenate([np.stack([prefix, np.zeros_like(prefix)], axis=1), self._basis[2]])
        inside = every <= arc[-1] + 1e-9
        every = np.append(every[inside], arc[-1])
        rows = np.concatenate([rows[inside], table[-1:]])
        marks = rows[:, 0] + rows[:, 1] * np.cos(rot[k] - turn)
        return MarkerKnots(every, marks[:, 1:])

    def _is_candidate(self, rot: FloatArray, lens: FloatArray) -> bool:
        """Whether a plan extends the executed prefix (a candidate of this step)."""
        k = len(self._rot)
        return (
            len(rot) > k
            and np.array_equal(rot[:k], self._rot)
            and np.array_equal(lens[:k], self._len)
        )

    def _table(self, length: float) -> tuple[FloatArray, FloatArray, float]:
        """The prediction of a next segment of ``length`` as one table: arcs (S,) and the
        coefficients (S, 2, K, 3) of markers = c_0 + c_1 cos(phi - phi_p) over the executed
        prefix (c_1 = 0 there) and the segment, up to its end; and phi_p. The candidates
        of a step share it (one per length: the last segment's lengths differ)."""
        arcs, coef, turn = self._basis_for(length)
        if self._tables_of is not self._basis:  # a new step, or a longer basis
            self._tables, self._tables_of = {}, self._basis
        if length not in self._tables:
            prefix = np.asarray(self._marks)
            prefix = np.stack([prefix, np.zeros_like(prefix)], axis=1)
            # the executed prefix, then the next segment; held beyond it
            arc = np.concatenate([np.asarray(self._arcs), arcs])
            table = np.concatenate([prefix, coef])
            last = np.append(np.diff(arc) > 1e-12, True)  # a rest: its last sample wins
            arc, table = arc[last], table[last]
            end = float(self._len.sum()) + length
            inside = arc <= end + 1e-9
            arc, table = arc[inside], table[inside]
            at_end = interpolate_rows(np.array([end]), arc, table)
            self._tables[length] = (np.append(arc, end), np.concatenate([table, at_end]))
        arc, table = self._tables[length]
        return arc, table, turn


def plan_dynamic(
    scenario: Scenario,
    *,
    model: TissueModel | None = None,
    n_segments: int | None = None,
    candidates: int | None = None,
    step_mm: float = 1.0,
    full_insertion_clearance: bool = True,
    duty_cycling: bool = False,
) -> PlanResult:
    """The dynamic planner: the fan planner aiming where the tissue model moves the markers.

    With ``full_insertion_clearance`` the chosen plan is inserted in full in the model at
    :class:`~needlesteer.planning.tissue_predictor.TissuePredictor`'s default step (the
    timeline that ``needlesteer plan`` writes), and the result is what that insertion does:
    its final tip and target, cost and status, re-aimed where it moves the target from the
    planner's prediction (:func:`~needlesteer.planning.verify.verified_by_insertion`); the
    clearances are lower bounds
    (:func:`~needlesteer.planning.objective.plan_clearance`), the smaller of the planner's
    and the full insertion's. Without it, the result is the planner's own prediction (a fit
    of two turns, coarser steps), some hundredths of a mm from the full insertion on the
    paper's phantom.

    Examples
    --------
    >>> from needlesteer.scenario import load_scenario
    >>> result = plan_dynamic(load_scenario("paper-phantom"))
    >>> result.planner, result.status, result.clearance_method
    ('dynamic', 'reached', 'interval-bound')
    """
    problem = PlanningProblem.from_scenario(scenario, candidates)
    problem = replace(problem, duty_cycling=duty_cycling)
    predictor = RollingTissuePredictor(scenario, model, step_mm=step_mm)
    # where a straight insertion to the target's depth leaves the target: the segments are
    # fitted to reach it (the last one may only be shortened). Coarse steps do: the fit
    # has a margin of 1 % of the depth, and a step of 5 mm moves the target 0.1-0.3 mm.
    depth = float(np.linalg.norm(problem.target_mm - scenario.entry.pose()[:3, 3]))
    sizing = TissuePredictor(scenario, predictor.model, step_mm=_SIZING_STEP_MM)
    straight = sizing.predict(np.zeros(1), np.array([depth]), np.array([depth]))
    result = plan_fan(
        problem,
        predictor,
        planner="dynamic",
        n_segments=n_segments,
        length_target_mm=straight.final_target_mm,
    )
    if not full_insertion_clearance:
        return result
    full = TissuePredictor(scenario, predictor.model, duty_cycle=result.duty_cycle)
    return verified_by_insertion(result, problem, full)
