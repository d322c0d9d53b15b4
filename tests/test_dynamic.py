"""The dynamic planner: the fan planner aiming where the tissue model moves the markers."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.optimize import minimize
from shared_models import shared_model

from needlesteer.analysis import executed_outcome
from needlesteer.kinematics import forward_kinematics, inverse_kinematics
from needlesteer.planning import plan_static
from needlesteer.planning.candidate_fan import fan_step
from needlesteer.planning.objective import Evaluation, evaluate_plan
from needlesteer.planning.problem import PlanningProblem
from needlesteer.planning.refine import _DESCENT_MARGIN_MM, descend
from needlesteer.planning.result import Candidate
from needlesteer.planning.rolling import RollingTissuePredictor, plan_dynamic
from needlesteer.planning.tissue_predictor import TissuePredictor
from needlesteer.scenario import (
    InteractionParameters,
    Marker,
    MeshSettings,
    Scenario,
    load_scenario,
)
from needlesteer.simulate import simulate_in_tissue
from needlesteer.tissue.model import TissueModel
from needlesteer.tissue.travel import base_for_tip_arc


def _coarse(name: str = "paper-phantom") -> Scenario:
    s = load_scenario(name)
    return replace(
        s,
        mesh=MeshSettings(
            element_size_mm=4.0, corridor_half_width_mm=4.0, corridor_element_size_mm=1.0
        ),
    )


def _executed_error(s: Scenario, model: TissueModel, result: object) -> tuple[float, float]:
    """Tip-to-target distance when the tip stops, executed in the model; the target's drag."""
    rot, arcs = result.rotations_rad, result.lengths_mm  # type: ignore[attr-defined]
    base = np.diff(base_for_tip_arc(model, np.cumsum(arcs)), prepend=0.0)
    run = simulate_in_tissue(s, rot, base, model)
    stop = int(np.argmax(run.base_mm >= run.base_mm.max() - 1e-9))
    error = float(np.linalg.norm(run.tip_mm[stop] - run.markers_mm[stop, 0]))
    drag = float(np.linalg.norm(run.markers_mm[stop, 0] - run.markers_mm[0, 0]))
    return error, drag


@pytest.fixture(scope="module")
def coarse() -> tuple[Scenario, TissueModel]:
    s = _coarse()
    return s, shared_model(s)


def test_the_dynamic_plan_reaches_the_target_the_needle_drags_deeper(
    coarse: tuple[Scenario, TissueModel],
) -> None:
    s, model = coarse
    dynamic = plan_dynamic(s, model=model)
    static = plan_static(s)
    assert dynamic.status == static.status == "reached"
    dyn_error, drag = _executed_error(s, model, dynamic)
    static_error, _ = _executed_error(s, model, static)
    assert drag > 1.0  # the target ahead of the tip is pushed deeper by the insertion
    assert dyn_error <= s.tolerance_mm
    # the static plan stops where the target was (and short of it: base travel is not tip
    # travel): it misses by about the drag
    assert static_error > 0.8 * drag
    assert dynamic.target_final_mm[1] > static.target_final_mm[1] + 0.8 * drag


def _fan_one_by_one(
    problem: PlanningProblem,
    predictor: RollingTissuePredictor,
    T_k: np.ndarray,
    prefix: tuple[np.ndarray, np.ndarray],
    remaining: np.ndarray,
    upper: float,
    aim: np.ndarray,
) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """The fan done the plain way: each start solved alone, re-aimed at the target its
    own insertion moves, and scored alone."""
    out = []
    for phi in np.linspace(-np.pi, np.pi, problem.candidates):
        guess, goal = np.r_[phi, np.zeros(len(remaining) - 1)], aim
        for _ in range(4):
            sol = inverse_kinematics(
                T_k,
                goal,
                remaining,
                problem.kappa,
                guess,
                last_length_bounds_mm=(1e-3, upper),
                tol_mm=problem.tolerance_mm,
            )
            rot = np.concatenate([prefix[0], sol.rotations_rad])
            lens = np.concatenate([prefix[1], sol.lengths_mm])
            moved = predictor.predict(rot, lens, np.array([lens.sum()])).final_target_mm
            if np.linalg.norm(moved - goal) <= 0.05 * problem.tolerance_mm:
                break
            goal, guess = moved, sol.rotations_rad
        out.append((rot, lens, evaluate_plan(problem, predictor, rot, lens).cost))
    return out


