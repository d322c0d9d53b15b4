"""The tissue model as a marker predictor: where the target and obstacles go for a candidate.

For a candidate plan (relative turns and segment arc lengths from the entry), the predictor
inserts the needle along the plan's path in the tissue model, quasi-statically, in steps of
``step_mm`` of base travel, with a rest of the scenario's pause at every rotation (the
interface relaxes there), and reads the markers at the depths the planner asks for
(linear interpolation between steps). Base travel is found from arc length by inverting
the puncture and axial-loss relation of :func:`needlesteer.tissue.model.tip_arc_for_base`.

Cost: one model step per ``step_mm`` (a few ms each on the paper phantom, see
``benchmarks/RESULTS.md``), after the compliance columns of the path's elements are cached
(the first candidates through a region pay for them).
"""

from __future__ import annotations

import numpy as np

from needlesteer.planning.predictor import MarkerTrack, interpolate_rows
from needlesteer.scenario import Scenario
from needlesteer.se3 import FloatArray
from needlesteer.tissue.model import TissueModel, initial_state, step
from needlesteer.tissue.path import NeedlePath

__all__ = ["TissuePredictor", "base_for_tip_arc"]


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

    def predict(
        self, rotations_rad: FloatArray, lengths_mm: FloatArray, depths_mm: FloatArray
    ) -> MarkerTrack:
        """Target (N, 3) and obstacles (N, K, 3) at tip arc lengths ``depths_mm`` (N,)."""
        m = self.model
        lengths = np.asarray(lengths_mm, dtype=np.float64)
        depths = np.asarray(depths_mm, dtype=np.float64)
        path = NeedlePath.from_plan(
            self.scenario.entry.pose(),
            np.asarray(rotations_rad),
            lengths,
            self.scenario.needle.curvature_per_mm,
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
            if pause > 0 and np.any(np.isclose(b, knots)):
                state = step(m, path, state, float(b), pause)  # the rest after the rotation
                self.n_steps += 1
            arcs.append(state.tip_arc_mm)
            markers.append(state.markers_mm)
        arc = np.asarray(arcs)
        mk = np.asarray(markers)  # (S, K, 3); tip arc is non-decreasing along the steps
        # at a rotation the rest's positions win: interpolate on the last sample of each arc
        last = np.append(np.diff(arc) > 1e-12, True)
        arc, mk = arc[last], mk[last]
        at = interpolate_rows(depths, arc, mk)
        return MarkerTrack(target_mm=at[:, 0], obstacles_mm=at[:, 1:])
