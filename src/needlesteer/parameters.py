"""The scenario's physical parameters a calibration fits and a study draws: where each lives,
its unit, bounds and scale.

A :class:`FitParameter` reads its value from a scenario and writes it into a copy (O(1));
:data:`PARAMETERS` names them as ``needlesteer calibrate --fit`` takes them. The bounds of
the interaction parameters are the scenario's own allowed ranges
(:func:`needlesteer.scenario.interaction_range`), so a fitted value is always one a
scenario file may hold.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

from needlesteer.scenario import Scenario, interaction_range
from needlesteer.se3 import FloatArray

__all__ = ["PARAMETERS", "FitParameter", "with_values"]


@dataclass(frozen=True)
class FitParameter:
    """A scenario value the calibration can fit.

    Attributes
    ----------
    name : str
        The name ``--fit`` takes.
    field : str
        Where it lives in a scenario file (``section.key``).
    unit : str
    lower, upper : float
        Bounds of the fit, in ``unit``.
    nominal : float
        Its scale when the starting value is 0, in ``unit``.
    """

    name: str
    field: str
    unit: str
    lower: float
    upper: float
    nominal: float

    def get(self, s: Scenario) -> float:
        """The parameter's value in a scenario.

        >>> from needlesteer.scenario import load_scenario
        >>> PARAMETERS["cutting"].get(load_scenario("paper-phantom"))
        0.483
        """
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


def with_values(s: Scenario, params: Sequence[FitParameter], values: FloatArray) -> Scenario:
    """The scenario with the parameters set to the values (p,), in their units."""
    for p, v in zip(params, values, strict=True):
        s = p.put(s, float(v))
    return s