def test_the_batched_fan_is_the_fan_done_one_candidate_at_a_time(
    coarse: tuple[Scenario, TissueModel],
) -> None:
    """fan_step solves, re-aims and scores its candidates together (and a plan that several
    starts reach once): the same candidates as the plain loop, at step 2 of a plan."""
    s, model = coarse
    problem = PlanningProblem.from_scenario(s)
    predictor = RollingTissuePredictor(s, model)
    nominal = np.asarray(s.insertion.segment_lengths_mm)
    prefix = (np.radians([10.0]), nominal[:1])
    predictor.begin_step(prefix[0], prefix[1], float(nominal[1]))
    T_k = forward_kinematics(problem.T_world_start, prefix[0], prefix[1], problem.kappa)[-1]
    aim = predictor.predict(np.zeros(3), nominal, np.array([nominal.sum()])).final_target_mm
    args = (T_k, prefix[0], prefix[1], nominal[1:], float(nominal[-1]), aim)
    batched = fan_step(problem, predictor, *args)
    plain = _fan_one_by_one(problem, predictor, T_k, prefix, nominal[1:], float(nominal[-1]), aim)
    assert len(batched) == len(plain) == problem.candidates
    for (cand, _), (rot, lens, cost) in zip(batched, plain, strict=True):
        # starts whose first solutions agree to 1e-6 share one plan in the batch
        np.testing.assert_allclose(np.exp(1j * cand.rotations_rad), np.exp(1j * rot), atol=1e-5)
        np.testing.assert_allclose(cand.lengths_mm, lens, atol=1e-5)
        assert cand.cost == pytest.approx(cost, rel=1e-9)


def _cobyla(
    problem: PlanningProblem,
    predictor: RollingTissuePredictor,
    prefix: tuple[np.ndarray, np.ndarray],
    start: Candidate,
    upper: float,
    bound: float,
) -> float:
    """The reference for the refinement's descent: the least eq. 17 cost a derivative-free
    constrained search (COBYLA) finds from ``start``, each plan scored alone."""
    k = len(prefix[0])

    def scored(x: np.ndarray) -> Evaluation:
        rot = np.concatenate([prefix[0], x[:-1]])
        lens = np.concatenate([prefix[1], start.lengths_mm[k:-1], x[-1:]])
        return evaluate_plan(problem, predictor, rot, lens)

    seen: list[float] = []

    def cost(x: np.ndarray) -> float:
        e = scored(x)
        if e.residual_mm <= bound and np.isfinite(e.cost):
            seen.append(e.cost)
        return e.cost - start.cost if np.isfinite(e.cost) else 1e6

    minimize(
        cost,
        np.append(start.rotations_rad[k:], start.lengths_mm[-1]),
        method="COBYLA",
        constraints=[
            {"type": "ineq", "fun": lambda x: bound - scored(x).residual_mm},
            {"type": "ineq", "fun": lambda x: x[-1] - 1e-3},
            {"type": "ineq", "fun": lambda x: upper - x[-1]},
        ],
        options={"rhobeg": 0.05, "maxiter": 600, "tol": 1e-5},
    )
    return min(seen)


def test_the_refinement_descent_finds_the_derivative_free_minimum(
    coarse: tuple[Scenario, TissueModel],
) -> None:
    """aim = "cost": the SLSQP descent with batched forward-difference gradients ends where
    a derivative-free search of the same constrained problem ends, at step 2 of a plan."""
    s, model = coarse
    problem = replace(PlanningProblem.from_scenario(s), aim="cost")
    predictor = RollingTissuePredictor(s, model)
    nominal = np.asarray(s.insertion.segment_lengths_mm)
    prefix = (np.radians([-20.0]), nominal[:1])
    predictor.begin_step(prefix[0], prefix[1], float(nominal[1]))
    T_k = forward_kinematics(problem.T_world_start, prefix[0], prefix[1], problem.kappa)[-1]
    aim = predictor.predict(np.zeros(3), nominal, np.array([nominal.sum()])).final_target_mm
    upper = float(nominal[-1])
    scored = fan_step(problem, predictor, T_k, prefix[0], prefix[1], nominal[1:], upper, aim)
    chosen = min((it for it in scored if it[0].feasible), key=lambda it: it[0].cost)
    bound = 0.5 * problem.tolerance_mm
    [best] = descend(problem, predictor, prefix, chosen, upper, bound)
    start = chosen[0]
    # the descent aims a hair inside the bound (its iterates then stay within it): so does
    # the reference, or the end constraint's multiplier times that hair is the difference
    reference = _cobyla(problem, predictor, prefix, start, upper, bound - _DESCENT_MARGIN_MM)
    assert best[0].residual_mm <= bound
    assert best[0].cost < start.cost - 1.0  # passing O5 wider is worth something
    # within 1 % of what the derivative-free search gains over the start (measured: 9.31 of
    # 9.38 on the distributed loads' phantom; SLSQP stops at a nearby point of the bound)
    assert best[0].cost - reference <= 0.01 * (start.cost - reference)


