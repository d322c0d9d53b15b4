"""The recorded quantities as the tissue model predicts them, and their weights.

:func:`predict` executes a recording's plan in the scenario's tissue model
(:func:`needlesteer.simulate.simulate_in_tissue`, with the recording's timing from
:func:`recording_scenario`) and reads off what the recording measured: each track sample
by linear interpolation in time of the simulated series, each summary entry (final x, y,
maximal |dx|, |dy|) from the whole series. Cost: one tissue simulation, plus O(N log T)
for N track samples over T simulated instants.

:func:`measurement_sigmas` gives each coordinate's uncertainty (its row's, else the
recording's default, else unknown); :func:`weighted_residuals` is the vector that the
least-squares fit (:func:`needlesteer.calibration.calibrate`) minimises.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Literal

import numpy as np

from needlesteer.observations import Observations
from needlesteer.scenario import Scenario
from needlesteer.se3 import FloatArray

if TYPE_CHECKING:
    from needlesteer.simulate import TissueRun
    from needlesteer.tissue.model import TissueModel

__all__ = [
    "Axis",
    "Label",
    "Prediction",
    "Quantity",
    "measurement_sigmas",
    "missing_uncertainty",
    "predict",
    "recording_scenario",
    "uncertainty_stated",
    "weighted_residuals",
]

Quantity = Literal["track", "final", "max"]
"""What a predicted coordinate is: a track sample, a final position or a maximal |d|."""

Axis = Literal["x", "y"]
"""The coordinate's axis in the XOY plane of the 2D model."""

Label = tuple[str, Quantity, Axis]
"""(marker, quantity, axis) of one predicted coordinate."""

_AXES: tuple[tuple[Axis, int], ...] = (("x", 0), ("y", 1))

Series = Callable[[str], FloatArray]
"""A marker's (or the tip's) simulated x, y over the run's instants, (T, 2), mm."""


def recording_scenario(scenario: Scenario, obs: Observations) -> Scenario:
    """The scenario with the recording's timing, resting until the last measurement."""
    ins = scenario.insertion
    speed = obs.speed_mm_s if obs.speed_mm_s is not None else ins.speed_mm_s
    pause = (
        obs.pause_after_rotation_s
        if obs.pause_after_rotation_s is not None
        else ins.pause_after_rotation_s
    )
    hold = obs.hold_at_end_s if obs.hold_at_end_s is not None else ins.hold_at_end_s
    motion_end = len(obs.base_lengths_mm) * pause + float(obs.base_lengths_mm.sum()) / speed
    if len(obs.track_t_s):
        hold = max(hold, float(obs.track_t_s.max()) - motion_end)
    return replace(
        scenario,
        insertion=replace(ins, speed_mm_s=speed, pause_after_rotation_s=pause, hold_at_end_s=hold),
    )


@dataclass(frozen=True)
class Prediction:
    """The recorded quantities as the model predicts them.

    Attributes
    ----------
    values : ndarray, shape (n,)
        Predicted coordinates, mm, in the order of ``labels``.
    observed : ndarray, shape (n,)
    sigma : ndarray, shape (n,)
        Uncertainty of each coordinate, mm (1 where the recording states none).
    labels : list of Label
        (marker, quantity, axis): quantity ``track``, ``final`` or ``max``; axis ``x`` or
        ``y``.
    run : TissueRun
    """

    values: FloatArray
    observed: FloatArray
    sigma: FloatArray
    labels: list[Label]
    run: TissueRun

    @property
    def residual_mm(self) -> FloatArray:
        """Predicted minus observed, mm."""
        return self.values - self.observed

    def rms_by_marker(self) -> dict[str, float]:
        """Root-mean-square residual of each marker's coordinates, mm."""
        out: dict[str, list[float]] = {}
        for (name, _, _), r in zip(self.labels, self.residual_mm, strict=True):
            out.setdefault(name, []).append(float(r))
        return {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in out.items()}


def measurement_sigmas(obs: Observations) -> tuple[FloatArray, FloatArray, bool]:
    """Per-coordinate sigma for the tracks (N,) and summary entries, and whether known.

    NaN where neither the row nor the recording states one; ``known`` is True when every
    measurement has a sigma.
    """
    default = np.nan if obs.sigma_mm is None else obs.sigma_mm
    track = np.where(np.isnan(obs.track_sigma_mm), default, obs.track_sigma_mm)
    summary = np.array(
        [default if e.sigma_mm is None else e.sigma_mm for e in obs.summary.values()]
    )
    both = np.concatenate([track, summary])
    return track, summary, bool(len(both)) and not np.isnan(both).any()


