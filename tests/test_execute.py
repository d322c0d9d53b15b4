"""The seams the CLI redesign made: executing a plan, replaying a recording, scanning the
entry face, the common input error."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from needlesteer.entry_scan import dead_zone_or_none, scan_entry_face, true_runs
from needlesteer.errors import NeedlesteerInputError
from needlesteer.execute import (
    MAX_SIMULATION_STEPS,
    ExecutionError,
    check_path_in_tissue,
    check_step_budget,
    relocations,
    segment_base_travel,
)
from needlesteer.io.plan_file import PlanFileError
from needlesteer.observations import load_observations
from needlesteer.planning import plan_static
from needlesteer.reachability import dead_zone_offset_mm
from needlesteer.recording import RecordingError, replay_frames
from needlesteer.scenario import load_scenario
from needlesteer.simulate import insertion_samples


@pytest.fixture(scope="module")
def phantom():
    return load_scenario("paper-phantom")


def test_every_input_error_is_a_needlesteer_input_error() -> None:
    for cls in (PlanFileError, ExecutionError, RecordingError):
        assert issubclass(cls, NeedlesteerInputError)
        assert issubclass(cls, ValueError)
        err = cls(["first problem", "second problem"])
        assert err.problems == ["first problem", "second problem"]
        assert str(err) == "first problem\nsecond problem"


def test_a_static_plan_travels_its_arc_a_dynamic_one_its_base_depths(phantom) -> None:
    result = plan_static(phantom)
    arcs = segment_base_travel(result, None)
    assert arcs == pytest.approx(result.lengths_mm, abs=1e-12)
    base = np.asarray(result.insertion_depths_mm) + np.array([2.0, 3.0, 4.0])
    assert segment_base_travel(result, base) == pytest.approx(np.diff(base, prepend=0.0))


def test_a_path_that_leaves_the_tissue_names_the_depth(phantom) -> None:
    check_path_in_tissue(phantom, np.radians([0.2, 178.66, -179.1]), np.array([34.0, 33, 33]))
    with pytest.raises(ExecutionError, match=r"the plan leaves the tissue: after \d"):
        check_path_in_tissue(phantom, np.zeros(1), np.array([400.0]))


def test_the_step_budget_counts_the_samples_of_the_insertion(phantom) -> None:
    lengths = np.array([34.0, 33.0, 33.0])
    assert len(insertion_samples(phantom, lengths)[0]) <= MAX_SIMULATION_STEPS
    check_step_budget(phantom, lengths, retract=False)
    slow = replace(phantom, insertion=replace(phantom.insertion, speed_mm_s=1e-3))
    with pytest.raises(ExecutionError, match="model steps"):
        check_step_budget(slow, lengths, retract=False)


def test_relocations_are_the_differences_of_where_things_are() -> None:
    differs = ["needle.curvature_per_mm: a -> b", "obstacles[0].position_mm: a -> b", "mesh.order"]
    assert relocations(differs) == differs[1:]


def test_a_replay_has_one_frame_per_time_the_tip_was_seen(phantom) -> None:
    target = phantom.target.name
    rec = replace(
        load_observations("paper-3rotation"),
        track_t_s=np.array([0.5, 1.0, 1.0, 1.5]),
        track_marker=("tip", "tip", target, target),
        track_xy_mm=np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0], [7.0, 8.0]]),
    )
    frames = replay_frames(rec, phantom)
    assert [f.t_s for f in frames] == [0.5, 1.0]  # the target alone at 1.5 s is no frame
    assert frames[1].tip_mm[:2].tolist() == [3.0, 4.0] and np.isnan(frames[1].tip_mm[2])
    assert frames[1].markers_mm[0, :2].tolist() == [5.0, 6.0]
    assert np.isnan(frames[0].markers_mm).all()  # nothing but the tip seen at 0.5 s
    total = float(np.sum(rec.base_lengths_mm))
    assert 0.0 <= frames[0].base_mm <= frames[1].base_mm <= total


def test_a_recording_without_the_tip_cannot_be_replayed(phantom) -> None:
    rec = load_observations("paper-3rotation")
    no_tip = replace(rec, track_t_s=np.zeros(0), track_marker=(), track_xy_mm=np.zeros((0, 2)))
    with pytest.raises(RecordingError, match="needs tracks with the tip"):
        replay_frames(no_tip, phantom)


def test_runs_of_true_against_a_plain_loop() -> None:
    rng = np.random.default_rng(4)
    for _ in range(50):
        ok = rng.random(int(rng.integers(1, 12))) < 0.5
        values = np.cumsum(rng.random(len(ok)))
        runs = true_runs(values, ok)
        inside = np.zeros(len(ok), dtype=bool)
        for a, b in runs:
            inside |= (values >= a) & (values <= b)
        assert np.array_equal(inside, ok)
        assert all(a <= b for a, b in runs)


def test_the_dead_zone_is_first_order_or_none(phantom) -> None:
    lengths = phantom.insertion.segment_lengths_mm
    assert dead_zone_or_none(0.0, lengths, 50.0) == 0.0
    assert dead_zone_or_none(1e-3, lengths, 50.0) == dead_zone_offset_mm(1e-3, lengths, 50.0)
    assert dead_zone_or_none(0.1, lengths, 50.0) is None


def test_the_entry_scan_spans_the_face(phantom) -> None:
    scan = scan_entry_face(phantom, np.asarray(phantom.target.position_mm), 10.0)
    size = phantom.tissue.size_mm[scan.axis]
    assert scan.coords_mm[0] == 0.0
    assert scan.coords_mm[-1] <= size + 1e-9
    assert len(scan.reachable) == len(scan.coords_mm)
    assert scan.intervals_mm == true_runs(scan.coords_mm, scan.reachable)
    start = phantom.entry.start_mm[scan.axis]
    assert any(a - 10.0 <= start <= b + 10.0 for a, b in scan.intervals_mm)
