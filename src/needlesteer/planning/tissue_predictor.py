"""The tissue model as a marker predictor: where the target and obstacles go for a candidate.

For a candidate plan (relative turns and segment arc lengths from the entry), the predictor
inserts the needle along the plan's path in the tissue model, quasi-statically, in steps of
``step_mm`` of base travel, with a rest of the scenario's pause at every rotation (the
interface relaxes there), and reads the markers at the depths the planner asks for
(linear interpolation between steps). Base travel is found from arc length by inverting
the puncture and axial-loss relation of :func:`needlesteer.tissue.model.tip_arc_for_base`.

Its knots (:meth:`TissuePredictor.knots`) are every state of that insertion, the ones the
interpolation drops included (the indentation before the puncture, the markers when the
base stops at a rotation and when the rest begins): a plan's clearance is bounded over
all of them.

Cost: one model step per ``step_mm`` (a few ms each on the paper phantom, see
``benchmarks/RESULTS.md``), plus one per rotation (the rest's start, for the knots), after
the compliance columns of the path's elements are cached (the first candidates through a
region pay for them). The last plan's states are kept: its knots and its prediction cost
one insertion.
"""

from __future__ import annotations

import numpy as np

from needlesteer.planning.predictor import MarkerKnots, MarkerTrack, interpolate_rows
from needlesteer.scenario import Scenario
from needlesteer.se3 import FloatArray
from needlesteer.tissue.model import TissueModel, initial_state, step
from needlesteer.tissue.path import NeedlePath

__all__ = ["REST_START_S", "TissuePredictor", "base_for_tip_arc"]

REST_START_S = 1e-9
"""How long into a rest its first knot is, s: the state once the base has stopped and the
interface holds by static friction, the relaxation not yet begun (the model's rest states
from there lie on one line, to rounding; a rest of no time would be the friction solve's
own state, which its tolerance puts some 1e-6 mm off that line)."""


def base_for_tip_arc(model: TissueModel, arc_mm: FloatArray) -> FloatArray:
    """Base travel (mm) that puts the tip at arc length ``arc_mm`` (inverse of the losses).

    For arc 0 it is the puncture point: the base travel spent indenting the surface.
    """
    arc = np.asarray(arc_mm, dtype=np.float64)
    return np.asarray(model.puncture_base_mm + arc / (1.0 - model.interaction.axial_loss))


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
    """

    def __init__(
        self,
        scenario: Scenario,
        model: TissueModel | None = None,
        step_mm: float = 5.0 / 12.0,
        pauses: bool = True,
    ):
        self.scenario = scenario
        self.model = model if model is not None else TissueModel.from_scenario(scenario)
        self.step_mm = step_mm
        self.pauses = pauses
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
        path = NeedlePath.from_plan(
            self.scenario.entry.pose(), rot, lengths, self.scenario.needle.curvature_per_mm
        )
        b_end = float(base_for_tip_arc(m, np.array([lengths.sum()]))[0])
        knots = base_for_tip_arc(m, np.cumsum(lengths)[:-1])
        grid = np.unique(
            np.concatenate(
                [
                    np.arange(0.0, b_end, self.step_mm),
                    [m.puncture_base_mm],
                    knots,
                    [b_end],
                ]
            )
        )
        pause = self.scenario.insertion.pause_after_rotation_s if self.pauses else 0.0
        state = initial_state(m)
        arcs = [0.0]
        markers = [m.markers_mm.copy()]
        for b in grid[1:]:
            state = step(m, path, state, float(b))
            self.n_steps += 1
            arcs.append(state.tip_arc_mm)
            markers.append(state.markers_mm)
            if pause > 0 and np.any(np.isclose(b, knots)):
                # the rest after the rotation; first, for the knots, its start (a rest of
                # REST_START_S: static friction, the relaxation not yet begun), off the
                # insertion's states
                held = step(m, path, state, float(b), REST_START_S)
                state = step(m, path, state, float(b), pause)
                self.n_steps += 2
                arcs += [held.tip_arc_mm, state.tip_arc_mm]
                markers += [held.markers_mm, state.markers_mm]
        arc = np.asarray(arcs)
        mk = np.asarray(markers)  # (S, 1 + K, 3); tip arc is non-decreasing along the steps
        self._last = (key, arc, mk)
        return arc, mk
