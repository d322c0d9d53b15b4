"""Random scenarios for the planner benchmarks: valid, reachable, reproducible."""

from __future__ import annotations

import numpy as np

from needlesteer.draws import random_scenario
from needlesteer.reachability import reachability
from needlesteer.scenario import load_scenario, scenario_to_dict


def test_draws_are_reachable_targets_with_obstacles_near_the_way() -> None:
    base = load_scenario("paper-phantom")
    rng = np.random.default_rng(5)
    T0 = base.entry.pose()
    start, axis = T0[:3, 3], T0[:3, 2]
    for i in range(8):
        s = random_scenario(base, rng, name=f"d{i}")
        target = np.asarray(s.target.position_mm)
        depth = float((target - start) @ axis)
        assert 60.0 <= depth <= 130.0
        assert 2 <= len(s.obstacles) <= 6
        reach = reachability(T0, target, s.needle.curvature_per_mm, [depth / 3] * 3, 150.0)
        assert reach.reachable, reach.reason
        line = (target - start) / np.linalg.norm(target - start)
        for p in s.obstacle_positions_mm:
            rel = p - start
            off = float(np.linalg.norm(rel - (rel @ line) * line))
            assert 1.0 - 1e-9 <= off <= 4.0 + 1e-9
            assert np.linalg.norm(p - target) >= 3.0
        # only the markers differ from the base scenario
        a, b = scenario_to_dict(s), scenario_to_dict(base)
        for key in ("tissue", "needle", "entry", "interaction", "mesh", "cost", "planner"):
            assert a[key] == b[key]


def test_the_same_seed_draws_the_same_scenarios() -> None:
    base = load_scenario("paper-phantom")
    one = [random_scenario(base, np.random.default_rng(9)) for _ in range(2)]
    assert scenario_to_dict(one[0]) == scenario_to_dict(one[1])
    other = random_scenario(base, np.random.default_rng(10))
    assert scenario_to_dict(other) != scenario_to_dict(one[0])


def test_a_draw_uses_only_the_callers_generator() -> None:
    """Randomness is explicit: the generator alone decides, and each draw advances it."""
    base = load_scenario("paper-phantom")
    rng = np.random.default_rng(11)
    first = random_scenario(base, rng)
    second = random_scenario(base, rng)  # the generator moved on: another scenario
    assert scenario_to_dict(first) != scenario_to_dict(second)
    assert scenario_to_dict(first) == scenario_to_dict(
        random_scenario(base, np.random.default_rng(11))
    )