def uncertainty_stated(obs: Observations) -> bool:
    """True when every measurement of the recording has a sigma (its own or the default)."""
    return measurement_sigmas(obs)[2]


def missing_uncertainty(obs: Observations) -> str | None:
    """Why the recording's uncertainties cannot be used (some stated, some not), or None."""
    track, summary, known = measurement_sigmas(obs)
    both = np.concatenate([track, summary])
    if not known and not np.isnan(both).all():
        return (
            f"{obs.name}: some measurements state sigma_mm and others do not: give "
            "[uncertainty] sigma_mm = ... as the default for the rest"
        )
    return None


class _Readings:
    """The predicted and observed coordinates, their sigmas and labels, collected in order."""

    def __init__(self) -> None:
        self.values: list[float] = []
        self.observed: list[float] = []
        self.sigmas: list[float] = []
        self.labels: list[Label] = []


def predict(scenario: Scenario, obs: Observations, model: TissueModel | None = None) -> Prediction:
    """Execute the recording's plan in the scenario's tissue and read the recorded quantities.

    ``scenario`` should carry the recording's timing (:func:`recording_scenario`).
    """
    from needlesteer.simulate import simulate_in_tissue

    run = simulate_in_tissue(scenario, obs.rotations_rad, obs.base_lengths_mm, model)
    index = {name: k for k, name in enumerate(run.marker_names)}

    def series(name: str) -> FloatArray:
        return run.tip_mm[:, :2] if name == "tip" else run.markers_mm[:, index[name], :2]

    track_sigma, summary_sigma, known = measurement_sigmas(obs)
    out = _Readings()
    _read_tracks(obs, run, series, track_sigma, out)
    _read_summary(obs, series, summary_sigma, out)
    sigma = np.asarray(out.sigmas, dtype=np.float64) if known else np.ones(len(out.values))
    return Prediction(
        np.asarray(out.values, dtype=np.float64),
        np.asarray(out.observed, dtype=np.float64),
        sigma,
        out.labels,
        run,
    )


def _read_tracks(
    obs: Observations,
    run: TissueRun,
    series: Series,
    track_sigma: FloatArray,
    out: _Readings,
) -> None:
    """Each track sample: the simulated series interpolated at its time, marker by marker."""
    names = np.asarray(obs.track_marker, dtype=object)
    for name in obs.markers:
        rows = np.flatnonzero(names == name) if len(names) else np.zeros(0, dtype=np.int64)
        if not len(rows):
            continue
        xy = series(name)
        for axis, a in _AXES:
            out.values.extend(np.interp(obs.track_t_s[rows], run.t_s, xy[:, a]))
            out.observed.extend(obs.track_xy_mm[rows, a])
            out.sigmas.extend(track_sigma[rows])
            out.labels.extend((name, "track", axis) for _ in rows)


def _read_summary(
    obs: Observations, series: Series, summary_sigma: FloatArray, out: _Readings
) -> None:
    """Each summary entry: the final x, y and the maximal |dx|, |dy| of the series."""
    for (name, entry), sig in zip(obs.summary.items(), summary_sigma, strict=True):
        xy = series(name)
        if entry.final_mm is not None:
            for axis, a in _AXES:
                out.values.append(float(xy[-1, a]))
                out.observed.append(float(entry.final_mm[a]))
                out.sigmas.append(float(sig))
                out.labels.append((name, "final", axis))
        if entry.max_displacement_mm is not None:
            peak = np.abs(xy - xy[0]).max(axis=0)
            for axis, a in _AXES:
                out.values.append(float(peak[a]))
                out.observed.append(float(entry.max_displacement_mm[a]))
                out.sigmas.append(float(sig))
                out.labels.append((name, "max", axis))


def weighted_residuals(predictions: Sequence[Prediction]) -> FloatArray:
    """The weighted residuals (predicted - observed) / sigma of every recording, one vector."""
    return np.concatenate([p.residual_mm / p.sigma for p in predictions])
