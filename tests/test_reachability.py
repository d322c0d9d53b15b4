"""Reachability against a brute-force dense sampling of the turns, dead zone included."""

from __future__ import annotations

import numpy as np
import pytest

from needlesteer.kinematics import arc_transform, forward_kinematics
from needlesteer.reachability import (
    dead_zone_offset_mm,
    insertion_points,
    insertion_pose,
    outer_offset_mm,
    reachability,
)
from needlesteer.se3 import rot_z

KAPPA = 1 / 200
LENGTHS = [20.0, 20.0, 40.0]  # two fixed segments, the third stops the tip (0..40 mm)
TOL = 0.5


def brute_force_tips(step_deg: float = 3.0, ds_mm: float = 0.2) -> np.ndarray:
    """(axial, radial) of tips over a dense grid of the two later turns and the last length.

    The first turn only rotates the path about the start axis, so it is fixed at 0.
    """
    A1 = arc_transform(KAPPA, LENGTHS[0])
    phis = np.radians(np.arange(-180.0, 180.0, step_deg))
    s = np.arange(0.0, LENGTHS[2] + 1e-9, ds_mm)
    half = 0.5 * KAPPA * s
    arc = np.stack(
        [0 * s, s * np.sin(half) * np.sinc(half / np.pi), s * np.sinc(KAPPA * s / np.pi)], axis=-1
    )  # (S, 3)
    out = []
    for phi2 in phis:
        T2 = A1 @ _rz(phi2) @ arc_transform(KAPPA, LENGTHS[1])
        for phi3 in phis:
            R = T2[:3, :3] @ rot_z(phi3)
            tips = T2[:3, 3] + arc @ R.T
            out.append(np.stack([tips[:, 2], np.hypot(tips[:, 0], tips[:, 1])], axis=1))
    return np.concatenate(out)


def _rz(phi: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rot_z(phi)
    return T


@pytest.fixture(scope="module")
def tips() -> np.ndarray:
    return brute_force_tips()


def test_reachability_agrees_with_brute_force(tips: np.ndarray) -> None:
    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(60):
        axial = rng.uniform(45.0, 78.0)
        radial = rng.uniform(0.0, outer_offset_mm(KAPPA, axial) + 1.5)
        d_brute = float(np.min(np.hypot(tips[:, 0] - axial, tips[:, 1] - radial)))
        if 0.25 < d_brute < 0.8:  # the grid resolves distances to about 0.2 mm
            continue
        point = [radial, 0.0, axial]
        r = reachability(np.eye(4), point, KAPPA, LENGTHS, max_depth_mm=80.0, tol_mm=TOL)
        assert r.reachable == (d_brute <= 0.25), (axial, radial, d_brute, r)
        if not r.reachable:
            assert r.reason
        checked += 1
    assert checked >= 40


def test_dead_zone_is_found_and_explained(tips: np.ndarray) -> None:
    axial = 60.0
    dz = dead_zone_offset_mm(KAPPA, LENGTHS, axial)
    assert dz == pytest.approx(1.0)  # 20 + 20 + 20 mm at a 200 mm radius: 200 kappa mm
    brute_min = tips[np.abs(tips[:, 0] - axial) < 0.2, 1].min()
    assert brute_min == pytest.approx(dz, rel=0.1)  # the first-order formula is close
    r = reachability(np.eye(4), [0.0, 0.0, axial], KAPPA, LENGTHS, 80.0, TOL)
    assert not r.reachable and "dead zone" in r.reason
    # more, shorter segments remove it
    r6 = reachability(np.eye(4), [0.0, 0.0, axial], KAPPA, [10.0] * 8, 80.0, TOL)
    assert r6.reachable


def test_spec_dead_zone_number() -> None:
    # SPEC.md: 3 segments of about 33 mm, tip at the paper target's depth: 631 kappa mm
    assert dead_zone_offset_mm(1.0, [33.33] * 3, 97.64) == pytest.approx(631, abs=1)
    assert dead_zone_offset_mm(1 / 664, [33.33] * 3, 97.64) == pytest.approx(0.95, abs=0.01)


def test_reachable_point_and_its_solution() -> None:
    r = reachability(np.eye(4), [2.0, 1.0, 65.0], KAPPA, LENGTHS, 80.0, TOL)
    assert r.reachable and r.solution is not None
    tip = forward_kinematics(np.eye(4), r.solution.rotations_rad, r.solution.lengths_mm, KAPPA)[-1][
        :3, 3
    ]
    np.testing.assert_allclose(tip, [2.0, 1.0, 65.0], atol=TOL)


@pytest.mark.parametrize(
    ("point", "needle_left", "words"),
    [
        ([0.0, 3.0, -5.0], 80.0, "behind"),
        ([0.0, 3.0, 120.0], 80.0, "beyond"),
        ([30.0, 0.0, 60.0], 80.0, "bends at most"),
    ],
)
def test_unreachable_reasons(point: list[float], needle_left: float, words: str) -> None:
    r = reachability(np.eye(4), point, KAPPA, LENGTHS, needle_left, TOL)
    assert not r.reachable and words in r.reason


def test_straight_needle() -> None:
    assert reachability(np.eye(4), [0.2, 0.0, 50.0], 0.0, [50.0], 80.0, TOL).reachable
    r = reachability(np.eye(4), [2.0, 0.0, 50.0], 0.0, [50.0], 80.0, TOL)
    assert not r.reachable and "straight" in r.reason


def test_insertion_pose_is_eq14() -> None:
    rot, lens = [0.3, 2.0, -1.0], [30.0, 30.0, 20.0]
    T_start = forward_kinematics(np.eye(4), [0.0], [0.0], 0.0)[-1]
    T_start[:3, 3] = [5.0, -2.0, 1.0]
    T_target = forward_kinematics(T_start, rot, lens, KAPPA)[-1]
    np.testing.assert_allclose(insertion_pose(T_target, rot, lens, KAPPA), T_start, atol=1e-9)


def test_insertion_points_scan_a_face() -> None:
    # the paper's entry face y = 0, target G; a radius of 664 mm
    xs = np.arange(45.0, 61.0, 1.0)
    pts = np.stack([xs, 0 * xs, np.full_like(xs, 5.08)], axis=1)
    ok, res = insertion_points(
        [52.66, 97.64, 5.08], pts, [0, 1, 0], [-1, 0, 0], 1 / 664, [33.33] * 3, 150.0
    )
    offsets = np.abs(xs - 52.66)
    assert not ok[np.argmin(offsets)]  # right above the target: in the dead zone
    assert ok[(offsets > 1.5) & (offsets < 6.0)].all()
    assert not ok[offsets > 8.0].any()  # beyond the bend at 97.64 mm depth (about 7.2 mm)
    assert np.all(res[ok] <= 0.5)
