"""`needlesteer simulate`: the tissue model from the command line, its files and bad input."""

from __future__ import annotations

import csv
import json
import math
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from needlesteer.cli import main

BASE = (resources.files("needlesteer") / "data" / "scenarios" / "paper-phantom.toml").read_text(
    encoding="utf-8"
)
# a coarse mesh and short pauses keep the test fast
FAST = (
    BASE.replace("element_size_mm = 2.0", "element_size_mm = 5.0")
    .replace("corridor_half_width_mm = 6.0", "corridor_half_width_mm = 4.0")
    .replace("corridor_element_size_mm = 1.0", "corridor_element_size_mm = 2.0")
)
assert FAST != BASE and FAST.rstrip().endswith("]")  # [mesh] is the last table: files go there


def _scenario(tmp_path: Path, text: str = FAST) -> Path:
    text = text.replace("pause_after_rotation_s = 10.0", "pause_after_rotation_s = 2.0")
    path = tmp_path / "fast.toml"
    path.write_text(text, encoding="utf-8")
    return path


def _no_nan(text: str) -> None:
    def refuse(token: str) -> float:
        raise AssertionError(f"{token} in a JSON file")

    json.loads(text, parse_constant=refuse)


def test_simulate_writes_every_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    rc = main(
        [
            "simulate",
            str(_scenario(tmp_path)),
            "--bevel-deg",
            "0,180",
            "--lengths-mm",
            "20,15",
            "--out",
            str(out),
        ]
    )
    assert rc == 0, capsys.readouterr().err
    for name in ("markers.csv", "simulation.json", "markers.png", "field.png", "field.vtu"):
        assert (out / name).stat().st_size > 0, name
    with (out / "markers.csv").open(encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["t_s", "marker", "x_mm", "y_mm", "z_mm"]
    names = {r["marker"] for r in rows}
    assert names == {"tip", "G", "O1", "O2", "O3", "O4", "O5"}
    assert all(math.isfinite(float(r[k])) for r in rows for k in ("t_s", "x_mm", "y_mm", "z_mm"))
    text = (out / "simulation.json").read_text(encoding="utf-8")
    _no_nan(text)
    sim = json.loads(text)
    assert sim["base_travel_mm"] == pytest.approx(35.0)
    assert 30.0 < sim["tip_arc_mm"] < 35.0  # base travel is not tip travel
    assert sim["segment_base_travel_mm"] == [20.0, 15.0]
    o2 = sim["markers"]["O2"]
    assert set(o2["max_displacement_mm"]) == {"x", "y", "resultant"}
    assert o2["max_displacement_mm"]["y"] > 0.05  # dragged by the needle passing at 2.4 mm
    assert o2["max_displacement_mm"]["resultant"] < 3.0  # and by about the paper's amount
    assert sim["warnings"] == []
    assert o2["initial_mm"] == [55.38, 39.87, 5.13]
    # the marker far from a 35 mm insertion barely moves
    assert (
        sim["markers"]["G"]["max_displacement_mm"]["resultant"]
        < o2["max_displacement_mm"]["resultant"]
    )
    vtu = (out / "field.vtu").read_text(encoding="utf-8", errors="replace")
    assert "displacement_mm" in vtu


def test_simulate_takes_a_plan_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scenario = _scenario(tmp_path)
    plan_dir = tmp_path / "plan"
    assert main(["plan", str(scenario), "--out", str(plan_dir), "--no-figure"]) == 0
    capsys.readouterr()
    rc = main(
        [
            "simulate",
            str(scenario),
            "--plan",
            str(plan_dir / "plan.json"),
            "--out",
            str(tmp_path / "sim"),
            "--no-figure",
            "--format",
            "json",
        ]
    )
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    plan = json.loads((plan_dir / "plan.json").read_text(encoding="utf-8"))
    assert out["base_travel_mm"] == pytest.approx(plan["insertion_depths_mm"][-1], abs=1e-6)
    np.testing.assert_allclose(out["rotations_deg"], plan["rotations_deg"], atol=1e-6)


def test_simulate_is_reproducible(tmp_path: Path) -> None:
    scenario = _scenario(tmp_path)
    args = ["simulate", str(scenario), "--rotations-deg", "0", "--depths-mm", "12", "--no-figure"]
    assert main([*args, "--out", str(tmp_path / "a")]) == 0
    assert main([*args, "--out", str(tmp_path / "b")]) == 0
    for name in ("markers.csv", "simulation.json"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()


def _expect_error(argv: list[str], capsys: pytest.CaptureFixture[str], *words: str) -> None:
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2, err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("needlesteer: error:"), err
    assert "Traceback" not in err
    for w in words:
        assert w in lines[0], (w, lines[0])


def test_simulate_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sc = str(_scenario(tmp_path))
    out = ["--out", str(tmp_path / "o"), "--no-figure"]
    _expect_error(
        ["simulate", sc, "--bevel-deg", "0,180", "--lengths-mm", "100,60", *out],
        capsys,
        "160",
        "needle.length_mm",
    )
    _expect_error(
        ["simulate", sc, "--bevel-deg", "0,180", "--lengths-mm", "30", *out],
        capsys,
        "2 angles",
        "1 segments",
    )
    _expect_error(
        ["simulate", sc, "--bevel-deg", "0,180", "--depths-mm", "30,20", *out], capsys, "advance"
    )
    _expect_error(["simulate", sc, "--bevel-deg", "0", *out], capsys, "--depths-mm")
    bad_plan = tmp_path / "bad.json"
    bad_plan.write_text("{not json", encoding="utf-8")
    _expect_error(["simulate", sc, "--plan", str(bad_plan), *out], capsys, "not JSON")
    bad_plan.write_text(json.dumps({"rotations_deg": [0.0]}), encoding="utf-8")
    _expect_error(["simulate", sc, "--plan", str(bad_plan), *out], capsys, "format_version")


def test_plans_and_meshes_the_model_cannot_take(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = ["--out", str(tmp_path / "o"), "--no-figure"]
    short = FAST.replace("size_mm = [80.0, 150.0, 20.0]", "size_mm = [80.0, 100.0, 20.0]")
    assert short != FAST
    _expect_error(
        [
            "simulate",
            str(_scenario(tmp_path, short)),
            "--bevel-deg",
            "0",
            "--lengths-mm",
            "120",
            *out,
        ],
        capsys,
        "leaves the tissue",
        "100.0",
    )
    fixed_entry = FAST.replace(
        'fixed_edges = ["x_min", "x_max", "y_max"]', 'fixed_edges = ["x_min", "y_min"]'
    )
    _expect_error(
        [
            "simulate",
            str(_scenario(tmp_path, fixed_entry)),
            "--bevel-deg",
            "0",
            "--lengths-mm",
            "10",
            *out,
        ],
        capsys,
        "mesh.fixed_edges",
        "entry face",
    )
    p1 = FAST.replace("order = 2", "order = 1")
    _expect_error(
        ["simulate", str(_scenario(tmp_path, p1)), "--bevel-deg", "0", "--lengths-mm", "10", *out],
        capsys,
        "constraint_spacing_mm",
        "P1",
    )


def test_unphysical_forces_are_flagged(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    huge = FAST.replace("cutting_force_n = 0.483", "cutting_force_n = 20.0")
    assert huge != FAST
    rc = main(
        [
            "simulate",
            str(_scenario(tmp_path, huge)),
            "--bevel-deg",
            "0",
            "--lengths-mm",
            "40",
            "--out",
            str(tmp_path / "o"),
            "--no-figure",
        ]
    )
    err = capsys.readouterr().err
    assert rc == 0 and "needlesteer: warning:" in err and "small strains" in err
    sim = json.loads((tmp_path / "o" / "simulation.json").read_text(encoding="utf-8"))
    assert sim["warnings"]


def test_bad_mesh_files_are_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = ["--out", str(tmp_path / "o"), "--no-figure", "--rotations-deg", "0", "--depths-mm", "10"]
    missing = FAST + 'file = "absent.msh"\n'
    _expect_error(
        ["simulate", str(_scenario(tmp_path, missing)), *out], capsys, "mesh.file", "absent.msh"
    )
    garbage = tmp_path / "garbage.vtu"
    garbage.write_text("this is not a mesh", encoding="utf-8")
    _expect_error(
        ["simulate", str(_scenario(tmp_path, FAST + 'file = "garbage.vtu"\n')), *out],
        capsys,
        "garbage.vtu",
        "cannot be read",
    )
    import meshio

    flat = tmp_path / "flat.vtu"
    pts = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    meshio.write(str(flat), meshio.Mesh(pts, [("triangle", np.array([[0, 1, 2], [0, 1, 3]]))]))
    _expect_error(
        ["simulate", str(_scenario(tmp_path, FAST + 'file = "flat.vtu"\n')), *out],
        capsys,
        "degenerate",
    )


def test_simulate_reuses_a_cached_model(tmp_path: Path) -> None:
    scenario = _scenario(tmp_path)
    cache = tmp_path / "cache"
    args = [
        "simulate",
        str(scenario),
        "--rotations-deg",
        "0",
        "--depths-mm",
        "12",
        "--no-figure",
        "--cache",
        str(cache),
    ]
    assert main([*args, "--out", str(tmp_path / "a")]) == 0
    saved = list(cache.glob("compliance-*.npz"))
    assert len(saved) == 1
    assert main([*args, "--out", str(tmp_path / "b")]) == 0
    assert (tmp_path / "a" / "markers.csv").read_bytes() == (
        tmp_path / "b" / "markers.csv"
    ).read_bytes()


def test_simulate_can_retract(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "o"
    rc = main(
        [
            "simulate",
            str(_scenario(tmp_path)),
            "--bevel-deg",
            "0",
            "--lengths-mm",
            "20",
            "--out",
            str(out),
            "--no-figure",
            "--retract",
            "--format",
            "json",
        ]
    )
    assert rc == 0
    captured = capsys.readouterr()
    sim = json.loads(captured.out)
    assert sim["tip_arc_mm"] == pytest.approx(0.0)  # the needle is out again
    # the retraction is no loss: no warning that the tip 'advanced 0 mm' (issue 13)
    assert "advanced" not in captured.err and not sim["warnings"], captured.err
    o2 = sim["markers"]["O2"]
    moved = o2["max_displacement_mm"]["resultant"]
    back = np.linalg.norm(np.subtract(o2["final_mm"], o2["initial_mm"]))
    assert moved > 0.02 and back < moved  # the tissue came back toward rest
