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
see :func:`_jacobian`). At the solution its columns are scaled to unit length and its
singular values tell whether the data fix every parameter: the collinearity index
``1 / s_min`` of Brun, Reichert and Kuensch (Water Resour. Res. 37(4), 2001) over 15 means
a combination of parameters the data hardly see (e.g. the modulus and the forces, which only
appear as ratios: a stiffer tissue pushed by proportionally larger forces deforms the same),
and the combination is reported. An exact degeneracy shows as a collinearity of tens, not
infinity: finite differences of a model with events resolve the Jacobian to about a
percent. Standard errors are the square roots of the diagonal of ``(J^T J)^-1``, times the
residual variance ``chi^2 / (n - p)`` when the recording states no uncertainty.

Cost: one simulation per residual evaluation (a few hundred real-time steps, about 0.3 s
for the paper phantom), 2p + 1 per iteration (p the number of fitted parameters) and 2p at
the end; the tissue model is built once (again only when the modulus changes).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
from scipy.optimize import least_squares

from needlesteer.observations import Observations
from needlesteer.scenario import Scenario, interaction_range
from needlesteer.se3 import FloatArray

if TYPE_CHECKING:
    from needlesteer.simulate import TissueRun
    from needlesteer.tissue.cache import ComplianceCache
    from needlesteer.tissue.model import TissueModel

__all__ = [
    "COLLINEARITY_LIMIT",
    "PARAMETERS",
    "Calibration",
    "FitParameter",
    "Prediction",
    "calibrate",
    "missing_uncertainty",
    "predict",
    "recording_scenario",
    "uncertainty_stated",
]

log = logging.getLogger(__name__)

COLLINEARITY_LIMIT = 15.0  # Brun et al. (2001): above it a parameter set is poorly identifiable


@dataclass(frozen=True)
class FitParameter:
    """A scenario value the calibration can fit.

    Attributes
    ----------
    name : str
        The name ``--fit`` takes.
    field : str
        Where it lives in a scenario file.
    unit : str
    lower, upper : float
        Bounds of the fit.
    nominal : float
        Its scale when the starting value is 0.
    """

    name: str
    field: str
    unit: str
    lower: float
    upper: float
    nominal: float

    def get(self, s: Scenario) -> float:
        """The parameter's value in a scenario."""
        section, key = self.field.split(".")
        return float(getattr(getattr(s, section), key))

    def put(self, s: Scenario, value: float) -> Scenario:
        """A copy of the scenario with the parameter set (friction keeps static/kinetic)."""
        section, key = self.field.split(".")
        changes = {key: float(value)}
        if self.name == "friction":
            ip = s.interaction
            ratio = ip.friction_static_n_per_mm / max(ip.friction_kinetic_n_per_mm, 1e-300)
            changes["friction_static_n_per_mm"] = float(value) * (ratio if ratio > 0 else 1.0)
        return replace(s, **{section: replace(getattr(s, section), **changes)})


def _interaction(name: str, key: str, unit: str, nominal: float) -> FitParameter:
    lo, hi = interaction_range(key)
    return FitParameter(name, f"interaction.{key}", unit, lo, hi, nominal)


