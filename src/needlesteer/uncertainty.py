"""Uncertain parameters: their distributions and the one seeded sampler every study draws from.

A plan is made in one model; the tissue and the needle are known only to within the
calibration's standard errors. An :class:`Uncertainty` says how the physical parameters
(:data:`UNCERTAIN`: the calibration's fittable ones, :data:`needlesteer.parameters.PARAMETERS`,
and the tissue's Poisson ratio) are distributed, each one:

- ``uniform`` on ``[low, high]``, or ``normal`` with a ``mean`` and a standard deviation
  ``sd``;
- of the value itself, or (``relative``) of a factor on the scenario's value, so that one
  distribution fits any scenario (``+-30 %``: uniform factors on ``[0.7, 1.3]``).

Normal parameters may be correlated (a calibration's correlation matrix,
:meth:`Uncertainty.from_calibration`): they are drawn jointly, ``mean + L z`` with ``L`` the
Cholesky factor of their covariance and ``z`` standard normal. A draw outside the
parameter's physical bounds is drawn again (the distribution truncated to them), so every
world is a valid scenario.

:meth:`Uncertainty.draw` takes the caller's ``numpy.random.Generator`` and draws in a fixed
order (first the normals' ``z``, as one vector, then each uniform in the order of
``names``): the same generator state gives the same worlds on any machine. A draw is the
numbers the distributions are of (a factor for a relative parameter, a value otherwise);
:meth:`Uncertainty.apply` puts them in a scenario and :meth:`Uncertainty.values` says the
parameters' values.
:meth:`Uncertainty.perturbation` is ``--perturb F``: the four uniform factors of
:data:`needlesteer.world.PERTURBED`, drawn exactly as :func:`needlesteer.world.perturbed_world`
draws them (which uses it). Cost: O(p^2) a draw for p parameters, after one O(p^3) Cholesky
factorisation.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np

from needlesteer.errors import NeedlesteerInputError
from needlesteer.parameters import PARAMETERS, FitParameter
from needlesteer.scenario import Scenario
from needlesteer.se3 import FloatArray

__all__ = ["UNCERTAIN", "Distribution", "Uncertainty", "UncertaintyError"]

UNCERTAIN: dict[str, FitParameter] = {
    **PARAMETERS,
    "poisson": FitParameter("poisson", "tissue.poisson_ratio", "", 0.0, 0.4999, 0.45),
    "bevel-offset": FitParameter("bevel-offset", "needle.bevel_offset_deg", "deg", -180, 180, 1),
    "torsion-lag": FitParameter("torsion-lag", "needle.torsion_lag", "", 0.0, 0.99, 0.05),
}
"""The parameters an :class:`Uncertainty` may draw: the calibration's, Poisson's ratio, and
the needle's bevel offset and torsion lag (:class:`needlesteer.scenario.Needle`; 0 in the
planner's model, so they are drawn as values, not as factors)."""

_ABSOLUTE = ("bevel-offset", "torsion-lag")  # 0 nominally: a factor on them would be 0

_MAX_TRIES = 1000  # redraws of a value outside its parameter's bounds


class UncertaintyError(NeedlesteerInputError):
    """An uncertainty that cannot be used; ``problems`` holds one line per problem."""

    def __init__(self, problems: list[str]):
        self.problems = list(problems)
        super().__init__("\n".join(self.problems))


@dataclass(frozen=True)
class Distribution:
    """One parameter's distribution.

    Attributes
    ----------
    kind : {"uniform", "normal"}
    a, b : float
        ``uniform``: the bounds ``low, high``; ``normal``: ``mean, sd``.
    relative : bool
        Of a factor on the scenario's value (True), or of the value itself.
    """

    kind: Literal["uniform", "normal"]
    a: float
    b: float
    relative: bool = False

    def problems(self, name: str) -> list[str]:
        """What is wrong with it, one line each (none: it can be drawn)."""
        if self.kind not in ("uniform", "normal"):
            return [f"uncertainty {name}: kind {self.kind!r} is not allowed: uniform or normal"]
        if not (math.isfinite(self.a) and math.isfinite(self.b)):
            return [f"uncertainty {name}: {self.a!r}, {self.b!r} must be finite numbers"]
        if self.kind == "uniform" and self.a > self.b:
            return [f"uncertainty {name}: low {self.a:g} is above high {self.b:g}"]
        if self.kind == "normal" and self.b < 0.0:
            return [
                f"uncertainty {name}: sd {self.b:g} is negative: a standard deviation is 0 or more"
            ]
        return []


