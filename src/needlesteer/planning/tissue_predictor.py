"""The tissue model as a marker predictor: where the target and obstacles go for a candidate.

For a candidate plan (relative turns and segment arc lengths from the entry), the predictor
inserts the needle along the plan's path in the tissue model, quasi-statically, in steps of
``step_mm`` of base travel, with a rest of the scenario's pause at every rotation (the
interface relaxes there): the insertion protocol's ``"grid"`` schedule
(:mod:`needlesteer.tissue.schedule`). It reads the markers at the depths the planner asks
for (linear interpolation between steps). Base travel is found from arc length by
inverting the puncture and axial-loss relation (:mod:`needlesteer.tissue.travel`).

Its knots (:meth:`TissuePredictor.knots`) are every state of that insertion, the ones the
interpolation drops included (the indentation before the puncture, the markers when the
base stops at a rotation and when the rest begins): a plan's clearance is bounded over
all of them.

Cost: one model step per ``step_mm`` (timed in ``benchmarks/RESULTS.md``), plus two per
rotation (the rest, and its start for the knots), after the compliance columns of the
path's elements are cached (the first candidates through a region pay for them). The
last plan's states are kept: its knots and its prediction cost one insertion.
"""

from __future__ import annotations

import numpy as np

from needlesteer.planning.predictor import (
    MarkerKnots,
    MarkerTrack,
    RecordedPredictor,
    interpolate_rows,
)
from needlesteer.scenario import Scenario
from needlesteer.se3 import FloatArray
from needlesteer.tissue.model import TissueModel
from needlesteer.tissue.schedule import (
    REST_START_S,
    InsertionProtocol,
    Segments,
    insertion_schedule,
    run_schedule,
)

__all__ = ["TissuePredictor"]


class TissuePredictor:
    """A :class:`~needlesteer.planning.MarkerPredictor` backed by the tissue model.

    Parameters
    ----------
    scenario : Scenario
    model : TissueModel, optional
        Built from the scenario when not given (the expensive part: share it).
    step_mm : float
        Base travel per model step, mm (the 12 Hz camera at 5 mm/s is 0.42 mm).
    pauses : bool
        Rest for the scenario's pause at each rotation, so the interface relaxes.
    duty_cycle : ndarray, shape (n,), optional
        The spinning share of each segment of the plans it predicts (plans of n segments:
        :mod:`needlesteer.duty_cycle`); none by default. The spin's own effect on the
        tissue (it lowers the axial friction, Minhas et al. 2007) is not modelled.
    """

    def __init__(
        self,
        scenario: Scenario,
        model: TissueModel | None = None,
        step_mm: float = 5.0 / 12.0,
        pauses: bool = True,
        duty_cycle: FloatArray | None = None,
    ):
        self.scenario = scenario
        self.duty_cycle = duty_cycle
        self.model = model if model is not None else TissueModel.from_scenario(scenario)
        self.step_mm = step_mm
        self.pauses = pauses
        pause = scenario.insertion.pause_after_rotation_s if pauses else 0.0
        # base travel every step_mm from the entry, the puncture and the rotations knots;
        # at each rotation the rest, after a look-ahead row at its start (for the knots)
        self.protocol = InsertionProtocol(
            "grid",
            speed_mm_s=scenario.insertion.speed_mm_s,
            pause_s=pause,
            step_mm=step_mm,
            rest_start_s=REST_START_S,
        )
        self.n_steps = 0
        self._last: tuple[tuple[bytes, bytes], FloatArray, FloatArray] | None = None

    def predict(
        self, rotations_rad: FloatArray, lengths_mm: FloatArray, depths_mm: FloatArray
    ) -> MarkerTrack:
        """Target (N, 3) and obstacles (N, K, 3) at tip arc lengths ``depths_mm`` (N,)."""
        arc, mk = self._simulated(rotations_rad, lengths_mm)
        # at a rotation the rest's positions win: interpolate on the last sample of each arc
        last = np.append(np.diff(arc) > 1e-12, True)
        at = interpolate_rows(np.asarray(depths_mm, dtype=np.float64), arc[last], mk[last])
        return MarkerTrack(target_mm=at[:, 0], obstacles_mm=at[:, 1:])

    def knots(self, rotations_rad: FloatArray, lengths_mm: FloatArray) -> MarkerKnots:
        """Every state of the plan's insertion (the one :meth:`predict` reads): the steps of
        the indentation at depth 0, then one per model step; at each rotation the state
        when the base stops, at the rest's start (:data:`REST_START_S` into it, the
        interface held by static friction) and after the rest (the relaxation moves the
        markers on a straight line between the last two: the interface forces decay by
        one factor, and the tissue is linear)."""
        arc, mk = self._simulated(rotations_rad, lengths_mm)
        return MarkerKnots(arc.copy(), mk[:, 1:].copy())

    def recorded(self, rotations_rad: FloatArray, lengths_mm: FloatArray) -> RecordedPredictor:
        """The plan's insertion (the one :meth:`predict` reads) as a recorded world."""
        arc, mk = self._simulated(rotations_rad, lengths_mm)
        return RecordedPredictor(arc, mk)

    def _simulated(
        self, rotations_rad: FloatArray, lengths_mm: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """Tip arc (S,) and markers (S, 1 + K, 3) of every state of the plan's insertion;
        the last plan's are kept (:meth:`knots` and :meth:`predict` of one plan simulate
        it once)."""
        rot = np.asarray(rotations_rad, dtype=np.float64)
        lengths = np.asarray(lengths_mm, dtype=np.float64)
        key = (rot.tobytes(), lengths.tobytes())
        if self._last is not None and self._last[0] == key:
            return self._last[1], self._last[2]
        m = self.model
        kappa = self.scenario.needle.curvature_per_mm
        bends = kappa if self.duty_cycle is None else kappa * (1.0 - self.duty_cycle)
        path = m.needle_path(self.scenario.entry.pose(), rot, lengths, bends)
        b_end = float(m.base_for_tip_arc(np.array([lengths.sum()]))[0])
        ends = np.append(m.base_for_tip_arc(np.cumsum(lengths)[:-1]), b_end)
        schedule = insertion_schedule(Segments.from_ends(ends), self.protocol, m.puncture_base_mm)
        arcs = [0.0]
        markers = [m.markers_mm.copy()]
        for state in run_schedule(m, path, m.initial_state(), schedule):
            self.n_steps += 1
            arcs.append(state.tip_arc_mm)
            markers.append(state.markers_mm)
        arc = np.asarray(arcs)
        mk = np.asarray(markers)  # (S, 1 + K, 3); tip arc is non-decreasing along the steps
        self._last = (key, arc, mk)
        return arc, mk
