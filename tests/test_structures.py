"""Structures of real shape in scenarios: files placed by their headers, plans that avoid
them, the built-in synthetic case and the mistakes a user makes with them."""

from __future__ import annotations

import json
from dataclasses import replace
from importlib import resources
from pathlib import Path

import nibabel
import nrrd
import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from needlesteer.anatomy.surface import point_triangle_distances
from needlesteer.cli import main
from needlesteer.io.synthetic_case import NAME, VESSELS, label_map, write_synthetic_liver
from needlesteer.kinematics import body_curve
from needlesteer.planning import PlanningProblem, StaticPredictor, evaluate_plan, plan_static
from needlesteer.planning.rolling import plan_dynamic
from needlesteer.scenario import (
    ScenarioError,
    load_scenario,
    scenario_digest,
    scenario_from_dict,
    scenario_to_dict,
)
from needlesteer.tissue.model import TissueModel

PHANTOM = resources.files("needlesteer").joinpath("data", "scenarios", "paper-phantom.toml")
BASE = PHANTOM.read_text(encoding="utf-8").split("[[obstacles]]")[0]
SHIPPED = Path(str(resources.files("needlesteer").joinpath("data", "anatomy")))


def _write(tmp_path: Path, extra: str, name: str = "case") -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(BASE.replace('name = "paper-phantom"', f'name = "{name}"') + extra)
    return path


def _body(s, result, spacing_mm: float) -> np.ndarray:
    """The planned needle's axis, a point every ``spacing_mm``."""
    kappa = s.needle.curvature_per_mm
    return body_curve(
        s.entry.pose(), result.rotations_rad, result.lengths_mm, kappa, spacing_mm=spacing_mm
    ).points_mm


def _blob(shape=(50, 70, 20), centre=(30.0, 60.0, 5.0), radius=3.0, label=7):
    """A ball of ``label`` in a label map over the phantom, 1 mm voxels, RAS."""
    affine = np.diag([1.0, 1.0, 1.0, 1.0])
    affine[:3, 3] = (15.0, 35.0, -3.0)
    ijk = np.indices(shape).reshape(3, -1).T
    world = ijk + affine[:3, 3]
    labels = np.zeros(len(ijk), dtype=np.uint8)
    labels[np.linalg.norm(world - centre, axis=1) <= radius] = label
    return labels.reshape(shape), affine


def _write_nrrd(path: Path, labels: np.ndarray, ijk_to_ras: np.ndarray, space: str | None) -> None:
    header: dict = {"kinds": ["domain"] * 3}
    m = ijk_to_ras if space != "LPS" else np.diag([-1.0, -1.0, 1.0, 1.0]) @ ijk_to_ras
    header["space directions"] = m[:3, :3].T
    header["space origin"] = m[:3, 3]
    if space is not None:
        header["space"] = {"RAS": "right-anterior-superior", "LPS": "left-posterior-superior"}[
            space
        ]
    nrrd.write(str(path), labels, header)


def test_the_shipped_case_is_what_the_generator_writes(tmp_path: Path) -> None:
    image, markups = write_synthetic_liver(tmp_path)
    assert markups.read_bytes() == (SHIPPED / markups.name).read_bytes()
    # the image: the same header and voxels (its gzip bytes may differ with zlib's version)
    shipped = (SHIPPED / image.name).read_bytes()
    made = image.read_bytes()
    end = made.index(b"\n\n") + 2
    assert made[:end] == shipped[:end]
    np.testing.assert_array_equal(nrrd.read(str(image))[0], nrrd.read(str(SHIPPED / image.name))[0])


def test_the_shipped_files_round_trip_through_their_readers() -> None:
    labels, ijk_to_ras = label_map()
    data, header = nrrd.read(str(SHIPPED / f"{NAME}.nrrd"))
    np.testing.assert_array_equal(data, labels)
    assert header["space"] == "left-posterior-superior"
    lps = np.eye(4)
    lps[:3, :3] = np.asarray(header["space directions"]).T
    lps[:3, 3] = header["space origin"]
    np.testing.assert_allclose(np.diag([-1.0, -1.0, 1.0, 1.0]) @ lps, ijk_to_ras, atol=1e-12)
    # the lesion's centroid is the scenario's target
    s = load_scenario(NAME)
    centre = np.argwhere(data == 3).mean(axis=0) @ ijk_to_ras[:3, :3].T + ijk_to_ras[:3, 3]
    np.testing.assert_allclose(s.target.position_mm, centre, atol=1e-9)
    # the curves, in LPS in the file, are the vessels' centre lines and radii
    nodes = {
        n["name"]: n for n in json.loads((SHIPPED / f"{NAME}.mrk.json").read_text())["markups"]
    }
    for (name, points, radii), spec in zip(VESSELS, s.structures, strict=False):
        got = [p["position"] for p in nodes[name]["controlPoints"]]
        np.testing.assert_allclose(np.array(got) * [-1, -1, 1], points, atol=1e-9)
        np.testing.assert_allclose(spec.points_mm, points, atol=1e-9)
        np.testing.assert_allclose(spec.radii_mm, radii, atol=1e-12)
    np.testing.assert_allclose(s.entry.start_mm, (52.0, 0.0, 30.0), atol=1e-9)


