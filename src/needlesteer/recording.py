"""A recorded insertion as the closed loop's frames: replaying tracks through the controller.

A recording (:class:`needlesteer.observations.Observations` with tracks) holds the tip and
the markers at the tracker's times, in the tissue plane. :func:`replay_frames` turns it
into the :class:`needlesteer.closed_loop.Frame` series a controller receives: one frame
per time the tip was seen, the markers in the scenario's order (target first; NaN where a
marker was not seen at that time, and z always NaN: the recording keeps x and y), the base
travel and whether the base was moving, both read from the recording's own plan (its
segment lengths, speed and pause; the scenario's where the recording does not say).

Cost: O(T x N) for T tip times and N track rows (each time gathers its rows), plus one
timeline of the plan.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from needlesteer.closed_loop import Frame
from needlesteer.errors import NeedlesteerInputError
from needlesteer.tissue.clock import camera_samples

if TYPE_CHECKING:
    from needlesteer.observations import Observations
    from needlesteer.scenario import Scenario

__all__ = ["RecordingError", "replay_frames"]


class RecordingError(NeedlesteerInputError):
    """A recording that cannot be replayed; ``problems`` holds one line per problem."""

    def __init__(self, problems: list[str]):
        self.problems = list(problems)
        super().__init__("\n".join(self.problems))


def replay_frames(rec: Observations, scenario: Scenario) -> list[Frame]:
    """Frames of a recorded insertion (tracks with the tip), base travel from its plan.

    Raises
    ------
    RecordingError
        When the recording has no track rows of the tip.
    """
    marker = np.asarray(rec.track_marker)
    if not np.any(marker == "tip"):
        raise RecordingError(
            [
                "a replay needs tracks with the tip (t_s, marker, x, y, z rows with marker "
                "'tip'); this recording has none"
            ]
        )
    names = (scenario.target.name, *(o.name for o in scenario.obstacles))
    ins = scenario.insertion
    t_plan, base_plan, moving_plan = camera_samples(
        np.asarray(rec.base_lengths_mm),
        rec.speed_mm_s or ins.speed_mm_s,
        ins.pause_after_rotation_s
        if rec.pause_after_rotation_s is None
        else rec.pause_after_rotation_s,
        ins.camera_rate_hz,
        pause_sample_s=0.5,
    )
    frames = []
    # the recording keeps the tissue plane (x, y): z is unknown (NaN) to the estimators
    for t in np.unique(rec.track_t_s[marker == "tip"]):
        rows = np.flatnonzero(np.abs(rec.track_t_s - t) < 1e-9)
        xyz = {marker[r]: np.append(rec.track_xy_mm[r], np.nan) for r in rows}
        markers = np.array([xyz.get(n, np.full(3, np.nan)) for n in names])
        base = float(np.interp(t, t_plan, base_plan))
        j = min(int(np.searchsorted(t_plan, t)), len(t_plan) - 1)
        frames.append(Frame(float(t), base, xyz["tip"], markers, bool(moving_plan[j])))
    return frames
