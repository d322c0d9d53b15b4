"""The ``needlesteer`` command line: plan.json content, figure, reproducibility, subcommands.

The default plan (built-in ``paper-phantom``) is run once per module and its plan.json shared
by the content tests; the other tests run their own command. Exit codes: 0 reached,
1 infeasible, 2 bad input (tests/test_bad_input.py).
"""

from __future__ import annotations

import json
import math
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import needlesteer
from needlesteer.cli import main

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
OBSTACLES = ["O1", "O2", "O3", "O4", "O5"]
BASE_TEXT = (
    resources.files("needlesteer")
    .joinpath("data", "scenarios", "paper-phantom.toml")
    .read_text(encoding="utf-8")
)


def _no_constant(name: str) -> Any:
    raise AssertionError(f"plan.json holds the non-JSON constant {name}")


def _load_strict(text: str) -> Any:
    """json.loads that refuses NaN, Infinity and -Infinity."""
    return json.loads(text, parse_constant=_no_constant)


def _wrap_deg(a: Any) -> Any:
    """Angles wrapped to [-180, 180)."""
    return (np.asarray(a, dtype=float) + 180.0) % 360.0 - 180.0


@pytest.fixture(scope="module")
def default_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[int, Path]:
    """Return code and plan.json path of ``needlesteer plan --out DIR --no-figure``."""
    out = tmp_path_factory.mktemp("default-plan")
    rc = main(["plan", "--out", str(out), "--no-figure"])
    return rc, out / "plan.json"


@pytest.fixture(scope="module")
def plan(default_run: tuple[int, Path]) -> dict[str, Any]:
    return dict(_load_strict(default_run[1].read_text(encoding="utf-8")))


def test_default_plan_reaches_the_target_and_writes_plan_json(
    default_run: tuple[int, Path],
) -> None:
    rc, path = default_run
    assert rc == 0
    assert path.is_file()
    assert not (path.parent / "plan.png").exists()  # --no-figure


def test_plan_json_has_the_documented_keys(plan: dict[str, Any]) -> None:
    keys = {
        "format_version",
        "scenario",
        "scenario_sha256",
        "scenario_content",
        "planner",
        "status",
        "reason",
        "rotations_deg",
        "bevel_deg",
        "segment_lengths_mm",
        "insertion_depths_mm",
        "start_pose",
        "tip_final_mm",
        "target_final_mm",
        "target_error_mm",
        "clearance_mm",
        "min_clearance_mm",
        "timeline",
        "parameters",
    }
    assert keys <= plan.keys(), keys - plan.keys()
    assert plan["format_version"] == 2
    assert plan["scenario"] == "paper-phantom"
    assert plan["planner"] == "dynamic"  # the default
    assert "tissue model" in plan["note"] and "consistency" in plan["note"]
    assert plan["status"] == "reached"
    assert isinstance(plan["reason"], str)
    timeline_keys = {"t_s", "tip_mm", "target_mm", "obstacles_mm", "epsilon"}
    assert timeline_keys <= plan["timeline"].keys(), timeline_keys - plan["timeline"].keys()
    parameter_keys = {
        "kappa_g",
        "kappa_o",
        "d0_mm",
        "candidates",
        "curvature_per_mm",
        "tolerance_mm",
    }
    assert parameter_keys <= plan["parameters"].keys(), parameter_keys - plan["parameters"].keys()


