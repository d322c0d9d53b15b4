"""The residual function of a calibration and its finite-difference Jacobian.

:class:`ForwardModel` maps the scaled parameters ``z = x / scale`` (p,) to the weighted
residuals of every recording (n,): one tissue simulation per recording and call, all in
one tissue model that is rebuilt only when the modulus changes (its interaction
parameters are set in place). :func:`jacobian` differences it column by column, 2p
evaluations, with a limiter for the model's events (see its docstring).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from needlesteer.calibration.prediction import (
    Prediction,
    predict,
    recording_scenario,
    weighted_residuals,
)
from needlesteer.observations import Observations
from needlesteer.parameters import FitParameter, with_values
from needlesteer.scenario import Scenario
from needlesteer.se3 import FloatArray

if TYPE_CHECKING:
    from needlesteer.tissue.cache import ComplianceCache
    from needlesteer.tissue.model import TissueModel

__all__ = ["ForwardModel", "jacobian"]


class ForwardModel:
    """The residual function: one tissue simulation per recording and call, one model.

    Parameters
    ----------
    scenario : Scenario
        The scenario whose parameters are fitted (its timing replaced by each recording's).
    recordings : tuple of Observations
    params : tuple of FitParameter
    scale : ndarray, shape (p,)
        The fit works in ``z = x / scale``.
    progress : callable(evaluation, chi2), optional
        Called after every evaluation.
    cache : ComplianceCache, optional
        Where a tissue model's compliance is read from.
    """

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
        """``base`` with the fitted parameters at ``values`` (p,), in their units."""
        return with_values(base, self.params, values)

    def model_for(self, s: Scenario) -> TissueModel:
        """The tissue model of ``s``: rebuilt only when the modulus changed."""
        from needlesteer.tissue.model import TissueModel

        if self._model is None or s.tissue.youngs_modulus_kpa != self._modulus:
            self._model = TissueModel.from_scenario(s, cache=self.cache)
            self._modulus = s.tissue.youngs_modulus_kpa
        self._model.interaction = s.interaction
        return self._model

    def predict(self, values: FloatArray) -> tuple[Prediction, ...]:
        """Every recording predicted at ``values`` (p,), in the parameters' units."""
        out = []
        for base, obs in zip(self.bases, self.recordings, strict=True):
            s = self.scenario_at(base, values)
            out.append(predict(s, obs, self.model_for(s)))
        self.tracks = np.array([q == "track" for p in out for _, q, _ in p.labels], dtype=bool)
        self.calls += 1
        if self.progress is not None:
            r = weighted_residuals(out)
            self.progress(self.calls, float(r @ r))
        return tuple(out)

    def store_compliance(self, cache: ComplianceCache) -> None:
        """Write the last tissue model's compliance to ``cache`` (nothing if none was built)."""
        if self._model is not None:
            cache.store(self._model.fingerprint, self._model.compliance)

    def __call__(self, z: FloatArray) -> FloatArray:
        """The weighted residuals at the scaled parameters ``z`` (p,)."""
        return weighted_residuals(self.predict(z * self.scale))


def jacobian(
    f: ForwardModel, z: FloatArray, lo: FloatArray, hi: FloatArray, h: float
) -> FloatArray:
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
