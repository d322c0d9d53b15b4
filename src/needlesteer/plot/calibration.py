"""The calibration figure: observed against modelled marker motion, before and after the fit.

One panel per recording and measured marker: its displacement in x and y over time for the
starting parameters (dashed) and the fitted ones (solid); a recording's tracks as dots, a
summary's final displacement as a diamond at the end and its maximal |dx|, |dy| as dotted
levels. The tip's panel shows its final position in the plane. The title lists the fitted
values with their standard errors, wrapped between parameters. Nothing is computed here:
the predictions come with the :class:`~needlesteer.calibration.Calibration`.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from needlesteer.observations import Observations
from needlesteer.plot.canvas import new_figure, save_if_given
from needlesteer.plot.layout import layout_with_legend_below, wrap_clauses
from needlesteer.plot.marks import PATH

if TYPE_CHECKING:
    from needlesteer.calibration import Calibration, Prediction

__all__ = ["calibration_figure"]


def calibration_figure(cal: Calibration, path: Path | None = None) -> Figure:
    """Observed against modelled marker motion, before and after the fit; written to
    ``path`` if given.

    Parameters
    ----------
    cal : Calibration
        The fit: its recordings, the predictions before and after it, the fitted values.
    path : Path, optional
        A file to write the figure to (PNG by its suffix), atomically.

    Returns
    -------
    Figure
        Up to three panels a row, one per recording and measured marker. The marker
        panels' legend goes into a spare panel, or under the panels when there is none.
    """
    panels = [
        (obs, before, after, name)
        for obs, before, after in zip(cal.recordings, cal.before, cal.after, strict=True)
        for name in obs.markers
    ]
    n_cols = min(len(panels), 3)
    n_rows = (len(panels) + 2) // 3
    fig = new_figure(4.0 * n_cols, 3.4 * n_rows, 110)
    axes = fig.subplots(n_rows, n_cols, squeeze=False).ravel()
    many = len(cal.recordings) > 1
    for ax, (obs, before, after, name) in zip(axes, panels, strict=False):
        prefix = f"{obs.name}: " if many else ""
        if name == "tip":
            _tip_panel(ax, before, after, obs, prefix)
        else:
            _marker_panel(ax, before, after, obs, name, prefix)
        clauses = ax.get_title().split(": ")
        ax.set_title(wrap_clauses(fig, clauses, 8, width=0.9 / n_cols, sep=": "), fontsize=8)
    spare = axes[len(panels) :]
    for ax in spare:
        ax.set_axis_off()
    fitted = [
        f"{p.name} {v:.4g}" + (f" +- {e:.2g}" if np.isfinite(e) else "") + f" {p.unit}".rstrip()
        for p, v, e in zip(cal.parameters, cal.values, cal.std_errors, strict=True)
    ]
    names = " + ".join(o.name for o in cal.recordings)
    clauses = [f"calibration on {names}: {fitted[0]}", *fitted[1:]] if fitted else [names]
    fig.suptitle(wrap_clauses(fig, clauses, 9, sep=", "), fontsize=9)
    markers = [ax for ax, p in zip(axes, panels, strict=False) if p[3] != "tip"]
    if not markers:
        fig.tight_layout()
    elif len(spare):
        handles, labels = markers[0].get_legend_handles_labels()
        spare[0].legend(handles, labels, loc="center", fontsize=8, frameon=False)
        fig.tight_layout()
    else:
        layout_with_legend_below(fig, markers[:1], ncol=4)
    return save_if_given(fig, path)


def _marker_panel(
    ax: Axes, before: Prediction, after: Prediction, obs: Observations, name: str, prefix: str
) -> None:
    colours = {"x": "#c0392b", "y": "#1f4e9c"}
    for label, run in (("start", before.run), ("fitted", after.run)):
        k = run.marker_names.index(name)
        d = run.markers_mm[:, k, :2] - run.markers_mm[0, k, :2]
        for axis, a in (("x", 0), ("y", 1)):
            ax.plot(
                run.t_s,
                d[:, a],
                color=colours[axis],
                lw=1.4 if label == "fitted" else 0.8,
                ls="-" if label == "fitted" else "--",
                label=f"{axis} {label}",
            )
    run = after.run
    k = run.marker_names.index(name)
    x0 = run.markers_mm[0, k, :2]
    rows = [i for i, m in enumerate(obs.track_marker) if m == name]
    entry = obs.summary.get(name)
    for axis, a in (("x", 0), ("y", 1)):
        if rows:
            ax.plot(
                obs.track_t_s[rows],
                obs.track_xy_mm[rows, a] - x0[a],
                ".",
                ms=2.5,
                color=colours[axis],
                alpha=0.6,
                label=f"{axis} observed",
            )
        if entry is not None and entry.final_mm is not None:
            ax.plot(
                run.t_s[-1],
                entry.final_mm[a] - x0[a],
                "D",
                color=colours[axis],
                ms=6,
                mfc="white",
                label=f"{axis} observed final",
            )
        if entry is not None and entry.max_displacement_mm is not None:
            # the level on the side the fitted motion goes to
            d_fit = run.markers_mm[:, k, a] - x0[a]
            side = float(np.sign(d_fit[np.argmax(np.abs(d_fit))])) or 1.0
            ax.axhline(
                side * entry.max_displacement_mm[a],
                color=colours[axis],
                ls=":",
                lw=1.0,
                label=f"{axis} observed max",
            )
    ax.axhline(0.0, color="0.6", lw=0.5)
    rms = before.rms_by_marker()[name], after.rms_by_marker()[name]
    ax.set_title(f"{prefix}{name}: rms residual {rms[0]:.3f} -> {rms[1]:.3f} mm", fontsize=8)
    ax.set_xlabel("time (s)", fontsize=8)
    ax.set_ylabel("displacement (mm)", fontsize=8)
    ax.tick_params(labelsize=7)


def _tip_panel(
    ax: Axes, before: Prediction, after: Prediction, obs: Observations, prefix: str
) -> None:
    for label, pred, style in (("start", before, "s"), ("fitted", after, "o")):
        tip = pred.run.tip_mm
        ax.plot(
            tip[:, 0],
            tip[:, 1],
            color="0.4",
            lw=0.8 if label == "start" else 1.4,
            ls="--" if label == "start" else "-",
        )
        ax.plot(
            tip[-1, 0], tip[-1, 1], style, color=PATH, mfc="none", zorder=4, label=f"tip {label}"
        )
    rows = [i for i, m in enumerate(obs.track_marker) if m == "tip"]
    if rows:
        ax.plot(
            obs.track_xy_mm[rows, 0],
            obs.track_xy_mm[rows, 1],
            ".",
            ms=2.5,
            color="#c0392b",
            label="tip observed",
        )
    entry = obs.summary.get("tip")
    if entry is not None and entry.final_mm is not None:
        ax.plot(
            entry.final_mm[0],
            entry.final_mm[1],
            "*",
            ms=11,
            color="#c0392b",
            label="tip observed final",
        )
    end = after.run.tip_mm[-1]
    ax.set_xlim(end[0] - 1.5, end[0] + 1.5)
    ax.set_ylim(end[1] - 1.5, end[1] + 1.5)
    ax.set_aspect("equal")
    rms = before.rms_by_marker()["tip"], after.rms_by_marker()["tip"]
    ax.set_title(f"{prefix}tip: rms residual {rms[0]:.3f} -> {rms[1]:.3f} mm", fontsize=8)
    ax.set_xlabel("x (mm)", fontsize=8)
    ax.set_ylabel("y (mm)", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.legend(fontsize=6, loc="best")
