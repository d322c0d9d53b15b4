"""The sampling planners on OMPL (needlesteer.planning.sampling) and their pieces: per-segment
curvature in the kinematics, the one arc through a point, the conservative sweep."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from needlesteer.duty_cycle import arc_to_point
from needlesteer.kinematics import forward_kinematics, positions_at_depths, segment_transform
from needlesteer.planning import PlanningProblem, StaticPredictor, plan_static
from needlesteer.planning.objective import plan_clearance
from needlesteer.planning.ompl_needle import Sweep, transport_step
from needlesteer.planning.sampling import SamplingSettings, plan_sampling
from needlesteer.scenario import load_scenario, scenario_from_dict, scenario_to_dict


def _frame(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    T[:3, 3] = rng.normal(size=3) * 10.0
    return T


def test_per_segment_curvature_is_the_chain_of_its_segments():
    rng = np.random.default_rng(3)
    rot, lens, kappa = rng.uniform(-3, 3, 4), rng.uniform(5, 30, 4), rng.uniform(0, 0.05, 4)
    frames = forward_kinematics(np.eye(4), rot, lens, kappa)
    T = np.eye(4)
    for phi, length, k in zip(rot, lens, kappa, strict=True):
        T = T @ segment_transform(phi, length, k)
    np.testing.assert_allclose(frames[-1], T, atol=1e-12)
    # a depth inside segment 2 lies on its own arc
    depth = lens[:2].sum() + 0.4 * lens[2]
    inside = frames[2] @ segment_transform(rot[2], 0.4 * lens[2], kappa[2])
    np.testing.assert_allclose(
        positions_at_depths(np.eye(4), rot, lens, kappa, [depth])[0], inside[:3, 3], atol=1e-12
    )
    # one curvature for all is the same as that curvature repeated
    np.testing.assert_array_equal(
        forward_kinematics(np.eye(4), rot, lens, 0.02),
        forward_kinematics(np.eye(4), rot, lens, np.full(4, 0.02)),
    )
    with pytest.raises(ValueError, match="one per segment"):
        forward_kinematics(np.eye(4), rot, lens, np.ones(3))


def test_the_one_arc_through_a_point_reaches_it_and_exists_only_inside_the_cone():
    reached = 0
    for seed in range(300):
        T = _frame(seed)
        p = T[:3, 3] + np.random.default_rng(seed + 1000).normal(size=3) * 30.0
        arc = arc_to_point(T, p, 0.05)
        local = np.linalg.solve(T, np.append(p, 1.0))[:3]
        r, z = np.hypot(local[0], local[1]), local[2]
        inside = 2 * r / (r * r + z * z) <= 0.05 and 2 * np.arctan2(r, z) <= np.pi
        assert (arc is not None) == inside
        if arc is not None:
            end = T @ segment_transform(arc.phi_rad, arc.length_mm, arc.curvature_per_mm)
            assert np.linalg.norm(end[:3, 3] - p) < 1e-9
            assert 0.0 <= arc.duty(0.05) <= 1.0
            reached += 1
    assert 50 < reached < 300  # both kinds were drawn


def test_a_transported_step_is_the_segment_and_its_steps_compose():
    T = _frame(7)
    one = transport_step(T, 0.7, 0.02, 12.0)
    two = transport_step(transport_step(T, 0.7, 0.02, 5.0), 0.7, 0.02, 7.0)
    np.testing.assert_allclose(one, two, atol=1e-12)
    # the same tip as the kinematics' segment (turn 0.7, then the arc); the frame differs
    # from the segment's by the turn about the tangent only
    seg = T @ segment_transform(0.7, 12.0, 0.02)
    np.testing.assert_allclose(one[:3, 3], seg[:3, 3], atol=1e-12)
    np.testing.assert_allclose(one[:3, 2], seg[:3, 2], atol=1e-12)


def test_the_sweep_slack_is_a_lower_bound_of_the_clearance_along_the_whole_arc():
    rng = np.random.default_rng(11)
    for trial in range(40):
        T = _frame(trial)
        centres = T[:3, 3] + rng.normal(size=(5, 3)) * 8.0
        sweep = Sweep(
            centres_mm=centres,
            needs_mm=rng.uniform(0.2, 2.0, 5),
            structures=(),
            structure_need_mm=0.0,
            lower_mm=T[:3, 3] - 100.0,
            upper_mm=T[:3, 3] + 100.0,
            spacing_mm=0.5,
        )
        phi, k, length = rng.uniform(-3, 3), rng.uniform(0, 0.05), rng.uniform(1, 20)
        slack = sweep.slack(sweep.points(T, phi, k, length))
        fine = [T @ segment_transform(phi, s, k) for s in np.linspace(0.0, length, 4001)]
        pts = np.array([f[:3, 3] for f in fine])
        true = (np.linalg.norm(pts[:, None] - centres[None], axis=2) - sweep.needs_mm).min()
        assert slack <= true + 1e-9
        assert true - slack <= 0.5 * sweep.spacing_mm + 1e-9  # and no further below it


def _paper(kappa: float) -> tuple[PlanningProblem, np.ndarray]:
    s = load_scenario("paper-phantom")
    return replace(PlanningProblem.from_scenario(s), kappa=kappa), s.obstacle_positions_mm


@pytest.mark.parametrize("duty", [True, False])
def test_rrt_reaches_the_paper_target_exactly_and_clear_of_every_obstacle(duty):
    problem, obstacles = _paper(1 / 300)
    settings = SamplingSettings(seed=3, duty_cycling=duty)
    result = plan_sampling(problem, obstacles, settings)
    assert result.status == "reached", result.reason
    assert result.planner == "rrt"
    assert result.target_error_mm < 1e-6
    assert result.clearance_method == "interval-bound"
    # the independent bound, of the exact arcs: the margin kept, less the bound's slack
    needs = problem.obstacle_radii_mm + problem.needle_radius_mm + settings.margin_mm
    assert np.all(np.array(list(result.clearance_mm.values())) > needs - 0.01)
    if duty:
        assert result.duty_cycle is not None and np.all(
            (result.duty_cycles >= 0) & (result.duty_cycles <= 1)
        )
    else:
        assert result.duty_cycle is None
        np.testing.assert_array_equal(result.curvatures(problem.kappa), problem.kappa)
    # the reported tip is the plan's own forward kinematics
    frames = forward_kinematics(
        problem.T_world_start,
        result.rotations_rad,
        result.lengths_mm,
        result.curvatures(problem.kappa),
    )
    np.testing.assert_allclose(frames[-1][:3, 3], result.tip_final_mm, atol=1e-9)


def test_the_same_seed_gives_the_same_plan_and_another_seed_another():
    problem, obstacles = _paper(1 / 300)
    a = plan_sampling(problem, obstacles, SamplingSettings(seed=5))
    b = plan_sampling(problem, obstacles, SamplingSettings(seed=5))
    c = plan_sampling(problem, obstacles, SamplingSettings(seed=6))
    np.testing.assert_array_equal(a.rotations_rad, b.rotations_rad)
    np.testing.assert_array_equal(a.lengths_mm, b.lengths_mm)
    np.testing.assert_array_equal(a.duty_cycles, b.duty_cycles)
    assert not (
        len(a.lengths_mm) == len(c.lengths_mm) and np.array_equal(a.lengths_mm, c.lengths_mm)
    )


def _sphere_across_the_path() -> tuple[PlanningProblem, np.ndarray]:
    """The issue's case: a 3 mm sphere across the straight path, curvature 5e-3 /mm."""
    d = scenario_to_dict(load_scenario("paper-phantom"))
    d["needle"]["curvature_per_mm"] = 5e-3
    d["target"]["position_mm"] = [53.0, 100.0, 5.0]
    d["obstacles"] = [{"name": "S", "position_mm": [53.0, 55.0, 5.0], "radius_mm": 3.0}]
    s = scenario_from_dict(d)
    return PlanningProblem.from_scenario(s), s.obstacle_positions_mm


