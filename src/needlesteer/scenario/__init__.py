"""Scenarios: the tissue, the needle, the entry frame, the target and the obstacles.

A scenario is a frozen :class:`Scenario`, read from TOML by :func:`load_scenario` and
checked once, there. Every problem found gives one line that names the field, the value
and what is allowed; all of them are raised together as a :class:`ScenarioError`. A
Scenario that was built is valid, and the code behind it trusts it.

Units are in the key names (``youngs_modulus_kpa``, ``start_mm``, ``curvature_per_mm``):
mm, s, degrees and kPa in files; the dataclasses keep the file's units and say so in their
names, and :meth:`Entry.pose` gives the (4, 4) tip frame at entry.

The package, by concept:

- :mod:`~needlesteer.scenario.values`: the frozen values (:class:`Scenario`,
  :class:`Needle`, :class:`Entry`, ...) and :class:`ScenarioError`; the tissue's own
  parameters are in :mod:`needlesteer.tissue.params` and re-exported here;
- :mod:`~needlesteer.scenario.table`: reading one TOML table, recording problems;
- :mod:`~needlesteer.scenario.read`: :func:`scenario_from_dict`, one reader per section;
- :mod:`~needlesteer.scenario.checks`: the checks across sections;
- :mod:`~needlesteer.scenario.store`: built-in scenarios, load and save, the table form,
  the digest and the differences between two scenarios.

Built-in scenarios live in ``needlesteer/data/scenarios/*.toml``; :func:`builtin_scenarios`
lists them, and :func:`load_scenario` takes either a built-in name or a path.
"""

from needlesteer.scenario.read import scenario_from_dict
from needlesteer.scenario.read_tissue import INTERACTION_FIELDS, interaction_range
from needlesteer.scenario.store import (
    builtin_scenarios,
    load_scenario,
    save_scenario,
    scenario_differences,
    scenario_digest,
    scenario_to_dict,
)
from needlesteer.scenario.values import (
    AIMS,
    FORMAT_VERSION,
    MAX_ELEMENTS,
    MAX_SEGMENTS,
    Aim,
    Entry,
    Insertion,
    Marker,
    Needle,
    PlannerSettings,
    Scenario,
    ScenarioError,
)
from needlesteer.tissue.params import (
    InteractionParameters,
    MeshEdge,
    MeshSettings,
    Plane,
    Region,
    RegionShape,
    Tissue,
)

__all__ = [
    "AIMS",
    "FORMAT_VERSION",
    "INTERACTION_FIELDS",
    "MAX_ELEMENTS",
    "MAX_SEGMENTS",
    "Aim",
    "Entry",
    "Insertion",
    "InteractionParameters",
    "Marker",
    "MeshEdge",
    "MeshSettings",
    "Needle",
    "Plane",
    "PlannerSettings",
    "Region",
    "RegionShape",
    "Scenario",
    "ScenarioError",
    "Tissue",
    "builtin_scenarios",
    "interaction_range",
    "load_scenario",
    "save_scenario",
    "scenario_differences",
    "scenario_digest",
    "scenario_from_dict",
    "scenario_to_dict",
]