PARAMETERS: dict[str, FitParameter] = {
    p.name: p
    for p in (
        FitParameter("curvature", "needle.curvature_per_mm", "1/mm", 0.0, 0.05, 1e-3),
        _interaction("friction", "friction_kinetic_n_per_mm", "N/mm", 0.02),
        _interaction("cutting", "cutting_force_n", "N", 0.5),
        _interaction("puncture", "puncture_force_n", "N", 0.2),
        _interaction("axial-loss", "axial_loss", "", 0.01),
        _interaction("relaxation", "relaxation_fraction", "", 0.3),
        FitParameter("relaxation-time", "interaction.relaxation_time_s", "s", 1e-2, 1e4, 3.0),
        FitParameter("modulus", "tissue.youngs_modulus_kpa", "kPa", 0.1, 1e5, 30.0),
    )
}
"""What ``--fit`` can name. ``friction`` scales the static and kinetic friction together."""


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
    labels : list of (marker, quantity, axis)
        ``quantity`` is ``track``, ``final`` or ``max``; axis ``x`` or ``y``.
    run : TissueRun
    """

    values: FloatArray
    observed: FloatArray
    sigma: FloatArray
    labels: list[tuple[str, str, str]]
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


def _sigmas(obs: Observations) -> tuple[FloatArray, FloatArray, bool]:
    """Per-coordinate sigma for the tracks (N,) and summary entries, and whether known."""
    default = np.nan if obs.sigma_mm is None else obs.sigma_mm
    track = np.where(np.isnan(obs.track_sigma_mm), default, obs.track_sigma_mm)
    summary = np.array(
        [default if e.sigma_mm is None else e.sigma_mm for e in obs.summary.values()]
    )
    both = np.concatenate([track, summary])
    return track, summary, bool(len(both)) and not np.isnan(both).any()


def uncertainty_stated(obs: Observations) -> bool:
    """True when every measurement of the recording has a sigma (its own or the default)."""
    return _sigmas(obs)[2]


def missing_uncertainty(obs: Observations) -> str | None:
    """Why the recording's uncertainties cannot be used (some stated, some not), or None."""
    track, summary, known = _sigmas(obs)
    both = np.concatenate([track, summary])
    if not known and not np.isnan(both).all():
        return (
            f"{obs.name}: some measurements state sigma_mm and others do not: give "
            "[uncertainty] sigma_mm = ... as the default for the rest"
        )
    return None


def predict(scenario: Scenario, obs: Observations, model: TissueModel | None = None) -> Prediction:
    """Execute the recording's plan in the scenario's tissue and read the recorded quantities.

    ``scenario`` should carry the recording's timing (:func:`recording_scenario`).
    """
    from needlesteer.simulate import simulate_in_tissue

    run = simulate_in_tissue(scenario, obs.rotations_rad, obs.base_lengths_mm, model)
    index = {name: k for k, name in enumerate(run.marker_names)}

    def series(name: str) -> FloatArray:
        return run.tip_mm[:, :2] if name == "tip" else run.markers_mm[:, index[name], :2]

    values: list[float] = []
    observed: list[float] = []
    labels: list[tuple[str, str, str]] = []
    track_sigma, summary_sigma, known = _sigmas(obs)
    sigmas: list[float] = []
    names = np.asarray(obs.track_marker, dtype=object)
    for name in obs.markers:
        rows = np.flatnonzero(names == name) if len(names) else np.zeros(0, dtype=np.int64)
        if not len(rows):
            continue
        xy = series(name)
        for axis, a in (("x", 0), ("y", 1)):
            values.extend(np.interp(obs.track_t_s[rows], run.t_s, xy[:, a]))
            observed.extend(obs.track_xy_mm[rows, a])
            sigmas.extend(track_sigma[rows])
            labels.extend((name, "track", axis) for _ in rows)
    for (name, entry), sig in zip(obs.summary.items(), summary_sigma, strict=True):
        xy = series(name)
        if entry.final_mm is not None:
            for axis, a in (("x", 0), ("y", 1)):
                values.append(float(xy[-1, a]))
                observed.append(float(entry.final_mm[a]))
                sigmas.append(float(sig))
                labels.append((name, "final", axis))
        if entry.max_displacement_mm is not None:
            peak = np.abs(xy - xy[0]).max(axis=0)
            for axis, a in (("x", 0), ("y", 1)):
                values.append(float(peak[a]))
                observed.append(float(entry.max_displacement_mm[a]))
                sigmas.append(float(sig))
                labels.append((name, "max", axis))
    sigma = np.asarray(sigmas, dtype=np.float64) if known else np.ones(len(values))
    return Prediction(
        np.asarray(values, dtype=np.float64),
        np.asarray(observed, dtype=np.float64),
        sigma,
        labels,
        run,
    )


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