def test_plan_json_angles_lengths_and_pose_agree(plan: dict[str, Any]) -> None:
    rotations = np.asarray(plan["rotations_deg"], dtype=float)
    bevel = np.asarray(plan["bevel_deg"], dtype=float)
    lengths = np.asarray(plan["segment_lengths_mm"], dtype=float)
    depths = np.asarray(plan["insertion_depths_mm"], dtype=float)
    n = len(rotations)
    assert n >= 1
    assert bevel.shape == lengths.shape == depths.shape == (n,)
    assert np.all((bevel >= -180.0) & (bevel < 180.0)), bevel
    # the absolute bevel is the running sum of the relative turns, wrapped
    assert np.allclose(_wrap_deg(np.cumsum(rotations) - bevel), 0.0, atol=1e-5)
    assert np.all(lengths > 0), lengths
    # the dynamic plan commands base travel; the tip's arc is less (puncture, axial loss)
    arcs = np.asarray(plan["tip_arc_depths_mm"], dtype=float)
    assert np.allclose(arcs, np.cumsum(lengths), atol=1e-5)
    assert np.all(depths > arcs) and np.all(depths - arcs < 0.05 * arcs + 2.0)
    pose = np.asarray(plan["start_pose"], dtype=float)
    assert pose.shape == (4, 4)
    assert np.allclose(pose[3], [0.0, 0.0, 0.0, 1.0])
    assert np.allclose(pose[:3, :3].T @ pose[:3, :3], np.eye(3), atol=1e-6)
    assert np.allclose(pose[:3, 3], [53.0, 0.0, 5.0])


def test_plan_json_scores(plan: dict[str, Any]) -> None:
    tip = np.asarray(plan["tip_final_mm"], dtype=float)
    target = np.asarray(plan["target_final_mm"], dtype=float)
    assert tip.shape == target.shape == (3,)
    assert plan["target_error_mm"] <= 0.5
    assert math.isclose(plan["target_error_mm"], float(np.linalg.norm(tip - target)), abs_tol=1e-5)
    clearance = plan["clearance_mm"]
    assert sorted(clearance) == OBSTACLES
    assert math.isclose(plan["min_clearance_mm"], min(clearance.values()), abs_tol=1e-6)
    params = plan["parameters"]
    assert params["candidates"] == 21
    assert params["tolerance_mm"] == 0.5
    assert params["curvature_per_mm"] == pytest.approx(4.75e-4)
    assert params["d0_mm"] == 2.0


def test_plan_json_timeline(plan: dict[str, Any]) -> None:
    tl = plan["timeline"]
    t = np.asarray(tl["t_s"], dtype=float)
    assert t.ndim == 1 and len(t) > 1
    assert np.all(np.diff(t) > 0), "t_s must be strictly increasing"
    assert np.asarray(tl["tip_mm"], dtype=float).shape == (len(t), 3)
    assert np.asarray(tl["target_mm"], dtype=float).shape == (len(t), 3)
    assert sorted(tl["obstacles_mm"]) == OBSTACLES
    for name, track in tl["obstacles_mm"].items():
        assert np.asarray(track, dtype=float).shape == (len(t), 3), name
    assert len(tl["epsilon"]) == len(t)
    # 12 Hz while the needle moves: about 100 mm at 5 mm/s, i.e. 20 s, or 240 samples
    moving = sum(1 for m in tl["moving"] if m is True)
    assert 230 <= moving <= 250, moving


def test_plan_json_has_no_nan_or_infinity(default_run: tuple[int, Path]) -> None:
    text = default_run[1].read_text(encoding="utf-8")
    assert "NaN" not in text
    assert "Infinity" not in text
    _load_strict(text)


def test_same_input_gives_a_byte_identical_plan_json(
    default_run: tuple[int, Path], tmp_path: Path
) -> None:
    assert main(["plan", "--out", str(tmp_path), "--no-figure"]) == 0
    assert (tmp_path / "plan.json").read_bytes() == default_run[1].read_bytes()


def test_plan_draws_the_figure(tmp_path: Path) -> None:
    assert main(["plan", "--out", str(tmp_path)]) == 0
    png = (tmp_path / "plan.png").read_bytes()
    assert len(png) > len(PNG_MAGIC)
    assert png.startswith(PNG_MAGIC)
    assert (tmp_path / "plan.json").is_file()


def test_format_json_prints_valid_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["plan", "--out", str(tmp_path), "--no-figure", "--format", "json"])
    out = capsys.readouterr().out
    assert rc == 0
    summary = _load_strict(out)
    assert summary["status"] == "reached"
    assert summary["scenario"] == "paper-phantom"
    written = ["plan.json", "plan.mrk.json", "needle.vtp"]
    assert summary["files"] == [str(tmp_path / name) for name in written]