@pytest.mark.slow
def test_with_the_tissue_switched_off_the_dynamic_plan_is_the_static_plan() -> None:
    still = InteractionParameters(
        friction_static_n_per_mm=0.0,
        friction_kinetic_n_per_mm=0.0,
        cutting_force_n=0.0,
        puncture_force_n=0.0,
        axial_loss=0.0,
    )
    s = replace(_coarse(), interaction=still)
    dynamic = plan_dynamic(s)
    static = plan_static(s)
    # the markers stay within 1e-4 mm of rest (the constraints' tiny compliance): the same
    # plan, to the inverse kinematics' tolerance
    np.testing.assert_allclose(dynamic.rotations_rad, static.rotations_rad, atol=1e-3)
    np.testing.assert_allclose(dynamic.lengths_mm, static.lengths_mm, atol=1e-3)
    np.testing.assert_allclose(dynamic.tip_final_mm, static.tip_final_mm, atol=1e-2)
    np.testing.assert_allclose(dynamic.target_final_mm, static.target_final_mm, atol=1e-4)
    assert dynamic.status == static.status
    assert dynamic.planner == "dynamic" and static.planner == "static"


@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper-phantom", "paper-phantom-4seg"])
def test_the_fast_prediction_stays_within_0_05_mm_of_a_fine_simulation(name: str) -> None:
    """Two turns at the predictor's steps against each candidate simulated at 0.2 mm steps."""
    s = load_scenario(name)
    model = shared_model(s)
    fast = RollingTissuePredictor(s, model)
    fine = TissuePredictor(s, model, step_mm=0.2)
    nominal = np.asarray(s.insertion.segment_lengths_mm)
    prefix_rot, prefix_len = np.radians([10.0]), nominal[:1]
    fast.begin_step(prefix_rot, prefix_len, float(nominal[1]))
    worst = 0.0
    for turn in np.radians([-150.0, -60.0, 0.0, 45.0, 120.0, 180.0]):
        rot = np.append(prefix_rot, turn)
        lens = nominal[:2]
        depths = np.array([lens.sum()])
        a = fast.predict(rot, lens, depths)
        b = fine.predict(rot, lens, depths)
        worst = max(
            worst,
            float(np.abs(a.target_mm - b.target_mm).max()),
            float(np.abs(a.obstacles_mm - b.obstacles_mm).max()),
        )
    moved = float(np.abs(b.obstacles_mm[-1] - s.obstacle_positions_mm).max())
    assert moved > 0.5  # the markers really move, so the agreement means something
    assert worst < 0.05, worst


def test_the_two_turn_fit_is_the_direct_simulation_of_each_turn() -> None:
    """The in-plane cos fit against each turn simulated directly with the same steps: the
    turn's own effect on the markers is captured, not only the step size's."""
    s = load_scenario("paper-phantom")
    model = shared_model(s)
    fast = RollingTissuePredictor(s, model, basis_step_mm=2.0)
    nominal = np.asarray(s.insertion.segment_lengths_mm)
    prefix_rot, prefix_len = np.radians([10.0]), nominal[:1]
    fast.begin_step(prefix_rot, prefix_len, float(nominal[1]))
    d0, d1 = float(nominal[0]), float(nominal[:2].sum())
    direct, fitted = [], []
    for turn in np.radians([-150.0, -60.0, 0.0, 45.0, 120.0, 180.0]):
        rot = np.append(prefix_rot, turn)
        path = fast._path(rot, nominal[:2])
        steps = fast._insert_steps(fast._state, path, d0, d1, 2.0)
        while True:
            try:
                next(steps)
            except StopIteration as done:
                direct.append(done.value[2][-1])
                break
        a = fast.predict(rot, nominal[:2], np.array([d1]))
        fitted.append(np.concatenate([a.target_mm, a.obstacles_mm[0]]))
    direct_a, fitted_a = np.asarray(direct), np.asarray(fitted)
    effect = float(np.abs(direct_a - direct_a.mean(axis=0)).max())
    assert effect > 1e-3  # the turn moves the markers: the fit has something to capture
    assert float(np.abs(fitted_a - direct_a).max()) < 0.3 * effect


