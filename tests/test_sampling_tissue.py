"""The sampling planners in deforming tissue (needlesteer.planning.sampling_tissue): obstacles
that move with the insertion in the sweep, the recorded world, and the fixed point over
whole plans."""

import numpy as np
import pytest

from needlesteer.planning import PlanningProblem
from needlesteer.planning.objective import evaluate_plan, plan_clearance
from needlesteer.planning.ompl_needle import ObstacleTrack, Sweep
from needlesteer.planning.predictor import RecordedPredictor
from needlesteer.planning.sampling_tissue import AGREED_SHARE, plan_in_tissue
from needlesteer.planning.tissue_predictor import TissuePredictor
from needlesteer.scenario import load_scenario
from needlesteer.segment import segment_transform


def _track(rng: np.random.Generator, k: int) -> tuple[np.ndarray, np.ndarray]:
    """A random track with repeated depths (rests, an indentation) and fast jumps."""
    depth = np.sort(rng.uniform(0.0, 30.0, 12))
    depth = np.sort(np.concatenate([[0.0, 0.0], depth, depth[[3, 7]]]))
    obstacles = rng.normal(size=(1, k, 3)) * 6.0 + np.cumsum(
        rng.normal(size=(len(depth), k, 3)) * 0.4, 0
    )
    return depth, obstacles


def _dense(
    depth: np.ndarray, obstacles: np.ndarray, n: int = 20001
) -> tuple[np.ndarray, np.ndarray]:
    """The track walked state by state, finely between states (the brute force)."""
    s, o = [], []
    for i in range(len(depth) - 1):
        w = np.linspace(0.0, 1.0, 200)[:, None, None]
        s.append(depth[i] + w[:, 0, 0] * (depth[i + 1] - depth[i]))
        o.append(obstacles[i] + w * (obstacles[i + 1] - obstacles[i]))
    return np.concatenate(s), np.concatenate(o)


def test_a_track_moves_its_obstacles_no_further_than_it_says_near_a_depth():
    rng = np.random.default_rng(4)
    for trial in range(20):
        depth, obstacles = _track(rng, 3)
        track = ObstacleTrack(depth, obstacles)
        s, o = _dense(depth, obstacles)
        for d in rng.uniform(-1.0, 31.0, 30):
            half = rng.uniform(0.05, 1.0)
            near = (s >= d - half) & (s <= d + half)
            centre = track.at(np.array([d]))[0]
            moves = track.moves(np.array([d]), half)[0]
            if near.any():  # every state within the window is within `moves` of the depth's
                far = np.linalg.norm(o[near] - centre[None], axis=2).max(axis=0)
                assert np.all(far <= moves + 1e-9), trial
            # and the window's path length is the motion, not more (brute force)
            if near.sum() > 1:
                walked = np.linalg.norm(np.diff(o[near], axis=0), axis=2).sum(axis=0)
                assert np.all(moves <= walked + 0.05 * (1 + walked)), trial


def test_the_sweep_slack_with_moving_obstacles_is_a_lower_bound_along_the_whole_arc():
    rng = np.random.default_rng(12)
    for trial in range(40):
        depth, obstacles = _track(rng, 4)
        track = ObstacleTrack(depth, obstacles)
        T = np.eye(4)
        sweep = Sweep(
            centres_mm=obstacles[0],
            needs_mm=rng.uniform(0.2, 2.0, 4),
            structures=(),
            structure_need_mm=0.0,
            lower_mm=np.full(3, -100.0),
            upper_mm=np.full(3, 100.0),
            spacing_mm=0.5,
            track=track,
        )
        phi, k, length, start = (
            rng.uniform(-3, 3),
            rng.uniform(0, 0.05),
            rng.uniform(1, 20),
            rng.uniform(0, 10),
        )
        slack = sweep.arc_slack(T, phi, k, length, start)
        # the truth: every state of the track whose depth the tip passes, against the tip there
        s, o = _dense(depth, obstacles)
        inside = (s >= start) & (s <= start + length)
        pts = np.array([(T @ segment_transform(phi, q - start, k))[:3, 3] for q in s[inside]])
        if len(pts) == 0:
            continue
        true = (np.linalg.norm(pts[:, None] - o[inside], axis=2) - sweep.needs_mm).min()
        assert slack <= true + 1e-9, trial


