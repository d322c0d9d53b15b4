"""The planner's tissue predictor as the closed loop sees it: from the estimated tip, corrected.

A re-plan at a rotation point scores candidate remainders (turns relative to the estimated
tip frame, arcs). :class:`EstimatedPredictor` maps each onto the tissue model's executed
prefix (the model's own turns and arcs so far, the first turn shifted by the difference
between the estimated and the model's bevel direction), asks the rolling tissue predictor
for the markers along it, and corrects them by the frames: the model's further motion
scaled by the marker filter's ``alpha`` and added to the markers' estimate now. The cost is
the rolling predictor's (its basis simulations are precomputed per step, so a query is an
interpolation in them) plus O(m) per depth for m markers.
"""

from __future__ import annotations

import numpy as np

from needlesteer.planning.predictor import MarkerTrack
from needlesteer.planning.rolling import RollingTissuePredictor
from needlesteer.se3 import FloatArray

__all__ = ["EstimatedPredictor"]


class EstimatedPredictor:
    """The rolling tissue predictor, seen from the estimated tip, corrected by the frames.

    Parameters
    ----------
    rolling : RollingTissuePredictor
        The planner's predictor, its step begun at the executed prefix.
    prefix_rot : FloatArray
        The model's turns of the executed segments, (k,) in rad.
    prefix_len : FloatArray
        The model's arcs of the executed segments, (k,) in mm.
    turn_offset : float
        Estimated tip's total turn minus the model's, rad (added to the first turn).
    now_mm : FloatArray
        The markers' estimate now, (m, 3) in mm, target first.
    model_now_mm : FloatArray
        The model's markers now, (m, 3) in mm.
    alpha : float
        The marker filter's scale of the model's displacements.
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
        """The markers at tip arcs ``depths_mm`` (from the estimated tip) of a remainder plan."""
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
