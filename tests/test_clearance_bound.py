"""Reported clearances never flatter: they bound the true minimum from below.

The true minimum is taken over the whole insertion, the needle's exact arcs inserted so far
at each instant against each obstacle's centre where the tissue model moves it. The
references here are brute force: instants every 0.01 mm of depth, the arcs sampled every
0.01 mm. A minimum over sampled instants and sampled body points is a distance that
occurs, so it is never below the true minimum: a reported clearance above it flatters.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pytest

from needlesteer.cost import (
    chord_to_arc_mm,
    interval_clearance,
    point_polyline_distance,
    prefix_clearance,
)
from needlesteer.kinematics import pose_at_depth, positions_at_depths
from needlesteer.planning import (
    MarkerTrack,
    PlanningProblem,
    PlanResult,
    StaticPredictor,
    plan_clearance,
    plan_fan,
    plan_static,
)
from needlesteer.planning.rolling import _SIZING_STEP_MM, RollingTissuePredictor, plan_dynamic
from needlesteer.planning.tissue_predictor import TissuePredictor
from needlesteer.scenario import Marker, Scenario, load_scenario
from needlesteer.tissue.model import TissueModel, Trajectory, run
from needlesteer.tissue.path import NeedlePath
from needlesteer.tissue.travel import base_for_tip_arc

FINE_MM = 0.01  # the references' sampling of the depth and of the needle's body
NEAR_MM = 5.0  # obstacles within this are sampled at every instant, the others every 0.25 mm
NOT_MUCH_LOWER_MM = 0.05
REST_SAMPLE_S = 0.5  # the references' sampling of a rest


def _brute_force(
    T0: np.ndarray,
    kappa: float,
    rot: np.ndarray,
    lens: np.ndarray,
    depth: np.ndarray,
    obstacles: np.ndarray,
    clearance: np.ndarray,
) -> np.ndarray:
    """min over the instants i of the distance from ``obstacles[i]`` (I, K, 3) to the
    needle's arcs up to ``depth[i]``, sampled every FINE_MM. Per obstacle only the body
    points within its clearance + 5 mm of its first position are compared (the others are
    farther than the minimum: leaving them out can only raise it), and an obstacle farther
    than NEAR_MM only at every 25th instant (still instants of the insertion)."""
    s = np.append(np.arange(0.0, lens.sum(), FINE_MM), lens.sum())
    body = positions_at_depths(T0, rot, lens, kappa, s)
    out = np.full(obstacles.shape[1], np.inf)
    for k in range(obstacles.shape[1]):
        stride = 1 if clearance[k] < NEAR_MM else 25
        close = np.linalg.norm(body - obstacles[0, k], axis=1) < clearance[k] + 5.0
        bs, bp = s[close], body[close]
        at, ok = depth[::stride], obstacles[::stride, k]
        for c in range(0, len(at), 1000):
            d = np.linalg.norm(ok[c : c + 1000, None] - bp[None], axis=2)
            d = np.where(bs[None] <= at[c : c + 1000, None] + 1e-12, d, np.inf)
            out[k] = min(out[k], float(d.min()))
    return out


def _brute_force_predicted(
    problem: PlanningProblem,
    predictor: object,
    rot: np.ndarray,
    lens: np.ndarray,
    clear: np.ndarray,
) -> np.ndarray:
    """The reference over what the predictor's ``predict`` says at every FINE_MM of depth."""
    depth = np.append(np.arange(0.0, lens.sum(), FINE_MM), lens.sum())
    obstacles = predictor.predict(rot, lens, depth).obstacles_mm  # type: ignore[attr-defined]
    obstacles = np.broadcast_to(obstacles, (len(depth), *obstacles.shape[-2:]))
    return _brute_force(problem.T_world_start, problem.kappa, rot, lens, depth, obstacles, clear)


def _rest_times(s: Scenario, sample_s: float) -> np.ndarray:
    """Times into a rest at which it is sampled, its end included, s."""
    pause = s.insertion.pause_after_rotation_s
    return np.append(np.arange(sample_s, pause - 1e-9, sample_s), pause)