@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper-phantom", "paper-phantom-4seg"])
def test_the_paper_scenarios_are_reached(name: str) -> None:
    s = load_scenario(name)
    model = shared_model(s)
    result = plan_dynamic(s, model=model)
    assert result.status == "reached"
    assert result.target_error_mm <= s.tolerance_mm
    assert result.n_segments == len(s.insertion.segment_lengths_mm)
    error, drag = _executed_error(s, model, result)
    assert error <= s.tolerance_mm and drag > 1.0
    assert min(result.clearance_mm["O2"], result.clearance_mm["O5"]) > 1.0


@pytest.mark.slow
def test_aiming_at_the_cost_passes_the_obstacle_wider_within_the_tolerance() -> None:
    """aim = "cost": the plan may end off the target where eq. 17 is lower for it."""
    s = load_scenario("paper-phantom-4seg")
    model = shared_model(s)
    exact = plan_dynamic(s, model=model)
    s_cost = replace(s, planner=replace(s.planner, aim="cost"))
    cost = plan_dynamic(s_cost, model=model)
    assert exact.status == cost.status == "reached"
    # O5 lies within d0 = 2 mm of the exact-aim path: the refined plan is cheaper under the
    # planner's own objective, passes O5 wider, and ends within the end constraint
    assert exact.clearance_mm["O5"] < s.cost.d0_mm
    assert cost.cost < exact.cost
    assert cost.clearance_mm["O5"] > exact.clearance_mm["O5"] + 0.05
    assert exact.target_error_mm < cost.target_error_mm <= s.tolerance_mm
    error, _ = _executed_error(s_cost, model, cost)
    assert error <= s.tolerance_mm
    # with nothing within d0 the exact aim stays
    far = replace(s_cost, obstacles=s.obstacles[:1])
    far_model = TissueModel.from_scenario(far, share=model)
    np.testing.assert_array_equal(
        plan_dynamic(far, model=far_model).rotations_rad,
        plan_dynamic(replace(far, planner=s.planner), model=far_model).rotations_rad,
    )


@pytest.mark.parametrize(
    ("name", "table_3"),
    [("paper-phantom", (2.05, 1.16)), ("paper-phantom-4seg", (2.15, 1.20))],
)
@pytest.mark.slow
def test_with_the_cost_aim_the_paper_scenarios_pass_o2_wider_than_table_3(
    name: str, table_3: tuple[float, float]
) -> None:
    """Table 3's numbers, executed in the planner's own model (consistency only): the cost
    aim ends within its end bound (half the tolerance; the paper's plans end 1.13 and
    1.09 mm off), passes O2 at least as wide as Table 3 and O5 wider than the exact aim.

    Table 3's O5 (1.16, 1.20 mm) is not met with the distributed loads' phantom: the end
    bound is the active constraint, and the plans pass O5 at 1.147 and 1.152 mm
    (docs/explanation/planner.md). With point loads they passed at 1.16 and 1.20 mm."""
    s = load_scenario(name)
    s = replace(s, planner=replace(s.planner, aim="cost"))
    model = shared_model(s)
    result = plan_dynamic(s, model=model)
    exact = plan_dynamic(load_scenario(name), model=model)
    assert result.status == "reached"
    base = np.diff(base_for_tip_arc(model, np.cumsum(result.lengths_mm)), prepend=0.0)
    outcome = executed_outcome(simulate_in_tissue(s, result.rotations_rad, base, model))
    assert outcome["target_error_mm"] <= 0.5 * s.tolerance_mm + 1e-6
    o2, o5 = outcome["clearance_mm"]["O2"], outcome["clearance_mm"]["O5"]
    assert o2 >= table_3[0]
    assert o5 > exact.clearance_mm["O5"] + 0.02


def test_an_unreachable_target_is_infeasible_with_a_reason(
    coarse: tuple[Scenario, TissueModel],
) -> None:
    s, _ = coarse
    far = replace(s, target=Marker("G", (10.0, 40.0, 5.0), 0.0))
    result = plan_dynamic(far)  # its own model: the target is a marker of the tissue
    assert result.status == "infeasible"
    assert "out of reach" in result.reason or "bends at most" in result.reason
    assert "more segments cannot help" in result.reason
    assert len(result.segment_counts_tried) == 1  # planned once: no count can reach it
