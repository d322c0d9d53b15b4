"""Outputs a robot can trust: a plan runs only where it was planned, a plan file is read as a
contract, no user file is lost, and a cache cannot poison a later run."""

from __future__ import annotations

import json
import os
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_simulate_cli import FAST, _scenario

import needlesteer.output
from needlesteer.cli import main
from needlesteer.output import atomic_write
from needlesteer.planning.rolling import plan_dynamic
from needlesteer.scenario import load_scenario
from needlesteer.tissue import cache as cache_module
from needlesteer.tissue.cache import ComplianceCache
from needlesteer.tissue.model import TissueModel

# 1.2 mm off the needle's line: outside the cut's patch (1 mm on FAST's 2 mm elements),
# which pushes a target on the line ahead of the tip on so coarse a mesh
MOVED_TARGET = "position_mm = [51.8, 80.0, 5.0]"


def _edited(tmp_path: Path, name: str = "my.toml") -> Path:
    """A user's copy of the (fast) paper phantom with the target moved up to y = 80 mm."""
    text = FAST.replace("pause_after_rotation_s = 10.0", "pause_after_rotation_s = 2.0")
    lines = text.splitlines()
    at = lines.index("[target]")
    pos = next(i for i in range(at, len(lines)) if lines[i].startswith("position_mm"))
    lines[pos] = MOVED_TARGET
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    rc = main(argv)
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    return rc, captured.out, captured.err


def _one_error(rc: int, err: str, *words: str) -> str:
    lines = err.splitlines()
    assert rc == 2, err
    assert len(lines) == 1 and lines[0].startswith("needlesteer: error:"), err
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


