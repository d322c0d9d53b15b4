"""The general insertion error (eqs. 9-13) against hand-computed values and a direct reference."""

from __future__ import annotations

import numpy as np
import pytest

from needlesteer.cost import (
    CostParameters,
    epsilon,
    epsilon_gt,
    epsilon_on,
    point_polyline_distance,
    prefix_clearance,
    prefix_clearances,
    rho,
)

STRAIGHT = np.array([[0.0, 0.0, z] for z in np.arange(0.0, 10.5, 0.5)])


def test_hand_computed_case() -> None:
    # needle along z to depth 10, obstacle 1 mm off the axis at z = 5, target at z = 12
    d_on = prefix_clearance(STRAIGHT, [[1.0, 0.0, 5.0]])
    assert d_on[-1, 0] == pytest.approx(1.0)
    assert d_on[0, 0] == pytest.approx(np.hypot(1.0, 5.0))
    assert d_on[4, 0] == pytest.approx(np.hypot(1.0, 3.0))  # tip at z = 2
    # rho = 1/1 - 1/2 = 0.5; eps_on = 10/2 * 0.25 = 1.25; eps_gt = 1/2 * 2^2 = 2
    eps = epsilon(STRAIGHT[-1:], [[0.0, 0.0, 12.0]], d_on[-1:], CostParameters(), 0.29)
    assert eps[0] == pytest.approx(3.25)


def test_rho_and_terms() -> None:
    np.testing.assert_allclose(rho([0.5, 1.0, 2.0, 2.5], 2.0), [1.5, 0.5, 0.0, 0.0])
    np.testing.assert_allclose(epsilon_gt([0.0, 3.0], 2.0), [0.0, 9.0])
    # two obstacles: rho = 1/0.5 - 1/2 = 1.5 and 0; kappa_o = 10 -> 5 * 2.25
    assert epsilon_on([[0.5, 4.0]], 10.0, 2.0)[0] == pytest.approx(11.25)
    # a sphere of radius 0.5 at 1.0 mm from the axis repels like a point at 0.5 mm
    assert epsilon_on([[1.0]], 10.0, 2.0, [0.5])[0] == pytest.approx(
        epsilon_on([[0.5]], 10.0, 2.0)[0]
    )


def test_collision_is_infinite_never_a_division_by_zero() -> None:
    params = CostParameters()
    with np.errstate(all="raise"):
        eps = epsilon(np.zeros((3, 3)), np.ones((3, 3)), [[0.0], [0.29], [0.2900001]], params, 0.29)
    assert np.isinf(eps[0]) and np.isinf(eps[1]) and np.isfinite(eps[2])
    # a sphere obstacle: collision when the axis is within needle + obstacle radius
    eps = epsilon(np.zeros((1, 3)), np.ones((1, 3)), [[1.0]], params, 0.29, [0.8])
    assert np.isinf(eps[0])