def _inserted(
    s: Scenario, model: TissueModel, rot: np.ndarray, lens: np.ndarray, rest_sample_s: float
) -> tuple[Trajectory, np.ndarray]:
    """The plan inserted in the model state by state: on the base grid of
    :class:`TissuePredictor` (its default step, the puncture, the rotations, the end), each
    rest sampled every ``rest_sample_s``. Returns the trajectory and the indices of the
    states in which a rest begins (the base stopped)."""
    path = NeedlePath.from_plan(s.entry.pose(), rot, lens, s.needle.curvature_per_mm)
    b_end = float(base_for_tip_arc(model, np.array([lens.sum()]))[0])
    turns = base_for_tip_arc(model, np.cumsum(lens)[:-1])
    grid = np.unique(
        np.concatenate(
            [np.arange(0.0, b_end, 5.0 / 12.0), [model.puncture_base_mm], turns, [b_end]]
        )
    )
    rest = _rest_times(s, rest_sample_s)
    t, base, stops = [0.0], [0.0], []
    for b in grid[1:]:
        t.append(t[-1] + 1.0)
        base.append(float(b))
        if np.any(np.isclose(b, turns)):
            stops.append(len(t) - 1)
            t += list(t[-1] + rest)
            base += [float(b)] * len(rest)
    return run(model, path, np.array(t), np.array(base)), np.array(stops)


def _brute_force_inserted(
    s: Scenario, traj: Trajectory, rot: np.ndarray, lens: np.ndarray, clear: np.ndarray
) -> np.ndarray:
    """The reference over every state of the insertion in time (rests included), the
    markers linear in depth from one state to the next, sampled every FINE_MM."""
    arc, marks = np.minimum(traj.tip_arc_mm, lens.sum()), traj.markers_mm[:, 1:]
    depth, obstacles = [arc[:1]], [marks[:1]]
    for i in range(len(arc) - 1):
        n = max(1, int(np.ceil((arc[i + 1] - arc[i]) / FINE_MM)))
        w = np.arange(1, n + 1) / n
        depth.append(arc[i] + w * (arc[i + 1] - arc[i]))
        obstacles.append(marks[i] + w[:, None, None] * (marks[i + 1] - marks[i]))
    return _brute_force(
        s.entry.pose(),
        s.needle.curvature_per_mm,
        rot,
        lens,
        np.concatenate(depth),
        np.concatenate(obstacles),
        clear,
    )


def _scenario(name: str) -> Scenario:
    """A built-in scenario, or ``close``: the paper phantom with a marker P that the plan
    passes 0.6 mm from (a point, where the needle's radius is 0.29 mm)."""
    if name != "close":
        return load_scenario(name)
    s = load_scenario("paper-phantom")
    return replace(s, name="close", obstacles=(*s.obstacles, Marker("P", (52.0, 80.0, 5.0), 0.0)))


@pytest.fixture(scope="module")
def models() -> dict[str, TissueModel]:
    """One model per scenario, all sharing the paper phantom's factorisation and columns."""
    base = TissueModel.from_scenario(load_scenario("paper-phantom"))
    names = ("paper-phantom", "paper-phantom-4seg", "close")
    return {n: TissueModel.from_scenario(_scenario(n), share=base) for n in names}


@dataclass(frozen=True)
class _Case:
    scenario: Scenario
    model: TissueModel
    problem: PlanningProblem
    result: PlanResult  # plan_dynamic's
    own: PlanResult  # the same planning, its predictor kept
    rolling: RollingTissuePredictor
    inserted: Trajectory
    stops: np.ndarray