def test_scenarios_lists_the_built_ins(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["scenarios"]) == 0
    names = [line.split()[0] for line in capsys.readouterr().out.splitlines() if line.strip()]
    assert "paper-phantom" in names
    assert "paper-phantom-4seg" in names


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--version"]) == 0
    out = capsys.readouterr().out
    assert needlesteer.__version__ in out
    assert out.startswith("needlesteer ")


def test_plan_help(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plan", "--help"]) == 0
    out = capsys.readouterr().out
    assert "usage:" in out
    assert "--candidates" in out


@pytest.mark.slow
def test_four_segment_scenario_reaches_the_target(tmp_path: Path) -> None:
    assert main(["plan", "paper-phantom-4seg", "--out", str(tmp_path), "--no-figure"]) == 0
    plan = _load_strict((tmp_path / "plan.json").read_text(encoding="utf-8"))
    assert plan["scenario"] == "paper-phantom-4seg"
    assert plan["status"] == "reached"


def test_evaluate_the_published_plan_matches_the_measured_tip(
    capsys: pytest.CaptureFixture[str],
) -> None:
    rc = main(
        [
            "evaluate",
            "--bevel-deg",
            "0.20,178.86,-0.24",
            "--lengths-mm",
            "34,33,33",
            "--format",
            "json",
        ]
    )
    result = _load_strict(capsys.readouterr().out)
    # SPEC.md: the measured tip of the Phi_3D run is x = 52.03 mm
    assert abs(result["tip_final_mm"][0] - 52.03) <= 0.3, result["tip_final_mm"]
    assert result["bevel_deg"] == pytest.approx([0.20, 178.86, -0.24], abs=1e-6)
    assert sorted(result["clearance_mm"]) == OBSTACLES
    # exit 0 only when the given plan ends within the tolerance without a collision
    reached = result["target_error_mm"] <= 0.5 and result["cost_status"] == "ok"
    assert rc == (0 if reached else 1)


def test_unreachable_target_is_reported_as_infeasible(tmp_path: Path) -> None:
    old = "position_mm = [52.66, 97.64, 5.08]"
    assert BASE_TEXT.count(old) == 1
    # 43 mm to the side at 40 mm depth: far beyond a 2.4 m bending radius. max_segments = 3
    # keeps the run short (with the default 50 the planner tries 3, 6, ..., 48 segments).
    text = BASE_TEXT.replace(old, "position_mm = [10.0, 40.0, 5.0]").replace(
        "max_segments = 50", "max_segments = 3"
    )
    scenario = tmp_path / "far-target.toml"
    scenario.write_text(text, encoding="utf-8")
    out = tmp_path / "out"
    assert main(["plan", str(scenario), "--out", str(out), "--no-figure"]) == 1
    raw = (out / "plan.json").read_text(encoding="utf-8")
    assert "NaN" not in raw
    assert "Infinity" not in raw
    plan = _load_strict(raw)
    assert plan["status"] == "infeasible"
    assert isinstance(plan["reason"], str) and plan["reason"].strip()
    assert plan["target_error_mm"] > 0.5


def test_reach_reports_the_target_and_entry_points(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["reach", "--format", "json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["reachable"] is True and out["entry_axis"] == "x"
    (lo, hi), *_ = out["reachable_entry_intervals_mm"]
    assert lo < 52.66 < hi and hi - lo < 6.0  # a 2.4 m radius bends about 2 mm at 98 mm
    assert main(["reach", "--point", "20,60,5"]) == 1
    text = capsys.readouterr().out
    assert "not reachable" in text
    # the point is on the line x = 20: entries within the dead zone of it reach it only
    # with a straight needle, so the intervals stop short of 20 on both sides
    assert "19.00..19.50, 20.50..21.00" in text
    assert main(["reach", "--point", "1,2"]) == 2
    assert "--point" in capsys.readouterr().err
