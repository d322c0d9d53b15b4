"""Bad input through the CLI: exit code 2, one 'needlesteer: error:' line per problem.

Every case is a user's mistake: a scenario file edited from the built-in ``paper-phantom.toml``
(one problem each), a name or path that does not exist, or a bad command-line flag. The CLI
must answer with exit code 2, only lines starting ``needlesteer: error:`` on stderr, no
traceback, and for a single problem exactly one line that names the field and the bad value.
"""

from __future__ import annotations

import json
import tomllib
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any

import pytest
import tomli_w

from needlesteer.cli import main

PREFIX = "needlesteer: error:"
BASE_TEXT = (
    resources.files("needlesteer")
    .joinpath("data", "scenarios", "paper-phantom.toml")
    .read_text(encoding="utf-8")
)

TextEdit = Callable[[str], str]
Argv = Callable[[Path], list[str]]


def _replace(old: str, new: str) -> TextEdit:
    """A text edit that replaces ``old`` (which must occur exactly once) by ``new``."""

    def edit(text: str) -> str:
        assert text.count(old) == 1, f"{old!r} must occur once in paper-phantom.toml"
        return text.replace(old, new)

    return edit


def _table(change: Callable[[dict[str, Any]], None]) -> TextEdit:
    """A text edit made on the parsed TOML table and written back with tomli_w."""

    def edit(text: str) -> str:
        data = tomllib.loads(text)
        change(data)
        return tomli_w.dumps(data)

    return edit


def _set(section: str, key: str, value: Any) -> TextEdit:
    def change(data: dict[str, Any]) -> None:
        assert key in data[section]
        data[section][key] = value

    return _table(change)


def _delete(section: str, key: str) -> TextEdit:
    def change(data: dict[str, Any]) -> None:
        del data[section][key]

    return _table(change)


def _set_obstacle(index: int, key: str, value: Any) -> TextEdit:
    def change(data: dict[str, Any]) -> None:
        data["obstacles"][index][key] = value

    return _table(change)


def _straight_needle_off_line_target(data: dict[str, Any]) -> None:
    """Curvature 0 and the target moved to x = 45 mm, 8 mm off the straight insertion line."""
    data["needle"]["curvature_per_mm"] = 0.0
    data["target"]["position_mm"] = [45.0, 97.64, 5.08]