def test_a_sweep_with_a_track_needs_the_depths():
    track = ObstacleTrack([0.0, 1.0], np.zeros((2, 1, 3)))
    sweep = Sweep(
        np.zeros((1, 3)), np.ones(1), (), 0.0, np.full(3, -9.0), np.full(3, 9.0), 0.5, track
    )
    with pytest.raises(ValueError, match="depths"):
        sweep.slack(np.zeros((1, 3)))


def test_a_recorded_world_replays_its_insertion_for_any_plan():
    depth = np.array([0.0, 0.0, 5.0, 5.0, 10.0])
    markers = np.arange(5 * 2 * 3, dtype=float).reshape(5, 2, 3)
    world = RecordedPredictor(depth, markers)
    track = world.predict(np.zeros(2), np.array([3.0, 9.0]), np.array([5.0, 7.5, 20.0]))
    np.testing.assert_allclose(track.target_mm[0], markers[3, 0])  # a rest: its last state
    np.testing.assert_allclose(track.obstacles_mm[1], 0.5 * (markers[3, 1:] + markers[4, 1:]))
    np.testing.assert_allclose(track.target_mm[2], markers[4, 0])  # held beyond the end
    np.testing.assert_allclose(world.final_target_mm, markers[4, 0])
    np.testing.assert_allclose(world.knots(np.zeros(1), np.ones(1)).obstacles_mm, markers[:, 1:])
    with pytest.raises(ValueError, match="decrease"):
        RecordedPredictor(depth[::-1], markers)


@pytest.mark.slow
def test_rrt_in_the_tissue_searches_again_until_its_own_insertion_agrees():
    s = load_scenario("paper-phantom")
    from needlesteer.tissue.model import TissueModel

    model = TissueModel.from_scenario(s)
    problem = PlanningProblem.from_scenario(s)
    result, _ = plan_in_tissue(s, model, problem)
    assert result.status == "reached" and result.tissue == "model"
    assert "searched again" in result.reason
    # what the result says is what its own full insertion in the model does
    rot, lens, bends = result.rotations_rad, result.lengths_mm, result.curvatures(problem.kappa)
    fresh = TissuePredictor(s, model, duty_cycle=result.duty_cycle)
    ev = evaluate_plan(problem, fresh, rot, lens, bends)
    np.testing.assert_allclose(ev.tip_mm, result.tip_final_mm, atol=1e-9)
    np.testing.assert_allclose(ev.target_mm, result.target_final_mm, atol=1e-9)
    assert result.target_error_mm <= AGREED_SHARE * problem.tolerance_mm + 1e-9
    bound, _ = plan_clearance(problem, fresh, rot, lens, bends)
    np.testing.assert_allclose(list(result.clearance_mm.values()), bound, atol=1e-9)
    assert np.all(bound > problem.obstacle_radii_mm + problem.needle_radius_mm)


def test_an_obstacle_darting_onto_the_arc_between_two_samples_is_caught():
    # straight along z, samples every 0.5 mm; the obstacle sits 2 mm aside except while the
    # tip passes 0.2-0.3 mm, when it crosses to 0.1 mm from the axis and back
    depth = np.array([0.0, 0.2, 0.25, 0.3, 10.0])
    x = np.array([2.0, 2.0, 0.1, 2.0, 2.0])
    obstacles = np.stack([x, np.zeros(5), np.zeros(5)], axis=1)[:, None, :]
    sweep = Sweep(
        obstacles[0], np.array([0.3]), (), 0.0, np.full(3, -9.0), np.full(3, 99.0), 0.5,
        ObstacleTrack(depth, obstacles),
    )  # fmt: skip
    assert sweep.arc_slack(np.eye(4), 0.0, 0.0, 5.0, 0.0) < -0.2 + 1e-9
    still = Sweep(obstacles[0], np.array([0.3]), (), 0.0, np.full(3, -9.0), np.full(3, 99.0), 0.5)
    assert still.arc_slack(np.eye(4), 0.0, 0.0, 5.0) > 1.0  # held still it is far away


@pytest.mark.slow
def test_the_closed_loop_starts_from_an_rrt_plan_and_steers_it(tmp_path):
    import json

    from needlesteer.cli import main

    out = tmp_path / "cl"
    argv = ["closed-loop", "--planner", "rrt", "--perturb", "0.2", "--seed", "3"]
    assert main([*argv, "--no-figure", "--out", str(out)]) == 0
    done = json.loads((out / "closed_loop.json").read_text(encoding="utf-8"))
    assert done["status"] == "reached" and done["settings"]["planner"] == "rrt"
    assert done["n_replans"] == len(done["commands"]) - 2  # every segment's turn re-planned
    assert done["target_error_mm"] <= 0.5
    # the plan is duty-cycled (the sampling planners' default): its segments are spun
    spins = [c["spin"] for c in done["commands"] if c["kind"] == "segment"]
    assert any(0.0 < v < 1.0 for v in spins)


