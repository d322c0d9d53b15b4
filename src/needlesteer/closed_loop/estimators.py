"""The closed loop's estimators: the needle's parameters and the markers, from noisy frames.

*The needle* (:class:`NeedleFit`): a MAP least-squares fit of five parameters
(:class:`NeedleEstimate`: curvature, bevel offset, torsion lag, axial loss, puncture travel)
to every tip observation so far, with the planner's values as a Gaussian prior. The
kinematics is known up to these few numbers, so a fit over the whole track averages the
noise over every frame and gives the full tip pose (its heading and bevel orientation,
which a filter on positions alone cannot see). A refit is a trust-region least squares
(``scipy.optimize.least_squares``, at most 50 evaluations, warm-started from the last
fit) of ``3 n + 5`` residuals for ``n`` tip frames seen: O(n) per refit.

*The markers* (:class:`MarkerFilter`): the planner's tissue model along the executed
commands predicts each marker; the filter fits one scale ``alpha`` of the predicted
displacements (a softer or slipperier world moves the markers more) over all frames, in
closed form from two running sums (O(m) a frame for m markers), and the remaining offset
as a mean over a sliding window of frames (O(window m) a query):
``x = x0 + alpha (model - x0) + offset``.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field, fields, replace
from typing import ClassVar

import numpy as np
from scipy.optimize import least_squares

from needlesteer.kinematics import pose_at_depth, positions_at_depths
from needlesteer.scenario import Scenario
from needlesteer.se3 import FloatArray
from needlesteer.tissue.model import TissueModel

__all__ = ["MarkerFilter", "NeedleEstimate", "NeedleFit"]


@dataclass(frozen=True)
class NeedleEstimate:
    """The needle's fitted parameters, by name.

    The optimiser works on a vector of these five numbers in the order of the fields;
    :meth:`to_vector` and :meth:`from_vector` are the one place that order is used.

    Attributes
    ----------
    curvature_per_mm : float
        Curvature of the needle's arcs, 1/mm.
    bevel_offset_rad : float
        Constant offset of the tip's bevel angle from the base's, rad.
    torsion_lag : float
        Fraction of every commanded turn the tip misses (the tip turns ``(1 - lag) phi``).
    axial_loss : float
        Fraction of the base travel past the puncture the tip does not advance.
    puncture_mm : float
        Base travel before the tip cuts in, mm.

    Examples
    --------
    >>> e = NeedleEstimate(0.0005, 0.0, 0.1, 0.01, 1.2)
    >>> NeedleEstimate.from_vector(e.to_vector()) == e
    True
    >>> round(e.base_for_tip_arc(e.tip_arc_mm(np.array([31.2]))[0]), 9)
    31.2
    """

    curvature_per_mm: float
    bevel_offset_rad: float
    torsion_lag: float
    axial_loss: float
    puncture_mm: float

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """The parameters' names in the optimiser's order."""
        return tuple(f.name for f in fields(cls))

    def to_vector(self) -> FloatArray:
        """The optimiser's vector, shape (5,), in the order of :meth:`names`."""
        return np.array([getattr(self, name) for name in self.names()], dtype=np.float64)

    @classmethod
    def from_vector(cls, x: FloatArray) -> NeedleEstimate:
        """The estimate of an optimiser's vector ``x``, shape (5,)."""
        return cls(*(float(v) for v in x))

    def is_finite(self) -> bool:
        """Whether every parameter is a finite number."""
        return bool(np.all(np.isfinite(self.to_vector())))

    def tip_arc_mm(self, base_mm: FloatArray) -> FloatArray:
        """Tip arcs (mm) inside the tissue for base travels ``base_mm`` (mm), any shape.

        The formula of :func:`needlesteer.tissue.model.tip_arc_for_base` with the fitted
        puncture and axial loss in place of the model's (that function reads a
        :class:`~needlesteer.tissue.model.TissueModel`, so it cannot take fitted values).
        """
        return np.maximum(0.0, (base_mm - self.puncture_mm) * (1.0 - self.axial_loss))

    def base_for_tip_arc(self, arc_mm: float) -> float:
        """Base travel (mm) that puts the tip at arc ``arc_mm`` (mm): the inverse.

        The formula of :func:`needlesteer.tissue.travel.base_for_tip_arc` with
        the fitted puncture and axial loss (that function reads a tissue model's).
        """
        return float(self.puncture_mm + arc_mm / (1.0 - self.axial_loss))


