"""The insertion protocol written once (tissue.schedule) and the simulator interface."""

from __future__ import annotations

import numpy as np
import pytest

from needlesteer.scenario import MeshSettings
from needlesteer.tissue.clock import camera_samples, motion_frames, rest_frames
from needlesteer.tissue.model import TissueModel, TissueState, initial_state, step
from needlesteer.tissue.path import NeedlePath
from needlesteer.tissue.protocol import TissueSimulator
from needlesteer.tissue.schedule import (
    REST_START_S,
    InsertionProtocol,
    Segments,
    insertion_schedule,
    rest_schedule,
    run_schedule,
)

T_ENTRY = np.array(
    [[0.0, -1.0, 0.0, 10.0], [0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)


@pytest.fixture(scope="module")
def model() -> TissueModel:
    return TissueModel(
        (20.0, 30.0),
        30.0,
        0.45,
        "strain",
        ("a", "b"),
        np.array([[12.0, 10.0, 0.0], [10.0, 25.0, 0.0]]),
        np.array([10.0, 0.0]),
        np.array([0.0, 1.0]),
        mesh=MeshSettings(element_size_mm=3.0, corridor_half_width_mm=0.0),
    )


def test_the_2d_model_is_a_tissue_simulator(model: TissueModel) -> None:
    simulator: TissueSimulator[TissueState, NeedlePath] = model  # checked by mypy
    assert isinstance(simulator, TissueSimulator)
    assert not isinstance(object(), TissueSimulator)
    path = model.needle_path(T_ENTRY, np.zeros(1), np.array([20.0]), 0.0)
    b = model.base_for_tip_arc(np.array([3.0]))
    assert model.tip_arc_for_base(float(b[0])) == pytest.approx(3.0, abs=1e-12)
    a = model.step(path, model.initial_state(), float(b[0]))
    c = step(model, path, initial_state(model), float(b[0]))
    np.testing.assert_array_equal(a.markers_mm, c.markers_mm)


def test_grid_schedule_is_the_predictors_old_grid() -> None:
    """The full-plan predictor's sampling, as it was written inline before the schedule."""
    b_p, step_mm, pause = 0.7, 0.4, 4.0
    inner, b_end = np.array([3.3, 6.1]), 9.05
    old = np.unique(np.concatenate([np.arange(0.0, b_end, step_mm), [b_p], inner, [b_end]]))
    rows = []
    for b in old[1:]:
        rows.append((b, False))
        if np.any(np.isclose(b, inner)):
            rows += [(b, True), (b, False)]
    protocol = InsertionProtocol("grid", step_mm=step_mm, pause_s=pause, rest_start_s=REST_START_S)
    sc = insertion_schedule(Segments.from_ends(np.append(inner, b_end)), protocol, b_p)
    np.testing.assert_array_equal(sc.base_mm, [r[0] for r in rows])
    np.testing.assert_array_equal(sc.lookahead, [r[1] for r in rows])
    rest = ~sc.moving
    np.testing.assert_array_equal(sc.dt_s[rest], [REST_START_S, pause] * 2)
    assert sc.moving.sum() == len(old) - 1


def test_even_schedule_is_the_rolling_segments_old_grid() -> None:
    for b0, b1, puncture in [(0.0, 7.3, True), (2.2, 7.3, False), (2.2, 2.25, False)]:
        n = max(1, int(np.ceil((b1 - b0) / 1.0 - 1e-9)))
        old = np.linspace(b0, b1, n + 1)[1:]
        if puncture:
            old = np.unique(np.append(old, 0.9))
        protocol = InsertionProtocol("even", step_mm=1.0, puncture_knot=puncture)
        sc = insertion_schedule(Segments.from_ends([b1], b0), protocol, 0.9)
        np.testing.assert_array_equal(sc.base_mm, old)
        assert sc.moving.all() and not sc.lookahead.any()


def test_camera_schedule_adds_the_hold_and_the_retraction() -> None:
    lengths = np.array([3.0, 2.0])
    t, d, moving = camera_samples(lengths, 5.0, 2.0, 12.0, 0.5)
    protocol = InsertionProtocol("camera", pause_s=2.0, rest_sample_s=0.5, hold_s=1.2, retract=True)
    sc = insertion_schedule(Segments.from_lengths(lengths), protocol)
    n = len(t)
    np.testing.assert_array_equal(sc.t_s[:n], t)
    np.testing.assert_array_equal(sc.base_mm[:n], d)
    np.testing.assert_array_equal(sc.moving[:n], moving)
    np.testing.assert_allclose(sc.t_s[n : n + 3] - t[-1], [0.5, 1.0, 1.2])
    assert not sc.moving[n : n + 3].any()
    assert sc.base_mm[-1] == 0.0 and sc.moving[-1]
    np.testing.assert_array_equal(sc.dt_s, np.diff(sc.t_s, prepend=0.0))


def test_the_camera_schedule_is_the_clocks_pieces() -> None:
    """A pause and a motion per segment on the absolute clock, then the hold: the pieces'
    samples, bit for bit; the plant's accumulated clock gives the same frames to rounding."""
    lengths, speed, pause, rate = np.array([3.0, 2.0]), 5.0, 2.0, 12.0
    protocol = InsertionProtocol("camera", speed, pause, rate, rest_sample_s=0.5, hold_s=1.2)
    sc = insertion_schedule(Segments.from_lengths(lengths), protocol)
    p1 = rest_frames(0.0, 0.0, pause, 0.5, with_start=True)
    m1 = motion_frames(p1.end_s, 0.0, 3.0, speed, rate)
    p2 = rest_frames(m1.end_s, m1.end_mm, pause, 0.5, with_start=True)
    m2 = motion_frames(p2.end_s, m1.end_mm, 2.0, speed, rate)
    hold = rest_frames(m2.end_s, m2.end_mm, 1.2, 0.5)
    # the end of each pause is the start of its motion: one sample
    t = np.concatenate([p1.t_s, m1.t_s[1:], p2.t_s, m2.t_s[1:], [m2.end_s], hold.t_s])
    base = np.concatenate([p1.base_mm, m1.base_mm[1:], p2.base_mm, m2.base_mm[1:]])
    np.testing.assert_array_equal(sc.t_s, t)
    np.testing.assert_array_equal(sc.base_mm[: len(base)], base)
    np.testing.assert_array_equal(sc.base_mm[len(base) :], m2.end_mm)
    on_clock = motion_frames(0.0, 1.0, 3.0, speed, rate)
    framed = motion_frames(0.0, 1.0, 3.0, speed, rate, "accumulated")
    assert len(framed) == len(on_clock) and framed.end_mm == 4.0
    np.testing.assert_allclose(framed.t_s[:-1], on_clock.t_s[1:], rtol=1e-12)
    np.testing.assert_allclose(framed.base_mm[:-1], on_clock.base_mm[1:], rtol=1e-12)
    assert not np.array_equal(framed.t_s[:-1], on_clock.t_s[1:])  # not bit for bit


def test_an_accumulated_rest_steps_every_sample_and_at_its_end() -> None:
    rate, dt = 12.0, 1.0 / 12.0
    pause = rest_frames(1.0, 3.0, 2.0, 0.5, "accumulated", rate, rested_s=0.25)
    assert len(pause) == round(1.75 * rate) and (pause.base_mm == 3.0).all()
    np.testing.assert_allclose(np.diff(pause.t_s), dt, rtol=1e-9)
    np.testing.assert_allclose(pause.dt_s[pause.steps], [0.5, 0.5, 0.5, 0.25], rtol=1e-9)
    assert pause.rest_s[-1] == pytest.approx(2.0) and not pause.moving.any()
    every = rest_frames(0.0, 3.0, 1.0, dt, "accumulated", rate)
    assert every.steps.all() and (every.dt_s == dt).all()
    assert len(rest_frames(0.0, 3.0, 2.0, 0.5, "accumulated", rate, rested_s=2.0)) == 0


def test_rest_schedule_samples_the_pause() -> None:
    one = rest_schedule(4.0, InsertionProtocol(pause_s=3.0, rest_start_s=REST_START_S))
    np.testing.assert_array_equal(one.dt_s, [REST_START_S, 3.0])
    np.testing.assert_array_equal(one.lookahead, [True, False])
    assert len(rest_schedule(4.0, InsertionProtocol(pause_s=0.0))) == 0


def test_run_schedule_drops_the_lookahead_rows(model: TissueModel) -> None:
    path = model.needle_path(T_ENTRY, np.zeros(1), np.array([20.0]), 0.0)
    b1 = float(model.base_for_tip_arc(np.array([4.0]))[0])
    protocol = InsertionProtocol(
        "even", step_mm=1.0, pause_s=5.0, rest_start_s=REST_START_S, rest_at_end=True
    )
    sc = insertion_schedule(Segments.from_ends([b1]), protocol, model.puncture_base_mm)
    states = list(run_schedule(model, path, model.initial_state(), sc))
    assert len(states) == len(sc)
    before_rest = states[-3]
    start = step(model, path, before_rest, b1, REST_START_S)
    end = step(model, path, before_rest, b1, 5.0)  # from the carried state, not the look-ahead
    np.testing.assert_array_equal(states[-2].markers_mm, start.markers_mm)
    np.testing.assert_array_equal(states[-1].markers_mm, end.markers_mm)
    assert not np.array_equal(start.markers_mm, end.markers_mm)


def test_the_reference_solver_is_an_argument(model: TissueModel) -> None:
    """Both solvers from the same states agree, and differ in their rounding only."""
    path = model.needle_path(T_ENTRY, np.zeros(1), np.array([20.0]), 0.0)
    state = model.initial_state()
    for b in model.base_for_tip_arc(np.array([0.0, 1.0, 2.0, 3.0])):
        fast = step(model, path, state, float(b))
        ref = step(model, path, state, float(b), solver="reference")
        scale = np.abs(fast.markers_mm - model.markers_mm).max()
        np.testing.assert_allclose(ref.markers_mm, fast.markers_mm, rtol=0, atol=1e-8 * scale)
        state = fast
    assert scale > 1e-3
