"""The plan for 3D Slicer: the markups file and the VTK polyline, read back."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from needlesteer.cli import main
from needlesteer.io.slicer_files import (
    MARKUPS_SCHEMA,
    needle_axis,
    plan_markups,
    read_markups,
    write_needle_vtp,
    write_plan_markups,
)
from needlesteer.kinematics import positions_at_depths
from needlesteer.scenario import (
    ScenarioError,
    load_scenario,
    scenario_from_dict,
    scenario_to_dict,
)

T0 = np.array([[0.0, -1, 0, 53], [0, 0, 1, 0], [-1, 0, 0, 5], [0, 0, 0, 1]])
ROT, LENS, KAPPA = np.array([0.2, 2.9, -0.3]), np.array([33.3, 33.3, 32.4]), 2e-3


def test_the_axis_has_a_point_every_mm_and_at_each_segment_s_end() -> None:
    arc, axis = needle_axis(T0, ROT, LENS, KAPPA)
    assert np.all(np.isin(np.cumsum(LENS), arc)) and arc[0] == 0.0 and arc[-1] == LENS.sum()
    assert np.diff(arc).max() <= 1.0 + 1e-12
    np.testing.assert_allclose(axis, positions_at_depths(T0, ROT, LENS, KAPPA, arc), atol=0)


def test_the_markups_file_reads_back_as_written(tmp_path: Path) -> None:
    arc, axis = needle_axis(T0, ROT, LENS, KAPPA)
    markers = {
        "markers before": {"G": [52.0, 98.0, 5.0]},
        "markers after": {"G": [52.5, 99.0, 5.1]},
    }
    write_plan_markups(tmp_path / "p.mrk.json", plan_markups(arc, axis, LENS, markers))
    data = json.loads((tmp_path / "p.mrk.json").read_text())
    assert data["@schema"] == MARKUPS_SCHEMA
    assert [m["type"] for m in data["markups"]] == ["Curve", "Fiducial", "Fiducial"]
    assert all(
        m["coordinateSystem"] == "RAS" and m["coordinateUnits"] == "mm" for m in data["markups"]
    )
    back = read_markups(tmp_path / "p.mrk.json")
    np.testing.assert_allclose(np.array([p for _, p in back["needle"]]), axis, atol=1e-6)
    assert back["markers after"] == [("G", pytest.approx(np.array([52.5, 99.0, 5.1])))]
    ends = [c["description"] for c in data["markups"][0]["controlPoints"]]
    assert ends[0] == "arc 0.000 mm, segment 1" and ends[-1] == "arc 99.000 mm, segment 3"


def test_an_lps_file_is_read_into_ras_and_another_system_is_refused(tmp_path: Path) -> None:
    lps = {"@schema": MARKUPS_SCHEMA, "markups": [{"type": "Fiducial", "controlPoints": [
        {"label": "T", "position": [1.0, 2.0, 3.0]}]}]}  # fmt: skip
    (tmp_path / "a.mrk.json").write_text(json.dumps(lps))
    assert read_markups(tmp_path / "a.mrk.json")["Fiducial-1"][0][0] == "T"
    np.testing.assert_array_equal(
        read_markups(tmp_path / "a.mrk.json")["Fiducial-1"][0][1], [-1, -2, 3]
    )
    lps["markups"][0]["coordinateSystem"] = "IJK"
    (tmp_path / "b.mrk.json").write_text(json.dumps(lps))
    with pytest.raises(ValueError, match=r"markups\[0\].coordinateSystem = 'IJK' .* RAS or LPS"):
        read_markups(tmp_path / "b.mrk.json")
    (tmp_path / "c.mrk.json").write_text("{}")
    with pytest.raises(ValueError, match="not a markups file"):
        read_markups(tmp_path / "c.mrk.json")


def test_the_polyline_holds_the_axis_and_its_arc_lengths(tmp_path: Path) -> None:
    arc, axis = needle_axis(T0, ROT, LENS, KAPPA)
    write_needle_vtp(tmp_path / "n.vtp", arc, axis)
    piece = ET.parse(tmp_path / "n.vtp").getroot().find("PolyData/Piece")
    assert piece is not None and piece.get("NumberOfPoints") == str(len(arc))

    def array(path: str) -> np.ndarray:
        node = piece.find(path)
        assert node is not None and node.text is not None
        return np.array(node.text.split(), dtype=float)

    np.testing.assert_allclose(array("Points/DataArray").reshape(-1, 3), axis, atol=1e-6)
    np.testing.assert_allclose(array("PointData/DataArray"), arc, atol=1e-6)
    np.testing.assert_array_equal(
        array("Lines/DataArray[@Name='connectivity']"), np.arange(len(arc))
    )
    np.testing.assert_array_equal(array("Lines/DataArray[@Name='offsets']"), [len(arc)])


def test_plan_writes_the_files_for_slicer_where_plan_json_says(tmp_path: Path) -> None:
    out = tmp_path / "o"
    assert main(["plan", "--planner", "static", "--no-figure", "--out", str(out)]) == 0
    plan = json.loads((out / "plan.json").read_text())
    back = read_markups(out / "plan.mrk.json")
    np.testing.assert_allclose(back["needle"][-1][1], plan["tip_final_mm"], atol=2e-6)
    after = dict(back["markers after"])
    np.testing.assert_allclose(after["G"], plan["timeline"]["target_mm"][-1], atol=2e-6)
    np.testing.assert_allclose(after["O5"], plan["timeline"]["obstacles_mm"]["O5"][-1], atol=2e-6)
    assert sorted(dict(back["markers before"])) == ["G", "O1", "O2", "O3", "O4", "O5"]
    assert (out / "needle.vtp").read_text().startswith("<?xml")


def test_a_scenario_says_its_frame_and_the_markups_carry_it(tmp_path: Path) -> None:
    data = scenario_to_dict(load_scenario("paper-phantom"))
    assert "frame" not in data  # the default, RAS, is not written (older digests stay)
    lps = scenario_from_dict({**data, "frame": "LPS"})
    assert lps.frame == "LPS" and scenario_to_dict(lps)["frame"] == "LPS"
    with pytest.raises(ScenarioError, match=r"frame = 'XYZ' is not allowed: .*RAS, LPS"):
        scenario_from_dict({**data, "frame": "XYZ"}, "s.toml")
    arc, axis = needle_axis(T0, ROT, LENS, KAPPA)
    write_plan_markups(tmp_path / "l.mrk.json", plan_markups(arc, axis, LENS, {}, lps.frame))
    nodes = json.loads((tmp_path / "l.mrk.json").read_text())["markups"]
    assert [n["coordinateSystem"] for n in nodes] == ["LPS"]
    as_lps = np.array([p for _, p in read_markups(tmp_path / "l.mrk.json", "LPS")["needle"]])
    as_ras = np.array([p for _, p in read_markups(tmp_path / "l.mrk.json")["needle"]])
    np.testing.assert_allclose(as_lps, axis, atol=1e-6)
    np.testing.assert_allclose(as_ras, axis * [-1.0, -1.0, 1.0], atol=1e-6)
    # the needle's model says its frame where 3D Slicer reads it (a string array: the
    # characters' codes, then 0); a model that does not say is taken as LPS
    for frame, codes in (("RAS", "82 65 83 0"), ("LPS", "76 80 83 0")):
        write_needle_vtp(tmp_path / f"{frame}.vtp", arc, axis, frame)
        text = (tmp_path / f"{frame}.vtp").read_text()
        assert f'Name="SPACE" NumberOfTuples="1" format="ascii">{codes}</Array>' in text


def _case(tmp_path: Path, system: str, extra: str = "") -> Path:
    """The paper phantom with its target, O5 and entry given by the labels of a markups file
    in ``system`` (the same points: LPS ones negated in x and y)."""
    sign = np.array([-1.0, -1.0, 1.0]) if system == "LPS" else np.ones(3)
    pts = {"T-1": [52.66, 97.64, 5.08], "V-1": [53.6, 70.11, 5.15], "E-1": [53.0, 0.0, 5.0]}
    node = {"type": "Fiducial", "coordinateSystem": system, "controlPoints": [
        {"label": k, "position": list(np.array(v) * sign)} for k, v in pts.items()]}  # fmt: skip
    (tmp_path / "case.mrk.json").write_text(
        json.dumps({"@schema": MARKUPS_SCHEMA, "markups": [node]})
    )
    text = (resources.files("needlesteer") / "data/scenarios/paper-phantom.toml").read_text()
    text = text.replace("position_mm = [52.66, 97.64, 5.08]", 'markup = "T-1"')
    text = text.replace("position_mm = [53.60, 70.11, 5.15]", 'markup = "V-1"')
    text = text.replace("start_mm = [53.0, 0.0, 5.0]", 'start_markup = "E-1"')
    path = tmp_path / "case.toml"
    path.write_text('markups = "case.mrk.json"\n' + extra + text)
    return path


@pytest.mark.parametrize("system", ["RAS", "LPS"])
def test_a_scenario_takes_its_markers_from_a_markups_file(tmp_path: Path, system: str) -> None:
    s = load_scenario(_case(tmp_path, system))
    builtin = load_scenario("paper-phantom")
    np.testing.assert_allclose(s.target.position_mm, builtin.target.position_mm, atol=1e-12)
    np.testing.assert_allclose(s.obstacle_positions_mm, builtin.obstacle_positions_mm, atol=1e-12)
    np.testing.assert_allclose(s.entry.start_mm, builtin.entry.start_mm, atol=1e-12)
    assert "markups" not in scenario_to_dict(s)  # the numbers are kept, not the reference


def test_a_markups_label_that_is_missing_or_doubled_is_an_error_naming_it(tmp_path: Path) -> None:
    path = _case(tmp_path, "RAS")
    path.write_text(path.read_text().replace('markup = "V-1"', 'markup = "V-9"'))
    with pytest.raises(ScenarioError, match=r"obstacles\[4\].markup = 'V-9' is not a point of "
                       r"case.mrk.json \(it has E-1, T-1, V-1\)"):  # fmt: skip
        load_scenario(path)
    path.write_text(
        path.read_text().replace('markup = "T-1"', 'markup = "T-1"\nposition_mm = [1, 2, 3]')
    )
    with pytest.raises(
        ScenarioError, match=r"target\.markup and target\.position_mm are both given"
    ):
        load_scenario(path)
    (tmp_path / "case.mrk.json").write_text("not json")
    with pytest.raises(ScenarioError, match=r"markups = 'case\.mrk\.json': cannot be read"):
        load_scenario(path)


def test_every_point_list_is_written_however_many() -> None:
    arc, axis = needle_axis(T0, ROT, LENS, KAPPA)
    groups = {f"g{i}": {"P": [float(i), 0.0, 0.0]} for i in range(3)}
    names = [n["name"] for n in plan_markups(arc, axis, LENS, groups)["markups"]]
    assert names == ["needle", "g0", "g1", "g2"]
