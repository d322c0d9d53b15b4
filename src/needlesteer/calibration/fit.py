"""Fitting needle and tissue-interaction parameters to a recorded insertion.

Problem: parameters theta (a chosen subset of :data:`PARAMETERS`: curvature, friction,
cutting force, puncture force, axial loss, relaxation, modulus) that minimise

    sum_i ((y_i(theta) - y_obs_i) / sigma_i)^2,

where y are the recorded coordinates (tracks: x, y of each marker at each time; summary:
final x, y and maximal |dx|, |dy| per marker, final tip) and y(theta) the same quantities
from the plan executed in the tissue model (:func:`needlesteer.simulate.simulate_in_tissue`)
with the recording's timing.

Algorithm: bounded least squares (``scipy.optimize.least_squares``, trust-region
reflective), each parameter scaled by its starting value so that the finite-difference
steps (1 % by default) and the trust region see numbers of order one. The Jacobian is
computed by central differences with a limiter for the model's events (the puncture: a
camera sample just before it sees the surface indented, one just after sees it released;
see :func:`~needlesteer.calibration.forward.jacobian`). At the solution its columns are
scaled to unit length and its singular values tell whether the data fix every parameter:
the collinearity index ``1 / s_min`` of Brun, Reichert and Kuensch (Water Resour. Res.
37(4), 2001) over 15 means a combination of parameters the data hardly see (e.g. the
modulus and the forces, which only appear as ratios: a stiffer tissue pushed by
proportionally larger forces deforms the same), and the combination is reported. An exact
degeneracy shows as a collinearity of tens, not infinity: finite differences of a model
with events resolve the Jacobian to about a percent. Standard errors are the square roots
of the diagonal of ``(J^T J)^-1``, times the residual variance ``chi^2 / (n - p)`` when the
recording states no uncertainty.

The parts: the fittable parameters in :mod:`needlesteer.parameters`, the
predicted quantities and their weights in :mod:`needlesteer.calibration.prediction`, the
residual function and its Jacobian in :mod:`needlesteer.calibration.forward`; this module
holds the fit and its statistics.

Cost: one tissue simulation per recording and residual evaluation (a few hundred
real-time steps), 2p + 1 evaluations per iteration (p the number of fitted parameters) and
2p at the end, plus an SVD of the n x p Jacobian; the tissue model (its factorised
stiffness and compliance) is built once, and again only when the modulus changes. Measured
times are in ``benchmarks/RESULTS.md``.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.optimize import least_squares

from needlesteer.calibration.forward import ForwardModel, jacobian
from needlesteer.calibration.prediction import (
    Prediction,
    measurement_sigmas,
    missing_uncertainty,
    weighted_residuals,
)
from needlesteer.observations import Observations
from needlesteer.parameters import PARAMETERS, FitParameter, with_values
from needlesteer.scenario import Scenario
from needlesteer.se3 import FloatArray

if TYPE_CHECKING:
    from needlesteer.tissue.cache import ComplianceCache

__all__ = ["COLLINEARITY_LIMIT", "Calibration", "FitStatistics", "calibrate", "fit_statistics"]

log = logging.getLogger(__name__)

COLLINEARITY_LIMIT = 15.0  # Brun et al. (2001): above it a parameter set is poorly identifiable


@dataclass(frozen=True)
class Calibration:
    """The result of a fit.

    Attributes
    ----------
    parameters : tuple of FitParameter
    start, values : ndarray, shape (p,)
        Starting and fitted values, in the parameters' units.
    std_errors : ndarray, shape (p,)
        One standard error each (inf where the data do not fix the parameter).
    correlation : ndarray, shape (p, p)
    singular_values : ndarray, shape (p,)
        Of the weighted Jacobian with unit columns, largest first.
    weak_directions : list of dict of str to float
        Parameter combinations (unit vectors over the normalised parameters) the data hardly
        see (singular value under ``1 / COLLINEARITY_LIMIT``): empty when every parameter is
        identifiable.
    sigma_known : bool
        True: the recording's uncertainties weight the residuals and set the errors; False:
        equal weights, errors scaled by the residual variance.
    chi2 : float
        Weighted sum of squares at the solution.
    recordings : tuple of Observations
    before, after : tuple of Prediction
        One per recording, for the starting and the fitted values.
    evaluations, jacobians : int
    status : str
    at_bounds : list of str
        Parameters that ended on a bound (their standard error assumes them free).
    calibrated : Scenario
        The scenario with the fitted values (and its own timing, not the recording's).
    """

    parameters: tuple[FitParameter, ...]
    start: FloatArray
    values: FloatArray
    std_errors: FloatArray
    correlation: FloatArray
    singular_values: FloatArray
    weak_directions: list[dict[str, float]]
    sigma_known: bool
    chi2: float
    recordings: tuple[Observations, ...]
    before: tuple[Prediction, ...]
    after: tuple[Prediction, ...]
    evaluations: int
    jacobians: int
    status: str
    at_bounds: list[str]
    calibrated: Scenario

    @property
    def identifiable(self) -> bool:
        """True when the data fix every fitted parameter."""
        return not self.weak_directions

    @property
    def collinearity(self) -> float:
        """Collinearity index ``1 / s_min`` (Brun et al. 2001); inf for a zero column."""
        smallest = float(self.singular_values[-1])
        return 1.0 / smallest if smallest > 0 else float("inf")

    @property
    def dof(self) -> int:
        """Residual degrees of freedom n - p."""
        return sum(len(p.values) for p in self.after) - len(self.parameters)


@dataclass(frozen=True)
class FitStatistics:
    """What the Jacobian at the solution says of the fitted values.

    Attributes
    ----------
    std_errors : ndarray, shape (p,)
        One standard error each (inf where the data do not fix the parameters).
    correlation : ndarray, shape (p, p)
        NaN where the standard errors are inf.
    singular_values : ndarray, shape (p,)
        Of the weighted Jacobian with unit columns, largest first.
    weak_directions : list of dict of str to float
        The combinations with a singular value under ``1 / COLLINEARITY_LIMIT``.
    """

    std_errors: FloatArray
    correlation: FloatArray
    singular_values: FloatArray
    weak_directions: list[dict[str, float]]


def fit_statistics(
    J: FloatArray,
    params: Sequence[FitParameter],
    chi2: float,
    n_residuals: int,
    sigma_known: bool,
) -> FitStatistics:
    """Standard errors, correlations and weak directions from the Jacobian d r / d x.

    ``J`` is (n, p), of the weighted residuals by the parameters in their units. Its
    columns are scaled to unit length and decomposed (SVD, O(n p^2)); the covariance is
    ``(J^T J)^-1``, times ``chi2 / (n - p)`` when the uncertainty is not known.
    """
    norms = np.linalg.norm(J, axis=0)
    safe = np.where(norms > 0, norms, 1.0)
    _, sv, Vt = np.linalg.svd(J / safe, full_matrices=False)
    weak = [
        {p.name: float(c) for p, c in zip(params, Vt[i], strict=True) if abs(c) > 0.05}
        for i in range(len(sv))
        if sv[i] < 1.0 / COLLINEARITY_LIMIT
    ]
    dof = n_residuals - len(params)
    variance = 1.0 if sigma_known else chi2 / max(dof, 1)
    std = np.full(len(params), np.inf)
    corr = np.full((len(params), len(params)), np.nan)
    good = sv > 1e-12 * max(sv[0], 1e-300)
    if good.all() and np.all(norms > 0):
        cov_n = (Vt.T / sv**2) @ Vt  # of the normalised parameters x * norms
        cov = cov_n / np.outer(safe, safe) * variance
        std = np.sqrt(np.diag(cov))
        corr = cov / np.outer(std, std)
    return FitStatistics(std, corr, sv, weak)


def _fit_parameters(scenario: Scenario, fit: Sequence[str]) -> tuple[FitParameter, ...]:
    """The named parameters, each known and starting within its bounds."""
    names = list(dict.fromkeys(fit))
    unknown = [n for n in names if n not in PARAMETERS]
    if unknown or not names:
        raise ValueError(
            f"--fit {','.join(fit)!r}: unknown parameter {', '.join(unknown) or '(none)'} "
            f"(allowed: {', '.join(PARAMETERS)})"
        )
    params = tuple(PARAMETERS[n] for n in names)
    x0 = np.array([p.get(scenario) for p in params])
    for p, v in zip(params, x0, strict=True):
        if not p.lower <= v <= p.upper:
            raise ValueError(
                f"{p.field} = {v:g} is outside the range the fit allows ({p.lower:g}..{p.upper:g})"
            )
    return params


def _recordings_sigma_known(recordings: tuple[Observations, ...], n_params: int) -> bool:
    """Whether the recordings state their uncertainty (all do, or none); enough data."""
    names_text = _recordings_name(recordings)
    n_values = sum(o.n_values for o in recordings)
    if n_values <= n_params:
        raise ValueError(
            f"{names_text} has {n_values} measured coordinates: more than the "
            f"{n_params} fitted parameters are needed"
        )
    for obs in recordings:
        problem = missing_uncertainty(obs)
        if problem:
            raise ValueError(problem)
    known_each = [measurement_sigmas(obs)[2] for obs in recordings]
    if len(set(known_each)) > 1:
        raise ValueError(
            f"{names_text}: some recordings state their uncertainty and others do not; "
            "state it in all of them, so that they can be weighed against each other"
        )
    return known_each[0]


def _recordings_name(recordings: tuple[Observations, ...]) -> str:
    return " + ".join(o.name for o in recordings)


def _least_squares(
    f: ForwardModel,
    z0: FloatArray,
    lo: FloatArray,
    hi: FloatArray,
    diff_step: float,
    max_evaluations: int,
) -> Any:
    """Bounded trust-region-reflective least squares over the scaled parameters."""
    return least_squares(
        f,
        z0,
        jac=lambda z: jacobian(f, z, lo, hi, diff_step),
        bounds=(lo, hi),
        method="trf",
        x_scale=1.0,
        # the model is resolved to about 1e-4 mm (its time steps): tighter tolerances only
        # chase that noise; 1e-4 of the cost and of the (scaled) step is far below the
        # standard errors
        ftol=1e-4,
        xtol=1e-4,
        max_nfev=max_evaluations,
    )


def _at_bounds(params: Sequence[FitParameter], values: FloatArray) -> list[str]:
    """The parameters whose fitted value lies on a bound."""
    return [
        p.name
        for p, v in zip(params, values, strict=True)
        if min(v - p.lower, p.upper - v) <= 1e-6 * (p.upper - p.lower)
    ]


def _calibrated_scenario(
    scenario: Scenario,
    params: Sequence[FitParameter],
    values: FloatArray,
    recordings: tuple[Observations, ...],
) -> Scenario:
    """The scenario with the fitted values, renamed and described as calibrated."""
    fitted = with_values(scenario, params, values)
    text = ", ".join(f"{p.name} {v:.4g}" for p, v in zip(params, values, strict=True))
    return replace(
        fitted,
        name=f"{scenario.name}-calibrated",
        description=(
            f"{scenario.description} (calibrated on {_recordings_name(recordings)}: {text})"
        ),
    )


def calibrate(
    scenario: Scenario,
    observations: Observations | Sequence[Observations],
    fit: Sequence[str],
    progress: Callable[[int, float], None] | None = None,
    max_evaluations: int = 300,
    diff_step: float = 1e-2,
    cache: ComplianceCache | None = None,
) -> Calibration:
    """Fit the named parameters of a scenario to one recording or several at once.

    Parameters
    ----------
    scenario : Scenario
        Its values of the fitted parameters are the starting point; the rest stay fixed.
    observations : Observations or sequence of Observations
        Recordings of the same phantom and needle (each its own plan and timing), checked
        against the scenario by the caller (:meth:`Observations.check_against`). Their
        uncertainties must be all stated or all unknown.
    fit : sequence of str
        Names from :data:`PARAMETERS`.
    progress : callable(evaluation, chi2), optional
        Called after every simulation.
    max_evaluations : int
        Budget of simulations for the least-squares iterations.
    diff_step : float
        Relative finite-difference step.
    cache : ComplianceCache, optional
        Where the tissue models' compliance is read from and the last model's written to.

    Returns
    -------
    Calibration

    Raises
    ------
    ValueError
        An unknown parameter name, a starting value outside its bounds, or fewer
        measurements than parameters.
    """
    params = _fit_parameters(scenario, fit)
    x0 = np.array([p.get(scenario) for p in params])
    recordings = (observations,) if isinstance(observations, Observations) else tuple(observations)
    known = _recordings_sigma_known(recordings, len(params))
    scale = np.array([abs(v) if v != 0 else p.nominal for p, v in zip(params, x0, strict=True)])
    lo = np.array([p.lower for p in params]) / scale
    hi = np.array([p.upper for p in params]) / scale
    f = ForwardModel(scenario, recordings, params, scale, progress, cache)
    before = f.predict(x0)
    res = _least_squares(f, np.clip(x0 / scale, lo, hi), lo, hi, diff_step, max_evaluations)
    z = np.asarray(res.x, dtype=np.float64)
    values = z * scale
    after = f.predict(values)
    r = weighted_residuals(after)
    chi2 = float(r @ r)
    J = jacobian(f, z, lo, hi, diff_step) / scale  # d r / d x
    if cache is not None:
        f.store_compliance(cache)
    stats = fit_statistics(J, params, chi2, len(r), known)
    return Calibration(
        parameters=params,
        start=x0,
        values=values,
        std_errors=stats.std_errors,
        correlation=stats.correlation,
        singular_values=stats.singular_values,
        weak_directions=stats.weak_directions,
        sigma_known=known,
        chi2=chi2,
        recordings=recordings,
        before=before,
        after=after,
        evaluations=f.calls,
        jacobians=int(res.njev or 0) + 1,
        status=str(res.message),
        at_bounds=_at_bounds(params, values),
        calibrated=_calibrated_scenario(scenario, params, values, recordings),
    )