class _Forward:
    """The residual function: one tissue simulation per recording and call, one model."""

    def __init__(
        self,
        scenario: Scenario,
        recordings: tuple[Observations, ...],
        params: tuple[FitParameter, ...],
        scale: FloatArray,
        progress: Callable[[int, float], None] | None,
        cache: ComplianceCache | None = None,
    ):
        self.cache = cache
        self.bases = [recording_scenario(scenario, obs) for obs in recordings]
        self.recordings = recordings
        self.params = params
        self.scale = scale
        self.progress = progress
        self.calls = 0
        # which residuals are track samples (the others: summary values)
        self.tracks = np.zeros(0, dtype=bool)
        self._model: TissueModel | None = None
        self._modulus = float("nan")

    def scenario_at(self, base: Scenario, values: FloatArray) -> Scenario:
        return _with_values(base, self.params, values)

    def model_for(self, s: Scenario) -> TissueModel:
        from needlesteer.tissue.model import TissueModel

        if self._model is None or s.tissue.youngs_modulus_kpa != self._modulus:
            self._model = TissueModel.from_scenario(s, cache=self.cache)
            self._modulus = s.tissue.youngs_modulus_kpa
        self._model.interaction = s.interaction
        return self._model

    def predict(self, values: FloatArray) -> tuple[Prediction, ...]:
        out = []
        for base, obs in zip(self.bases, self.recordings, strict=True):
            s = self.scenario_at(base, values)
            out.append(predict(s, obs, self.model_for(s)))
        self.tracks = np.array([q == "track" for p in out for _, q, _ in p.labels], dtype=bool)
        self.calls += 1
        if self.progress is not None:
            r = _weighted(out)
            self.progress(self.calls, float(r @ r))
        return tuple(out)

    def __call__(self, z: FloatArray) -> FloatArray:
        return _weighted(self.predict(z * self.scale))


def _with_values(s: Scenario, params: Sequence[FitParameter], values: FloatArray) -> Scenario:
    """The scenario with the parameters set to the values."""
    for p, v in zip(params, values, strict=True):
        s = p.put(s, float(v))
    return s


def _weighted(predictions: Sequence[Prediction]) -> FloatArray:
    """The weighted residuals of every recording, one vector."""
    return np.concatenate([p.residual_mm / p.sigma for p in predictions])