def test_the_synthetic_case_is_reached_without_touching_a_vessel_where_a_straight_needle_hits_one():
    s = load_scenario(NAME)
    result = plan_static(s)
    assert result.status == "reached"
    for spec in s.structures:
        assert result.clearance_mm[spec.name] > s.needle.radius_mm
    straight = replace(PlanningProblem.from_scenario(s), kappa=0.0)
    still = StaticPredictor(straight.target_mm, s.obstacle_positions_mm)
    depth = float(np.linalg.norm(np.subtract(s.target.position_mm, s.entry.start_mm)))
    ev = evaluate_plan(straight, still, np.zeros(1), np.array([depth]))
    assert ev.cost == float("inf")
    hit = dict(zip(straight.obstacle_names, ev.clearance_mm, strict=True))
    assert hit["branch across"] <= s.needle.radius_mm


def test_a_tube_plan_reports_the_exact_clearance_to_its_surface(tmp_path: Path) -> None:
    tube = """
[[structures]]
name = "vessel"
kind = "tube"
points_mm = [[40.0, 50.0, 5.0], [50.0, 50.0, 5.0], [51.5, 50.0, 5.0]]
radii_mm = [1.0, 1.0, 0.8]
"""
    s = load_scenario(_write(tmp_path, tube))
    result = plan_static(s)
    body = _body(s, result, 0.01)
    exact = float(s.anatomy[0].point_distances(body).min())
    # a lower bound, below the densely sampled distance by at most the chords' sag bound
    # (kappa h^2 / 8 = 1.4e-5 mm for h = 0.5 mm) and the rounding
    assert result.clearance_mm["vessel"] <= exact + 1e-9
    assert exact - result.clearance_mm["vessel"] < 2e-5
    # the table round-trips, and says what it read
    again = scenario_from_dict(scenario_to_dict(s), "again")
    assert again.structures == s.structures


@pytest.mark.parametrize("fmt", ["nrrd-lps", "nifti"])
def test_a_label_map_in_lps_ras_or_nifti_gives_the_same_plan(tmp_path: Path, fmt: str) -> None:
    labels, affine = _blob()
    _write_nrrd(tmp_path / "ras.nrrd", labels, affine, "RAS")
    if fmt == "nrrd-lps":
        _write_nrrd(tmp_path / "other.nrrd", labels, affine, "LPS")
        other = "other.nrrd"
    else:
        nibabel.save(nibabel.Nifti1Image(labels, affine), str(tmp_path / "other.nii.gz"))
        other = "other.nii.gz"
    plans = []
    for file in ("ras.nrrd", other):
        extra = f'\n[[structures]]\nname = "blob"\nkind = "label"\nfile = "{file}"\nlabel = 7\n'
        s = load_scenario(_write(tmp_path, extra, name=file.split(".")[0]))
        plans.append(plan_static(s))
    a, b = plans
    np.testing.assert_allclose(a.rotations_rad, b.rotations_rad, atol=1e-9)
    np.testing.assert_allclose(a.lengths_mm, b.lengths_mm, atol=1e-9)
    assert a.clearance_mm["blob"] == pytest.approx(b.clearance_mm["blob"], abs=1e-9)


