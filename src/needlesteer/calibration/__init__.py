"""Calibration: fit needle and tissue-interaction parameters to recorded insertions.

:func:`calibrate` fits a chosen subset of :data:`PARAMETERS` by bounded least squares and
returns a :class:`Calibration` (values, standard errors, identifiability, the predictions
before and after). The parts: :mod:`~needlesteer.parameters` (what can be
fitted), :mod:`~needlesteer.calibration.prediction` (the predicted quantities and their
weights), :mod:`~needlesteer.calibration.forward` (the residual function and its
Jacobian), :mod:`~needlesteer.calibration.fit` (the fit and its statistics).
"""

from needlesteer.calibration.fit import (
    COLLINEARITY_LIMIT,
    Calibration,
    FitStatistics,
    calibrate,
    fit_statistics,
)
from needlesteer.calibration.forward import ForwardModel, jacobian
from needlesteer.calibration.prediction import (
    Prediction,
    missing_uncertainty,
    predict,
    recording_scenario,
    uncertainty_stated,
)
from needlesteer.parameters import PARAMETERS, FitParameter

__all__ = [
    "COLLINEARITY_LIMIT",
    "PARAMETERS",
    "Calibration",
    "FitParameter",
    "FitStatistics",
    "ForwardModel",
    "Prediction",
    "calibrate",
    "fit_statistics",
    "jacobian",
    "missing_uncertainty",
    "predict",
    "recording_scenario",
    "uncertainty_stated",
]
