"""The static candidate-fan planner on the paper's phantom and on cases built to fail."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from needlesteer.kinematics import forward_kinematics
from needlesteer.planning import (
    KnotPredictor,
    MarkerPredictor,
    MarkerTrack,
    PlanningProblem,
    StaticPredictor,
    SteppingPredictor,
    evaluate_plan,
    plan_clearance,
    plan_fan,
    plan_static,
)
from needlesteer.planning.candidate_fan import fan_angles
from needlesteer.planning.objective import evaluate_plans
from needlesteer.planning.sizing import segment_counts
from needlesteer.scenario import Marker, Scenario, load_scenario


def _check_plan(s: Scenario, result_status: str = "reached") -> None:
    r = plan_static(s)
    assert r.status == result_status, r.reason
    assert r.target_error_mm <= s.tolerance_mm
    # recompute the tip from the plan itself
    tip = forward_kinematics(
        s.entry.pose(), r.rotations_rad, r.lengths_mm, s.needle.curvature_per_mm
    )[-1][:3, 3]
    np.testing.assert_allclose(tip, r.tip_final_mm, atol=1e-9)
    assert np.linalg.norm(tip - np.asarray(s.target.position_mm)) <= s.tolerance_mm
    # clears every obstacle (needle radius + marker radius) and lengths never grow
    for o in s.obstacles:
        assert r.clearance_mm[o.name] > s.needle.radius_mm + o.radius_mm
    assert np.all(np.diff(r.lengths_mm) <= 1e-9)
    assert r.insertion_depths_mm[-1] <= s.needle.length_mm
    assert np.isfinite(r.cost)
    np.testing.assert_allclose(r.bevel_rad, np.angle(np.exp(1j * np.cumsum(r.rotations_rad))))


@pytest.mark.parametrize("name", ["paper-phantom", "paper-phantom-4seg"])
def test_paper_static_plans_reach_and_clear(name: str) -> None:
    s = load_scenario(name)
    _check_plan(s)
    r = plan_static(s)
    assert r.n_segments == len(s.insertion.segment_lengths_mm)
    assert len(r.fan) == 21
    # O5 lies 0.6 mm off the straight line: the plan must bend away from it
    assert r.clearance_mm["O5"] > 0.9


def test_plan_is_deterministic() -> None:
    s = load_scenario("paper-phantom")
    a, b = plan_static(s), plan_static(s)
    np.testing.assert_array_equal(a.rotations_rad, b.rotations_rad)
    np.testing.assert_array_equal(a.lengths_mm, b.lengths_mm)


def test_fan_and_segment_counts_follow_the_paper() -> None:
    np.testing.assert_allclose(np.degrees(np.diff(fan_angles(21))), 18.0)
    assert np.degrees(fan_angles(21))[[0, -1]].tolist() == [-180.0, 180.0]
    assert segment_counts(3, 50) == [3, 6, 12, 18, 24, 30, 36, 42, 48]
    assert segment_counts(4, 50) == [4, 8, 16, 24, 32, 40, 48]


def _dead_zone_scenario() -> Scenario:
    """A stiff-tissue needle (radius 664 mm) aimed 0.3 mm off its straight line."""
    s = load_scenario("paper-phantom")
    return replace(
        s,
        needle=replace(s.needle, curvature_per_mm=1 / 664),
        target=replace(s.target, position_mm=(52.7, 97.64, 5.0)),
        obstacles=(),
    )


def test_dead_zone_raises_the_segment_count() -> None:
    s = _dead_zone_scenario()
    r = plan_static(s)
    assert r.status == "reached"
    assert r.segment_counts_tried[0] == 3 and r.n_segments >= 6
    assert "raised" in r.reason
    _check_plan(s)


def test_unreachable_target_is_a_result_with_the_best_plan() -> None:
    s = load_scenario("paper-phantom")
    s = replace(s, target=replace(s.target, position_mm=(40.0, 97.64, 5.0)))
    r = plan_static(s, candidates=5)
    assert r.status == "infeasible"
    assert "bends at most" in r.reason and "cannot help" in r.reason
    assert "a proof" in r.reason and "not a proof" not in r.reason  # the geometry's bound
    assert r.segment_counts_tried == (3,)  # out of reach whatever the count: no escalation
    assert r.target_error_mm > 5 and np.all(np.isfinite(r.rotations_rad))


def test_dead_zone_with_one_segment_count_only_says_why() -> None:
    s = _dead_zone_scenario()
    s = replace(s, planner=replace(s.planner, max_segments=5))
    r = plan_static(s)
    assert r.status == "infeasible" and "dead zone" in r.reason


def test_blocked_target_is_a_collision_result() -> None:
    s = load_scenario("paper-phantom")
    wall = Marker("wall", (52.7, 88.0, 5.05), radius_mm=3.0)
    r = plan_static(replace(s, obstacles=(wall,)), candidates=7)
    assert r.status == "collision"
    assert "wall" in r.reason
    # what the fan searched, and that its verdict is no proof that no safe plan exists
    assert "7 starts" in r.reason and "not a proof" in r.reason
    assert r.cost == float("inf")


class _Moved:
    """A predictor that moves the scenario's markers: the target by ``target_shift_mm``,
    the obstacles by ``drift_mm`` per mm of insertion (still obstacles when it is 0)."""

    def __init__(
        self,
        s: Scenario,
        target_shift_mm: tuple[float, float, float] = (0.0, 0.0, 0.0),
        drift_mm: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ):
        self.static = StaticPredictor(s.target.position_mm, s.obstacle_positions_mm)
        self.shift, self.drift = np.asarray(target_shift_mm), np.asarray(drift_mm)

    def predict(
        self, rotations_rad: np.ndarray, lengths_mm: np.ndarray, depths_mm: np.ndarray
    ) -> MarkerTrack:
        track = self.static.predict(rotations_rad, lengths_mm, depths_mm)
        obstacles = track.obstacles_mm
        if self.drift.any():
            obstacles = obstacles + np.multiply.outer(np.asarray(depths_mm), self.drift)[:, None]
        return MarkerTrack(track.target_mm + self.shift, obstacles)


def test_planner_aims_where_the_predictor_says() -> None:
    s = load_scenario("paper-phantom")
    shifted = _Moved(s, target_shift_mm=(0.0, 1.0, 0.0))  # the target 1 mm deeper
    r = plan_fan(PlanningProblem.from_scenario(s), shifted, planner="dynamic")
    assert r.status == "reached"
    np.testing.assert_allclose(r.target_final_mm, np.add(s.target.position_mm, [0, 1, 0]))
    assert r.insertion_depths_mm[-1] > plan_static(s).insertion_depths_mm[-1] + 0.9


def test_cost_sums_uniform_depth_samples() -> None:
    """The plan's cost is independent of where the segment ends fall (uniform samples)."""
    s = load_scenario("paper-phantom")
    problem = replace(PlanningProblem.from_scenario(s), kappa=0.0)  # a straight needle
    static = StaticPredictor(problem.target_mm, s.obstacle_positions_mm)
    one = evaluate_plan(problem, static, np.zeros(1), np.array([90.0]))
    three = evaluate_plan(problem, static, np.zeros(3), np.array([33.3, 33.3, 23.4]))
    assert one.cost == pytest.approx(three.cost, rel=1e-12)
    # by hand for the straight needle: sum over depths 0, 0.5, ..., 90 of eps_gt + eps_on
    depths = np.arange(0.0, 90.0 + 1e-9, 0.5)
    tips = np.asarray(s.entry.start_mm) + depths[:, None] * [0.0, 1.0, 0.0]
    gt = 0.5 * np.sum(np.linalg.norm(tips - problem.target_mm, axis=1) ** 2)
    # O5 at 0.6 mm from the line; O2 at 2.38 (> d0): only O5 repels, once the tip passes it
    o5 = np.asarray(s.obstacles[4].position_mm)
    d5 = np.array(
        [
            np.linalg.norm(np.maximum(0.0, 0.0) + o5 - _closest(tips[: i + 1], o5))
            for i in range(len(tips))
        ]
    )
    rho = np.where(d5 <= 2.0, 1 / d5 - 0.5, 0.0)
    assert one.cost == pytest.approx(gt + 5.0 * np.sum(rho**2), rel=1e-9)


