"""Duty-cycled spinning: the effective arc against the spin it stands for (issue 17)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from needlesteer.duty_cycle import effective_curvature, spin_schedule, spun_transform
from needlesteer.segment import segment_transform


def _sampled_spin(
    phi: float, length: float, kappa: float, duty: float, cycle: float, forward_back: bool
) -> np.ndarray:
    """The needle turning at the stated rate while it inserts, sampled every 2 um: each
    sample turns the bevel by half the spin over the sample, inserts it along the arc, and
    turns the other half (a symmetric splitting: second order in the sample)."""
    s = spin_schedule(length, duty, cycle, 1.0)
    T = segment_transform(phi, 0.0, kappa)
    phases = [(s.spin_mm, 1.0), (s.still_mm, 0.0), (s.spin_mm, -1.0 if forward_back else 1.0)]
    for _ in range(s.cycles):
        for mm, sense in phases:
            n = max(1, round(mm / 0.002))
            turn = sense * 2.0 * math.pi / n if s.spin_mm > 0 else 0.0
            half = segment_transform(0.5 * turn, 0.0, kappa)
            step = segment_transform(0.5 * turn, mm / n, kappa) @ half
            for _ in range(n):
                T = T @ step
    return T


@pytest.mark.parametrize(("kappa", "duty"), [(0.02, 0.5), (0.05, 0.8), (0.005, 0.2)])
def test_the_spin_s_exponentials_are_the_sampled_spin(kappa: float, duty: float) -> None:
    exact = spun_transform(0.3, 6.0, kappa, duty, 1.0)
    sampled = _sampled_spin(0.3, 6.0, kappa, duty, 1.0, forward_back=True)
    np.testing.assert_allclose(sampled[:3, 3], exact[:3, 3], atol=1e-6)
    np.testing.assert_allclose(sampled[:3, :3], exact[:3, :3], atol=1e-6)


@pytest.mark.parametrize("kappa", [0.005, 0.02, 0.05])
@pytest.mark.parametrize("duty", [0.0, 0.2, 0.5, 0.8, 1.0])
def test_the_effective_arc_is_the_spun_segment_to_a_hundredth_of_a_mm(
    kappa: float, duty: float
) -> None:
    """Issue 17: the effective-curvature arc against the spin (1 mm cycles, 30 mm)."""
    arc = segment_transform(1.1, 30.0, effective_curvature(kappa, duty))
    spun = spun_transform(1.1, 30.0, kappa, duty, 1.0)
    assert np.linalg.norm(arc[:3, 3] - spun[:3, 3]) <= 0.01
    np.testing.assert_allclose(arc[:3, :3], spun[:3, :3], atol=1e-3)
    if duty == 0.0:
        np.testing.assert_allclose(spun, segment_transform(1.1, 30.0, kappa), atol=1e-12)


def test_a_spin_in_one_direction_drifts_sideways_and_forward_and_back_does_not() -> None:
    """Why the stated spin turns forward and back: one way, the tip ends 0.03 mm beside the
    effective arc after 30 mm (kappa 0.02 /mm, duty 0.8); forward and back, 1e-4 mm."""
    arc = segment_transform(0.0, 30.0, effective_curvature(0.02, 0.8))
    one_way = _sampled_spin(0.0, 30.0, 0.02, 0.8, 1.0, forward_back=False)
    both = _sampled_spin(0.0, 30.0, 0.02, 0.8, 1.0, forward_back=True)
    assert abs(one_way[0, 3] - arc[0, 3]) > 0.02  # sideways: body x, out of the bend plane
    assert np.linalg.norm(both[:3, 3] - arc[:3, 3]) < 1e-3


def test_the_schedule_spells_out_the_robot_s_commands() -> None:
    s = spin_schedule(25.0, 0.4, 2.0, 5.0)
    assert s.cycles == 13 and s.cycle_mm == pytest.approx(25.0 / 13)
    assert 2 * s.spin_mm + s.still_mm == pytest.approx(s.cycle_mm)
    assert s.spin_mm == pytest.approx(0.2 * s.cycle_mm)
    # a full turn during each spin's insertion, at the insertion speed
    assert s.spin_rate_rad_s * s.spin_mm / s.speed_mm_s == pytest.approx(2 * math.pi)
    assert s.duration_s == pytest.approx(5.0)
    assert spin_schedule(25.0, 0.0, 2.0, 5.0).spin_rate_rad_s == 0.0


@pytest.mark.parametrize("duty", [-0.1, 1.5, float("nan")])
def test_a_duty_cycle_outside_0_to_1_is_refused_by_name(duty: float) -> None:
    with pytest.raises(ValueError, match=r"duty_cycle = .* must be within 0\.\.1"):
        effective_curvature(0.01, duty)


@pytest.mark.parametrize(
    ("args", "field"),
    [
        ((0.0, 0.5, 1.0, 5.0), "length_mm"),
        ((10.0, 0.5, -1.0, 5.0), "cycle_mm"),
        ((10.0, 0.5, 1.0, 0.0), "speed_mm_s"),
    ],
)
def test_a_bad_schedule_is_refused_by_name(args: tuple[float, ...], field: str) -> None:
    with pytest.raises(ValueError, match=field):
        spin_schedule(*args)


def test_the_spin_commands_keep_the_turn_rate_and_end_near_the_effective_arc():
    from needlesteer.duty_cycle import (
        CYCLE_MM,
        MAX_SPIN_RATE_RAD_S,
        cycle_for,
        spin_error_mm,
        spin_schedule,
    )

    for duty in (0.02, 0.1, 0.5, 0.9, 1.0):
        cycle = cycle_for(duty, 5.0)
        assert cycle >= CYCLE_MM
        s = spin_schedule(200.0, duty, cycle, 5.0)  # a long segment: whole cycles fit
        assert s.spin_rate_rad_s <= MAX_SPIN_RATE_RAD_S * (1 + 1e-9)
        # the spun insertion ends within a few hundredths of a mm of the arc the plan assumes,
        # at a curvature (0.02 /mm) forty times the paper needle's
        assert spin_error_mm(40.0, 0.02, duty, cycle) < 0.05
    assert cycle_for(0.0, 5.0) == CYCLE_MM


def test_the_robots_schedule_never_turns_faster_than_the_cap():
    from needlesteer.duty_cycle import MAX_SPIN_RATE_RAD_S, robot_schedule

    rng = np.random.default_rng(4)
    for _ in range(500):
        length, duty = rng.uniform(0.5, 80.0), rng.uniform(0.0, 1.0)
        s = robot_schedule(length, duty, 5.0)
        assert s.spin_rate_rad_s <= MAX_SPIN_RATE_RAD_S * (1 + 1e-9)
        assert s.speed_mm_s <= 5.0 and s.cycles >= 1
        assert abs(s.cycles * s.cycle_mm - length) < 1e-9
        # the cycle's phases add up: two turns and the still part
        assert abs(2 * s.spin_mm + s.still_mm - s.cycle_mm) < 1e-9