@dataclass
class NeedleFit:
    """MAP fit of the needle's parameters to the tip observations (see the module docstring).

    Parameters
    ----------
    T0 : FloatArray
        The entry frame, (4, 4).
    prior : NeedleEstimate
        The prior's mean: the planner's values.
    prior_sigma : NeedleEstimate
        The prior's standard deviation of each parameter, in its unit.
    noise_mm : float
        The tracker's noise per coordinate, mm (the residuals' weight).
    """

    T0: FloatArray
    prior: NeedleEstimate
    prior_sigma: NeedleEstimate
    noise_mm: float
    estimate: NeedleEstimate = field(init=False)
    """The current fit (the prior before the first)."""
    _bases: list[float] = field(default_factory=list)
    _tips: list[FloatArray] = field(default_factory=list)
    _turns: list[float] = field(default_factory=list)  # commanded
    _turn_bases: list[float] = field(default_factory=list)
    _spins: list[float] = field(default_factory=list)  # each segment's spinning share

    NAMES: ClassVar[tuple[str, ...]] = NeedleEstimate.names()

    def __post_init__(self) -> None:
        self.estimate = self.prior

    @classmethod
    def for_scenario(cls, s: Scenario, model: TissueModel, noise_mm: float) -> NeedleFit:
        """Prior: the planner's values; spreads wide enough for a +-30 % world."""
        k, a = s.needle.curvature_per_mm, s.interaction.axial_loss
        prior = NeedleEstimate(k, 0.0, 0.0, a, model.puncture_base_mm)
        sigma = NeedleEstimate(0.3 * k, float(np.radians(5.0)), 0.2, 0.5 * a + 0.005, 1.0)
        return cls(s.entry.pose(), prior, sigma, max(noise_mm, 0.02))

    def turned(self, commanded_rad: float, base_mm: float, spin: float = 0.0) -> None:
        """The base turned by ``commanded_rad`` at base travel ``base_mm``, the segment
        from there spun over the share ``spin`` of its length (:mod:`needlesteer.duty_cycle`:
        it bends at ``(1 - spin)`` times the fitted curvature)."""
        self._turns.append(float(commanded_rad))
        self._turn_bases.append(float(base_mm))
        self._spins.append(float(spin))

    def bends(self, e: NeedleEstimate | None = None) -> float | FloatArray:
        """Each segment's curvature (1/mm) under ``e``: the fitted one, less its spin (one
        number where none spins)."""
        e = self.estimate if e is None else e
        if not any(self._spins):
            return e.curvature_per_mm
        return e.curvature_per_mm * (1.0 - np.asarray(self._spins, dtype=np.float64))

    def add(self, base_mm: float, tip_mm: FloatArray) -> None:
        """One tip observation, shape (3,) in mm (NaN where unseen), at base travel ``base_mm``."""
        self._bases.append(float(base_mm))
        self._tips.append(np.asarray(tip_mm, dtype=np.float64))

    @property
    def n_frames(self) -> int:
        """Tip observations so far."""
        return len(self._tips)

    def segments(self, e: NeedleEstimate | None = None) -> tuple[FloatArray, FloatArray]:
        """The tip's turns (rad) and segment arcs (mm) under ``e`` (the last one open)."""
        e = self.estimate if e is None else e
        turns = (1.0 - e.torsion_lag) * np.asarray(self._turns)
        if len(turns):
            turns[0] += e.bevel_offset_rad
        starts = e.tip_arc_mm(np.asarray(self._turn_bases))
        ends = np.append(starts[1:], starts[-1] + 1000.0) if len(starts) else np.zeros(0)
        return turns, np.maximum(ends - starts, 1e-9)

    def _predict(self, e: NeedleEstimate, bases: FloatArray) -> FloatArray:
        turns, arcs = self.segments(e)
        return positions_at_depths(self.T0, turns, arcs, self.bends(e), e.tip_arc_mm(bases))

    def fit(self) -> NeedleEstimate:
        """Refit to every observation so far (warm-started); returns the estimate."""
        if not self._tips or not self._turns:
            return self.estimate
        bases = np.asarray(self._bases)
        tips = np.asarray(self._tips)
        prior = self.prior.to_vector()
        scale = self.prior_sigma.to_vector()

        seen = np.isfinite(tips)  # a tracker may see only some coordinates
        tips = np.where(seen, tips, 0.0)

        def residual(z: FloatArray) -> FloatArray:
            e = NeedleEstimate.from_vector(prior + z * scale)
            r = np.where(seen, self._predict(e, bases) - tips, 0.0).ravel() / self.noise_mm
            return np.concatenate([r, z])

        z0 = (self.estimate.to_vector() - prior) / scale
        sol = least_squares(residual, z0, method="trf", x_scale=1.0, max_nfev=50)
        fitted = NeedleEstimate.from_vector(prior + sol.x * scale)
        fitted = replace(
            fitted,
            torsion_lag=float(np.clip(fitted.torsion_lag, -0.9, 0.9)),
            axial_loss=float(np.clip(fitted.axial_loss, 0.0, 0.5)),
        )
        if fitted.is_finite():
            self.estimate = fitted
        return self.estimate

    def tip_arc(self, base_mm: float) -> float:
        """Estimated tip arc (mm) at a base travel (mm)."""
        return float(self.estimate.tip_arc_mm(np.array([base_mm]))[0])

    def pose(self, base_mm: float) -> FloatArray:
        """Estimated tip frame (4, 4) at a base travel (mm)."""
        turns, arcs = self.segments()
        s = float(np.clip(self.tip_arc(base_mm), 0.0, arcs.sum()))
        return pose_at_depth(self.T0, turns, arcs, self.bends(), s)

    def base_for_arc(self, arc_mm: float) -> float:
        """Base travel (mm) that puts the tip at arc ``arc_mm`` (mm) under the estimates."""
        return self.estimate.base_for_tip_arc(arc_mm)