@pytest.mark.parametrize("moving", [False, True])
def test_scoring_some_obstacles_only(moving: bool) -> None:
    """evaluate_plans(..., obstacles): those obstacles' clearances, and the whole cost when
    the others stay beyond d0 (the refinement's descent scores the near ones only)."""
    s = load_scenario("paper-phantom")
    problem = PlanningProblem.from_scenario(s)
    predictor = (
        _Moved(s, drift_mm=(0.01, 0.0, 0.0))  # 1 mm in +x over each 100 mm
        if moving
        else StaticPredictor(problem.target_mm, s.obstacle_positions_mm)
    )
    rot, lens = [np.radians([10.0, 170.0, 0.0])], [np.array([33.3, 33.3, 31.0])]
    [whole] = evaluate_plans(problem, predictor, rot, lens)
    near = np.flatnonzero(whole.clearance_mm - problem.obstacle_radii_mm < problem.cost.d0_mm)
    assert 0 < len(near) < len(s.obstacles)
    [some] = evaluate_plans(problem, predictor, rot, lens, near.tolist())
    np.testing.assert_array_equal(some.clearance_mm, whole.clearance_mm[near])
    assert some.cost == whole.cost and some.residual_mm == whole.residual_mm
    [far] = evaluate_plans(problem, predictor, rot, lens, [0])  # O1 only: O5's term is gone
    assert far.clearance_mm[0] == whole.clearance_mm[0] and far.cost < whole.cost
    [none] = evaluate_plans(problem, predictor, rot, lens, [])  # the target's term alone:
    assert none.clearance_mm.shape == (0,) and none.cost == far.cost  # O1 is beyond d0


