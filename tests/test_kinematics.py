"""Needle kinematics against independent references (SPEC.md "Kinematics")."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy.linalg import expm

from needlesteer.kinematics import (
    arc_transform,
    body_curve,
    forward_kinematics,
    inverse_kinematics,
    inverse_kinematics_many,
    pose_at_depth,
    positions_at_depths,
    positions_at_depths_many,
    sample_depths,
    segment_transform,
)
from needlesteer.planning.candidate_fan import fan_angles
from needlesteer.se3 import hat6, is_se3
from needlesteer.segment import segment_transforms

ZHAT = hat6([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])


def twist_hat(kappa: float) -> np.ndarray:
    """The needle's body twist per unit length, (omega, v) = (-kappa, 0, 0, 0, 0, 1)."""
    return hat6([-kappa, 0.0, 0.0, 0.0, 0.0, 1.0])


def product_of_exponentials(phi: float, length: float, kappa: float) -> np.ndarray:
    return expm(phi * ZHAT) @ expm(length * twist_hat(kappa))


# curvatures from 1e-10 /mm (straight for all purposes) up to a 20 mm radius
curvatures = st.one_of(
    st.just(0.0),
    st.floats(1e-10, 0.05).map(float),
    st.floats(-10.0, -1.3).map(lambda e: 10.0**e),
)
lengths = st.floats(0.0, 150.0, allow_nan=False)
angles = st.floats(-2 * np.pi, 2 * np.pi, allow_nan=False)


@given(angles, lengths, curvatures)
@example(0.0, 1.0, 5e-324)  # a subnormal curvature: its half arc angle rounds to 0
@example(0.3, 40.0, 1e-310)
@example(0.0, 1.5, 5e-324)  # kappa l rounds to 2 kappa: l must not be read back from it
def test_segment_equals_product_of_exponentials(phi: float, length: float, kappa: float) -> None:
    np.testing.assert_allclose(
        segment_transform(phi, length, kappa),
        product_of_exponentials(phi, length, kappa),
        atol=1e-9,
    )
    # the batched form the solvers use is the same transform
    batch = segment_transforms(np.array([phi, 0.0]), np.array([length, 0.0]), kappa)
    np.testing.assert_allclose(batch[0], segment_transform(phi, length, kappa), atol=1e-12)
    np.testing.assert_allclose(batch[1], np.eye(4), atol=1e-15)


@settings(max_examples=50)
@given(st.lists(st.tuples(angles, st.floats(0.0, 40.0)), min_size=1, max_size=6), curvatures)
def test_plan_equals_product_of_exponentials(
    segments: list[tuple[float, float]], kappa: float
) -> None:
    T0 = segment_transform(0.3, 5.0, 0.01)  # any start pose
    expected = T0.copy()
    for phi, length in segments:
        expected = expected @ product_of_exponentials(phi, length, kappa)
    rot, lens = zip(*segments, strict=True)
    frames = forward_kinematics(T0, rot, lens, kappa)
    np.testing.assert_allclose(frames[-1], expected, atol=1e-9)
    assert all(is_se3(F) for F in frames)


@given(st.floats(1e-10, 1e-4), st.floats(1.0, 150.0))
def test_small_curvature_loses_no_digits(kappa: float, length: float) -> None:
    # offset = (1 - cos(kl)) / k, computed here in a form without cancellation
    T = arc_transform(kappa, length)
    expected = 2.0 * np.sin(kappa * length / 2) ** 2 / kappa
    assert T[1, 3] == pytest.approx(expected, rel=1e-12)
    kl = kappa * length
    assert T[1, 3] == pytest.approx(kappa * length**2 / 2 * (1 - kl * kl / 12), rel=1e-9)


@given(st.floats(1e-3, 0.05), st.floats(0.1, 100.0))
def test_arc_lies_on_its_circle(kappa: float, length: float) -> None:
    # the circle of radius 1/kappa centred at body y = 1/kappa, in the body y-z plane
    s = np.linspace(0.0, length, 25)
    pts = positions_at_depths(np.eye(4), [0.0], [length], kappa, s)
    radius = np.hypot(pts[:, 1] - 1.0 / kappa, pts[:, 2])
    np.testing.assert_allclose(radius, 1.0 / kappa, rtol=1e-10)
    np.testing.assert_allclose(pts[:, 0], 0.0, atol=1e-12)
    # and the arc length between dense samples adds up to the depth
    dense = positions_at_depths(np.eye(4), [0.0], [length], kappa, np.linspace(0, length, 2001))
    chord_sum = np.linalg.norm(np.diff(dense, axis=0), axis=1).sum()
    assert chord_sum == pytest.approx(length, rel=1e-6)