def _write(tmp_path: Path, text: str, name: str = "bad.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def _simulate_argv(tmp_path: Path, *flags: str) -> list[str]:
    """A short straight insertion of the default scenario, with ``flags``."""
    return [
        "simulate",
        "--bevel-deg",
        "0",
        "--lengths-mm",
        "10",
        *flags,
        "--out",
        str(tmp_path / "out"),
    ]


def _plan_argv(tmp_path: Path, scenario: str) -> list[str]:
    return ["plan", scenario, "--out", str(tmp_path / "out"), "--no-figure"]


def _error_lines(rc: int, out: str, err: str) -> list[str]:
    """Check what every bad input must give and return the stderr lines."""
    shown = f"rc={rc}\n--- stdout\n{out}\n--- stderr\n{err}"
    assert rc == 2, shown
    assert "Traceback" not in out and "Traceback" not in err, shown
    lines = err.splitlines()
    assert lines, shown
    for line in lines:
        assert line.startswith(PREFIX), f"line does not start with {PREFIX!r}: {line!r}\n{shown}"
    return lines


def _assert_single(lines: list[str], expected: tuple[str, ...]) -> None:
    assert len(lines) == 1, "expected exactly one error line, got:\n" + "\n".join(lines)
    for text in expected:
        assert text in lines[0], f"{text!r} not in {lines[0]!r}"


# (edit of paper-phantom.toml, substrings the single error line must hold: field and value)
FILE_CASES = [
    pytest.param(
        _set("interaction", "friction_kinetic_n_per_mm", -1.0),
        ("interaction.friction_kinetic_n_per_mm", "-1", ">= 0"),
        id="negative-friction",  # one line: the refused value is not cross-checked again
    ),
    pytest.param(
        _delete("needle", "curvature_per_mm"),
        ("needle.curvature_per_mm", "missing"),
        id="missing-curvature",
    ),
    pytest.param(
        _replace("youngs_modulus_kpa = 30.0", "youngs_modulus_pa = 30.0"),
        ("tissue.youngs_modulus_pa", "youngs_modulus_kpa"),
        id="wrong-unit-key",
    ),
    pytest.param(
        _set("insertion", "segment_lengths_mm", [33.33, 33.33, -10.0]),
        ("insertion.segment_lengths_mm", "-10.0", "> 0"),
        id="negative-segment-length",
    ),
    pytest.param(
        _set("insertion", "segment_lengths_mm", [20.0, 30.0, 40.0]),
        ("insertion.segment_lengths_mm", "[20.0, 30.0, 40.0]", "grow"),
        id="growing-segment-lengths",
    ),
    pytest.param(
        _set("insertion", "segment_lengths_mm", [60.0, 50.0, 50.0]),
        ("insertion.segment_lengths_mm", "160", "needle.length_mm"),
        id="segments-longer-than-needle",
    ),
    pytest.param(
        _set("target", "position_mm", [52.66, 170.0, 5.08]),
        ("target", "position_mm", "170", "outside the tissue"),
        id="target-outside-tissue",
    ),
    pytest.param(
        _set_obstacle(0, "position_mm", [-5.0, 38.18, 4.98]),
        ("O1", "position_mm", "-5", "outside the tissue"),
        id="obstacle-outside-tissue",
    ),
    pytest.param(
        _set_obstacle(0, "position_mm", [53.0, 0.0, 5.0]),
        ("O1", "[53.0, 0.0, 5.0]", "entry point"),
        id="obstacle-on-entry-point",
    ),
    pytest.param(
        _set("needle", "curvature_per_mm", -4.1e-4),
        ("needle.curvature_per_mm", "-0.00041", ">= 0"),
        id="negative-curvature",
    ),
    pytest.param(
        _table(_straight_needle_off_line_target),
        ("needle.curvature_per_mm", "= 0", "curved needle"),
        id="straight-needle-off-line-target",
    ),
    pytest.param(
        _set("planner", "candidates", 1),
        ("planner.candidates", "= 1", ">= 2"),
        id="one-candidate",
    ),
    pytest.param(
        _set("tissue", "youngs_modulus_kpa", 0.0),
        ("tissue.youngs_modulus_kpa", "= 0", ">= 0.01"),
        id="zero-modulus",
    ),
    pytest.param(
        _set("interaction", "axial_loss", 0.9),
        ("interaction.axial_loss", "0.9", "<= 0.5"),
        id="axial-loss-out-of-range",
    ),
    pytest.param(
        _set("mesh", "fixed_edges", ["bottom"]),
        ("mesh.fixed_edges", "bottom", "x_min"),
        id="unknown-fixed-edge",
    ),
    pytest.param(
        _set("tissue", "poisson_ratio", 0.5),
        ("tissue.poisson_ratio", "0.5", "< 0.5"),
        id="poisson-ratio-0.5",
    ),
    pytest.param(
        _set("tissue", "youngs_modulus_kpa", "thirty"),
        ("tissue.youngs_modulus_kpa", "'thirty'", "number"),
        id="string-for-number",
    ),
    pytest.param(
        _set("target", "position_mm", [52.66, 97.64]),
        ("target.position_mm", "[52.66, 97.64]", "3 numbers"),
        id="two-numbers-for-3-vector",
    ),
    pytest.param(
        _replace("youngs_modulus_kpa = 30.0", "youngs_modulus_kpa = nan"),
        ("tissue.youngs_modulus_kpa", "nan", "finite"),
        id="nan-value",
    ),
    pytest.param(
        _replace("[needle]", "[needle"),
        ("bad.toml", "malformed TOML"),
        id="malformed-toml",
    ),
    pytest.param(
        _set("entry", "bevel_zero_direction", [0.0, 1.0, 0.0]),
        ("entry.bevel_zero_direction", "[0.0, 1.0, 0.0]", "perpendicular"),
        id="bevel-zero-not-perpendicular",
    ),
    pytest.param(
        _set("entry", "start_mm", [53.0, 10.0, 5.0]),
        ("entry.start_mm", "[53.0, 10.0, 5.0]", "surface"),
        id="entry-not-on-surface",
    ),
    pytest.param(
        _set_obstacle(1, "name", "O1"),
        ("'O1'", "more than once"),
        id="duplicate-marker-names",
    ),
    pytest.param(
        _replace("[planner]", "[solver]\nsteps = 3\n\n[planner]"),
        ("solver", "not a known key"),
        id="unknown-top-level-section",
    ),
    # found by review: keys and values that once slipped through or exhausted the machine
    pytest.param(
        _replace("tolerance_mm = 0.5", "tolerance_m = 0.0005"),
        ("target.tolerance_m", "tolerance_mm"),
        id="wrong-unit-key-in-target",
    ),
    pytest.param(
        _set_obstacle(4, "radius_m", 0.004),
        ("obstacles[4].radius_m", "radius_mm"),
        id="wrong-unit-key-in-obstacle",
    ),
    pytest.param(
        _table(lambda data: data["planner"].update(aim="sideways")),
        ("planner.aim", "sideways", "exact, cost"),
        id="unknown-aim",
    ),
    pytest.param(
        _table(lambda data: data["planner"].update(aim=["exact"])),
        ("planner.aim", "['exact']", "exact, cost"),
        id="aim-a-list",
    ),
    pytest.param(
        _set("planner", "candidates", 99999999999),
        ("planner.candidates", "99999999999", "<= 3600"),
        id="huge-candidate-count",
    ),
    pytest.param(
        _set("insertion", "speed_mm_s", 1e-6),
        ("insertion.speed_mm_s", "1e-06", ">= 0.01"),
        id="crawling-speed",
    ),
    pytest.param(
        _set("insertion", "camera_rate_hz", 1e6),
        ("insertion.camera_rate_hz", "1000000", "<= 240"),
        id="huge-camera-rate",
    ),
    pytest.param(
        _set("cost", "sample_spacing_mm", 1e-6),
        ("cost.sample_spacing_mm", "1e-06", ">= 0.01"),
        id="tiny-cost-spacing",
    ),
    pytest.param(
        _set("entry", "direction", [0.0, 0.0, 1.0]),
        ("entry.direction", "into the tissue"),
        id="direction-along-the-entry-face",
    ),
    pytest.param(
        _replace(
            "[planner]",
            '[[regions]]\nshape = "box"\nyoungs_modulus_kpa = 90.0\n'
            "min_mm = [10.0, 10.0]\nmax_mm = [5.0, 20.0]\n\n[planner]",
        ),
        ("regions[0].max_mm", "[5.0, 20.0]", "exceed"),
        id="region-box-inside-out",
    ),
    pytest.param(
        _set_obstacle(0, "name", ""),
        ("obstacles[0].name", "non-empty"),
        id="empty-marker-name",
    ),
    # issue 13: values that once gave a silently wrong answer
    pytest.param(
        _set("needle", "diameter_mm", 1e6),
        ("needle.diameter_mm", "1000000", "<= 10"),
        id="needle-a-metre-wide",  # was blamed on the obstacles
    ),
    pytest.param(
        _set("needle", "curvature_per_mm", 10.0),
        ("needle.curvature_per_mm", "10", "<= 0.2"),
        id="curvature-10-per-mm",  # was a 6.31e3 mm dead zone
    ),
    pytest.param(
        _table(lambda d: d["target"].__setitem__("position_mm", [53.0, 0.0, 5.0])),
        ("target.position_mm", "[53.0, 0.0, 5.0]", "ahead of the entry"),
        id="target-on-the-entry",  # was 'reached' by plan, 'not reachable' by reach
    ),
    pytest.param(
        _replace("youngs_modulus_kpa = 30.0", "youngs_modulus_kpa = 1e300"),
        ("tissue.youngs_modulus_kpa", "1e+300", "<= 100000"),
        id="modulus-1e300",
    ),
    pytest.param(
        _set_obstacle(1, "name", "tip"),
        ("obstacles[1].name", "'tip'", "needle tip"),
        id="obstacle-named-tip",  # was a second 'tip' in markers.csv
    ),
    pytest.param(
        _set_obstacle(1, "name", "O2\nx"),
        ("obstacles[1].name", "printable"),
        id="name-with-a-newline",  # broke every one-line output
    ),
    pytest.param(
        _set("tissue", "size_mm", [8000.0, 15000.0, 20.0]),
        ("tissue mesh", "elements", "coarsen"),
        id="tissue-too-large-to-mesh",  # was a hang building the mesh
    ),
]


@pytest.mark.parametrize(("edit", "expected"), FILE_CASES)
def test_bad_scenario_file_gives_one_clear_line(
    edit: TextEdit, expected: tuple[str, ...], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _write(tmp_path, edit(BASE_TEXT))
    rc = main(_plan_argv(tmp_path, str(path)))
    captured = capsys.readouterr()
    lines = _error_lines(rc, captured.out, captured.err)
    _assert_single(lines, expected)
    assert not (tmp_path / "out" / "plan.json").exists()


# (argv built from tmp_path, substrings the single error line must hold)
ARGV_CASES = [
    pytest.param(
        lambda tmp: _plan_argv(tmp, "no-such-scenario"),
        ("'no-such-scenario'", "paper-phantom"),
        id="unknown-scenario-name",
    ),
    pytest.param(
        lambda tmp: _plan_argv(tmp, str(tmp / "absent.toml")),
        ("absent.toml", "existing file"),
        id="missing-file",
    ),
    pytest.param(
        lambda tmp: ["plan", "--foo", "--out", str(tmp / "out"), "--no-figure"],
        ("--foo",),
        id="unknown-flag",
    ),
    pytest.param(
        lambda tmp: ["plan", "--candidates", "1", "--out", str(tmp / "out"), "--no-figure"],
        ("--candidates", "1"),
        id="candidates-1",
    ),
    pytest.param(
        lambda tmp: ["plan", "--segments", "0", "--out", str(tmp / "out"), "--no-figure"],
        ("--segments", "0"),
        id="segments-0",
    ),
    pytest.param(
        lambda tmp: ["plan", "--segments", "51", "--out", str(tmp / "out"), "--no-figure"],
        ("--segments", "51"),
        id="segments-51",
    ),
    pytest.param(
        lambda tmp: ["plan", "--format", "xml", "--out", str(tmp / "out"), "--no-figure"],
        ("--format", "xml"),
        id="format-xml",
    ),
    pytest.param(
        lambda tmp: ["reproduce", "paper", "--aim", "sideways", "--out", str(tmp / "out")],
        ("--aim", "sideways", "exact", "cost"),
        id="reproduce-unknown-aim",
    ),
    pytest.param(
        lambda tmp: ["evaluate", "--bevel-deg", "0,180", "--lengths-mm", "34,33,33"],
        ("--bevel-deg", "2", "--lengths-mm", "3"),
        id="evaluate-count-mismatch",
    ),
    pytest.param(
        lambda tmp: ["evaluate", "--bevel-deg", "a,b", "--lengths-mm", "1,2"],
        ("--bevel-deg", "'a,b'"),
        id="evaluate-non-numeric-angles",
    ),
    pytest.param(
        lambda tmp: [
            "plan",
            "--out",
            str(_write(tmp, "not a folder\n", "a-file")),
            "--no-figure",
        ],
        ("--out", "a-file"),
        id="out-is-a-file",
    ),
    pytest.param(
        lambda tmp: ["closed-loop", "--noise-mm", "-1", "--out", str(tmp / "out")],
        ("--noise-mm", "-1", "0..50"),
        id="closed-loop-negative-noise",
    ),
    pytest.param(
        lambda tmp: ["closed-loop", "--drop", "1.5", "--out", str(tmp / "out")],
        ("--drop", "1.5", "0..0.9"),
        id="closed-loop-drop-above-one",
    ),
    pytest.param(
        lambda tmp: ["closed-loop", "--rate-hz", "nan", "--out", str(tmp / "out")],
        ("--rate-hz", "nan"),
        id="closed-loop-rate-nan",
    ),
    pytest.param(
        lambda tmp: ["closed-loop", "--torsion-lag", "2", "--out", str(tmp / "out")],
        ("--torsion-lag", "2"),
        id="closed-loop-lag-2",
    ),
    # issue 13
    pytest.param(
        lambda tmp: [
            "closed-loop",
            "--latency-frames",
            "100",
            "--rate-hz",
            "1",
            "--out",
            str(tmp / "out"),
        ],
        ("--latency-frames 100", "--rate-hz 1", "100 s", "first segment"),
        id="closed-loop-latency-longer-than-a-segment",  # was an IndexError
    ),
    pytest.param(
        lambda tmp: ["closed-loop", "--rate-hz", "1000", "--out", str(tmp / "out")],
        ("--rate-hz 1000", "0.5..60"),
        id="closed-loop-1000-hz",  # was minutes of silence
    ),
    pytest.param(
        lambda tmp: [
            "simulate",
            str(
                _write(
                    tmp,
                    BASE_TEXT.replace("speed_mm_s = 5.0", "speed_mm_s = 0.01").replace(
                        "camera_rate_hz = 12.0", "camera_rate_hz = 240.0"
                    ),
                )
            ),
            "--bevel-deg",
            "0",
            "--lengths-mm",
            "60",
            "--out",
            str(tmp / "out"),
        ],
        ("model steps", "speed_mm_s = 0.01", "camera_rate_hz = 240", "100000"),
        id="simulate-a-million-steps",  # was hours of simulation
    ),
    pytest.param(
        lambda tmp: ["evaluate", "--bevel-deg", "0.2,,178.86", "--lengths-mm", "34,33,33"],
        ("--bevel-deg", "'0.2,,178.86'", "empty item"),
        id="empty-list-item",  # was silently dropped
    ),
    pytest.param(
        lambda tmp: _simulate_argv(tmp, "--perturb", "0.3", "--seed", "-1"),
        ("--seed", "-1", "0.."),
        id="negative-seed",  # was a traceback from numpy
    ),
    pytest.param(
        lambda tmp: _simulate_argv(tmp, "--seed", "3"),
        ("--seed 3", "--perturb"),
        id="seed-without-perturb",  # was silently ignored
    ),
    pytest.param(
        lambda tmp: _simulate_argv(tmp, "--cache", str(_write(tmp, "x", "a-file"))),
        ("--cache", "a-file", "not a folder"),
        id="cache-is-a-file",  # was reported as an --out problem
    ),
    pytest.param(
        lambda tmp: ["plan", "--out", ""],
        ("--out", "empty"),
        id="out-empty",
    ),
    pytest.param(
        lambda tmp: [
            "simulate",
            "--bevel-deg",
            ",".join(["0"] * 10_000),
            "--lengths-mm",
            ",".join(["0.01"] * 10_000),
            "--out",
            str(tmp / "out"),
        ],
        ("10000 segments", "at most 50"),
        id="simulate-10000-segments",  # was minutes of silence
    ),
    pytest.param(
        lambda tmp: [
            "evaluate",
            "--bevel-deg",
            ",".join(["0"] * 60),
            "--lengths-mm",
            ",".join(["1"] * 60),
        ],
        ("60 segments", "at most 50"),
        id="evaluate-60-segments",
    ),
    pytest.param(
        lambda tmp: ["reproduce", "paper", "--draws", "5000", "--out", str(tmp / "out")],
        ("--draws", "5000", "0..1000"),
        id="reproduce-5000-draws",
    ),
    pytest.param(
        lambda tmp: _simulate_argv(tmp, "--allow-unreached"),
        ("--allow-unreached", "--plan"),
        id="allow-unreached-without-a-plan",
    ),
    pytest.param(
        lambda tmp: _simulate_argv(tmp, "--another-world"),
        ("--another-world", "--plan"),
        id="another-world-without-a-plan",
    ),
    pytest.param(
        lambda tmp: [
            "plan",
            "--world",
            str(_write(tmp, "x = 1\n", "w.toml")),
            "--out",
            str(tmp / "out"),
        ],
        ("--world", "--execute"),
        id="world-without-execute",
    ),
]


@pytest.mark.parametrize(("argv", "expected"), ARGV_CASES)
def test_bad_command_line_gives_one_clear_line(
    argv: Argv, expected: tuple[str, ...], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc = main(argv(tmp_path))
    captured = capsys.readouterr()
    lines = _error_lines(rc, captured.out, captured.err)
    _assert_single(lines, expected)


def test_two_problems_are_reported_together(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = _replace("poisson_ratio = 0.45", "poisson_ratio = 0.5")(BASE_TEXT)
    text = _replace("curvature_per_mm = 4.75e-4", "curvature_per_mm = -4.1e-4")(text)
    rc = main(_plan_argv(tmp_path, str(_write(tmp_path, text))))
    captured = capsys.readouterr()
    lines = _error_lines(rc, captured.out, captured.err)
    assert len(lines) == 2, lines
    assert any("tissue.poisson_ratio" in line and "0.5" in line for line in lines), lines
    assert any("needle.curvature_per_mm" in line and "-0.00041" in line for line in lines), lines


# bad recordings for 'needlesteer calibrate': (tracks CSV text, header TOML, expected)
GOOD_HEADER = "[plan]\nbevel_deg = [0.2, 178.86, -0.24]\nbase_travel_mm = [34, 33, 33]\n"
GOOD_CSV = "t_s,marker,x_mm,y_mm,z_mm\n" + "".join(
    f"{0.5 * i},O2,55.38,{39.87 + 0.01 * i:.2f},\n" for i in range(4)
)
RECORDING_CASES = [
    pytest.param(
        "t_s,marker,x_mm,z_mm\n0.0,O2,55.38,5.1\n",
        GOOD_HEADER,
        ("missing column y_mm",),
        id="missing-column",
    ),
    pytest.param(
        GOOD_CSV + "2.0,O9,55.4,40.0,\n",
        GOOD_HEADER,
        ("marker 'O9'", "O2"),
        id="unknown-marker",
    ),
    pytest.param(
        GOOD_CSV + "0.2,O2,55.4,40.0,\n",
        GOOD_HEADER,
        ("line 6", "t_s = 0.2 after 1.5", "increase"),
        id="time-goes-back",
    ),
    pytest.param(
        GOOD_CSV + "2.0,O2,nan,40.0,\n",
        GOOD_HEADER,
        ("line 6", "x_mm = 'nan'", "finite"),
        id="nan",
    ),
    pytest.param(
        GOOD_CSV,
        "[plan]\nbevel_deg = [0.2, 178.86, -0.24]\nbase_travel_mm = [60, 60, 40]\n",
        ("base_travel_mm sums to 160", "needle.length_mm = 150"),
        id="plan-longer-than-the-needle",
    ),
    pytest.param(
        GOOD_CSV,
        "[plan]\nbevel_deg = [0.2, 178.86]\nbase_travel_mm = [34, 33, 33]\n",
        ("plan.bevel_deg has 2 angles", "3 segments"),
        id="angles-and-segments-differ",
    ),
    pytest.param(
        GOOD_CSV + "2.0,O2,1e300,40.0,\n",
        GOOD_HEADER,
        ("row 5", "1e+300", "outside the tissue"),
        id="track-at-1e300",  # was chi2 inf and 'identifiable: yes'
    ),
    pytest.param(
        GOOD_CSV,
        GOOD_HEADER + "[uncertainty]\nsigma_mm = -1\n",
        ("uncertainty.sigma_mm = -1", "> 0"),
        id="negative-sigma",
    ),
]


@pytest.mark.parametrize(("tracks", "header", "expected"), RECORDING_CASES)
def test_bad_recording_gives_one_clear_line(
    tracks: str,
    header: str,
    expected: tuple[str, ...],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    csv_path = _write(tmp_path, tracks, "run.csv")
    _write(tmp_path, header, "run.toml")
    argv = ["calibrate", "--observations", str(csv_path), "--out", str(tmp_path / "out")]
    rc = main([*argv, "--no-figure"])
    captured = capsys.readouterr()
    lines = _error_lines(rc, captured.out, captured.err)
    _assert_single(lines, expected)
    assert not (tmp_path / "out" / "calibration.json").exists()


def test_calibrate_refuses_an_unknown_parameter(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["calibrate", "--observations", "paper-3rotation", "--fit", "curvature,stiffnes"]
    rc = main([*argv, "--out", str(tmp_path / "out")])
    captured = capsys.readouterr()
    _assert_single(_error_lines(rc, captured.out, captured.err), ("stiffnes", "modulus"))


def test_a_mesh_that_does_not_cover_the_tissue_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A mesh file smaller than the tissue block: once a silently wrong model or a
    traceback with exit 1 (which means 'not reached' here)."""
    import meshio
    import numpy as np
    from skfem import MeshTri

    m = MeshTri.init_tensor(np.linspace(0, 60, 7), np.linspace(0, 100, 11))
    points = np.column_stack([m.p.T, np.zeros(m.p.shape[1])])
    meshio.write(str(tmp_path / "small.vtu"), meshio.Mesh(points, [("triangle", m.t.T)]))
    text = BASE_TEXT.rstrip() + '\nfile = "small.vtu"\n'  # [mesh] is the file's last table
    rc = main(_plan_argv(tmp_path, str(_write(tmp_path, text))))
    captured = capsys.readouterr()
    lines = _error_lines(rc, captured.out, captured.err)
    _assert_single(lines, ("small.vtu", "x 0..60, y 0..100", "0..80 x 0..150", "tissue.size_mm"))


def test_a_list_may_start_with_a_negative_number(capsys: pytest.CaptureFixture[str]) -> None:
    """Exactly what the planner prints: once 'expected one argument'."""
    argv = ["evaluate", "--bevel-deg", "-13.25,146.48,-171.11", "--lengths-mm", "34,33,33"]
    rc = main([*argv, "--format", "json"])
    captured = capsys.readouterr()
    assert rc in (0, 1), captured.err
    assert json.loads(captured.out)["bevel_deg"][0] == -13.25