def test_point_polyline_distance_is_exact() -> None:
    line = [[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [10.0, 10.0, 0.0]]
    pts = [[5.0, 3.0, 0.0], [12.0, 5.0, 0.0], [-3.0, -4.0, 0.0], [5.0, 5.0, 4.0]]
    np.testing.assert_allclose(
        point_polyline_distance(pts, line), [3.0, 2.0, 5.0, np.hypot(5.0, 4.0)]
    )
    assert point_polyline_distance([[1.0, 1.0, 1.0]], [[0.0, 0.0, 0.0]])[0] == pytest.approx(
        np.sqrt(3.0)
    )


def _direct_prefix_clearance(line: np.ndarray, obs: np.ndarray) -> np.ndarray:
    """Reference: for every sample, the distance to the polyline inserted so far."""
    out = np.empty(obs.shape[:2])
    for j in range(len(line)):
        out[j] = point_polyline_distance(obs[j], line[: j + 1])
    return out


def test_moving_and_fixed_obstacles_agree_with_direct_reference() -> None:
    rng = np.random.default_rng(3)
    line = np.cumsum(rng.normal(size=(300, 3)), axis=0)
    fixed = rng.normal(scale=5.0, size=(4, 3))
    moving = fixed + rng.normal(scale=0.5, size=(300, 4, 3))
    for block in (1, 7, 16, 64, 500):
        np.testing.assert_allclose(
            prefix_clearance(line, moving, block=block),
            _direct_prefix_clearance(line, moving),
            atol=1e-9,
        )
    np.testing.assert_allclose(
        prefix_clearance(line, fixed),
        _direct_prefix_clearance(line, np.broadcast_to(fixed, (300, 4, 3))),
        atol=1e-12,
    )
    # the fixed fast path equals the moving path with a constant track
    np.testing.assert_allclose(
        prefix_clearance(line, fixed),
        prefix_clearance(line, np.broadcast_to(fixed, (300, 4, 3))),
        atol=1e-12,
    )
    assert prefix_clearance(line, np.zeros((0, 3))).shape == (300, 0)


def test_the_pruned_moving_clearance_is_exact_far_from_the_origin_and_near_the_axis() -> None:
    """Obstacles grazing the needle, far from the origin, moving little or much: the pruning
    (a block's ball bound) and the expanded squares must not change the minimum."""
    rng = np.random.default_rng(11)
    for trial in range(40):
        n = int(rng.integers(2, 300))
        line = np.cumsum(rng.normal(scale=0.5, size=(n, 3)), axis=0) + rng.normal(
            scale=100.0, size=3
        )
        line[3:6] = line[3]  # repeated samples: zero-length segments
        on = line[rng.integers(0, n, size=int(rng.integers(1, 6)))]
        fixed = on + rng.normal(scale=[1e-3, 2.0][trial % 2], size=on.shape)
        scale = [1e-4, 0.3, 3.0][trial % 3]
        moving = fixed + np.cumsum(rng.normal(scale=scale / n, size=(n, *fixed.shape)), axis=0)
        np.testing.assert_allclose(
            prefix_clearance(line, moving), _direct_prefix_clearance(line, moving), atol=1e-9
        )


def test_needles_scored_together_are_each_their_own_clearance() -> None:
    """prefix_clearances: U needles of one length at once, each against its own moving
    obstacles, as the direct reference gives them one by one; with and without a prefix
    that all of them share (a fan's executed segments, computed once)."""
    rng = np.random.default_rng(5)
    for shared in (0, 1, 2, 40, 119, 120):
        lines = np.cumsum(rng.normal(size=(6, 120, 3)), axis=1)
        moving = rng.normal(scale=4.0, size=(6, 1, 3, 3)) + rng.normal(
            scale=0.05, size=(6, 120, 3, 3)
        ).cumsum(axis=1)
        lines[:, :shared] = lines[0, :shared]
        moving[:, :shared] = moving[0, :shared]
        lines[2] = lines[1]  # two needles the same
        lines[4, 100:] = lines[4, 99]  # a needle padded with its last sample
        together = prefix_clearances(lines, moving)
        for u in range(6):
            np.testing.assert_allclose(
                together[u], _direct_prefix_clearance(lines[u], moving[u]), atol=1e-9
            )


def test_the_clearances_are_importable_from_the_cost_module() -> None:
    import needlesteer.clearance as clearance
    import needlesteer.cost as cost

    for name in clearance.__all__:
        assert getattr(cost, name) is getattr(clearance, name), name


def test_each_obstacle_repels_within_its_own_margin() -> None:
    params = CostParameters(kappa_g=0.0, kappa_o=2.0, d0_mm=2.0)
    d_on = np.array([[3.5, 3.5]])  # both 3 mm from their surfaces (radius 0.5)
    tip = np.zeros((1, 3))
    common = epsilon(tip, tip, d_on, params, 0.29, [0.5, 0.5])
    own = epsilon(tip, tip, d_on, params, 0.29, [0.5, 0.5], [4.0, 2.0])
    assert common[0] == 0.0  # beyond d0 = 2 mm: no repulsion
    assert own[0] == pytest.approx(0.5 * 2.0 * (1 / 3.0 - 1 / 4.0) ** 2, rel=1e-15)


def test_an_obstacle_s_margin_is_read_written_and_checked() -> None:
    from needlesteer.scenario import (
        ScenarioError,
        load_scenario,
        scenario_from_dict,
        scenario_to_dict,
    )

    data = scenario_to_dict(load_scenario("paper-phantom"))
    assert all("margin_mm" not in o for o in data["obstacles"])  # none given: d0 for all
    data["obstacles"][4]["margin_mm"] = 4.0
    s = scenario_from_dict(data)
    np.testing.assert_array_equal(s.obstacle_margins_mm, [2.0, 2.0, 2.0, 2.0, 4.0])
    assert scenario_to_dict(s)["obstacles"][4]["margin_mm"] == 4.0
    data["obstacles"][4]["margin_mm"] = 0.0
    with pytest.raises(ScenarioError, match=r"obstacles\[4\]\.margin_mm = 0\.0 is not allowed"):
        scenario_from_dict(data, "s.toml")


def test_a_wider_margin_round_an_obstacle_makes_the_cost_aim_pass_it_wider() -> None:
    from dataclasses import replace

    from needlesteer.planning import plan_static
    from needlesteer.scenario import load_scenario

    s = load_scenario("paper-phantom")
    s = replace(s, planner=replace(s.planner, aim="cost"))  # the aim that trades for clearance
    wide = replace(s, obstacles=(*s.obstacles[:4], replace(s.obstacles[4], margin_mm=4.0)))
    base, wider = plan_static(s), plan_static(wide)
    assert wider.status == "reached"
    # (measured: 1.218 -> 1.221 mm; the exact aim keeps the same plan at a higher cost)
    assert wider.clearance_mm["O5"] > base.clearance_mm["O5"]
