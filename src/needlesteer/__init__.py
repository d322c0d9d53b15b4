"""needlesteer: plan and simulate bevel-tip flexible needle insertion into deforming soft tissue.

The handful of things a notebook needs, importable from here:

>>> import needlesteer as ns
>>> s = ns.load_scenario("paper-phantom")
>>> plan = ns.plan_static(s)
>>> plan.status
'reached'

- scenarios: :func:`load_scenario`, :func:`save_scenario`, :class:`Scenario`,
  :func:`builtin_scenarios`;
- planning: :func:`plan_static` (the tissue held still), :func:`plan_dynamic` (aiming where
  the tissue model moves the target), :func:`plan_rrt` (RRT or AO-RRT on OMPL, by
  :class:`SamplingSettings`), :func:`evaluate_plan`, :class:`PlanResult`;
- the tissue: :class:`TissueModel` (built once per tissue, reused),
  :func:`simulate_in_tissue` (a plan inserted at the scenario's speed, with its pauses and
  hold), :func:`base_for_tip_arc` (the base travel that puts the tip at a given arc length:
  a dynamic plan's depths are the tip's, the linear stage is commanded the base's);
- calibration: :func:`load_observations`, :func:`calibrate`;
- the closed loop: :func:`run_closed_loop`, :func:`run_open_loop`;
- figures (matplotlib): :func:`plan_figure`, :func:`markers_figure`, each returning a
  ``Figure`` and saving only when given a path.

Each name is imported on first use, so ``import needlesteer`` stays cheap (no scipy, no
matplotlib until they are needed). Units: mm, s, N; radians inside the code, degrees only in
files and on the command line.
"""

from __future__ import annotations

import importlib
from importlib.metadata import PackageNotFoundError, version
from typing import TYPE_CHECKING, Any

try:
    __version__ = version("needlesteer")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0+unknown"

# public name -> (module, name in that module)
_API: dict[str, tuple[str, str]] = {
    "Scenario": ("needlesteer.scenario", "Scenario"),
    "ScenarioError": ("needlesteer.scenario", "ScenarioError"),
    "builtin_scenarios": ("needlesteer.scenario", "builtin_scenarios"),
    "load_scenario": ("needlesteer.scenario", "load_scenario"),
    "save_scenario": ("needlesteer.scenario", "save_scenario"),
    "PlanResult": ("needlesteer.planning", "PlanResult"),
    "evaluate_plan": ("needlesteer.planning", "evaluate_plan"),
    "plan_static": ("needlesteer.planning", "plan_static"),
    "plan_dynamic": ("needlesteer.planning.rolling", "plan_dynamic"),
    "plan_rrt": ("needlesteer.planning.sampling_tissue", "plan_rrt"),
    "SamplingSettings": ("needlesteer.planning.sampling", "SamplingSettings"),
    "TissueModel": ("needlesteer.tissue.model", "TissueModel"),
    "simulate_in_tissue": ("needlesteer.simulate", "simulate_in_tissue"),
    "base_for_tip_arc": ("needlesteer.tissue.travel", "base_for_tip_arc"),
    "load_observations": ("needlesteer.observations", "load_observations"),
    "calibrate": ("needlesteer.calibration", "calibrate"),
    "run_closed_loop": ("needlesteer.closed_loop", "run_closed_loop"),
    "run_open_loop": ("needlesteer.closed_loop", "run_open_loop"),
    "plan_figure": ("needlesteer.plot", "plan_figure"),
    "markers_figure": ("needlesteer.plot", "markers_figure"),
}

__all__ = [
    "PlanResult",
    "SamplingSettings",
    "Scenario",
    "ScenarioError",
    "TissueModel",
    "__version__",
    "base_for_tip_arc",
    "builtin_scenarios",
    "calibrate",
    "evaluate_plan",
    "load_observations",
    "load_scenario",
    "markers_figure",
    "plan_dynamic",
    "plan_figure",
    "plan_rrt",
    "plan_static",
    "run_closed_loop",
    "run_open_loop",
    "save_scenario",
    "simulate_in_tissue",
]

if TYPE_CHECKING:  # the names as a type checker and an editor see them
    from needlesteer.calibration import calibrate
    from needlesteer.closed_loop import run_closed_loop, run_open_loop
    from needlesteer.observations import load_observations
    from needlesteer.planning import PlanResult, evaluate_plan, plan_static
    from needlesteer.planning.rolling import plan_dynamic
    from needlesteer.planning.sampling import SamplingSettings
    from needlesteer.planning.sampling_tissue import plan_rrt
    from needlesteer.plot import markers_figure, plan_figure
    from needlesteer.scenario import (
        Scenario,
        ScenarioError,
        builtin_scenarios,
        load_scenario,
        save_scenario,
    )
    from needlesteer.simulate import simulate_in_tissue
    from needlesteer.tissue.model import TissueModel
    from needlesteer.tissue.travel import base_for_tip_arc


def __getattr__(name: str) -> Any:
    """Import a public name on first use (PEP 562) and keep it in the module."""
    try:
        module, attr = _API[name]
    except KeyError:
        raise AttributeError(f"module 'needlesteer' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), attr)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_API})