class MarkerFilter:
    """Markers from noisy frames and the tissue model: scale fit plus windowed offset.

    Parameters
    ----------
    rest_mm : FloatArray
        The markers at rest, (m, 3) in mm.
    noise_mm : float
        The tracker's noise per coordinate, mm.
    window : int
        Frames the offset is averaged over.
    alpha_sigma : float
        The prior's spread of the scale (its mean is 1).
    """

    def __init__(
        self, rest_mm: FloatArray, noise_mm: float, window: int = 24, alpha_sigma: float = 0.3
    ):
        self.x0 = np.asarray(rest_mm, dtype=np.float64)
        self.var = max(noise_mm, 0.02) ** 2
        self.window = window
        self._num = 1.0 / alpha_sigma**2  # prior alpha = 1
        self._den = 1.0 / alpha_sigma**2
        self._recent: deque[tuple[FloatArray, FloatArray]] = deque(maxlen=window)

    @property
    def alpha(self) -> float:
        """Scale of the model's displacements that fits the frames seen."""
        return self._num / self._den

    def add(self, observed_mm: FloatArray, model_mm: FloatArray) -> None:
        """One frame: observed markers (m, 3) (NaN rows unseen) and the model's markers then."""
        seen = np.all(np.isfinite(observed_mm[:, :2]), axis=1)
        if not seen.any():
            return
        d_obs = (observed_mm[seen] - self.x0[seen])[:, :2]
        d_mod = (model_mm[seen] - self.x0[seen])[:, :2]
        self._num += float(np.sum(d_obs * d_mod)) / self.var
        self._den += float(np.sum(d_mod * d_mod)) / self.var
        self._recent.append((np.asarray(observed_mm, dtype=np.float64), model_mm.copy()))

    def offset(self) -> FloatArray:
        """Mean of observed - scaled model over the window, per marker (0 when unseen)."""
        if not self._recent:
            return np.zeros_like(self.x0)
        a = self.alpha
        diffs = np.stack([o - (self.x0 + a * (m - self.x0)) for o, m in self._recent])
        seen = np.isfinite(diffs)
        count = seen.sum(axis=0)
        total = np.where(seen, diffs, 0.0).sum(axis=0)
        return np.where(count > 0, total / np.maximum(count, 1), 0.0)

    def estimate(self, model_mm: FloatArray) -> FloatArray:
        """The markers now (m, 3), given the model's markers now (m, 3)."""
        return self.x0 + self.alpha * (model_mm - self.x0) + self.offset()