@pytest.fixture(scope="module", params=["paper-phantom", "paper-phantom-4seg", "close"])
def case(request: pytest.FixtureRequest, models: dict[str, TissueModel]) -> _Case:
    s, model = _scenario(request.param), models[request.param]
    problem = PlanningProblem.from_scenario(s)
    result = plan_dynamic(s, model=model)
    # plan_dynamic's planning, its rolling predictor kept (where the last step left it)
    rolling = RollingTissuePredictor(s, model)
    depth = float(np.linalg.norm(problem.target_mm - s.entry.pose()[:3, 3]))
    sizing = TissuePredictor(s, model, step_mm=_SIZING_STEP_MM)
    aim = sizing.predict(np.zeros(1), np.array([depth]), np.array([depth])).final_target_mm
    own = plan_fan(problem, rolling, planner="dynamic", length_target_mm=aim)
    traj, stops = _inserted(s, model, result.rotations_rad, result.lengths_mm, REST_SAMPLE_S)
    return _Case(s, model, problem, result, own, rolling, traj, stops)


@pytest.mark.slow
def test_the_reported_clearance_never_exceeds_the_brute_force_minimum(case: _Case) -> None:
    """plan_dynamic's clearance against the plan inserted in full in the model (the
    timeline's simulation): what its ``predict`` says, and every state in time (the rests
    sampled every 0.5 s). Before the bound, the paper phantom's O5 and the close scenario's
    P were reported above both references."""
    s, r = case.scenario, case.result
    reported = np.array(list(r.clearance_mm.values()))
    full = TissuePredictor(s, case.model)
    rot, lens = r.rotations_rad, r.lengths_mm
    predicted = _brute_force_predicted(case.problem, full, rot, lens, reported)
    inserted = _brute_force_inserted(s, case.inserted, rot, lens, reported)
    assert r.clearance_method == "interval-bound"
    assert np.all(reported <= predicted) and np.all(reported <= inserted)
    near = reported < NEAR_MM
    assert near.sum() >= 2  # O2 and O5 at least: the bound is tested where it matters
    assert np.all(reported[near] >= np.minimum(predicted, inserted)[near] - NOT_MUCH_LOWER_MM)


@pytest.mark.slow
def test_the_planners_own_prediction_is_bounded_too(case: _Case) -> None:
    """The planning's own marker track (the rolling prediction the plan's cost came from):
    its bound is below the brute force over it and within 0.01 mm of it, and plan_dynamic
    reports the smaller of that bound and the full insertion's."""
    own, r = case.own, case.result
    np.testing.assert_array_equal(own.rotations_rad, r.rotations_rad)
    np.testing.assert_array_equal(own.lengths_mm, r.lengths_mm)
    bound = np.array(list(own.clearance_mm.values()))
    brute = _brute_force_predicted(case.problem, case.rolling, r.rotations_rad, r.lengths_mm, bound)
    assert own.clearance_method == "interval-bound"
    assert np.all(bound <= brute)
    near = bound < NEAR_MM
    assert np.all(bound[near] >= brute[near] - 0.01)
    full, _ = plan_clearance(
        case.problem, TissuePredictor(case.scenario, case.model), r.rotations_rad, r.lengths_mm
    )
    np.testing.assert_array_equal(list(r.clearance_mm.values()), np.minimum(bound, full))


@pytest.mark.slow
def test_a_rest_moves_the_markers_on_a_line_between_its_knots(case: _Case) -> None:
    """What the bound assumes of a rest: the knots hold the markers when the base stops,
    when the rest begins and after it, and in between (the rest sampled every 0.5 s) the
    markers are on the line from the second to the third (the interface relaxes by one
    factor, the tissue is linear)."""
    r = case.result
    knots = TissuePredictor(case.scenario, case.model).knots(r.rotations_rad, r.lengths_mm)
    marks = case.inserted.markers_mm[:, 1:]
    rests = len(r.lengths_mm) - 1
    assert len(case.stops) == rests
    for stop in case.stops:
        at = np.flatnonzero(np.isclose(knots.depth_mm, case.inserted.tip_arc_mm[stop]))
        assert len(at) == 3  # stopped, rest begun, rested
        stopped, begun, rested = knots.obstacles_mm[at]
        np.testing.assert_allclose(stopped, marks[stop], atol=1e-9)
        samples = len(_rest_times(case.scenario, REST_SAMPLE_S))
        during = marks[stop + 1 : stop + 1 + samples]  # the rest's samples, its end the last
        np.testing.assert_allclose(during[-1], rested, atol=1e-9)
        line = rested - begun
        w = np.einsum("tki,ki->tk", during - begun, line) / np.einsum("ki,ki->k", line, line)
        assert np.all((w >= -1e-9) & (w <= 1 + 1e-9))
        off = during - (begun + w[..., None] * line)
        assert np.abs(off).max() < 1e-9
        assert np.abs(rested - stopped).max() > 0.05  # the rest does move them