def _closest(line: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Closest point to p on a straight polyline (a segment here)."""
    a, b = line[0], line[-1]
    ab = b - a
    t = 0.0 if not ab.any() else float(np.clip((p - a) @ ab / (ab @ ab), 0.0, 1.0))
    return a + t * ab


@pytest.mark.parametrize("depth", [10.0, 45.0, 60.0])
def test_shallow_targets_stop_inside_an_early_segment(depth: float) -> None:
    """The tip stops at the target: later nominal segments are not used (review finding)."""
    s = load_scenario("paper-phantom")
    s = replace(s, target=replace(s.target, position_mm=(52.5, depth, 5.0)), obstacles=())
    r = plan_static(s)
    assert r.status == "reached", r.reason
    assert r.insertion_depths_mm[-1] == pytest.approx(depth, abs=1.0)
    assert r.n_segments == int(np.ceil(depth / 33.33 - 1e-9))
    assert np.all(np.diff(r.lengths_mm) <= 1e-9)


def test_a_target_just_past_a_segment_end_stretches_the_segments_before() -> None:
    """Cut at the target's depth plus the margin, 2 x 33.33 mm and a 0.1 mm sliver remain;
    a sliver that may only shrink cannot stop the tip short enough, at any segment count.
    The segments before it are stretched instead (found by benchmarks/planners.py)."""
    s = load_scenario("paper-phantom")
    s = replace(s, target=replace(s.target, position_mm=(52.5, 65.6, 5.0)), obstacles=())
    r = plan_static(s)
    assert r.status == "reached", r.reason
    assert r.n_segments == 2 and r.segment_counts_tried == (2,)
    assert np.all(np.diff(r.lengths_mm) <= 1e-9)
    assert r.insertion_depths_mm[-1] == pytest.approx(65.6, abs=0.5)


class _Stepping(StaticPredictor):
    """The still tissue, recording each rolling step's executed prefix (the
    :class:`~needlesteer.planning.SteppingPredictor` hook)."""

    def __init__(self, s: Scenario):
        super().__init__(s.target.position_mm, s.obstacle_positions_mm)
        self.steps: list[tuple[list[float], list[float], float]] = []

    def begin_step(
        self,
        prefix_rotations_rad: np.ndarray,
        prefix_lengths_mm: np.ndarray,
        next_length_mm: float = 0.0,
    ) -> None:
        self.steps.append((list(prefix_rotations_rad), list(prefix_lengths_mm), next_length_mm))


def test_the_predictor_hooks_are_protocols_the_planner_checks() -> None:
    s = load_scenario("paper-phantom")
    still = StaticPredictor(s.target.position_mm, s.obstacle_positions_mm)
    moved = _Moved(s)
    assert isinstance(still, KnotPredictor) and not isinstance(still, SteppingPredictor)
    assert not isinstance(moved, KnotPredictor) and not isinstance(moved, SteppingPredictor)
    assert isinstance(moved, MarkerPredictor)
    stepping = _Stepping(s)
    assert isinstance(stepping, SteppingPredictor) and isinstance(stepping, KnotPredictor)
    # a predictor without knots: its markers are taken as linear between the samples
    problem = PlanningProblem.from_scenario(s)
    plan = plan_static(s)
    _, method = plan_clearance(problem, moved, plan.rotations_rad, plan.lengths_mm)
    assert method == "interval-linear-assumed"
    assert plan.clearance_method == "interval-bound"


def test_the_rolling_loop_tells_a_stepping_predictor_each_prefix() -> None:
    s = load_scenario("paper-phantom")
    stepping = _Stepping(s)
    r = plan_fan(PlanningProblem.from_scenario(s), stepping, planner="static")
    static = plan_static(s)
    np.testing.assert_array_equal(r.rotations_rad, static.rotations_rad)  # the hook only listens
    np.testing.assert_array_equal(r.lengths_mm, static.lengths_mm)
    assert r.segment_counts_tried == (3,)
    # one call per step: the empty prefix, then the executed turns and arcs so far
    assert [len(rot) for rot, _, _ in stepping.steps] == [0, 1, 2]
    for k, (rot, lens, longest) in enumerate(stepping.steps):
        np.testing.assert_array_equal(rot, r.rotations_rad[:k])
        np.testing.assert_array_equal(lens, r.lengths_mm[:k])
        assert longest > 0.0


def test_the_problem_carries_the_scenarios_aim() -> None:
    s = load_scenario("paper-phantom")
    assert PlanningProblem.from_scenario(s).aim == "exact"
    cost = replace(s, planner=replace(s.planner, aim="cost"))
    assert PlanningProblem.from_scenario(cost).aim == "cost"