def test_bevel_zero_bends_toward_body_y_and_pi_toward_minus_y() -> None:
    assert arc_transform(0.01, 10.0)[1, 3] > 0
    assert segment_transform(np.pi, 10.0, 0.01)[1, 3] < 0


@settings(max_examples=50)
@given(
    st.lists(st.tuples(angles, st.floats(1.0, 40.0)), min_size=1, max_size=5),
    st.floats(0.0, 0.02),
    st.floats(0.0, 1.0),
)
def test_pose_and_positions_part_way(
    segments: list[tuple[float, float]], kappa: float, frac: float
) -> None:
    rot, lens = (np.array(v) for v in zip(*segments, strict=True))
    depth = frac * lens.sum()
    T = pose_at_depth(np.eye(4), rot, lens, kappa, depth)
    # reference: cut the plan at the depth and run full forward kinematics
    ends = np.cumsum(lens)
    k = int(np.searchsorted(ends, depth, side="left"))
    k = min(k, len(lens) - 1)
    cut = lens[: k + 1].copy()
    cut[-1] = depth - (ends[k - 1] if k else 0.0)
    expected = forward_kinematics(np.eye(4), rot[: k + 1], cut, kappa)[-1]
    np.testing.assert_allclose(T, expected, atol=1e-9)
    pos = positions_at_depths(np.eye(4), rot, lens, kappa, [depth])[0]
    np.testing.assert_allclose(pos, T[:3, 3], atol=1e-9)


def test_pose_at_depth_rejects_depth_past_the_plan() -> None:
    with pytest.raises(ValueError, match="outside the plan"):
        pose_at_depth(np.eye(4), [0.0], [10.0], 0.0, 10.5)


def test_body_curve_spacing_and_turning_points() -> None:
    lens = [10.3, 7.1, 5.0]
    curve = body_curve(np.eye(4), [0.0, 2.0, -1.0], lens, 0.02, depth_mm=20.0, spacing_mm=0.5)
    d = curve.depths_mm
    assert d[0] == 0.0 and d[-1] == 20.0
    assert np.all(np.diff(d) > 0) and np.all(np.diff(d) <= 0.5 + 1e-12)
    assert np.any(np.isclose(d, 10.3)) and np.any(np.isclose(d, 17.4))
    assert np.all(np.diff(sample_depths(lens, 22.4, 0.1)) <= 0.1 + 1e-12)
    frames = forward_kinematics(np.eye(4), [0.0, 2.0, -1.0], lens, 0.02)
    i = int(np.argmin(np.abs(d - 10.3)))
    np.testing.assert_allclose(curve.points_mm[i], frames[1][:3, 3], atol=1e-12)


