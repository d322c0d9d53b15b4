"""The tissue model as the planner's marker predictor."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from shared_models import shared_model

from needlesteer.planning import PlanningProblem, StaticPredictor, evaluate_plan
from needlesteer.planning.tissue_predictor import TissuePredictor
from needlesteer.scenario import MeshSettings, Scenario, load_scenario
from needlesteer.simulate import simulate_in_tissue
from needlesteer.tissue.model import TissueModel, tip_arc_for_base
from needlesteer.tissue.travel import base_for_tip_arc

ROT = np.diff(np.radians([0.20, 178.86, -0.24]), prepend=0.0)
BASE = np.array([20.0, 15.0, 15.0])


@pytest.fixture(scope="module")
def setup() -> tuple[Scenario, TissueModel]:
    s = load_scenario("paper-phantom")
    s = replace(
        s,
        mesh=MeshSettings(
            element_size_mm=4.0, corridor_half_width_mm=4.0, corridor_element_size_mm=1.0
        ),
        insertion=replace(s.insertion, hold_at_end_s=0.0, pause_after_rotation_s=4.0),
    )
    return s, shared_model(s)


def test_base_for_tip_arc_inverts_the_losses(setup: tuple[Scenario, TissueModel]) -> None:
    _, model = setup
    arcs = np.array([0.0, 10.0, 47.5])
    back = [tip_arc_for_base(model, float(b)) for b in base_for_tip_arc(model, arcs)]
    np.testing.assert_allclose(back, arcs, atol=1e-9)


def test_predictor_matches_the_simulation(setup: tuple[Scenario, TissueModel]) -> None:
    s, model = setup
    run = simulate_in_tissue(s, ROT, BASE, model)
    pred = TissuePredictor(s, model)
    track = pred.predict(ROT, run.arc_lengths_mm, np.array([run.arc_lengths_mm.sum()]))
    # same model, same path, steps on slightly different grids: the same end state
    np.testing.assert_allclose(track.target_mm[-1], run.markers_mm[-1, 0], atol=0.05)
    np.testing.assert_allclose(track.obstacles_mm[-1], run.markers_mm[-1, 1:], atol=0.05)
    moved = np.abs(run.markers_mm[-1] - run.markers_mm[0]).max()
    assert moved > 0.2  # a real deformation, so the agreement means something


def test_predictor_converges_with_the_step(setup: tuple[Scenario, TissueModel]) -> None:
    s, model = setup
    arcs = np.array([20.0, 15.0, 12.0])
    depths = np.linspace(0.0, arcs.sum(), 60)
    fine = TissuePredictor(s, model, step_mm=0.2).predict(ROT, arcs, depths)
    camera = TissuePredictor(s, model, step_mm=5 / 12).predict(ROT, arcs, depths)
    assert np.abs(fine.obstacles_mm[-1] - camera.obstacles_mm[-1]).max() < 0.05
    assert np.abs(fine.target_mm[-1] - camera.target_mm[-1]).max() < 0.05


def test_tissue_prediction_changes_the_score(setup: tuple[Scenario, TissueModel]) -> None:
    """Through the planner's seam: the moving markers change the cost of a plan."""
    s, model = setup
    problem = PlanningProblem.from_scenario(s)
    arcs = np.array([33.0, 33.0, 31.0])
    still = evaluate_plan(
        problem, StaticPredictor(problem.target_mm, s.obstacle_positions_mm), ROT, arcs
    )
    moving = evaluate_plan(problem, TissuePredictor(s, model, step_mm=1.0), ROT, arcs)
    assert moving.target_mm[1] > still.target_mm[1] + 0.3  # the target is pushed deeper
    assert moving.cost != still.cost
