"""Scenario loading, the entry frame, the TOML round trip, and the package's parts: the
table reader, the section readers, the cross checks, the tissue parameters below it."""

from __future__ import annotations

import math
import subprocess
import sys
from dataclasses import fields, replace
from pathlib import Path
from typing import Any, get_args

import numpy as np
import pytest

from needlesteer.scenario import (
    AIMS,
    INTERACTION_FIELDS,
    Aim,
    InteractionParameters,
    MeshEdge,
    MeshSettings,
    Plane,
    RegionShape,
    ScenarioError,
    Tissue,
    builtin_scenarios,
    interaction_range,
    load_scenario,
    save_scenario,
    scenario_digest,
    scenario_from_dict,
    scenario_to_dict,
)
from needlesteer.scenario.checks import (
    check_constraint_spacing,
    check_entry,
    check_entry_face_free,
    check_markers_inside,
    check_mesh_size,
    check_obstacles_clear,
    check_segments,
    check_straight_needle_reach,
    check_target_ahead,
    cross_check,
)
from needlesteer.scenario.table import TableReader, nan_to, show_value
from needlesteer.se3 import is_se3
from needlesteer.tissue import params
from needlesteer.tissue.params import Loads, Mesher


def test_builtins_load_with_the_paper_values() -> None:
    assert {"paper-phantom", "paper-phantom-4seg"} <= set(builtin_scenarios())
    s = load_scenario("paper-phantom")
    assert s.insertion.segment_lengths_mm == (33.33, 33.33, 33.33)
    assert load_scenario("paper-phantom-4seg").insertion.segment_lengths_mm == (25.0,) * 4
    assert (s.cost.kappa_g, s.cost.kappa_o, s.cost.d0_mm) == (1.0, 10.0, 2.0)
    assert s.tolerance_mm == 0.5 and s.planner.candidates == 21
    assert [o.name for o in s.obstacles] == ["O1", "O2", "O3", "O4", "O5"]
    assert s.obstacles[1].position_mm == (55.38, 39.87, 5.13)
    assert s.target.position_mm == (52.66, 97.64, 5.08)
    assert 1 / s.needle.curvature_per_mm > 2000.0  # SPEC.md: radius about 2.4 m


def test_entry_frame_is_spec_md() -> None:
    T = load_scenario("paper-phantom").entry.pose()
    assert is_se3(T)
    np.testing.assert_allclose(T[:3, 2], [0, 1, 0])  # body z = world +y
    np.testing.assert_allclose(T[:3, 1], [-1, 0, 0])  # body y = world -x
    np.testing.assert_allclose(T[:3, 0], [0, 0, -1])  # body x = world -z
    np.testing.assert_allclose(T[:3, 3], [53, 0, 5])


def test_round_trip(tmp_path: Path) -> None:
    s = load_scenario("paper-phantom")
    path = tmp_path / "copy.toml"
    save_scenario(s, path)
    assert load_scenario(path) == s


# ------------------------------------------------------------------ the package's seams


def _paper_table() -> dict[str, Any]:
    return scenario_to_dict(load_scenario("paper-phantom"))