def test_a_label_plan_clearance_is_within_the_stated_bound(tmp_path: Path) -> None:
    labels, affine = _blob(centre=(52.0, 60.0, 7.5), radius=2.0)
    _write_nrrd(tmp_path / "blob.nrrd", labels, affine, "RAS")
    extra = '\n[[structures]]\nname = "blob"\nkind = "label"\nfile = "blob.nrrd"\nlabel = 7\n'
    s = load_scenario(_write(tmp_path, extra))
    result = plan_static(s)
    body = _body(s, result, 0.01)
    field = s.anatomy[0].field
    centres = np.argwhere(labels == 7) + affine[:3, 3]
    exact = float(cKDTree(centres).query(body)[0].min()) - field.offset_mm
    got = result.clearance_mm["blob"]
    assert got <= exact + 1e-9
    assert exact - got <= 2 * field.bound_mm + 0.5 * s.anatomy[0].resolution_mm


def _stl(path: Path, mesh: trimesh.Trimesh, space: str | None) -> None:
    text = mesh.export(file_type="stl_ascii")
    head = f"solid {'SPACE=' + space if space else 'model'}\n"
    path.write_text(head + text.split("\n", 1)[1])


def test_a_surface_plan_avoids_it_and_its_clearance_is_exact_to_the_bound(tmp_path: Path) -> None:
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=2.0)
    mesh.apply_translation((50.0, 60.0, 8.0))
    _stl(tmp_path / "ball.stl", mesh, "RAS")
    extra = (
        '\n[[structures]]\nname = "ball"\nkind = "surface"\nfile = "ball.stl"\nspacing_mm = 0.25\n'
    )
    s = load_scenario(_write(tmp_path, extra))
    result = plan_static(s)
    body = _body(s, result, 0.05)
    tri = mesh.vertices[mesh.faces]
    exact = min(
        float(point_triangle_distances(p, tri[:, 0], tri[:, 1], tri[:, 2]).min()) for p in body
    )
    got = result.clearance_mm["ball"]
    surface = s.anatomy[0]
    assert got <= exact + 1e-9
    assert exact - got <= 2 * surface.bound_mm + 0.5 * surface.resolution_mm + 0.05


def test_a_changed_image_is_another_world(tmp_path: Path) -> None:
    labels, affine = _blob()
    _write_nrrd(tmp_path / "blob.nrrd", labels, affine, "RAS")
    extra = '\n[[structures]]\nname = "blob"\nkind = "label"\nfile = "blob.nrrd"\nlabel = 7\n'
    path = _write(tmp_path, extra)
    before = scenario_digest(load_scenario(path))
    labels[0, 0, 0] = 7
    _write_nrrd(tmp_path / "blob.nrrd", labels, affine, "RAS")
    assert scenario_digest(load_scenario(path)) != before


