"""Executing plans in worlds that differ from the planner's model: --world, --perturb, --execute."""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from needlesteer.cli import main
from needlesteer.scenario import ScenarioError, load_scenario
from needlesteer.world import PERTURBED, perturbed_world, scaled_world, world_from_file

BASE = (resources.files("needlesteer") / "data" / "scenarios" / "paper-phantom.toml").read_text(
    encoding="utf-8"
)
FAST = (
    BASE.replace("element_size_mm = 2.0", "element_size_mm = 4.0")
    .replace("corridor_half_width_mm = 6.0", "corridor_half_width_mm = 4.0")
    .replace("pause_after_rotation_s = 10.0", "pause_after_rotation_s = 2.0")
    .replace("hold_at_end_s = 10.0", "hold_at_end_s = 1.0")
)


def _fast(tmp_path: Path) -> Path:
    assert FAST != BASE
    path = tmp_path / "fast.toml"
    path.write_text(FAST, encoding="utf-8")
    return path


def test_a_perturbed_world_is_drawn_within_its_bounds_from_its_seed() -> None:
    s = load_scenario("paper-phantom")
    w1, f1 = perturbed_world(s, 0.3, np.random.default_rng(7))
    w2, f2 = perturbed_world(s, 0.3, np.random.default_rng(7))
    _, f3 = perturbed_world(s, 0.3, np.random.default_rng(8))
    assert f1 == f2 and f1 != f3 and set(f1) == set(PERTURBED)
    assert all(0.7 <= v <= 1.3 for v in f1.values())
    assert w1 == w2
    assert w1.needle.curvature_per_mm == pytest.approx(s.needle.curvature_per_mm * f1["curvature"])
    assert w1.tissue.youngs_modulus_kpa == pytest.approx(30.0 * f1["modulus"])
    ratio = w1.interaction.friction_static_n_per_mm / s.interaction.friction_static_n_per_mm
    assert ratio == pytest.approx(f1["friction"])
    # what is not drawn stays
    assert w1.interaction.cutting_force_n == s.interaction.cutting_force_n
    assert w1.target == s.target and w1.entry == s.entry


def test_a_world_file_overlays_and_is_validated(tmp_path: Path) -> None:
    s = load_scenario("paper-phantom")
    good = tmp_path / "world.toml"
    good.write_text("[needle]\ncurvature_per_mm = 5e-4\n[interaction]\naxial_loss = 0.02\n")
    w = world_from_file(s, good)
    assert w.needle.curvature_per_mm == 5e-4 and w.interaction.axial_loss == 0.02
    assert w.tissue == s.tissue and w.obstacles == s.obstacles
    bad = tmp_path / "bad.toml"
    bad.write_text("[tissue]\nyoungs_modulus_kpa = -3\n")
    with pytest.raises(ScenarioError, match="youngs_modulus_kpa"):
        world_from_file(s, bad)


@pytest.mark.slow
def test_plan_execute_in_its_own_model_and_in_a_perturbed_world(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    scenario = str(_fast(tmp_path))
    own, other = tmp_path / "own", tmp_path / "other"
    assert main(["plan", scenario, "--execute", "--out", str(own), "--no-figure"]) == 0
    sim = json.loads((own / "simulation.json").read_text())
    assert sim["world"]["kind"] == "the scenario's own model"
    assert sim["executed"]["target_error_mm"] <= 0.5  # consistency with its own model
    argv = ["plan", scenario, "--execute", "--perturb", "0.3", "--seed", "4"]
    assert main([*argv, "--out", str(other), "--no-figure"]) == 0
    sim2 = json.loads((other / "simulation.json").read_text())
    assert sim2["world"]["kind"] == "perturbed" and sim2["world"]["seed"] == 4
    assert sim2["executed"]["target_error_mm"] != sim["executed"]["target_error_mm"]
    assert set(sim2["executed"]["clearance_mm"]) == {"O1", "O2", "O3", "O4", "O5"}
    # the same seed, the same files
    again = tmp_path / "again"
    assert main([*argv, "--out", str(again), "--no-figure"]) == 0
    assert (again / "simulation.json").read_bytes() == (other / "simulation.json").read_bytes()
    assert (again / "plan.json").read_bytes() == (other / "plan.json").read_bytes()
    out = capsys.readouterr().out
    assert "perturbed world" in out and "target error" in out


@pytest.mark.parametrize(
    ("extra", "expected"),
    [
        (["--perturb", "1.5", "--execute"], "--perturb 1.5"),
        (["--perturb", "0.2"], "add --execute"),
        (["--world", "missing.toml", "--execute"], "missing.toml"),
    ],
)
def test_bad_worlds_give_one_clear_line(
    extra: list[str], expected: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc = main(["plan", str(_fast(tmp_path)), *extra, "--out", str(tmp_path / "o"), "--no-figure"])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("needlesteer: error:") and expected in lines[0]
    assert not (tmp_path / "o" / "plan.json").exists()


def test_a_perturbed_world_takes_its_factors_from_the_callers_generator_in_order() -> None:
    """Randomness is explicit: four uniform draws from the given generator, nothing else."""
    s = load_scenario("paper-phantom")
    world, factors = perturbed_world(s, 0.2, np.random.default_rng(3))
    expected = np.random.default_rng(3).uniform(0.8, 1.2, size=len(PERTURBED))
    assert list(factors) == list(PERTURBED)
    np.testing.assert_array_equal(list(factors.values()), expected)
    assert world == scaled_world(s, factors)
    assert world.needle.curvature_per_mm == s.needle.curvature_per_mm * factors["curvature"]
    assert world.interaction.axial_loss == min(0.5, s.interaction.axial_loss * expected[3])
