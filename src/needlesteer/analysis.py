"""Verdicts on results: how an executed insertion ended, and what a user must know about it.

- :func:`executed_outcome`: the target error when the tip stops and the clearance to every
  obstacle over the insertion, of one tissue run; :func:`judged_outcome` adds whether that
  reached the target without touching an obstacle.
- :func:`simulation_warnings`: what in a run lies outside the small strains the linear
  tissue model stands for.
- :func:`closed_loop_outcome`: a closed-loop run's status (reached, missed, collision, no
  frames) and its reason.
- :func:`calibration_warnings`: what a fit leaves undetermined or does not explain.

The outcome's numbers are the ones the files hold (rounded to 1e-6 by
:mod:`needlesteer.json_values`), so a verdict read from a file and one computed here
agree. Cost: one pass over the run's samples; the clearance is
:func:`needlesteer.cost.interval_clearance`, O(samples x obstacles).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from needlesteer.json_values import finite_or_none, rounded

if TYPE_CHECKING:
    from needlesteer.anatomy import Structure
    from needlesteer.calibration import Calibration
    from needlesteer.closed_loop import ClosedLoopRun
    from needlesteer.scenario import Scenario
    from needlesteer.simulate import TissueRun

__all__ = [
    "ClosedLoopStatus",
    "calibration_warnings",
    "closed_loop_outcome",
    "executed_outcome",
    "judged_outcome",
    "simulation_warnings",
]

ClosedLoopStatus = Literal["reached", "missed", "collision", "no frames"]
"""How a closed-loop run ended (see :func:`closed_loop_outcome`)."""


def executed_outcome(run: TissueRun, structures: Sequence[Structure] = ()) -> dict[str, Any]:
    """Target error when the tip stops, and the clearance to every obstacle over the insertion.

    The clearance is the distance from each obstacle's centre, where the tissue moves it, to
    the needle axis inserted so far (the tip's track: the needle follows its tip), minimised
    over the insertion up to the stop: exactly between the samples too, the tip and the
    markers moving linearly from one sample to the next
    (:func:`needlesteer.cost.interval_clearance`). ``structures`` (the last
    names of ``clearance_mm``): from their surfaces, where the run's tracking markers put
    them, to the tip's track, a lower bound
    (:func:`needlesteer.anatomy.moving.executed_clearances`).
    """
    from needlesteer.anatomy.moving import executed_clearances, is_tracking
    from needlesteer.cost import interval_clearance

    stop = int(np.argmax(run.base_mm >= run.base_mm.max() - 1e-9))
    tip, target = run.tip_mm[stop], run.markers_mm[stop, 0]
    own = [k for k, n in enumerate(run.marker_names) if k > 0 and not is_tracking(n)]
    d_on = interval_clearance(run.tip_mm[: stop + 1], run.markers_mm[: stop + 1, own])[None, :]
    shaped = executed_clearances(
        structures, run.tip_mm[: stop + 1], run.marker_names, run.markers_mm[: stop + 1]
    )
    return {
        "t_stop_s": finite_or_none(run.t_s[stop]),
        "tip_at_stop_mm": rounded(tip),
        "target_at_stop_mm": rounded(target),
        "target_error_mm": finite_or_none(float(np.linalg.norm(tip - target))),
        "clearance_mm": {
            **{run.marker_names[c]: finite_or_none(d_on[:, k].min()) for k, c in enumerate(own)},
            **{name: finite_or_none(v) for name, v in shaped.items()},
        },
    }


def judged_outcome(outcome: dict[str, Any], scenario: Scenario) -> dict[str, Any]:
    """The outcome with ``reached``: the tip stopped within the target's tolerance and the
    needle touched no obstacle (clearance above needle radius + obstacle radius)."""
    error = outcome["target_error_mm"]
    shapes = [(t.name, 0.0) for t in scenario.structures]
    touched = [
        name
        for name, radius in [*((o.name, o.radius_mm) for o in scenario.obstacles), *shapes]
        if (c := outcome["clearance_mm"].get(name)) is not None
        and c <= radius + scenario.needle.radius_mm
    ]
    reached = error is not None and error <= scenario.tolerance_mm and not touched
    return {**outcome, "reached": reached, "touched": touched}


def simulation_warnings(scenario: Scenario, run: TissueRun) -> list[str]:
    """What in a run lies outside the small strains the linear model stands for."""
    out = []
    disp = np.linalg.norm(run.markers_mm[:, :, :2] - run.markers_mm[:1, :, :2], axis=2)
    size = np.asarray(scenario.tissue.size_mm[:2])
    for k, name in enumerate(run.marker_names):
        final = run.markers_mm[-1, k, :2]
        if disp[:, k].max() > 10.0 or np.any(final < 0) or np.any(final > size):
            out.append(
                f"marker {name} moved {disp[:, k].max():.3g} mm: far beyond the small "
                "strains of this linear model; check the interaction forces"
            )
    base = float(run.base_mm.max())
    deepest = float(run.tip_arc_mm.max())  # a retracted needle ends at arc 0
    lost = base - deepest
    if base > 0 and lost > 0.2 * base:
        out.append(
            f"the tip advanced {deepest:.3g} mm for {base:.3g} mm of base "
            f"travel: {lost:.3g} mm lost to the puncture and the axial loss; check "
            "puncture_force_n and axial_loss"
        )
    return out


def closed_loop_outcome(run: ClosedLoopRun, scenario: Scenario) -> tuple[ClosedLoopStatus, str]:
    """A closed-loop run's status and its reason.

    ``reached``: the tip stopped within the target's tolerance and no obstacle was hit;
    ``missed``; ``collision``; ``no frames``: the controller never saw the needle.
    """
    if not run.estimates:
        return "no frames", "the controller received no frame: it steered blind"
    radii = [
        *((o.name, o.radius_mm) for o in scenario.obstacles),
        *((t.name, 0.0) for t in scenario.structures),
    ]
    hits = [
        f"{name} ({run.clearance_mm[name]:.3g} mm)"
        for name, radius in radii
        if name in run.clearance_mm and run.clearance_mm[name] <= radius + scenario.needle.radius_mm
    ]
    if hits:
        return "collision", "the needle touched " + ", ".join(hits)
    if not run.target_error_mm <= scenario.tolerance_mm:
        return "missed", (
            f"the tip stopped {run.target_error_mm:.3g} mm from the target "
            f"(tolerance {scenario.tolerance_mm:g} mm)"
        )
    return "reached", ""


def calibration_warnings(cal: Calibration) -> list[str]:
    """What a user must know before trusting the fitted values."""
    from needlesteer.calibration import COLLINEARITY_LIMIT

    out = []
    for direction in cal.weak_directions:
        combo = " ".join(f"{c:+.2f} {n}" for n, c in direction.items())
        out.append(
            f"poorly identifiable (collinearity index {cal.collinearity:.3g} > "
            f"{COLLINEARITY_LIMIT:g}): the data hardly see the combination [{combo}] of the "
            "normalised parameters; fix one of them or add measurements"
        )
    for name in cal.at_bounds:
        out.append(f"{name} ended on a bound of its range: its standard error assumes it free")
    if not cal.sigma_known:
        out.append(
            "the recording states no uncertainty: residuals weighted equally, standard "
            "errors from the residual scatter (reduced chi-square set to 1)"
        )
    elif cal.dof > 0 and cal.chi2 / cal.dof > 4.0:
        out.append(
            f"reduced chi-square {cal.chi2 / cal.dof:.3g}: the model does not fit the data "
            "within their stated uncertainty; the standard errors are too small"
        )
    return out