def _error_lines(capsys: pytest.CaptureFixture[str], path: Path) -> list[str]:
    code = main(
        ["plan", str(path), "--planner", "static", "--no-figure", "--out", str(path.parent / "out")]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert all(line.startswith("needlesteer: error:") for line in err), err
    return err


def test_bad_anatomy_gives_one_clear_line_each(tmp_path: Path, capsys) -> None:
    labels, affine = _blob()
    _write_nrrd(tmp_path / "lps.nrrd", labels, affine, "LPS")
    _write_nrrd(tmp_path / "nospace.nrrd", labels, affine, None)
    (tmp_path / "broken.nrrd").write_bytes(b"NRRD0004\nthis is not a header\n")
    open_mesh = trimesh.creation.icosphere(subdivisions=2, radius=2.0)
    open_mesh.apply_translation((30.0, 60.0, 5.0))
    open_mesh = trimesh.Trimesh(open_mesh.vertices, open_mesh.faces[:-3])
    _stl(tmp_path / "open.stl", open_mesh, "RAS")
    label = '\n[[structures]]\nname = "s"\nkind = "label"\nfile = "{}"\nlabel = {}\n{}'
    cases = {
        "unreadable": (label.format("broken.nrrd", 7, ""), "cannot read"),
        "missing label": (label.format("lps.nrrd", 9, ""), "label 9 is not in"),
        "frames contradict": (
            label.format("lps.nrrd", 7, 'frame = "RAS"\n'),
            "says its space is LPS",
        ),
        "no frame said": (label.format("nospace.nrrd", 7, ""), "does not say its frame"),
        "open surface": (
            '\n[[structures]]\nname = "s"\nkind = "surface"\nfile = "open.stl"\n',
            "is not a closed surface",
        ),
        "target inside": (
            '\n[[structures]]\nname = "s"\nkind = "tube"\n'
            "points_mm = [[52.66, 90.0, 5.08], [52.66, 100.0, 5.08]]\nradius_mm = 1.0\n",
            "inside or on structure 's'",
        ),
        "no such file": (label.format("nowhere.nrrd", 7, ""), "is not an existing file"),
        "bad radii": (
            '\n[[structures]]\nname = "s"\nkind = "tube"\n'
            "points_mm = [[30.0, 50.0, 5.0], [40.0, 50.0, 5.0]]\nradii_mm = [1.0]\n",
            "structures[0].radii_mm",
        ),
    }
    for name, (extra, needle) in cases.items():
        err = _error_lines(capsys, _write(tmp_path, extra, name=name.replace(" ", "-")))
        assert len(err) == 1, (name, err)
        assert needle in err[0], (name, err)


def test_a_target_label_gives_its_centroid_and_the_tolerance_the_region_allows(tmp_path: Path):
    labels, affine = _blob(centre=(52.0, 90.0, 5.0), radius=4.0)
    _write_nrrd(tmp_path / "lesion.nrrd", labels, affine, "RAS")
    text = BASE.replace(
        '[target]\nname = "G"\nposition_mm = [52.66, 97.64, 5.08]\ntolerance_mm = 0.5\n',
        '[target]\nname = "G"\nfile = "lesion.nrrd"\nlabel = 7\n',
    )
    assert "lesion.nrrd" in text
    (tmp_path / "t.toml").write_text(text)
    s = load_scenario(tmp_path / "t.toml")
    np.testing.assert_allclose(s.target.position_mm, (52.0, 90.0, 5.0), atol=1e-9)
    # the nearest voxel outside the ball of radius 4 is sqrt(17) mm from its centre; less
    # half a voxel (the field's offset) and the field's bound (half a cell's diagonal)
    assert s.tolerance_mm == pytest.approx(np.sqrt(17.0) - 0.5 - np.sqrt(3) / 2, abs=1e-6)
    with pytest.raises(ScenarioError, match="label 8 is not in"):
        (tmp_path / "u.toml").write_text(text.replace("label = 7", "label = 8"))
        load_scenario(tmp_path / "u.toml")


def test_the_dynamic_planner_moves_the_structures_with_the_tissue():
    s = load_scenario(NAME)
    model = TissueModel.from_scenario(s)
    tracked = [n for n in model.marker_names if n.startswith("@")]
    assert tracked[:2] == ["@portal trunk:1", "@portal trunk:2"]
    assert "@gallbladder:8" in tracked and len(tracked) == 9 + 8  # 3 tubes of 3, a box
    moving = plan_dynamic(s, model=model)
    held = plan_static(s)
    assert moving.status == "reached"
    # the tissue moves the crossing branch: its clearance differs from the still one's
    assert moving.clearance_mm["branch across"] != pytest.approx(
        held.clearance_mm["branch across"], abs=1e-3
    )
    for spec in s.structures:
        assert moving.clearance_mm[spec.name] > s.needle.radius_mm
    # a name of the tissue's own is refused
    with pytest.raises(ScenarioError, match="are the tissue's"):
        scenario_from_dict(
            {**scenario_to_dict(s), "target": {**scenario_to_dict(s)["target"], "name": "@lesion"}}
        )


@pytest.mark.slow
def test_needlesteer_plan_of_the_built_in_case_reaches_the_lesion(tmp_path: Path) -> None:
    out = tmp_path / "liver"
    assert main(["plan", NAME, "--out", str(out), "--no-cache"]) == 0
    plan = json.loads((out / "plan.json").read_text())
    assert plan["status"] == "reached" and plan["planner"] == "dynamic"
    radius = load_scenario(NAME).needle.radius_mm
    assert set(plan["structures"]) == {
        "portal trunk",
        "branch across",
        "branch deep",
        "gallbladder",
    }
    assert all(plan["clearance_mm"][name] > radius for name in plan["structures"])
    assert "moves it" in plan["structures"]["branch across"]["clearance"]
    assert (out / "anatomy.png").stat().st_size > 10_000
    # the plan's needle for Slicer ends where its timeline does (the planned axis)
    curve = json.loads((out / "plan.mrk.json").read_text())["markups"][0]
    end = np.array(curve["controlPoints"][-1]["position"])
    np.testing.assert_allclose(end, plan["timeline"]["tip_mm"][-1], atol=2e-6)


def _read_vtp(path: Path) -> tuple[np.ndarray, np.ndarray, str]:
    """Points, triangles and the SPACE field of a PolyData file we write."""
    import xml.etree.ElementTree as ET

    root = ET.parse(path).getroot()
    points = np.array(root.find(".//Points/DataArray").text.split(), float).reshape(-1, 3)
    conn = root.find(".//Polys/DataArray[@Name='connectivity']").text.split()
    space = root.find(".//FieldData/Array[@Name='SPACE']").text.split()
    text = "".join(chr(int(c)) for c in space if c != "0")
    return points, np.array(conn, int).reshape(-1, 3), text


def test_plan_writes_each_structure_as_a_model_where_the_insertion_leaves_it(tmp_path: Path):
    from needlesteer.anatomy.moving import moved, tracking_points
    from needlesteer.io.structure_models import model_file_names, write_structure_models

    out = tmp_path / "m"
    assert main(["plan", NAME, "--planner", "static", "--no-figure", "--out", str(out)]) == 0
    s = load_scenario(NAME)
    files = model_file_names([t.name for t in s.structures])
    assert files[0] == "structure-portal_trunk.vtp"
    for built, file in zip(s.anatomy, files, strict=True):
        points, triangles, space = _read_vtp(out / file)
        assert space == "RAS" and triangles.max() < len(points)
        d = built.point_distances(points)
        if built.kind == "tube":  # rings on the tube's surface (a disc's rim, not the hull's)
            assert np.abs(d).max() < 0.05
        else:  # a label's voxel faces: within a voxel of its field's zero
            assert np.abs(d).max() <= built.field.spacing_mm.max()
        assert len(triangles) > 100
    # moved by their tracking points, they are written where the points are
    shift = np.array([0.0, 0.5, -0.25])
    rest = [tracking_points(b) for b in s.anatomy]
    now = [r + shift for r in rest]
    write_structure_models(tmp_path, s.anatomy, now, rest, "LPS")
    for built, file, r in zip(s.anatomy, files, now, strict=True):
        points, _, space = _read_vtp(tmp_path / file)
        assert space == "LPS"
        d = moved(built, r, tracking_points(built)).point_distances(points)
        bound = 0.05 if built.kind == "tube" else built.field.spacing_mm.max()
        assert np.abs(d).max() <= bound


def test_a_safest_target_is_the_point_of_the_region_reached_with_the_widest_clearance(
    tmp_path: Path,
) -> None:
    from needlesteer.planning.target_search import search_target

    text = (
        Path(str(resources.files("needlesteer"))) / "data" / "scenarios" / f"{NAME}.toml"
    ).read_text()
    text = text.replace("../anatomy/", str(SHIPPED) + "/")
    assert text.count("label = 3 ") == 1
    (tmp_path / "safe.toml").write_text(text.replace("label = 3 ", 'choose = "safest"\nlabel = 3 '))
    s = load_scenario(tmp_path / "safe.toml")
    points = [p for p, _ in s.target_alternatives]
    assert points[0] == s.target.position_mm  # the centroid first, once
    assert len(set(points)) == len(points) > 5
    labels, ijk_to_ras = label_map()
    for p, tol in s.target_alternatives:  # inside the lesion, with the depth it allows
        ijk = np.rint(np.linalg.solve(ijk_to_ras[:3, :3], np.subtract(p, ijk_to_ras[:3, 3])))
        assert labels[tuple(ijk.astype(int))] == 3 and 0.0 < tol <= s.tolerance_mm + 1e-9
    aimed, search = search_target(s)
    chosen = search.candidates[search.chosen]
    reached = [c for c in search.candidates if c.status == "reached"]
    assert chosen.min_clearance_mm == max(c.min_clearance_mm for c in reached)
    assert (
        chosen.min_clearance_mm > search.candidates[0].min_clearance_mm
    )  # wider than the centroid
    assert aimed.target.position_mm == chosen.position_mm
    assert aimed.tolerance_mm == chosen.tolerance_mm
    again = scenario_from_dict(scenario_to_dict(s))
    assert again.target_alternatives == s.target_alternatives


def test_a_tubes_point_distances_are_its_chord_distances_of_points() -> None:
    from needlesteer.anatomy.tube import Tube

    rng = np.random.default_rng(8)
    for _ in range(100):
        n = int(rng.integers(1, 6))
        tube = Tube("v", np.cumsum(rng.normal(size=(n, 3)) * 5.0, 0), rng.uniform(0.3, 2.5, n))
        x = rng.normal(size=(200, 3)) * 10.0
        np.testing.assert_allclose(tube.point_distances(x), tube.chord_distances(x, x), atol=1e-12)