def test_rrt_plans_around_a_sphere_across_the_straight_path():
    problem, obstacles = _sphere_across_the_path()
    result = plan_sampling(problem, obstacles, SamplingSettings(seed=1))
    assert result.status == "reached", result.reason
    assert result.clearance_mm["S"] > 3.0 + problem.needle_radius_mm
    assert result.target_error_mm < 1e-6


def test_ao_rrt_is_never_longer_than_its_first_round_and_says_how_it_stopped():
    problem, obstacles = _sphere_across_the_path()
    settings = SamplingSettings(planner="ao-rrt", seed=2, iterations=3000)
    result = plan_sampling(problem, obstacles, settings)
    assert result.status == "reached", result.reason
    assert result.planner == "ao-rrt"
    assert "ao-rrt: the shortest plan of" in result.reason
    straight = np.linalg.norm(problem.target_mm - problem.T_world_start[:3, 3])
    first = plan_sampling(problem, obstacles, replace(settings, iterations=1))
    assert straight <= result.lengths_mm.sum()
    assert first.status != "reached" or result.lengths_mm.sum() <= first.lengths_mm.sum()


def test_an_unreached_target_is_infeasible_with_the_closest_plan_and_says_if_it_is_a_proof():
    problem, obstacles = _paper(1 / 300)
    # 2 mm deep and 10 mm across: a curvature of 0.19 /mm would be needed, whatever the plan
    beyond = replace(problem, target_mm=np.array([53.0, 2.0, 15.0]))
    result = plan_sampling(beyond, obstacles, SamplingSettings(seed=1, iterations=300))
    assert result.status == "infeasible"
    assert "a proof" in result.reason and "not a proof" not in result.reason
    assert np.isfinite(result.target_error_mm)
    # reachable, behind a sphere, and a budget too small to find the way round: no proof
    problem, obstacles = _sphere_across_the_path()
    result = plan_sampling(problem, obstacles, SamplingSettings(seed=1, iterations=1))
    assert result.status == "infeasible"
    assert "not a proof" in result.reason


