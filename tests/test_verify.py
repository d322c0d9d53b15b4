"""The dynamic plan reports what its full insertion does, re-aimed where that moves the target."""

from __future__ import annotations

import sys
import tomllib

import numpy as np
import pytest
from shared_models import POINT_LOAD_CALIBRATION
from test_simulate_cli import FAST

from needlesteer.kinematics import forward_kinematics
from needlesteer.planning import StaticPredictor, plan_static
from needlesteer.planning.objective import evaluate_plan
from needlesteer.planning.problem import PlanningProblem
from needlesteer.planning.rolling import plan_dynamic
from needlesteer.planning.tissue_predictor import TissuePredictor
from needlesteer.planning.verify import REAIM_SHARE, verified_by_insertion
from needlesteer.scenario import load_scenario, scenario_from_dict
from needlesteer.tissue.model import TissueModel


def _static(shift_mm: list[float]) -> tuple[PlanningProblem, object, StaticPredictor]:
    """The paper phantom's static plan, and a 'full insertion' that leaves the target
    ``shift_mm`` from where the plan aimed (a still tissue: the move does not depend on
    the plan)."""
    s = load_scenario("paper-phantom")
    problem = PlanningProblem.from_scenario(s)
    result = plan_static(s)
    moved = StaticPredictor(problem.target_mm + np.array(shift_mm), s.obstacle_positions_mm)
    return problem, result, moved


def test_a_plan_whose_target_moved_is_re_aimed_there_and_reports_it() -> None:
    problem, result, moved = _static([0.3, 1.0, 0.0])
    out = verified_by_insertion(result, problem, moved)
    tip = forward_kinematics(problem.T_world_start, out.rotations_rad, out.lengths_mm,
                             problem.kappa)[-1][:3, 3]  # fmt: skip
    np.testing.assert_allclose(out.tip_final_mm, tip, atol=1e-12)
    np.testing.assert_allclose(out.target_final_mm, np.add(problem.target_mm, [0.3, 1.0, 0.0]))
    assert out.status == "reached"
    # (not re-aimed it would end 1.04 mm off; the inverse kinematics of 3 segments, the
    # first two of fixed length, ends 0.18 mm from the moved target)
    assert out.target_error_mm < 0.5 * problem.tolerance_mm
    assert "moved the target 1.04 mm" in out.reason and "re-aimed there" in out.reason
    assert not np.allclose(out.lengths_mm, result.lengths_mm)


def test_a_plan_its_insertion_confirms_is_kept_with_the_insertion_s_numbers() -> None:
    problem, result, moved = _static([0.0, 0.5 * REAIM_SHARE * 0.5, 0.0])
    out = verified_by_insertion(result, problem, moved)
    np.testing.assert_array_equal(out.rotations_rad, result.rotations_rad)
    np.testing.assert_array_equal(out.lengths_mm, result.lengths_mm)
    assert out.reason == result.reason and out.status == "reached"
    np.testing.assert_allclose(out.target_final_mm, moved.predict(
        out.rotations_rad, out.lengths_mm, np.zeros(1)).final_target_mm)  # fmt: skip


def test_a_target_the_needle_cannot_follow_makes_the_plan_infeasible_not_silently_wrong() -> None:
    # moved behind the entry face: no plan of this needle reaches it
    problem, result, moved = _static([0.0, -150.0, 0.0])
    out = verified_by_insertion(result, problem, moved)
    assert out.status == "infeasible"
    assert out.target_error_mm > problem.tolerance_mm
    assert "beyond its 0.5 mm tolerance" in out.reason
    assert np.isfinite(out.cost) and all(np.isfinite(list(out.clearance_mm.values())))


def test_an_obstacle_the_insertion_moves_onto_the_plan_makes_it_a_collision() -> None:
    """A plan (made with the markers still) whose full insertion finds O5 on its path is not
    reported reached: the tissue moved it there."""
    s = load_scenario("paper-phantom")
    problem = PlanningProblem.from_scenario(s)
    result = plan_static(s)
    on_path = forward_kinematics(
        problem.T_world_start, result.rotations_rad[:2], result.lengths_mm[:2], problem.kappa
    )[-1][:3, 3]
    obstacles = s.obstacle_positions_mm.copy()
    obstacles[4] = on_path  # O5 where the needle's second turn is
    out = verified_by_insertion(result, problem, StaticPredictor(problem.target_mm, obstacles))
    assert out.status == "collision"
    assert "'O5'" in out.reason and "where the tissue moves it" in out.reason


@pytest.mark.slow
def test_with_distributed_loads_the_dynamic_plan_s_error_is_its_full_insertion_s() -> None:
    # the coarse phantom, the target on the needle's line at 80 mm, loads spread over the
    # needle: the planner's coarse steps under-predict how far the tip pushes the target
    data = tomllib.loads(
        FAST.replace("pause_after_rotation_s = 10.0", "pause_after_rotation_s = 2.0")
    )
    data["target"]["position_mm"] = [52.5, 80.0, 5.0]
    # the case as measured with the point-load calibration's values, loads spread: with
    # the distributed calibration (a larger cutting force) the target, inside the cut's
    # 1 mm patch on this coarse mesh, is pushed so far that the re-aim does not improve
    data["needle"]["curvature_per_mm"] = 4.55e-4
    data["interaction"].update({**POINT_LOAD_CALIBRATION, "loads": "distributed"})
    s = scenario_from_dict(data)
    model = TissueModel.from_scenario(s)
    problem = PlanningProblem.from_scenario(s)
    raw = plan_dynamic(s, model=model, full_insertion_clearance=False)
    out = plan_dynamic(s, model=model)
    # an independent insertion of each plan, in a predictor of its own
    raw_full = evaluate_plan(problem, TissuePredictor(s, model), raw.rotations_rad, raw.lengths_mm)
    out_full = evaluate_plan(problem, TissuePredictor(s, model), out.rotations_rad, out.lengths_mm)
    assert raw_full.residual_mm > raw.target_error_mm + REAIM_SHARE * problem.tolerance_mm
    assert out.target_error_mm == pytest.approx(out_full.residual_mm, abs=1e-9)
    assert out_full.residual_mm < raw_full.residual_mm
    assert (out.status == "reached") == (out_full.residual_mm <= problem.tolerance_mm)
    print(raw.target_error_mm, raw_full.residual_mm, out_full.residual_mm, file=sys.stderr)