def test_a_moving_obstacle_comes_closer_between_the_samples_than_at_them() -> None:
    """interval_clearance against dense sampling in time: polylines with rests (repeated
    points), obstacles moving linearly from sample to sample or still. Each interval at
    5001 instants, at each the distance to the chords inserted so far (the last one
    growing), point to segment."""
    rng = np.random.default_rng(7)

    def dense(p: np.ndarray, o: np.ndarray) -> np.ndarray:
        tau = np.linspace(0.0, 1.0, 5001)[:, None]
        best = np.full(o.shape[1], np.inf)
        for j in range(len(p) - 1):
            tip = p[j] + tau * (p[j + 1] - p[j])  # (T, 3)
            for k in range(o.shape[1]):
                ob = o[j, k] + tau * (o[j + 1, k] - o[j, k])
                grown = tip - p[j]  # the growing chord, from p[j]
                den = np.maximum(np.einsum("ti,ti->t", grown, grown), 1e-300)
                t = np.clip(np.einsum("ti,ti->t", ob - p[j], grown) / den, 0.0, 1.0)
                d = np.linalg.norm(ob - (p[j] + t[:, None] * grown), axis=1)
                if j > 0:  # the chords inserted before
                    d = np.minimum(d, point_polyline_distance(ob, p[: j + 1]))
                best[k] = min(best[k], float(d.min()))
        return best

    gaps = []
    for trial in range(40):
        n = int(rng.integers(2, 9))
        p = np.cumsum(rng.normal(size=(n, 3)) * [0.3, 0.3, 1.0], axis=0)
        if n > 4 and trial % 3 == 0:
            p[2:4] = p[2]  # the needle rests while the obstacles move
        start = p[rng.integers(0, n)] + rng.normal(size=(2, 3))
        o = start + np.cumsum(rng.normal(size=(n, 2, 3)) * 0.4, axis=0)
        if trial % 5 == 0:
            o[:] = o[0]  # still
        exact = interval_clearance(p, o, block=int(rng.integers(1, 4)))
        reference = dense(p, o)
        assert np.all(exact <= reference + 1e-12)
        gaps.append(float((reference - exact).max()))
    assert max(gaps) < 1e-3  # the dense sampling's own error: exact between the samples
    # what the samples alone say can be far above it (the module docstring's example)
    tip, ob = np.array([[0.0, 0, 0], [0, 0, 1]]), np.array([[[1.0, 0.5, 1]], [[-1.0, 0.5, 1]]])
    assert interval_clearance(tip, ob)[0] < prefix_clearance(tip, ob).min() - 0.4


