"""Files of a calibration: calibration.json (and calibrated.toml, a scenario).

``calibration.json`` (``format_version`` 1): the recordings it was fitted to; the fitted
parameters (start, value, standard error, bounds, whether at a bound) and their
correlation; the singular values of the Jacobian with unit columns, the collinearity index
and whether every parameter is identifiable (with the weak directions when not);
chi-square and its degrees of freedom; for each recording the residual of every summary
value before and after, with an rms per marker (tracks: the rms only); the number of
simulations; and warnings. No NaN or Infinity: an undetermined standard error is ``null``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from needlesteer import __version__
from needlesteer.analysis import calibration_warnings
from needlesteer.calibration import COLLINEARITY_LIMIT, Calibration, Prediction
from needlesteer.json_values import finite_or_none
from needlesteer.output import write_json_atomic

__all__ = [
    "CALIBRATION_FORMAT_VERSION",
    "calibration_to_dict",
    "write_calibration",
]

CALIBRATION_FORMAT_VERSION = 1


def _significant(x: float) -> float | None:
    """Six significant digits (a curvature of 6e-4 /mm keeps its digits), None if not finite."""
    return float(f"{x:.6g}") if np.isfinite(x) else None


def _residuals(pred: Prediction) -> dict[str, Any]:
    out: dict[str, Any] = {}
    rms = pred.rms_by_marker()
    for (name, quantity, axis), v, o in zip(pred.labels, pred.values, pred.observed, strict=True):
        entry = out.setdefault(name, {"rms_mm": finite_or_none(rms[name]), "values": []})
        if quantity == "track":
            continue  # tracks: too many values to list; the rms says it
        entry["values"].append(
            {
                "quantity": quantity,
                "axis": axis,
                "observed_mm": finite_or_none(o),
                "model_mm": finite_or_none(v),
                "residual_mm": finite_or_none(v - o),
            }
        )
    for entry in out.values():
        if not entry["values"]:
            del entry["values"]
    return out


def calibration_to_dict(cal: Calibration, scenario: str) -> dict[str, Any]:
    """The content of calibration.json."""
    params = {}
    for i, p in enumerate(cal.parameters):
        params[p.name] = {
            "field": p.field,
            "unit": p.unit,
            "start": _significant(cal.start[i]),
            "value": _significant(cal.values[i]),
            "std_error": _significant(cal.std_errors[i]),
            "lower": p.lower,
            "upper": p.upper,
            "at_bound": p.name in cal.at_bounds,
        }
    corr = np.where(np.isfinite(cal.correlation), cal.correlation, np.nan)
    return {
        "format_version": CALIBRATION_FORMAT_VERSION,
        "needlesteer_version": __version__,
        "scenario": scenario,
        "observations": [o.name for o in cal.recordings],
        "fit": [p.name for p in cal.parameters],
        "parameters": params,
        "correlation": [[finite_or_none(v) for v in row] for row in corr],
        "singular_values": [finite_or_none(v) for v in cal.singular_values],
        "collinearity_index": finite_or_none(cal.collinearity),
        "collinearity_limit": COLLINEARITY_LIMIT,
        "identifiable": cal.identifiable,
        "weak_directions": cal.weak_directions,
        "sigma_known": cal.sigma_known,
        "chi2": finite_or_none(cal.chi2),
        "n_values": sum(len(p.values) for p in cal.after),
        "dof": cal.dof,
        "reduced_chi2": finite_or_none(cal.chi2 / cal.dof) if cal.dof > 0 else None,
        "residuals_before": {
            o.name: _residuals(p) for o, p in zip(cal.recordings, cal.before, strict=True)
        },
        "residuals_after": {
            o.name: _residuals(p) for o, p in zip(cal.recordings, cal.after, strict=True)
        },
        "residual_evaluations": cal.evaluations,
        "simulations": cal.evaluations * len(cal.recordings),
        "jacobians": cal.jacobians,
        "status": cal.status,
        "warnings": calibration_warnings(cal),
    }


def write_calibration(path: Path, content: dict[str, Any]) -> None:
    """Write calibration.json; refuses NaN and Infinity."""
    write_json_atomic(path, content)