def test_the_fan_and_rrt_share_the_verification_of_a_plan():
    """The clearances an RRT plan reports are plan_clearance's, as the fan's are."""
    s = load_scenario("paper-phantom")
    problem = PlanningProblem.from_scenario(s)
    result = plan_sampling(problem, s.obstacle_positions_mm, SamplingSettings(seed=4))
    still = StaticPredictor(problem.target_mm, s.obstacle_positions_mm)
    clearance, _ = plan_clearance(
        problem, still, result.rotations_rad, result.lengths_mm, result.curvatures(problem.kappa)
    )
    np.testing.assert_allclose(list(result.clearance_mm.values()), clearance)
    assert plan_static(s).status == "reached"


# --- the command line ----------------------------------------------------------------------


def _plan_json(out):
    import json

    return json.loads((out / "plan.json").read_text(encoding="utf-8"))


def test_plan_with_rrt_writes_the_duty_cycles_and_the_robots_spin_commands(tmp_path):
    from needlesteer.cli import main

    a, b = tmp_path / "a", tmp_path / "b"
    args = ["plan", "paper-phantom", "--planner", "rrt", "--tissue", "still", "--no-figure"]
    assert main([*args, "--out", str(a)]) == 0
    assert main([*args, "--out", str(b)]) == 0
    # the same seed gives the same plan file, byte for byte
    assert (a / "plan.json").read_bytes() == (b / "plan.json").read_bytes()
    plan = _plan_json(a)
    assert plan["planner"] == "rrt" and plan["status"] == "reached"
    n = plan["n_segments"]
    assert len(plan["duty_cycle"]) == n and all(0 <= d <= 1 for d in plan["duty_cycle"])
    spin = plan["spin"]
    assert len(spin["cycles"]) == n and len(spin["spin_rate_deg_s"]) == n
    assert max(spin["spin_rate_deg_s"]) <= 1800.0 + 1e-6
    assert len(spin["insertion_speed_mm_s"]) == n and max(spin["insertion_speed_mm_s"]) <= 5.0
    assert max(spin["arc_error_mm"]) < 0.01
    assert "held at their pre-operative positions" in plan["note"]
    assert plan["target_error_mm"] < 1e-6
    other = tmp_path / "c"
    assert main([*args, "--planner-seed", "2", "--out", str(other)]) == 0
    assert _plan_json(other)["rotations_deg"] != plan["rotations_deg"]


def test_the_sampling_flags_are_refused_with_the_fan(tmp_path, capsys):
    from needlesteer.cli import main

    rc = main(["plan", "paper-phantom", "--iterations", "5", "--out", str(tmp_path / "x")])
    assert rc == 2
    err = capsys.readouterr().err
    assert "--iterations" in err and "--planner rrt" in err


