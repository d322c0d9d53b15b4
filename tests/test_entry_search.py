"""The insertion-point search over an entry region (eq. 14 in 3D)."""

from __future__ import annotations

import json
from dataclasses import replace
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from needlesteer.cli import main
from needlesteer.planning import plan_static
from needlesteer.planning.entry_search import entry_grid, search_entry
from needlesteer.scenario import ScenarioError, load_scenario, scenario_from_dict, scenario_to_dict

PHANTOM = resources.files("needlesteer").joinpath("data", "scenarios", "paper-phantom.toml")


def _with_region(region, spacing=4.0, extra: str = "") -> str:
    text = PHANTOM.read_text(encoding="utf-8")
    line = "bevel_zero_direction = [-1.0, 0.0, 0.0]"
    assert text.count(line) == 1
    add = f"\nregion_mm = {region}\nregion_spacing_mm = {spacing}"
    return text.replace(line, line + add) + extra


def test_the_grid_holds_the_nominal_point_first_and_the_region_s_ends():
    s = load_scenario("paper-phantom")
    s = replace(s, entry=replace(s.entry, region_mm=((-5.0, 6.0), (-3.0, 0.0))))
    grid = entry_grid(s)
    np.testing.assert_array_equal(grid[0], s.entry.start_mm)
    xs, zs = np.unique(grid[:, 0] - 53.0), np.unique(grid[:, 2] - 5.0)
    np.testing.assert_allclose(xs, [-5.0, -4.0, 0.0, 4.0, 6.0])
    np.testing.assert_allclose(zs, [-3.0, 0.0])
    assert (grid[:, 1] == 0.0).all() and len(grid) == 10


def test_the_search_takes_the_reached_plan_of_least_cost(tmp_path: Path):
    (tmp_path / "r.toml").write_text(_with_region([[-8.0, 8.0], [-4.0, 4.0]], 4.0))
    s = load_scenario(tmp_path / "r.toml")
    chosen, search = search_entry(s)
    reached = [c for c in search.candidates if c.status == "reached"]
    assert reached and search.candidates[search.chosen] in reached
    assert search.candidates[search.chosen].cost == min(c.cost for c in reached)
    # each planned candidate is the static plan from that point; an unreachable one, one
    # the static planner does not reach either
    for c in search.candidates[:5]:
        here = replace(s, entry=replace(s.entry, start_mm=c.start_mm))
        plan = plan_static(here)
        if c.status == "unreachable":
            assert plan.status != "reached"
        else:
            assert (plan.status, plan.cost) == (c.status, c.cost)
    assert chosen.entry.start_mm == search.chosen_start_mm


def test_a_blocked_point_is_skipped_and_an_unreachable_one_says_why(tmp_path: Path):
    tube = """
[[structures]]
name = "skin vessel"
kind = "tube"
points_mm = [[49.0, 0.5, 5.0], [57.0, 0.5, 5.0]]
radius_mm = 0.4
"""
    # a vessel under a point of the region; its far end beyond the needle's reach
    text = _with_region([[-4.0, 26.0], [0.0, 0.0]], 4.0, tube)
    text = text.replace("start_mm = [53.0, 0.0, 5.0]", "start_mm = [49.0, 0.0, 5.0]")
    (tmp_path / "b.toml").write_text(text)
    with pytest.raises(ScenarioError, match="inside or on structure"):
        load_scenario(tmp_path / "b.toml")  # the nominal entry itself must be clear
    text = text.replace("start_mm = [49.0, 0.0, 5.0]", "start_mm = [53.0, 0.0, 5.0]")
    text = text.replace(
        "[[49.0, 0.5, 5.0], [57.0, 0.5, 5.0]]", "[[56.0, 0.5, 5.0], [58.0, 0.5, 5.0]]"
    )
    (tmp_path / "b.toml").write_text(text)
    _, search = search_entry(load_scenario(tmp_path / "b.toml"))
    status = {round(c.start_mm[0], 6): c for c in search.candidates}
    assert status[57.0].status == "blocked" and "skin vessel" in status[57.0].reason
    assert status[77.0].status == "unreachable" and status[77.0].reason
    assert search.chosen_start_mm == (53.0, 0.0, 5.0)
    assert search.candidates[search.chosen].status == "reached"


def test_plan_writes_the_search_and_plans_from_the_chosen_point(tmp_path: Path, capsys):
    (tmp_path / "r.toml").write_text(_with_region([[-4.0, 4.0], [0.0, 0.0]], 4.0))
    out = tmp_path / "o"
    assert (
        main(
            [
                "plan",
                str(tmp_path / "r.toml"),
                "--planner",
                "static",
                "--no-figure",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    assert "chosen of 3 points" in capsys.readouterr().out
    plan = json.loads((out / "plan.json").read_text())
    chosen = plan["entry_search"]["chosen_start_mm"]
    assert plan["scenario_content"]["entry"]["start_mm"] == chosen
    assert len(plan["entry_search"]["candidates"]) == 3
    assert (
        main(
            [
                "simulate",
                "--plan",
                str(out / "plan.json"),
                "--no-figure",
                "--out",
                str(tmp_path / "sim"),
            ]
        )
        == 0
    )
    # the region round-trips through the table
    s = load_scenario(tmp_path / "r.toml")
    assert scenario_from_dict(scenario_to_dict(s)).entry == s.entry


@pytest.mark.parametrize(
    ("region", "needle"),
    [
        ("[[-60.0, 4.0], [0.0, 0.0]]", "leaves the entry face"),
        ("[[4.0, 8.0], [0.0, 0.0]]", "min <= 0 <= max"),
        ("[1.0, 2.0]", "entry.region_mm"),
    ],
)
def test_a_bad_region_is_one_clear_line(tmp_path: Path, capsys, region: str, needle: str):
    (tmp_path / "bad.toml").write_text(_with_region(region))
    code = main(
        [
            "plan",
            str(tmp_path / "bad.toml"),
            "--planner",
            "static",
            "--no-figure",
            "--out",
            str(tmp_path / "o"),
        ]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and needle in err[0], err
