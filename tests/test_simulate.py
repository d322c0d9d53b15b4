"""The 12 Hz timeline of an executed plan."""

from __future__ import annotations

import numpy as np
import pytest

from needlesteer.planning import StaticPredictor, plan_static
from needlesteer.scenario import load_scenario
from needlesteer.simulate import timeline
from needlesteer.tissue.clock import camera_samples


def test_samples_follow_speed_pauses_and_rate() -> None:
    lengths = np.array([34.0, 33.0, 33.0])
    t, d, moving = camera_samples(lengths, 5.0, 10.0, rate_hz=12.0)
    assert np.all(np.diff(t) > 0) and np.all(np.diff(d) >= 0)
    assert t[-1] == pytest.approx(3 * 10.0 + 100.0 / 5.0)
    assert d[-1] == pytest.approx(100.0)
    assert 235 <= moving.sum() <= 245  # about 250 frames for 20 s of motion at 12 Hz
    np.testing.assert_allclose(np.diff(t[moving])[:10], 1 / 12)
    np.testing.assert_allclose(np.diff(d[moving])[:10], 5.0 / 12)
    # the depth only changes while moving, and pauses hold it
    paused = ~moving
    assert np.all(np.diff(d)[paused[:-1] & paused[1:]] == 0)


def test_timeline_of_the_static_plan() -> None:
    s = load_scenario("paper-phantom")
    r = plan_static(s)
    T0 = s.entry.pose()
    tl = timeline(
        T0,
        r.rotations_rad,
        r.lengths_mm,
        s.needle.curvature_per_mm,
        StaticPredictor(s.target.position_mm, s.obstacle_positions_mm),
        s.cost,
        s.needle.radius_mm,
        s.obstacle_radii_mm,
        speed_mm_s=5.0,
        pause_s=10.0,
    )
    np.testing.assert_allclose(tl.tip_mm[0], s.entry.start_mm)
    np.testing.assert_allclose(tl.tip_mm[-1], r.tip_final_mm, atol=1e-9)
    np.testing.assert_allclose(
        tl.target_mm, np.broadcast_to(s.target.position_mm, tl.target_mm.shape)
    )
    assert tl.obstacles_mm.shape == (len(tl.t_s), 5, 3)
    assert np.all(np.isfinite(tl.epsilon))
    # epsilon ends at its obstacle term: the tip is on the target
    assert tl.epsilon[-1] < tl.epsilon[0]
    assert tl.epsilon[0] == pytest.approx(
        0.5 * np.linalg.norm(np.subtract(s.target.position_mm, s.entry.start_mm)) ** 2
    )