def test_the_tissue_parameters_do_not_import_the_scenario_layer() -> None:
    """tissue/params.py sits below the scenario package: importing it pulls no scenario."""
    code = (
        "import sys, needlesteer.tissue.params; "
        "print(sorted(m for m in sys.modules if m.startswith('needlesteer.scenario')))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    assert out.strip() == "[]"
    assert params.Tissue is Tissue and params.MeshSettings is MeshSettings  # re-exported


def test_the_literal_choices_are_the_ones_the_reader_accepts() -> None:
    assert get_args(Plane) == ("strain", "stress")
    assert get_args(RegionShape) == ("circle", "box")
    assert get_args(Aim) == tuple(AIMS) == ("exact", "cost")
    assert get_args(MeshEdge) == ("x_min", "x_max", "y_min", "y_max", "z_min", "z_max")
    assert get_args(Mesher) == ("gmsh", "structured")
    assert get_args(Loads) == ("point", "distributed")
    data = _paper_table()
    assert data["interaction"]["loads"] == "distributed"  # the built-ins' converged loads
    data["interaction"]["loads"] = "point"
    before = scenario_digest(scenario_from_dict(data))
    # the paper's point loads are not written: older scenarios keep their digests
    assert "loads" not in scenario_to_dict(scenario_from_dict(data))["interaction"]
    data["interaction"]["loads"] = "distributed"
    spread = scenario_from_dict(data)
    assert spread.interaction.loads == "distributed"
    assert scenario_to_dict(spread)["interaction"]["loads"] == "distributed"
    assert scenario_digest(spread) != before
    data["interaction"]["loads"] = "spread"
    with pytest.raises(ScenarioError, match=r"interaction.loads = 'spread' .* point, distributed"):
        scenario_from_dict(data)
    for mesher in get_args(Mesher):
        data = _paper_table()
        data["mesh"]["mesher"] = mesher
        assert scenario_from_dict(data).mesh.mesher == mesher
    data = _paper_table()
    data["mesh"]["fixed_edges"] = ["x_min", "z_max"]
    with pytest.raises(ScenarioError, match=r"mesh.fixed_edges .* 2D block's edges x_min"):
        scenario_from_dict(data)
    # 3D, on a mesh a 3D model can factor (the 2D phantom's sizes would be refused)
    data["mesh"].update(
        dimension=3, element_size_mm=10.0, corridor_half_width_mm=3.0, corridor_element_size_mm=2.0
    )
    assert scenario_from_dict(data).mesh.fixed_edges == ("x_min", "z_max")
    # a 3D scenario spreads the needle's loads unless it says otherwise
    assert scenario_from_dict(data).interaction.loads == "distributed"
    data["interaction"]["loads"] = "point"
    assert scenario_from_dict(data).interaction.loads == "point"
    del data["interaction"]["loads"]
    # the 3D checks: the entry face (z_min holds the face z = 0), the tetrahedra's count
    data["entry"]["start_mm"] = [53.0, 0.0, 0.0]
    data["mesh"]["fixed_edges"] = ["x_min", "z_min"]
    with pytest.raises(ScenarioError, match=r"fixed_edges holds 'z_min', the edge the needle"):
        scenario_from_dict(data)
    data["mesh"].update(fixed_edges=["x_min"], roller_faces=["z_min"])
    with pytest.raises(ScenarioError, match=r"roller_faces holds 'z_min', the edge the needle"):
        scenario_from_dict(data)
    data["mesh"]["roller_faces"] = ["z_max", "w_min"]
    with pytest.raises(ScenarioError, match=r"mesh.roller_faces .* list \(maybe empty\)"):
        scenario_from_dict(data)
    data = _paper_table()
    data["mesh"].update(dimension=3, corridor_element_size_mm=0.3)
    with pytest.raises(ScenarioError, match=r"3D tissue mesh would have about .* tetrahedra"):
        scenario_from_dict(data)
    for plane in get_args(Plane):
        data = _paper_table()
        data["tissue"]["plane"] = plane
        assert scenario_from_dict(data).tissue.plane == plane
    for aim in get_args(Aim):
        data = _paper_table()
        data["planner"]["aim"] = aim
        assert scenario_from_dict(data).planner.aim == aim
    data = _paper_table()
    data["tissue"]["plane"] = "membrane"
    with pytest.raises(ScenarioError, match=r"tissue.plane = 'membrane' .* one of strain, stress"):
        scenario_from_dict(data)


def test_table_reader_records_problems_in_order_and_returns_stand_ins() -> None:
    problems: list[str] = []
    sec = TableReader(
        {"a": -1.0, "b": "x", "spede": 3.0, "zzz": 1}, "t", problems, ["a", "b", "speed"]
    )
    assert math.isnan(sec.number("a", "mm", gt=0.0))
    assert sec.string("b", "a choice", choices=("p", "q")) == ""
    assert math.isnan(sec.number("speed", "mm/s"))  # misspelt: reported as the misspelling
    np.testing.assert_array_equal(sec.vector("v", "xyz", default=[1, 2, 3]), [1.0, 2.0, 3.0])
    sec.finish()
    assert problems == [
        "t.a = -1.0 is not allowed: must be > 0 (mm)",
        "t.b = 'x' is not allowed: must be one of p, q (a choice)",
        "t.spede is not a known key; did you mean 'speed' (mm/s)?",
        "t.zzz is not a known key (allowed: a, b, speed)",
    ]
    assert TableReader([], "u", problems, []).data == {}
    assert problems[-1] == "u = [] is not allowed: must be a table"
    assert nan_to(math.nan, 2.0) == 2.0 and nan_to(1.0, 2.0) == 1.0
    assert show_value("x" * 100).endswith("...") and len(show_value("x" * 100)) == 60


def test_problems_of_every_section_come_together_in_file_order() -> None:
    data = _paper_table()
    data["needle"]["diameter_mm"] = -1.0
    data["tissue"]["poisson_ratio"] = 0.5
    data["mesh"]["order"] = 3
    data["regions"] = [{"shape": "circle", "youngs_modulus_kpa": 60.0, "min_mm": [0, 0]}]
    with pytest.raises(ScenarioError) as err:
        scenario_from_dict(data, "f.toml")
    assert [p.split(" = ")[0] for p in err.value.problems] == [
        "f.toml: tissue.poisson_ratio",
        "f.toml: needle.diameter_mm",
        "f.toml: regions[0].centre_mm is missing: give x, y in mm",
        "f.toml: regions[0].radius_mm is missing: give mm",
        "f.toml: regions[0].min_mm",
        "f.toml: mesh.order",
    ]


def test_cross_checks_each_name_their_problem() -> None:
    s = load_scenario("paper-phantom")
    assert cross_check(s) == []
    straight = replace(s, needle=replace(s.needle, curvature_per_mm=0.0))
    assert check_straight_needle_reach(straight) == []  # the target is 0.34 mm off the line
    straight = replace(straight, target=replace(s.target, position_mm=(58.0, 97.64, 5.08)))
    assert "a curved needle (> 0) is required" in check_straight_needle_reach(straight)[0]
    short = replace(s, needle=replace(s.needle, length_mm=50.0))
    assert check_segments(short) == [
        "insertion.segment_lengths_mm adds up to 99.99 mm, more than needle.length_mm = 50 mm"
    ]
    huge = replace(s, mesh=replace(s.mesh, element_size_mm=0.05, corridor_element_size_mm=0.05))
    assert "coarsen the mesh" in check_mesh_size(huge)[0]
    sparse = replace(s, interaction=replace(s.interaction, constraint_spacing_mm=0.1))
    assert "refine the corridor" in check_constraint_spacing(sparse)[0]
    inside = replace(s, entry=replace(s.entry, start_mm=(53.0, 5.0, 5.0)))
    assert "is not on the tissue surface" in check_entry(inside)[0]
    assert check_entry_face_free(replace(s, mesh=replace(s.mesh, fixed_edges=("y_min",))))
    behind = replace(s, target=replace(s.target, position_mm=(53.0, 0.2, 5.0)))
    assert "ahead of the entry" in check_target_ahead(behind)[0]
    out = replace(s, obstacles=(replace(s.obstacles[0], position_mm=(53.0, 40.0, 500.0)),))
    assert check_markers_inside(out) == [
        "obstacles[0].position_mm (O1) = [53.0, 40.0, 500.0] is outside the tissue: "
        f"z = 500 mm is not within 0..{s.tissue.size_mm[2]:g} mm"
    ]
    on_target = replace(s, obstacles=(replace(s.obstacles[0], position_mm=s.target.position_mm),))
    assert "can never be reached" in check_obstacles_clear(on_target)[0]
    # a scenario with several cross-section problems reports them in check order
    both = replace(straight, needle=replace(straight.needle, length_mm=50.0))
    assert cross_check(both) == check_segments(both) + check_straight_needle_reach(both)


def test_interaction_fields_are_the_parameters_fields() -> None:
    names = {f.name for f in fields(InteractionParameters)}
    assert set(INTERACTION_FIELDS) == names - {"capture_deformed", "loads"}
    for key in INTERACTION_FIELDS:
        lo, hi = interaction_range(key)
        assert lo <= getattr(InteractionParameters(), key) <= hi