@pytest.mark.slow
def test_an_rrt_plan_is_checked_in_the_tissue_model_and_executes_at_its_curvatures(tmp_path):
    import json

    from needlesteer.cli import main

    out = tmp_path / "plan"
    assert (
        main(["plan", "paper-phantom", "--planner", "rrt", "--no-figure", "--out", str(out)]) == 0
    )
    plan = _plan_json(out)
    assert "where the tissue model moves" in plan["note"]
    assert plan["target_error_mm"] <= 0.5
    sim = tmp_path / "sim"
    assert (
        main(["simulate", "--plan", str(out / "plan.json"), "--no-figure", "--out", str(sim)]) == 0
    )
    done = json.loads((sim / "simulation.json").read_text(encoding="utf-8"))
    assert done["duty_cycle"] == plan["duty_cycle"]
    # executed in its own model, at each segment's curvature: the tip ends where the plan says
    tip = np.array(done["tip_final_mm"])
    assert np.linalg.norm(tip - np.array(plan["tip_final_mm"])) < 0.05


def _dead_zone_scenario():
    """A target 0.3 mm off the entry's line at 90 mm: inside the dead zone of three
    segments of the paper needle (0.398 mm there: needlesteer reach)."""
    d = scenario_to_dict(load_scenario("paper-phantom"))
    d["target"]["position_mm"] = [52.7, 90.0, 5.0]
    return scenario_from_dict(d)


def test_the_fan_reaches_a_dead_zone_target_with_three_spun_segments():
    s = _dead_zone_scenario()
    plain = plan_static(s)
    assert plain.n_segments == 3 and plain.target_error_mm > 0.05  # the dead zone's miss
    spun = plan_static(s, duty_cycling=True)
    assert spun.status == "reached" and spun.n_segments == 3
    assert spun.target_error_mm < 1e-6
    assert "dead zone" in spun.reason
    duty = spun.duty_cycles
    assert np.all((duty > 0.0) & (duty < 1.0)) and np.ptp(duty) == 0.0
    # the reported tip is the spun plan's own kinematics
    problem = PlanningProblem.from_scenario(s)
    frames = forward_kinematics(
        problem.T_world_start, spun.rotations_rad, spun.lengths_mm, spun.curvatures(problem.kappa)
    )
    np.testing.assert_allclose(frames[-1][:3, 3], spun.tip_final_mm, atol=1e-9)
    # a target outside the dead zone is planned as before: no spinning
    assert plan_static(load_scenario("paper-phantom"), duty_cycling=True).duty_cycle is None


def test_plan_duty_cycling_on_spins_the_fan_and_writes_it(tmp_path):
    import tomli_w

    from needlesteer.cli import main

    path = tmp_path / "dead-zone.toml"
    path.write_bytes(tomli_w.dumps(scenario_to_dict(_dead_zone_scenario())).encode())
    out = tmp_path / "out"
    argv = ["plan", str(path), "--planner", "static", "--duty-cycling", "on", "--no-figure"]
    assert main([*argv, "--out", str(out)]) == 0
    plan = _plan_json(out)
    assert plan["n_segments"] == 3 and plan["target_error_mm"] < 1e-6
    assert len(plan["duty_cycle"]) == 3 and "spin" in plan


def test_a_spun_segment_of_the_closed_loops_world_bends_at_its_share():
    from needlesteer.closed_loop.plant import World
    from needlesteer.kinematics import positions_at_depths
    from needlesteer.tissue.model import TissueModel

    s = load_scenario("paper-phantom")
    s = replace(
        s,
        mesh=replace(s.mesh, element_size_mm=8.0, corridor_element_size_mm=2.0, order=1),
        interaction=replace(s.interaction, loads="point"),
    )
    world = World(s, TissueModel.from_scenario(s))
    world.turn(0.3, spin=0.6)
    for base in np.linspace(1.0, 30.0, 30):
        world.advance(float(base))
    world.turn(-1.1)
    for base in np.linspace(31.0, 50.0, 20):
        world.advance(float(base))
    kappa = s.needle.curvature_per_mm
    first = world._starts[1]
    expected = positions_at_depths(
        s.entry.pose(),
        [0.3, -1.1],
        [first, 200.0],
        [0.4 * kappa, kappa],
        [world.state.tip_arc_mm],
    )[0]
    np.testing.assert_allclose(world.tip_mm(), expected, atol=1e-9)
    # not the unspun path: the spin is what moved it
    unspun = positions_at_depths(
        s.entry.pose(), [0.3, -1.1], [first, 200.0], kappa, [world.state.tip_arc_mm]
    )[0]
    assert np.linalg.norm(world.tip_mm() - unspun) > 0.05