def test_the_bound_is_below_the_arcs_not_only_their_chords() -> None:
    """A strongly curved needle (radius 50 mm) and a still obstacle on the outside of its
    bend, where the chords between the depth samples pass farther from it than the arc:
    the bound is below the arc's distance (dense sampling), by at most kappa h^2 / 8."""
    s = load_scenario("paper-phantom")
    kappa = 0.02
    problem = replace(PlanningProblem.from_scenario(s), kappa=kappa)
    rot, lens = np.zeros(1), np.array([40.0])
    # the needle bends toward its body +y: a marker 1 mm the other way from the arc at
    # 20.25 mm of depth, the middle of the chord between the samples at 20 and 20.5 mm
    T = pose_at_depth(problem.T_world_start, rot, lens, kappa, 20.25)
    obstacle = T[:3, 3] - 1.0 * T[:3, 1]
    obstacles = np.vstack([obstacle, s.obstacle_positions_mm[1:]])
    still = StaticPredictor(problem.target_mm, obstacles)
    bound, _ = plan_clearance(problem, still, rot, lens)
    depths = np.linspace(0.0, 40.0, 400_001)
    arc = positions_at_depths(problem.T_world_start, rot, lens, kappa, depths)
    true = float(np.linalg.norm(arc - obstacle, axis=1).min())
    chords = positions_at_depths(problem.T_world_start, rot, lens, kappa, np.arange(0, 40.5, 0.5))
    on_chords = float(prefix_clearance(chords, obstacle[None])[-1, 0])
    sagitta = chord_to_arc_mm(kappa, 0.5)
    assert true == pytest.approx(1.0, abs=1e-9)
    assert on_chords > true + 0.9 * sagitta  # the chords alone would flatter, by the sagitta
    assert true - sagitta - 1e-6 <= bound[0] <= true


class _Drifting:
    """A predictor without knots: the obstacles drift by ``drift_mm`` per mm of depth."""

    def __init__(self, s: Scenario, drift_mm: tuple[float, float, float]):
        self.still = StaticPredictor(s.target.position_mm, s.obstacle_positions_mm)
        self.drift = np.asarray(drift_mm)

    def predict(self, rot: np.ndarray, lens: np.ndarray, depths: np.ndarray) -> MarkerTrack:
        track = self.still.predict(rot, lens, depths)
        moved = track.obstacles_mm + np.multiply.outer(np.asarray(depths), self.drift)[:, None]
        return MarkerTrack(track.target_mm, moved)


def test_a_predictor_without_knots_is_taken_as_linear_between_the_samples() -> None:
    """Its markers are taken as linear between the needle's depth samples, and the method
    says so; for markers that are (a steady drift) the bound is below the brute force and
    within its sampling of it."""
    s = load_scenario("paper-phantom")
    problem = PlanningProblem.from_scenario(s)
    drifting = _Drifting(s, (-0.02, 0.0, 0.0))  # 2 mm toward -x over 100 mm: O5 onto the line
    result = plan_fan(problem, drifting, planner="dynamic")
    assert result.clearance_method == "interval-linear-assumed"
    reported = np.array(list(result.clearance_mm.values()))
    rot, lens = result.rotations_rad, result.lengths_mm
    brute = _brute_force_predicted(problem, drifting, rot, lens, reported)
    assert np.all(reported <= brute)
    near = reported < NEAR_MM
    assert np.all(reported[near] >= brute[near] - 1e-3)


def test_a_static_plan_reports_a_lower_bound_of_its_arcs() -> None:
    """The tissue held still: the bound is the distance to the chords less their departure
    from the arcs, below the brute force and within 1e-4 mm of it."""
    s = load_scenario("paper-phantom")
    result = plan_static(s)
    problem = PlanningProblem.from_scenario(s)
    still = StaticPredictor(problem.target_mm, s.obstacle_positions_mm)
    reported = np.array(list(result.clearance_mm.values()))
    rot, lens = result.rotations_rad, result.lengths_mm
    brute = _brute_force_predicted(problem, still, rot, lens, reported)
    assert result.clearance_method == "interval-bound"
    assert np.all(reported <= brute)
    assert np.all(reported >= brute - 1e-4)


def test_a_result_built_without_a_method_says_samples() -> None:
    r = plan_static(load_scenario("paper-phantom"))
    built = PlanResult(
        r.planner,
        r.status,
        r.reason,
        r.rotations_rad,
        r.lengths_mm,
        r.cost,
        r.tip_final_mm,
        r.target_final_mm,
        r.clearance_mm,
        r.segment_counts_tried,
    )
    assert built.clearance_method == "samples"