def _jacobian(f: _Forward, z: FloatArray, lo: FloatArray, hi: FloatArray, h: float) -> FloatArray:
    """d residual / d z by central differences with a limiter for events.

    The model has events: a camera sample taken just before the puncture sees the surface
    indented, one just after sees it released, so at that sample a track's residual jumps
    when a parameter moves the puncture across it. A difference across the jump would put
    jump / h into the Jacobian. Where the forward and backward differences of a track
    residual disagree (by more than a tenth), the one smaller in magnitude is kept: the
    jump is on the other side, and it dominates there (a jump of one sigma over a 1 % step
    is a hundred times a typical slope). Summary values (final positions, maxima over the
    insertion) are continuous in the parameters, with kinks where a maximum moves from
    one instant to another: they take the central difference, as do tracks where the two
    sides agree. At a bound the difference is one-sided.
    """
    r0 = f(z)
    cols = []
    for j in range(len(z)):
        step = h * max(1.0, abs(z[j]))
        up, down = z.copy(), z.copy()
        up[j] = min(hi[j], z[j] + step)
        down[j] = max(lo[j], z[j] - step)
        fwd = (f(up) - r0) / (up[j] - z[j]) if up[j] > z[j] else None
        bwd = (r0 - f(down)) / (z[j] - down[j]) if down[j] < z[j] else None
        if fwd is None or bwd is None:
            one = fwd if fwd is not None else bwd
            cols.append(np.zeros_like(r0) if one is None else one)
            continue
        central = 0.5 * (fwd + bwd)
        smaller = np.where(np.abs(fwd) < np.abs(bwd), fwd, bwd)
        agree = np.abs(fwd - bwd) <= 0.1 * np.maximum(np.abs(fwd), np.abs(bwd)) + 1e-12
        cols.append(np.where(agree | ~f.tracks, central, smaller))
    return np.stack(cols, axis=1)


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
    recordings = (observations,) if isinstance(observations, Observations) else tuple(observations)
    names_text = " + ".join(o.name for o in recordings)
    n_values = sum(o.n_values for o in recordings)
    if n_values <= len(params):
        raise ValueError(
            f"{names_text} has {n_values} measured coordinates: more than the "
            f"{len(params)} fitted parameters are needed"
        )
    for obs in recordings:
        problem = missing_uncertainty(obs)
        if problem:
            raise ValueError(problem)
    known_each = [_sigmas(obs)[2] for obs in recordings]
    if len(set(known_each)) > 1:
        raise ValueError(
            f"{names_text}: some recordings state their uncertainty and others do not; "
            "state it in all of them, so that they can be weighed against each other"
        )
    known = known_each[0]
    scale = np.array([abs(v) if v != 0 else p.nominal for p, v in zip(params, x0, strict=True)])
    lo = np.array([p.lower for p in params]) / scale
    hi = np.array([p.upper for p in params]) / scale
    f = _Forward(scenario, recordings, params, scale, progress, cache)
    before = f.predict(x0)
    z0 = np.clip(x0 / scale, lo, hi)
    res = least_squares(
        f,
        z0,
        jac=lambda z: _jacobian(f, z, lo, hi, diff_step),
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
    z = np.asarray(res.x, dtype=np.float64)
    values = z * scale
    after = f.predict(values)
    r = _weighted(after)
    chi2 = float(r @ r)
    J = _jacobian(f, z, lo, hi, diff_step) / scale  # d r / d x
    if cache is not None and f._model is not None:
        cache.store(f._model.fingerprint, f._model.compliance)
    norms = np.linalg.norm(J, axis=0)
    safe = np.where(norms > 0, norms, 1.0)
    _, sv, Vt = np.linalg.svd(J / safe, full_matrices=False)
    weak = [
        {p.name: float(c) for p, c in zip(params, Vt[i], strict=True) if abs(c) > 0.05}
        for i in range(len(sv))
        if sv[i] < 1.0 / COLLINEARITY_LIMIT
    ]
    dof = len(r) - len(params)
    variance = 1.0 if known else chi2 / max(dof, 1)
    std = np.full(len(params), np.inf)
    corr = np.full((len(params), len(params)), np.nan)
    good = sv > 1e-12 * max(sv[0], 1e-300)
    if good.all() and np.all(norms > 0):
        cov_n = (Vt.T / sv**2) @ Vt  # of the normalised parameters x * norms
        cov = cov_n / np.outer(safe, safe) * variance
        std = np.sqrt(np.diag(cov))
        corr = cov / np.outer(std, std)
    at_bounds = [
        p.name
        for p, v in zip(params, values, strict=True)
        if min(v - p.lower, p.upper - v) <= 1e-6 * (p.upper - p.lower)
    ]
    fitted = _with_values(scenario, params, values)
    text = ", ".join(f"{p.name} {v:.4g}" for p, v in zip(params, values, strict=True))
    fitted = replace(
        fitted,
        name=f"{scenario.name}-calibrated",
        description=f"{scenario.description} (calibrated on {names_text}: {text})",
    )
    return Calibration(
        parameters=params,
        start=x0,
        values=values,
        std_errors=std,
        correlation=corr,
        singular_values=sv,
        weak_directions=weak,
        sigma_known=known,
        chi2=chi2,
        recordings=recordings,
        before=before,
        after=after,
        evaluations=f.calls,
        jacobians=int(res.njev or 0) + 1,
        status=str(res.message),
        at_bounds=at_bounds,
        calibrated=fitted,
    )