def _random_plan(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    return rng.uniform(-np.pi, np.pi, n), np.full(n, 100.0 / n)


@pytest.mark.parametrize("n", [2, 3, 4, 6])
def test_fk_of_ik_is_the_target(n: int) -> None:
    """Random reachable targets: the ends of random plans; IK from a fresh guess finds them."""
    rng = np.random.default_rng(n)
    kappa = 1 / 400
    T0 = segment_transform(0.0, 0.0, 0.0)
    for _ in range(10):
        rot, lens = _random_plan(rng, n)
        lens[-1] *= rng.uniform(0.5, 1.0)
        target = forward_kinematics(T0, rot, lens, kappa)[-1][:3, 3]
        guesses = [np.r_[phi, np.zeros(n - 1)] for phi in np.linspace(-np.pi, np.pi, 9)]
        sols = [
            inverse_kinematics(
                T0, target, np.full(n, 100.0 / n), kappa, g, last_length_bounds_mm=(1e-3, 100.0 / n)
            )
            for g in guesses
        ]
        best = min(sols, key=lambda s: s.residual_mm)
        assert best.reachable and best.residual_mm < 1e-6
        tip = forward_kinematics(T0, best.rotations_rad, best.lengths_mm, kappa)[-1][:3, 3]
        np.testing.assert_allclose(tip, target, atol=1e-6)
        np.testing.assert_allclose(best.lengths_mm[:-1], 100.0 / n)  # only the last one moves
        assert 1e-3 <= best.lengths_mm[-1] <= 100.0 / n
        assert np.all(np.abs(best.rotations_rad) <= np.pi)


def test_ik_stops_at_the_target_and_respects_bounds() -> None:
    sol = inverse_kinematics(
        np.eye(4),
        [0.0, 2.5, 60.0],
        [33.0, 33.0],
        1 / 664,
        [0.0, 0.0],
        last_length_bounds_mm=(1e-3, 33.0),
    )
    assert sol.reachable
    assert sol.depth_mm == pytest.approx(60.0, abs=0.1)  # not run past the target
    far = inverse_kinematics(
        np.eye(4),
        [0.0, 0.0, 200.0],
        [33.0, 33.0],
        1 / 664,
        [0.0, 0.0],
        last_length_bounds_mm=(1e-3, 50.0),
    )
    assert not far.reachable
    assert far.lengths_mm[-1] == pytest.approx(50.0)


def test_many_starts_solved_together_are_each_solved_alone() -> None:
    """inverse_kinematics_many: each row follows its own iteration (its own damping and
    stop), so the batch gives what each start gives alone, reachable targets or not
    (the trust-region fallback, which looks at the whole batch, off)."""
    rng = np.random.default_rng(7)
    lengths = np.array([30.0, 30.0, 30.0])
    kappa = 1 / 500
    starts = np.column_stack([np.linspace(-np.pi, np.pi, 9), np.zeros((9, 2))])
    starts[4:] += rng.normal(scale=1.0, size=(5, 3))  # some planar, some not
    targets = np.tile([1.0, 3.0, 80.0], (9, 1))
    targets[2] = [0.0, 40.0, 60.0]  # out of reach: the row stops at a local minimum
    targets[6] = [0.0, 0.0, 200.0]  # too deep: the last length ends on its bound
    bounds = (1e-3, 40.0)
    many = inverse_kinematics_many(
        np.eye(4), targets, lengths, kappa, starts, last_length_bounds_mm=bounds, fallback=False
    )
    for start, target, sol in zip(starts, targets, many, strict=True):
        one = inverse_kinematics(
            np.eye(4), target, lengths, kappa, start, last_length_bounds_mm=bounds, fallback=False
        )
        np.testing.assert_allclose(sol.rotations_rad, one.rotations_rad, atol=1e-12)
        np.testing.assert_allclose(sol.lengths_mm, one.lengths_mm, atol=1e-12)
        assert sol.n_evaluations == one.n_evaluations and sol.reachable == one.reachable
    assert many[0].reachable and not many[2].reachable and not many[6].reachable
    assert len({s.n_evaluations for s in many}) > 1  # the rows really stop at different times


def test_positions_of_many_plans_are_each_plans_positions() -> None:
    rng = np.random.default_rng(8)
    T0 = forward_kinematics(np.eye(4), [0.3], [5.0], 0.01)[-1]
    rot = rng.uniform(-np.pi, np.pi, size=(4, 3))
    lens = rng.uniform(5.0, 30.0, size=(4, 3))
    lens[3, 2] = 0.0  # a plan of fewer segments ends in one of length 0
    depths = np.array([np.linspace(0.0, lens[u].sum(), 50) for u in range(4)])
    many = positions_at_depths_many(T0, rot, lens, 1 / 300, depths)
    for u in range(4):
        np.testing.assert_allclose(
            many[u], positions_at_depths(T0, rot[u], lens[u], 1 / 300, depths[u]), atol=1e-12
        )
    np.testing.assert_allclose(
        many[3], positions_at_depths(T0, rot[3, :2], lens[3, :2], 1 / 300, depths[3]), atol=1e-12
    )


def test_straight_needle_ik() -> None:
    sol = inverse_kinematics(np.eye(4), [0.0, 0.0, 42.0], [50.0], 0.0, [0.0])
    assert sol.reachable and sol.depth_mm == pytest.approx(42.0)
    off = inverse_kinematics(np.eye(4), [3.0, 0.0, 42.0], [50.0], 0.0, [0.0])
    assert not off.reachable and off.residual_mm == pytest.approx(3.0)


def _best(T0: np.ndarray, target: np.ndarray, lens: np.ndarray, kappa: float, solver: str) -> float:
    sols = [
        inverse_kinematics(
            T0,
            target,
            lens,
            kappa,
            np.r_[phi, np.zeros(len(lens) - 1)],
            last_length_bounds_mm=(1e-3, float(lens[-1])),
            solver=solver,
        )
        for phi in np.linspace(-np.pi, np.pi, 9)
    ]
    return min(s.residual_mm for s in sols)


@pytest.mark.slow
@pytest.mark.parametrize("n", [2, 3, 5])
def test_fast_solver_agrees_with_scipy(n: int) -> None:
    """The damped least-squares iteration against scipy's trust-region solver."""
    rng = np.random.default_rng(10 + n)
    kappa = 1 / 300
    T0 = np.eye(4)
    lens = np.full(n, 90.0 / n)
    for _ in range(6):
        # a reachable target (the end of a random plan) and one on the axis (dead zone
        # for few segments): the best residual over the same starts must agree
        rot = rng.uniform(-np.pi, np.pi, n)
        reach = forward_kinematics(T0, rot, lens, kappa)[-1][:3, 3]
        on_axis = np.array([0.0, 0.0, rng.uniform(70.0, 89.0)])
        for target in (reach, on_axis):
            fast = _best(T0, target, lens, kappa, "dls")
            ref = _best(T0, target, lens, kappa, "scipy")
            assert fast == pytest.approx(ref, abs=1e-3), (target, fast, ref)


def _random_reachable(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, float]:
    """A target made by forward kinematics of a random plan (curvature up to 0.05 /mm, 1 to
    6 segments of 10-30 mm, the last one 0.3-1.5 times the others), the nominal lengths."""
    n = int(rng.integers(1, 7))
    kappa = float(rng.uniform(0.002, 0.05))
    lengths = np.full(n, float(rng.uniform(10.0, 30.0)))
    true = lengths.copy()
    true[-1] *= float(rng.uniform(0.3, 1.5))
    tip = forward_kinematics(np.eye(4), rng.uniform(-np.pi, np.pi, n), true, kappa)[-1][:3, 3]
    return tip, lengths, kappa


def _fan_solve(tip: np.ndarray, lengths: np.ndarray, kappa: float) -> float:
    """The nearest of the fan's 21 starts' solutions (first turn over the full turn)."""
    guesses = np.zeros((21, len(lengths)))
    guesses[:, 0] = fan_angles(21)
    sols = inverse_kinematics_many(np.eye(4), tip, lengths, kappa, guesses, tol_mm=1e-6)
    return min(s.residual_mm for s in sols)


def test_a_target_where_damped_least_squares_stalls_is_solved_by_the_fallback() -> None:
    """From all 21 starts the damped least squares ends 2.06 mm off this reachable target
    (3 segments, curvature 0.0358 /mm, over 200 degrees of bend); the trust-region
    fallback from where it stopped reaches it."""
    rot = np.array([-0.764187508130934, 3.022074280948715, 0.6990683283000063])
    kappa, nominal = 0.035752557093147716, 22.864555682844596
    true = np.array([nominal, nominal, 27.34547275406786])
    tip = forward_kinematics(np.eye(4), rot, true, kappa)[-1][:3, 3]
    assert _fan_solve(tip, np.full(3, nominal), kappa) <= 1e-6


@pytest.mark.parametrize(
    ("seed", "count"), [(0, 200), pytest.param(1, 1000, marks=pytest.mark.slow)]
)
def test_every_random_reachable_target_is_solved_to_a_micrometre_fraction(
    seed: int, count: int
) -> None:
    """Issue 17: 200 of 200 (and 1,000 of 1,000, of which the damped least squares alone
    misses 3) random reachable targets solved to 1e-6 mm from the fan's starts."""
    rng = np.random.default_rng(seed)
    missed = [k for k in range(count) if _fan_solve(*_random_reachable(rng)) > 1e-6]
    assert missed == []


def test_targets_of_plans_with_a_curvature_per_segment_are_solved_too() -> None:
    """A duty-cycled plan's segments bend each at its own curvature (the closed loop
    re-plans them so): 200 of 200 random reachable targets solved to 1e-6 mm."""
    rng = np.random.default_rng(5)
    missed = []
    for k in range(200):
        n = int(rng.integers(1, 5))
        kappa = rng.uniform(0.0, 0.03, n)
        lengths = rng.uniform(10.0, 30.0, n)
        tip = forward_kinematics(np.eye(4), rng.uniform(-np.pi, np.pi, n), lengths, kappa)
        if _fan_solve(tip[-1][:3, 3], lengths, kappa) > 1e-6:  # type: ignore[arg-type]
            missed.append(k)
    assert missed == []
    with pytest.raises(ValueError, match="one per segment"):
        inverse_kinematics_many(np.eye(4), [0, 0, 10], [10.0, 5.0], np.ones(3), [[0.0, 0.0]])


def test_unknown_solver_is_refused() -> None:
    with pytest.raises(ValueError, match="solver"):
        inverse_kinematics(np.eye(4), [0, 0, 10], [10.0], 0.0, [0.0], solver="newton")


def test_the_kinematics_module_is_the_one_place_to_import_the_needle_from() -> None:
    import needlesteer.inverse_kinematics as ik
    import needlesteer.kinematics as kin
    import needlesteer.segment as seg

    for name in ("IKSolution", "inverse_kinematics", "inverse_kinematics_many"):
        assert getattr(kin, name) is getattr(ik, name), name
    for name in ("arc_transform", "segment_transform", "wrap_angle"):
        assert getattr(kin, name) is getattr(seg, name), name
