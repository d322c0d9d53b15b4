"""Robust planning (needlesteer.robust): the outcome model against direct executions, the
choice by each objective, and a robust plan of a coarse phantom."""

from dataclasses import replace

import numpy as np
import pytest
from shared_models import coarse_phantom

from needlesteer.planning import plan_static
from needlesteer.robust import CandidateRisk, _choose, _outcome, outcome_model, plan_robust
from needlesteer.scenario import load_scenario
from needlesteer.tissue.model import TissueModel
from needlesteer.uncertainty import Distribution, Uncertainty


def _coarse():
    return coarse_phantom()


def _direct(s, model, u, plan, base, point):
    world = u.apply(s, point)
    y, _, needs = _outcome(world, TissueModel.from_scenario(world), plan, base)
    return np.concatenate([y[:3], y[3:] - needs])


@pytest.mark.slow
def test_the_outcome_model_is_the_execution_at_its_points_and_near_it_between():
    s = load_scenario("paper-phantom")  # (a coarse mesh with point loads is rough in its
    # parameters: the outcome of a stick or a slip, which no smooth model follows)
    model = TissueModel.from_scenario(s)
    plan = plan_static(s)
    base = np.diff(model.base_for_tip_arc(plan.insertion_depths_mm), prepend=0.0)
    u = Uncertainty(
        {
            "curvature": Distribution("uniform", 0.8, 1.2, relative=True),
            "modulus": Distribution("normal", 1.0, 0.1, relative=True),
        }
    )
    m = outcome_model(plan, s, model, u, base)
    assert m.names == ("curvature", "modulus") and m.y0.shape == (3 + len(m.obstacles),)
    # the quadratic passes through the executions it was made from (to the scaled
    # model's rounding, which the friction's stick and slip carry to some 1e-5 mm)
    for i, name in enumerate(m.names):
        for sign in (-1.0, 1.0):
            point = {"curvature": 1.0, "modulus": 1.0, name: 1.0 + sign * m.h[i]}
            x = np.array([[point[n] for n in m.names]])
            assert m(x)[0] == pytest.approx(_direct(s, model, u, plan, base, point), abs=1e-4)
    both = {n: 1.0 + m.h[i] for i, n in enumerate(m.names)}
    x = np.array([[both[n] for n in m.names]])
    assert m(x)[0] == pytest.approx(_direct(s, model, u, plan, base, both), abs=1e-4)
    # the tip through the pair both up too; between: the higher orders it leaves out
    for point in ({"curvature": 1.15, "modulus": 0.9}, {"curvature": 0.85, "modulus": 1.12}):
        x = np.array([[point[n] for n in m.names]])
        got, want = m(x)[0], _direct(s, model, u, plan, base, point)
        assert np.linalg.norm(got[:3] - want[:3]) < 0.1  # mm, of a ~1-2 mm change
        assert np.abs(got[3:] - want[3:]).max() < 0.1


def _risk(name, success, collision, error):
    return CandidateRisk(name, None, success, collision, error, error)  # type: ignore[arg-type]


def test_each_objective_chooses_as_it_says():
    risks = [_risk("a", 0.9, 0.05, 0.3), _risk("b", 0.8, 0.0, 0.5), _risk("c", 0.92, 0.0, 0.4)]
    assert _choose(risks, "success", 0.01) == 2  # the highest success, then the lower error
    assert _choose(risks, "chance", 0.01) == 2  # safe: b and c; c the more accurate
    assert _choose(risks, "chance", 0.1) == 0  # all safe: the most accurate
    unsafe = [_risk("a", 0.9, 0.05, 0.3), _risk("b", 0.8, 0.02, 0.5)]
    assert _choose(unsafe, "chance", 0.01) == 1  # none safe: the least likely to collide


@pytest.mark.slow
def test_a_robust_plan_is_its_best_candidate():
    s = _coarse()
    model = TissueModel.from_scenario(s)
    u = Uncertainty.perturbation(0.3)
    calls: list[tuple[int, int, str]] = []
    r = plan_robust(s, model, u, candidates=("dynamic", "dynamic, aim cost"), draws=300,
                    progress=lambda i, n, name: calls.append((i, n, name)))  # fmt: skip
    assert [c.name for c in r.candidates] == ["dynamic", "dynamic, aim cost"]
    assert calls == [(0, 2, "dynamic"), (1, 2, "dynamic, aim cost"), (2, 2, r.chosen)]
    best = max(r.candidates, key=lambda c: (c.success, -c.mean_error_mm))
    assert r.chosen == best.name and r.plan is best.plan
    assert all(0.0 <= c.success <= 1.0 and 0.0 <= c.collision <= 1.0 for c in r.candidates)
    with pytest.raises(ValueError, match="candidates"):
        plan_robust(s, model, u, candidates=("magic",))


@pytest.mark.slow
def test_plan_robust_writes_the_chosen_plan_and_every_candidates_risk(tmp_path):
    import json

    from needlesteer.cli import main
    from needlesteer.scenario import save_scenario

    path = tmp_path / "coarse.toml"
    s = _coarse()
    save_scenario(replace(s, interaction=replace(s.interaction, constraint_spacing_mm=4.0)), path)
    argv = ["plan", str(path), "--robust", "--uncertainty-fraction", "0.2", "--no-figure"]
    assert main([*argv, "--out", str(tmp_path / "a")]) in (0, 1)
    robust = json.loads((tmp_path / "a" / "robust.json").read_text())
    plan = json.loads((tmp_path / "a" / "plan.json").read_text())
    assert [c["name"] for c in robust["candidates"]] == [
        "dynamic", "dynamic, aim cost", "dynamic, one segment more", "dynamic, duty-cycled", "rrt"
    ]  # fmt: skip
    best = max(robust["candidates"], key=lambda c: (c["success"], -c["mean_error_mm"]))
    assert robust["chosen"] == best["name"] and robust["objective"] == "success"
    assert plan["rotations_deg"] == pytest.approx(best["rotations_deg"], abs=1e-5)


def test_robust_flags_that_do_not_fit_are_one_line_and_exit_2(tmp_path, capsys):
    from needlesteer.cli import main

    for argv, expected in (
        (["plan", "--max-collision", "0.01"], "add --robust"),
        (["plan", "--robust", "--planner", "rrt"], "makes its own candidates"),
        (["plan", "--uncertainty-seed", "3"], "add --uncertainty N or --robust"),
    ):
        assert main([*argv, "--out", str(tmp_path / "x")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and expected in err[0], err