@pytest.mark.slow
def test_a_spun_plan_executed_open_loop_in_its_own_model_ends_where_it_says():
    from needlesteer.closed_loop import run_open_loop
    from needlesteer.planning.sampling_tissue import plan_rrt
    from needlesteer.tissue.model import TissueModel

    s = load_scenario("paper-phantom")
    model = TissueModel.from_scenario(s)
    plan = plan_rrt(s, model=model)
    assert plan.duty_cycle is not None and np.any(plan.duty_cycles > 0.0)
    run = run_open_loop(plan, model, s, world_model=model)
    assert run.target_error_mm < 0.05
    spins = [c.spin for c in run.commands if c.kind == "segment"]
    np.testing.assert_allclose(spins, plan.duty_cycles)


@pytest.mark.parametrize(
    ("extra", "says"),
    [
        (["--duty-cycling", "on"], "spun plans come from --planner rrt"),
        (["--iterations", "50"], "add --planner rrt"),
    ],
)
def test_the_closed_loop_refuses_what_it_cannot_steer(tmp_path, capsys, extra, says):
    from needlesteer.cli import main

    out = tmp_path / "x"
    assert main(["closed-loop", "--no-figure", "--out", str(out), *extra]) == 2
    assert says in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.slow
def test_a_target_the_still_search_misses_is_reached_where_the_tissue_pushes_it():
    """Scenario 80 of benchmarks/planners.py: near the edge of the paper needle's cone, no
    plan reaches it with the tissue held still; the insertion of the closest plan pushes
    it 1.3 mm deeper, into the cone, and the search there reaches it."""
    from needlesteer.draws import random_scenario
    from needlesteer.planning.sampling import SamplingSettings, plan_sampling
    from needlesteer.tissue.model import TissueModel
    from needlesteer.world import PERTURBED

    base = load_scenario("paper-phantom")
    rng = np.random.default_rng(0)
    for _ in range(12):  # the benchmark's pool of worlds, drawn first
        [rng.uniform(0.7, 1.3) for _ in PERTURBED]
    for i in range(81):
        s = random_scenario(base, rng, name=f"draw-{i}")
        rng.choice(12, size=3, replace=False)
    problem = PlanningProblem.from_scenario(s)
    still = plan_sampling(problem, s.obstacle_positions_mm, SamplingSettings(seed=1))
    assert still.status == "infeasible"
    result, _ = plan_in_tissue(s, TissueModel.from_scenario(s), problem, SamplingSettings(seed=1))
    assert result.status == "reached" and "searched again" in result.reason
    assert result.target_error_mm <= problem.tolerance_mm


def test_the_fan_step_solves_and_scores_spun_segments_at_their_curvatures():
    """The closed loop re-plans a duty-cycled plan's turns at its segments' curvatures:
    the candidates must end on the target there, not at the needle's own curvature."""
    from needlesteer.kinematics import forward_kinematics
    from needlesteer.planning import StaticPredictor
    from needlesteer.planning.aiming import drained
    from needlesteer.planning.candidate_fan import fan_step_steps

    s = load_scenario("paper-phantom")
    problem = PlanningProblem.from_scenario(s)
    still = StaticPredictor(problem.target_mm, s.obstacle_positions_mm)
    remaining = np.asarray(problem.nominal_lengths_mm, dtype=float)
    bends = problem.kappa * np.array([0.5, 0.3, 0.6])
    scored = drained(
        fan_step_steps(
            problem, still, problem.T_world_start, [], [], remaining, 100.0, problem.target_mm,
            bends,
        )
    )  # fmt: skip
    reached = [(c, e) for c, e in scored if c.feasible]
    assert reached
    for cand, ev in reached:
        np.testing.assert_allclose(cand.curvatures, bends)
        tip = forward_kinematics(problem.T_world_start, cand.rotations_rad, cand.lengths_mm, bends)
        assert np.linalg.norm(tip[-1][:3, 3] - problem.target_mm) < 1e-6
        np.testing.assert_allclose(ev.tip_mm, tip[-1][:3, 3], atol=1e-9)  # scored there too
