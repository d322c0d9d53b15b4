"""Scenario loading, the entry frame and the TOML round trip."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from needlesteer.scenario import builtin_scenarios, load_scenario, save_scenario
from needlesteer.se3 import is_se3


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
