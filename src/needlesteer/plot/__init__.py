"""Figures: the only package that imports matplotlib; it reads results and never the reverse.

One function per figure, each returning its :class:`~matplotlib.figure.Figure` and writing it
to a file (atomically) only when given a path:

- :func:`plan_figure` (:mod:`.plan`): the scenario, the candidate fan and the chosen path.
- :func:`markers_figure`, :func:`field_figure` (:mod:`.tissue`): the markers' displacement
  over time; the deformed mesh coloured by |u|.
- :func:`paths_figure` (:mod:`.paths`): planned and executed paths with the moved markers.
- :func:`calibration_figure` (:mod:`.calibration`): observed against modelled marker
  motion, before and after the fit.
- :func:`closed_loop_figure`, :func:`closed_loop_frames`, :func:`closed_loop_animation`
  (:mod:`.closed_loop`): a closed loop in the plane and over time; its animation, drawn
  from the tissue fields :func:`needlesteer.tissue.snapshots.snapshot_fields` computes.
- :func:`study_figure` (:mod:`.study`): a study's target errors and success rates.

The shared drawing lives in :mod:`.canvas` (the figure outside pyplot, the atomic write),
:mod:`.marks` (colours, the d0 circles), :mod:`.labels` (marker names placed without
overlap, at most :data:`LABEL_LIMIT` a panel) and :mod:`.layout` (titles wrapped between
clauses, a legend under the panels). Figures are never registered with pyplot: a figure
the caller ignores is freed when dropped.
"""

from needlesteer.plot.calibration import calibration_figure
from needlesteer.plot.closed_loop import (
    closed_loop_animation,
    closed_loop_figure,
    closed_loop_frames,
)
from needlesteer.plot.labels import LABEL_LIMIT
from needlesteer.plot.paths import paths_figure
from needlesteer.plot.plan import plan_figure
from needlesteer.plot.study import study_figure
from needlesteer.plot.tissue import field_figure, markers_figure

__all__ = [
    "LABEL_LIMIT",
    "calibration_figure",
    "closed_loop_animation",
    "closed_loop_figure",
    "closed_loop_frames",
    "field_figure",
    "markers_figure",
    "paths_figure",
    "plan_figure",
    "study_figure",
]