@pytest.fixture
def planned(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> Path:
    """The plan of a user's edited scenario (static planner: fast), in ``tmp/r``."""
    rc, _, err = _run(
        ["plan", str(_edited(tmp_path)), "--planner", "static", "--out", str(tmp_path / "r")],
        capsys,
    )
    assert rc == 0, err
    return tmp_path / "r" / "plan.json"


def _simulation(folder: Path) -> dict[str, Any]:
    return json.loads((folder / "simulation.json").read_text(encoding="utf-8"))


# 1. A plan carries its world


@pytest.mark.slow
def test_a_plan_executes_in_the_world_it_was_planned_in(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The issue's case: an edited copy of the phantom, planned (dynamic), then executed from
    the plan file alone; it once ran in the built-in phantom, 16.7 mm off."""
    rc, _, err = _run(["plan", str(_edited(tmp_path)), "--out", str(tmp_path / "r")], capsys)
    assert rc == 0, err
    planned = tmp_path / "r" / "plan.json"
    plan = json.loads(planned.read_text(encoding="utf-8"))
    assert plan["scenario_content"]["target"]["position_mm"] == [51.8, 80.0, 5.0]
    assert len(plan["scenario_sha256"]) == 64
    (tmp_path / "my.toml").unlink()  # the plan needs no scenario file: it carries its world
    out = tmp_path / "s"
    rc, stdout, err = _run(["simulate", "--plan", str(planned), "--out", str(out)], capsys)
    assert rc == 0, err
    sim = _simulation(out)
    assert sim["markers"]["G"]["initial_mm"][:2] == [51.8, 80.0]
    assert sim["executed"]["target_error_mm"] <= plan["scenario_content"]["target"]["tolerance_mm"]
    assert sim["world"]["kind"] == "planned"
    assert sim["world"]["plan_sha256"] == plan["scenario_sha256"] == sim["scenario_sha256"]
    assert "the world the plan was planned in" in stdout


def test_another_scenario_is_refused_unless_said(
    planned: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    other = _scenario(tmp_path)  # the phantom with the target where it was
    argv = ["simulate", str(other), "--plan", str(planned), "--out", str(tmp_path / "s")]
    rc, _, err = _run(argv, capsys)
    _one_error(rc, err, "target.position_mm", "--another-world", "not the world")
    assert not (tmp_path / "s" / "simulation.json").exists()
    rc, stdout, err = _run([*argv, "--another-world"], capsys)
    assert rc == 0, err
    assert "not in the world it was planned in" in err
    assert "ANOTHER world" in stdout
    world = _simulation(tmp_path / "s")["world"]
    assert world["kind"] == "another scenario"
    assert any(d.startswith("target.position_mm") for d in world["differs"])


def test_the_same_world_by_another_name_is_accepted(
    planned: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    copy = _edited(tmp_path, "renamed.toml")  # same content, another name: same world
    rc, _, err = _run(
        ["simulate", str(copy), "--plan", str(planned), "--out", str(tmp_path / "s")], capsys
    )
    assert rc == 0, err


def test_a_saved_scenario_plans_and_executes_from_another_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """As calibrate's ``calibrated.toml``: a scenario written by needlesteer, planned, then
    executed from the plan alone (the run that once failed with 'scenario not found')."""
    from needlesteer.scenario import save_scenario

    cal = tmp_path / "cal"
    cal.mkdir()
    s = load_scenario(_edited(tmp_path))
    save_scenario(s, cal / "calibrated.toml")
    rc, _, err = _run(
        ["plan", str(cal / "calibrated.toml"), "--planner", "static", "--out", str(cal)], capsys
    )
    assert rc == 0, err
    monkeypatch.chdir(tmp_path)
    rc, _, err = _run(["simulate", "--plan", str(cal / "plan.json"), "--out", "s"], capsys)
    assert rc == 0, err


# 2. A plan file is read as a contract


def _edit_plan(planned: Path, change: Any) -> Path:
    data = json.loads(planned.read_text(encoding="utf-8"))
    change(data)
    path = planned.with_name("edited.json")
    path.write_text(json.dumps(data), encoding="utf-8")
    return path


def _set(key: str, value: Any) -> Any:
    def change(data: dict[str, Any]) -> None:
        data[key] = value

    return change


def _drop(key: str) -> Any:
    return lambda data: data.pop(key)


def _scale(key: str, index: int, factor: float) -> Any:
    def change(data: dict[str, Any]) -> None:
        data[key][index] *= factor

    return change


def _move_target(data: dict[str, Any]) -> None:
    data["scenario_content"]["target"]["position_mm"][1] = 90.0


CONTRACT_CASES = [
    pytest.param(_drop("format_version"), ("format_version is missing",), id="no-version"),
    pytest.param(_set("format_version", 99), ("format_version = 99",), id="unknown-version"),
    pytest.param(_drop("scenario_content"), ("scenario_content",), id="no-scenario"),
    pytest.param(_move_target, ("scenario_sha256", "edited"), id="edited-scenario"),
    pytest.param(_scale("bevel_deg", 1, 0.5), ("bevel_deg[1]", "rotations_deg"), id="bevel"),
    pytest.param(_scale("rotations_deg", 2, 3.0), ("bevel_deg[2]",), id="rotations"),
    pytest.param(
        _scale("segment_lengths_mm", 0, 1.1), ("tip_arc_depths_mm[0]",), id="segment-lengths"
    ),
    pytest.param(
        _scale("insertion_depths_mm", 1, 0.1), ("insertion_depths_mm[1]",), id="base-depths"
    ),
    pytest.param(_set("rotations_deg", [0.0, "x", 1.0]), ("rotations_deg",), id="not-numbers"),
    pytest.param(_set("status", None), ("status",), id="no-status"),
    pytest.param(_set("status", "bogus"), ("status = 'bogus'", "reached"), id="unknown-status"),
    pytest.param(_drop("scenario_sha256"), ("scenario_sha256 is missing",), id="no-hash"),
    pytest.param(
        _set("scenario_content", []), ("scenario_content is not a table",), id="content-a-list"
    ),
]


@pytest.mark.parametrize(("change", "words"), CONTRACT_CASES)
def test_a_plan_file_is_read_as_a_contract(
    change: Any,
    words: tuple[str, ...],
    planned: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    edited = _edit_plan(planned, change)
    rc, _, err = _run(["simulate", "--plan", str(edited), "--out", str(tmp_path / "s")], capsys)
    _one_error(rc, err, "--plan", *words)


def test_a_failed_plan_runs_only_on_purpose(
    planned: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    def fail(data: dict[str, Any]) -> None:
        data["status"], data["reason"] = "collision", "every path collides"

    edited = _edit_plan(planned, fail)
    argv = ["simulate", "--plan", str(edited), "--out", str(tmp_path / "s")]
    rc, _, err = _run(argv, capsys)
    _one_error(rc, err, "status = 'collision'", "--allow-unreached")
    rc, _, err = _run([*argv, "--allow-unreached"], capsys)
    assert rc == 0, err


# 3. No file is lost


def test_no_file_is_silently_replaced(
    planned: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = planned.parent
    notes = out / "notes.txt"
    notes.write_text("my notes", encoding="utf-8")
    before = planned.read_bytes()
    argv = ["plan", str(tmp_path / "my.toml"), "--planner", "static", "--out", str(out)]
    rc, _, err = _run(argv, capsys)
    _one_error(rc, err, "plan.json", "plan.png", "--overwrite")
    assert planned.read_bytes() == before
    rc, _, err = _run([*argv, "--overwrite"], capsys)
    assert rc == 0, err
    assert notes.read_text(encoding="utf-8") == "my notes"  # not this command's file
    # the same input gives the same file
    assert planned.read_bytes() == before


@pytest.mark.parametrize("command", ["plan", "simulate", "calibrate", "reproduce", "closed-loop"])
def test_an_empty_out_is_refused(command: str, capsys: pytest.CaptureFixture[str]) -> None:
    argv = {
        "plan": ["plan"],
        "simulate": ["simulate", "--bevel-deg", "0", "--lengths-mm", "10"],
        "calibrate": ["calibrate", "--observations", "paper-3rotation"],
        "reproduce": ["reproduce", "paper"],
        "closed-loop": ["closed-loop"],
    }[command]
    rc, _, err = _run([*argv, "--out", ""], capsys)
    _one_error(rc, err, "--out")


def test_every_output_file_is_renamed_into_place(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    renamed: list[str] = []
    real = os.replace

    def spy(src: Any, dst: Any) -> None:
        renamed.append(Path(dst).name)
        real(src, dst)

    monkeypatch.setattr(needlesteer.output.os, "replace", spy)
    out = tmp_path / "o"
    rc, _, err = _run(
        ["plan", str(_edited(tmp_path)), "--planner", "static", "--execute", "--out", str(out)],
        capsys,
    )
    assert rc == 0, err
    written = sorted(p.name for p in out.iterdir())
    plan_files = ["plan.json", "plan.png", "plan.mrk.json", "needle.vtp"]
    simulation_files = ["markers.csv", "simulation.json", "field.vtu", "markers.png", "field.png"]
    assert written == sorted(plan_files + simulation_files)
    assert set(written) <= set(renamed)


def test_a_folder_where_a_file_goes_is_refused_even_with_overwrite(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "o"
    (out / "plan.json").mkdir(parents=True)
    argv = ["plan", "--planner", "static", "--no-figure", "--out", str(out), "--overwrite"]
    rc, _, err = _run(argv, capsys)
    _one_error(rc, err, "folder named plan.json")


def test_a_file_that_cannot_be_written_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    def full(src: Any, dst: Any) -> None:
        raise OSError(28, "No space left on device", str(dst))

    monkeypatch.setattr(needlesteer.output.os, "replace", full)
    out = tmp_path / "o"
    rc, _, err = _run(["plan", "--planner", "static", "--no-figure", "--out", str(out)], capsys)
    _one_error(rc, err, "cannot write", "plan.json", "No space left")
    assert list(out.iterdir()) == []  # nor a temporary file left behind


def test_an_interrupted_write_leaves_the_old_file(tmp_path: Path) -> None:
    path = tmp_path / "plan.json"
    path.write_text("old", encoding="utf-8")

    def half(tmp: Path) -> None:
        tmp.write_text("ha", encoding="utf-8")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_write(path, half)
    assert path.read_text(encoding="utf-8") == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["plan.json"]


# 4. Caches that cannot poison later runs


def _fast_scenario(tmp_path: Path) -> Any:
    return load_scenario(_scenario(tmp_path))


def test_a_warm_cache_needs_no_factorisation_and_gives_the_same_plan(tmp_path: Path) -> None:
    s = _fast_scenario(tmp_path)
    cold_cache = ComplianceCache(tmp_path / "c")
    cold = TissueModel.from_scenario(s, cache=cold_cache)
    plan_cold = plan_dynamic(s, model=cold)
    assert cold.elastic.factorised
    cold_cache.store(cold.fingerprint, cold.compliance)
    warm = TissueModel.from_scenario(s, cache=ComplianceCache(tmp_path / "c"))
    plan_warm = plan_dynamic(s, model=warm)
    assert not warm.elastic.factorised  # every column it used came from the file
    assert warm.compliance.n_solves == 0
    np.testing.assert_array_equal(plan_warm.rotations_rad, plan_cold.rotations_rad)
    np.testing.assert_array_equal(plan_warm.lengths_mm, plan_cold.lengths_mm)
    # the entry's checksum is the CRC-32 of each of its arrays' bytes (the block's computed
    # by the reader as it reads, in chunks, on another thread): the same as zlib's
    (entry,) = (tmp_path / "c").glob("compliance-*.npz")
    with np.load(entry) as data:
        crcs = [f"{zlib.crc32(data[name].tobytes()):08x}" for name in ("dofs", "block", "history")]
        assert str(data["checksum"]) == "crc32:" + "-".join(crcs)
        assert data["block"].shape == (len(data["dofs"]),) * 2 and len(data["dofs"]) > 0


def test_a_block_read_in_chunks_is_the_block_written_and_a_flipped_byte_is_caught(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    s = _fast_scenario(tmp_path)
    model = TissueModel.from_scenario(s)
    plan_dynamic(s, model=model)
    ComplianceCache(tmp_path / "c").store(model.fingerprint, model.compliance)
    dofs, block, _ = model.compliance.export()
    # chunks that do not divide the block, nor a float: every boundary case of the reader
    monkeypatch.setattr(cache_module, "_CHUNK", 4099)
    again = TissueModel.from_scenario(s, cache=ComplianceCache(tmp_path / "c"))
    got_dofs, got_block, _ = again.compliance.export()
    np.testing.assert_array_equal(got_dofs, dofs)
    np.testing.assert_array_equal(got_block, block)
    # one byte of the block changed in the file itself (not a new file: the zip's own CRC,
    # which zipfile would check, is not what the reader relies on)
    (entry,) = (tmp_path / "c").glob("compliance-*.npz")
    raw = bytearray(entry.read_bytes())
    at = raw.find(block.tobytes()[:64]) + 8 * block.size // 2
    raw[at] ^= 0x01
    entry.write_bytes(bytes(raw))
    cache = ComplianceCache(tmp_path / "c")
    rebuilt = TissueModel.from_scenario(s, cache=cache)
    assert len(rebuilt.compliance.held()[0]) < len(dofs)  # only what its set-up computes
    assert len(cache.warnings) == 1 and "do not match its checksum" in cache.warnings[0]


def test_a_compliance_with_a_non_finite_value_is_not_written(tmp_path: Path) -> None:
    s = _fast_scenario(tmp_path)
    model = TissueModel.from_scenario(s)
    plan_dynamic(s, model=model)
    model.compliance._buf[0, 0] = np.nan
    cache = ComplianceCache(tmp_path / "c")
    cache.store(model.fingerprint, model.compliance)
    assert not list((tmp_path / "c").glob("*")) if (tmp_path / "c").exists() else True
    assert len(cache.warnings) == 1 and "non-finite" in cache.warnings[0]


def _simulate_argv(tmp_path: Path, cache: Path, out: str) -> list[str]:
    return [
        "simulate",
        str(_scenario(tmp_path)),
        "--bevel-deg",
        "0",
        "--lengths-mm",
        "12",
        "--no-figure",
        "--cache",
        str(cache),
        "--out",
        str(tmp_path / out),
    ]


@pytest.mark.parametrize(
    "damage",
    ["truncated", "garbage", "another-model", "bad-shape", "bad-history", "changed-numbers"],
)
def test_a_damaged_cache_is_rebuilt_with_one_warning(
    damage: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cache = tmp_path / "cache"
    rc, _, err = _run(_simulate_argv(tmp_path, cache, "a"), capsys)
    assert rc == 0, err
    (entry,) = cache.glob("compliance-*.npz")
    good = entry.read_bytes()
    if damage == "truncated":
        entry.write_bytes(good[: len(good) // 2])
    elif damage == "garbage":
        entry.write_bytes(b"not a cache")
    else:
        with np.load(entry) as data:
            key, dofs, block = str(data["key"]), data["dofs"], data["block"]
            history, checksum = data["history"], str(data["checksum"])
        if damage == "another-model":
            key = "0" * 64
        elif damage == "bad-shape":
            block = block[:-1]
        elif damage == "bad-history":  # batches that do not add up to the dofs
            history = history[:-1]
        else:  # right key and shape, other numbers (a flipped bit, another writer)
            block = 2.0 * block
        np.savez(
            entry, key=np.array(key), dofs=dofs, block=block, history=history,
            checksum=np.array(checksum),
        )  # fmt: skip
    rc, _, err = _run(_simulate_argv(tmp_path, cache, "b"), capsys)
    assert rc == 0, err
    warnings = [line for line in err.splitlines() if "cache" in line]
    assert len(warnings) == 1 and warnings[0].startswith("needlesteer: warning:"), err
    assert "rebuilding" in warnings[0]
    if damage not in ("truncated", "garbage"):  # the reason, not a failure to read
        assert "cannot be read" not in warnings[0], warnings[0]
    assert (tmp_path / "a" / "markers.csv").read_bytes() == (
        tmp_path / "b" / "markers.csv"
    ).read_bytes()
    rc, _, err = _run(_simulate_argv(tmp_path, cache, "c"), capsys)  # rebuilt: used again
    assert rc == 0 and "cache" not in err, err


def test_the_cache_command_lists_the_entries_and_clears_only_the_caches_files(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cache = tmp_path / "cache"
    rc, _, err = _run(_simulate_argv(tmp_path, cache, "a"), capsys)
    assert rc == 0, err
    (entry,) = cache.glob("compliance-*.npz")
    # an entry of format 3 (no meta member), a write that was killed, and a user's file
    with np.load(entry) as data:
        old = {k: data[k] for k in data.files if k != "meta"}
    np.savez(cache / ("compliance-" + "0" * 32 + ".npz"), **old)
    killed = cache / f".compliance-{'1' * 32}.abcd0123.partial.npz"
    killed.write_bytes(b"half")
    os.utime(killed, (killed.stat().st_mtime - 7200.0,) * 2)  # two hours before its write
    running = cache / f".compliance-{'2' * 32}.abcd0123.partial.npz"  # a write under way
    running.write_bytes(b"half")
    mine = ["notes.txt", "compliance-mine.npz", f"compliance-{'3' * 32}.npz.bak"]
    for name in mine:
        (cache / name).write_bytes(good_bytes := entry.read_bytes())
    rc, out, err = _run(["cache", "--cache", str(cache)], capsys)
    assert rc == 0 and not err, err
    lines = out.splitlines()
    assert lines[0].startswith(f"tissue cache {cache}: 4 entries")
    (usable,) = [line for line in lines if entry.name in line]
    assert "dofs" in usable and "stale" not in usable
    assert sum("stale:" in line for line in lines) == 2
    assert "a write that did not finish" in out and "an older format" in out
    assert "a write in progress" in out and not any(n in out for n in mine)
    rc, out, _ = _run(["cache", "--cache", str(cache), "--clear-stale"], capsys)
    assert rc == 0 and "removed 2 entries" in out and "2 kept" in out
    assert sorted(p.name for p in cache.iterdir()) == sorted([entry.name, running.name, *mine])
    rc, _, err = _run(_simulate_argv(tmp_path, cache, "b"), capsys)  # the entry still used
    assert rc == 0 and "cache" not in err, err
    rc, out, _ = _run(["cache", "--cache", str(cache), "--clear"], capsys)
    assert rc == 0 and "removed 1 entry" in out
    assert sorted(p.name for p in cache.iterdir()) == sorted([running.name, *mine])
    assert all((cache / name).read_bytes() == good_bytes for name in mine)
    _one_error(*_run(["cache", "--cache", str(tmp_path / "a" / "markers.csv")], capsys)[::2],
               "--cache", "markers.csv", "not a folder")  # fmt: skip


def test_cache_pointing_at_a_file_is_named(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a_file = tmp_path / "cache-file"
    a_file.write_text("x", encoding="utf-8")
    rc, _, err = _run(_simulate_argv(tmp_path, a_file, "a"), capsys)
    line = _one_error(rc, err, "--cache", "cache-file", "not a folder")
    assert "--out" not in line


def test_the_default_cache_is_used_and_can_be_turned_off(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    folder = tmp_path / "user-cache"
    monkeypatch.setenv("NEEDLESTEER_CACHE_DIR", str(folder))
    argv = _simulate_argv(tmp_path, folder, "a")
    argv = argv[: argv.index("--cache")] + argv[argv.index("--cache") + 2 :]
    rc, _, err = _run([*argv, "--no-cache"], capsys)
    assert rc == 0, err
    assert not folder.exists()
    argv[-1] = str(tmp_path / "b")
    rc, _, err = _run(argv, capsys)
    assert rc == 0, err
    assert len(list(folder.glob("compliance-*.npz"))) == 1


# 6. Clearances that never flatter


@pytest.mark.slow
def test_a_plans_clearance_is_no_more_than_its_own_timeline_shows(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The issue's independent check: the minimum over the plan file's own timeline (the tip
    track against the obstacles where they are at each sample) bounds the reported value
    from above; it was once exceeded (1.309 vs 1.288 mm)."""
    from needlesteer.cost import prefix_clearance

    rc, _, err = _run(["plan", str(_edited(tmp_path)), "--out", str(tmp_path / "r")], capsys)
    assert rc == 0, err
    plan = json.loads((tmp_path / "r" / "plan.json").read_text(encoding="utf-8"))
    assert plan["clearance_method"] == "interval-bound"
    assert "lower bound" in plan["clearance_note"]
    tl = plan["timeline"]
    names = list(tl["obstacles_mm"])
    obstacles = np.stack([np.asarray(tl["obstacles_mm"][n]) for n in names], axis=1)
    seen = prefix_clearance(np.asarray(tl["tip_mm"]), obstacles).min(axis=0)
    for name, shown in zip(names, seen, strict=True):
        assert plan["clearance_mm"][name] <= shown + 1e-6, (name, plan["clearance_mm"][name])


def test_a_world_overlay_changes_physics_not_where_things_are(
    planned: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A --world that moved the entry once executed the plan 13 mm off, without a word."""
    moved = tmp_path / "moved.toml"
    moved.write_text("[entry]\nstart_mm = [40.0, 0.0, 5.0]\n", encoding="utf-8")
    argv = ["simulate", "--plan", str(planned), "--world", str(moved), "--no-figure"]
    rc, _, err = _run([*argv, "--out", str(tmp_path / "a")], capsys)
    _one_error(rc, err, "--world", "entry.start_mm", "--another-world")
    rc, _, err = _run([*argv, "--another-world", "--out", str(tmp_path / "b")], capsys)
    assert rc == 0, err
    physics = tmp_path / "physics.toml"
    physics.write_text("[needle]\ncurvature_per_mm = 5e-4\n", encoding="utf-8")
    argv = ["simulate", "--plan", str(planned), "--world", str(physics), "--no-figure"]
    rc, _, err = _run([*argv, "--out", str(tmp_path / "c")], capsys)
    assert rc == 0, err
    sim = _simulation(tmp_path / "c")
    assert sim["world"]["kind"] == "file"
    assert sim["world"]["executed_sha256"] == sim["scenario_sha256"]
    assert sim["world"]["plan_sha256"] != sim["scenario_sha256"]
    assert any(d.startswith("needle.curvature_per_mm") for d in sim["world"]["differs"])
    assert isinstance(sim["executed"]["reached"], bool)


def test_a_closed_stdout_is_no_bad_input(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """``needlesteer reach | head -1``: the reader went away; once 'error: cannot write'."""

    class Closed:
        def write(self, text: str) -> int:
            raise BrokenPipeError(32, "Broken pipe")

        def flush(self) -> None:
            raise BrokenPipeError(32, "Broken pipe")

    monkeypatch.setattr("sys.stdout", Closed())
    rc = main(["reach"])
    monkeypatch.undo()
    assert rc == 141
    assert "error" not in capsys.readouterr().err
