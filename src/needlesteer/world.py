"""Worlds that differ from the planner's model: where a plan is executed to test it honestly.

A plan executed in the very model it was planned with only shows consistency. A *world* is
a scenario whose physical parameters differ from the planner's: set in a TOML overlay (a
partial scenario, e.g. ``[needle] curvature_per_mm = 5e-4``), or drawn at random within
plus or minus a fraction of the planner's values:

- ``needle.curvature_per_mm``, ``tissue.youngs_modulus_kpa``, the friction
  (``interaction.friction_static_n_per_mm`` and ``friction_kinetic_n_per_mm`` by one factor)
  and ``interaction.axial_loss``, each by an independent factor uniform in [1 - f, 1 + f].

Randomness is explicit: the caller passes a ``numpy.random.Generator`` (four uniform draws
per world, in the order of :data:`PERTURBED`). The draw is the uncertainty sampler's
(:meth:`needlesteer.uncertainty.Uncertainty.perturbation`), the one every study draws from.
An overlay is merged into the scenario's table and validated as a whole scenario
(:func:`needlesteer.scenario.scenario_from_dict`), so a world is as valid as a file; both
cost one pass over the table.
"""

from __future__ import annotations

import tomllib
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from needlesteer.scenario import Scenario, ScenarioError, scenario_from_dict, scenario_to_dict
from needlesteer.uncertainty import Uncertainty

__all__ = ["PERTURBED", "perturbed_world", "scaled_world", "world_from_file"]

PERTURBED = ("curvature", "modulus", "friction", "axial_loss")
"""What :func:`perturbed_world` draws."""


def perturbed_world(
    scenario: Scenario, fraction: float, rng: np.random.Generator
) -> tuple[Scenario, dict[str, float]]:
    """The scenario with its physical parameters each scaled by a factor in [1 - f, 1 + f].

    Returns the world and the factors drawn (name to factor).

    Examples
    --------
    >>> from needlesteer.scenario import load_scenario
    >>> s = load_scenario("paper-phantom")
    >>> w, factors = perturbed_world(s, 0.3, np.random.default_rng(1))
    >>> sorted(factors) == sorted(PERTURBED), all(0.7 <= f <= 1.3 for f in factors.values())
    (True, True)
    """
    if not 0.0 <= fraction < 1.0:
        raise ValueError(f"perturbation {fraction:g} is not allowed: must be 0 <= f < 1")
    world, drawn = Uncertainty.perturbation(fraction).world(scenario, rng)
    return world, {name: drawn[_SAMPLER_NAME.get(name, name)] for name in PERTURBED}


_SAMPLER_NAME = {"axial_loss": "axial-loss"}  # the sampler's (and calibration's) names


def scaled_world(scenario: Scenario, factors: dict[str, float]) -> Scenario:
    """The scenario with the parameters of :data:`PERTURBED` scaled by the given factors
    (each held within its parameter's bounds: :data:`needlesteer.uncertainty.UNCERTAIN`)."""
    drawn = {_SAMPLER_NAME.get(name, name): factors[name] for name in PERTURBED}
    return Uncertainty.perturbation(0.0).apply(scenario, drawn)


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``base`` with ``over``'s keys, tables merged key by key, anything else replaced."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def world_from_file(scenario: Scenario, path: Path) -> Scenario:
    """The scenario with a TOML overlay of some of its fields, validated like a scenario.

    Raises
    ------
    ScenarioError
        An unreadable file, malformed TOML, or an invalid field (named, with its value).
    """
    try:
        overlay = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError([f"--world {str(path)!r}: cannot read the file ({exc})"]) from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError([f"--world {Path(path).name}: malformed TOML: {exc}"]) from None
    data = _merge(scenario_to_dict(scenario), overlay)
    world = scenario_from_dict(data, source=Path(path).name)
    return replace(world, mesh=replace(world.mesh, file=scenario.mesh.file))