@dataclass(frozen=True)
class Uncertainty:
    """The distributions of the uncertain parameters and their correlation.

    Parameters
    ----------
    distributions : mapping of str to Distribution
        By parameter name (:data:`UNCERTAIN`), in the order they are drawn.
    correlation : array_like, shape (p, p), optional
        Between the parameters, in that order; only normal parameters may correlate.

    Raises
    ------
    UncertaintyError
        A name that is not a parameter, a negative standard deviation, bounds the wrong
        way round, or a correlation that is not one (symmetric, unit diagonal, positive
        semi-definite, within [-1, 1]).

    Examples
    --------
    >>> from needlesteer.scenario import load_scenario
    >>> u = Uncertainty.perturbation(0.3)
    >>> world, drawn = u.world(load_scenario("paper-phantom"), np.random.default_rng(1))
    >>> sorted(drawn), all(0.7 <= f <= 1.3 for f in drawn.values())
    (['axial-loss', 'curvature', 'friction', 'modulus'], True)
    """

    distributions: Mapping[str, Distribution]
    correlation: FloatArray | None = None
    _factor: FloatArray | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "distributions", dict(self.distributions))
        problems = []
        for name, d in self.distributions.items():
            if name not in UNCERTAIN:
                problems.append(
                    f"uncertainty: {name!r} is not a parameter; allowed: {', '.join(UNCERTAIN)}"
                )
            problems += d.problems(name)
            if name in _ABSOLUTE and d.relative:
                problems.append(
                    f"uncertainty {name}: relative is not allowed (its value is 0 in the "
                    "planner's model): give its distribution as values"
                )
        if self.correlation is not None:
            problems += self._correlation_problems(np.asarray(self.correlation, dtype=float))
        if problems:
            raise UncertaintyError(problems)
        object.__setattr__(self, "_factor", self._cholesky())

    @property
    def names(self) -> tuple[str, ...]:
        """The parameters, in the order they are drawn."""
        return tuple(self.distributions)

    def _normals(self) -> list[int]:
        return [i for i, d in enumerate(self.distributions.values()) if d.kind == "normal"]

    def _correlation_problems(self, c: FloatArray) -> list[str]:
        p = len(self.distributions)
        if c.shape != (p, p) or not np.all(np.isfinite(c)):
            return [f"uncertainty: the correlation must be {p} x {p} finite numbers"]
        if not np.allclose(c, c.T, atol=1e-9) or not np.allclose(np.diag(c), 1.0, atol=1e-9):
            return ["uncertainty: the correlation must be symmetric with a unit diagonal"]
        if np.any(np.abs(c) > 1.0 + 1e-9):
            return ["uncertainty: a correlation is outside [-1, 1]"]
        if float(np.linalg.eigvalsh(c).min()) < -1e-9:
            return ["uncertainty: the correlation is not positive semi-definite"]
        normal = set(self._normals())
        off = [
            (self.names[i], self.names[j])
            for i in range(p)
            for j in range(i + 1, p)
            if abs(c[i, j]) > 1e-12 and not (i in normal and j in normal)
        ]
        if off:
            return [
                f"uncertainty: {off[0][0]} and {off[0][1]} are correlated, but only normal "
                "parameters may be"
            ]
        return []

    def _cholesky(self) -> FloatArray:
        """The normals' covariance factor L (q, q): sd_i sd_j corr_ij = (L L^T)_ij."""
        idx = self._normals()
        sd = np.array([list(self.distributions.values())[i].b for i in idx])
        corr = np.eye(len(idx))
        if self.correlation is not None:
            corr = np.asarray(self.correlation, dtype=float)[np.ix_(idx, idx)]
        cov = sd[:, None] * corr * sd[None, :]
        # a semi-definite covariance (a parameter fixed, or two moving as one): the
        # eigen-factor, which always exists, in place of Cholesky's
        w, v = np.linalg.eigh(cov)
        return np.asarray(v * np.sqrt(np.clip(w, 0.0, None)), dtype=np.float64)

    def draw(self, scenario: Scenario, rng: np.random.Generator) -> dict[str, float]:
        """One draw, by name: a factor for a relative parameter, a value (in its unit)
        otherwise (module docstring); within the parameters' bounds."""
        dists = list(self.distributions.values())
        idx = self._normals()
        assert self._factor is not None
        out: dict[str, float] = {}
        for _ in range(_MAX_TRIES):
            z = self._factor @ rng.standard_normal(len(idx)) if idx else np.zeros(0)
            drawn = {self.names[i]: dists[i].a + float(z[k]) for k, i in enumerate(idx)}
            if all(self._inside(scenario, n, x) for n, x in drawn.items()):
                out.update(drawn)
                break
        else:
            raise UncertaintyError(
                [f"uncertainty: no draw of {', '.join(self.names[i] for i in idx)} within "
                 f"their bounds in {_MAX_TRIES} tries"]
            )  # fmt: skip
        for i, d in enumerate(dists):
            if d.kind == "uniform":
                out[self.names[i]] = self._uniform(scenario, self.names[i], d, rng)
        return {n: out[n] for n in self.names}

    def _uniform(
        self, scenario: Scenario, name: str, d: Distribution, rng: np.random.Generator
    ) -> float:
        for _ in range(_MAX_TRIES):
            x = float(rng.uniform(d.a, d.b))
            # a relative uniform is held at the bound instead (--perturb's worlds are)
            if d.relative or self._inside(scenario, name, x):
                return x
        raise UncertaintyError(
            [f"uncertainty {name}: no draw in [{d.a:g}, {d.b:g}] within its bounds "
             f"[{UNCERTAIN[name].lower:g}, {UNCERTAIN[name].upper:g}]"]
        )  # fmt: skip

    def values(self, scenario: Scenario, drawn: Mapping[str, float]) -> dict[str, float]:
        """The parameters' values (in their units) of a draw in ``scenario``."""
        return {n: self._value(scenario, n, x) for n, x in drawn.items()}

    def _value(self, scenario: Scenario, name: str, x: float) -> float:
        return UNCERTAIN[name].get(scenario) * x if self.distributions[name].relative else x

    def _inside(self, scenario: Scenario, name: str, x: float) -> bool:
        p = UNCERTAIN[name]
        return p.lower <= self._value(scenario, name, x) <= p.upper

    def world(
        self, scenario: Scenario, rng: np.random.Generator
    ) -> tuple[Scenario, dict[str, float]]:
        """One drawn world: the scenario with a draw put in, and the draw by name."""
        drawn = self.draw(scenario, rng)
        return self.apply(scenario, drawn), drawn

    def apply(self, scenario: Scenario, drawn: Mapping[str, float]) -> Scenario:
        """The scenario with a draw put in: a relative parameter's factor scales every
        field it stands for (a value beyond the parameter's bounds held at them; friction's
        static and kinetic by one factor, as drawn), an absolute one's value replaces it."""
        s = scenario
        for name, x in drawn.items():
            p = UNCERTAIN[name]
            s = _scaled(s, name, x, p) if self.distributions[name].relative else p.put(s, x)
        return s

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> Uncertainty | None:
        """The scenario's own ``[uncertainty]`` table (None where it has none)."""
        if not scenario.uncertainty:
            return None
        own = scenario.uncertainty
        return cls({p.name: Distribution(p.kind, p.a, p.b, p.relative) for p in own})

    @classmethod
    def perturbation(cls, fraction: float) -> Uncertainty:
        """``--perturb F``: curvature, modulus, friction and axial loss each by a uniform
        factor in ``[1 - F, 1 + F]``, in that order."""
        if not 0.0 <= fraction < 1.0:
            raise UncertaintyError(
                [f"perturbation {fraction:g} is not allowed: must be 0 <= f < 1"]
            )
        d = Distribution("uniform", 1.0 - fraction, 1.0 + fraction, relative=True)
        return cls({n: d for n in ("curvature", "modulus", "friction", "axial-loss")})

    @classmethod
    def from_calibration(
        cls, calibration: Mapping[str, Any], names: Sequence[str] | None = None
    ) -> Uncertainty:
        """Normal distributions at a calibration's fitted values with its standard errors
        and correlation (``calibration.json``'s ``parameters`` and ``correlation``), of
        ``names`` (all its parameters by default). A parameter the data did not determine
        (its standard error ``null``) is refused: give it bounds instead."""
        params = list(calibration.get("parameters", []))
        given = [p["name"] for p in params]
        names = list(names) if names is not None else given
        missing = [n for n in names if n not in given]
        if missing:
            raise UncertaintyError(
                [f"uncertainty: {', '.join(missing)} not in the calibration (it fitted "
                 f"{', '.join(given) or 'nothing'})"]
            )  # fmt: skip
        undetermined = [p["name"] for p in params if p["name"] in names and p["std_error"] is None]
        if undetermined:
            raise UncertaintyError(
                [f"uncertainty: the calibration did not determine {', '.join(undetermined)} "
                 "(standard error null): state its bounds instead"]
            )  # fmt: skip
        at = [given.index(n) for n in names]
        dists = {
            n: Distribution("normal", float(params[i]["value"]), float(params[i]["std_error"]))
            for n, i in zip(names, at, strict=True)
        }
        corr = np.asarray(calibration["correlation"], dtype=float)[np.ix_(at, at)]
        return cls(dists, corr)


def _scaled(s: Scenario, name: str, factor: float, p: FitParameter) -> Scenario:
    """The scenario with a parameter's fields scaled by ``factor`` (held at its bound)."""
    if name == "friction":
        ip = s.interaction
        return replace(
            s,
            interaction=replace(
                ip,
                friction_static_n_per_mm=ip.friction_static_n_per_mm * factor,
                friction_kinetic_n_per_mm=ip.friction_kinetic_n_per_mm * factor,
            ),
        )
    section, key = p.field.split(".")
    value = min(p.upper, max(p.lower, float(getattr(getattr(s, section), key)) * factor))
    return replace(s, **{section: replace(getattr(s, section), **{key: value})})
