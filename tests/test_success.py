"""The probability of success of a plan (needlesteer.success, plan --uncertainty N): the
Wilson interval's coverage, each draw's execution against a direct one, the file and its
refusals."""

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from needlesteer.analysis import executed_outcome
from needlesteer.cli import main
from needlesteer.planning import plan_static
from needlesteer.scenario import load_scenario, save_scenario
from needlesteer.simulate import simulate_in_tissue
from needlesteer.success import execute_draw, success_probability, wilson_interval
from needlesteer.tissue.model import TissueModel
from needlesteer.uncertainty import Distribution, Uncertainty


@pytest.mark.parametrize("p", [0.2, 0.5, 0.9, 0.97])
@pytest.mark.parametrize("n", [30, 100, 300])
def test_the_wilson_interval_covers_the_true_rate_at_its_level(p, n):
    rng = np.random.default_rng([int(1000 * p), n])
    k = rng.binomial(n, p, 4000)
    covered = np.mean([lo <= p <= hi for lo, hi in (wilson_interval(int(x), n) for x in k)])
    assert abs(covered - 0.95) < 0.03  # 4000 repeats: sd of the coverage 0.0034
    lo90, hi90 = wilson_interval(int(k[0]), n, 0.9)
    lo95, hi95 = wilson_interval(int(k[0]), n, 0.95)
    assert lo95 <= lo90 <= hi90 <= hi95  # a higher level, a wider interval


def test_the_wilson_interval_refuses_what_is_not_a_count():
    for k, n, level in ((1, 0, 0.95), (5, 4, 0.95), (-1, 4, 0.95), (1, 4, 1.0)):
        with pytest.raises(ValueError):
            wilson_interval(k, n, level)


def _coarse():
    s = load_scenario("paper-phantom")
    return replace(
        s,
        mesh=replace(s.mesh, element_size_mm=8.0, corridor_element_size_mm=2.0, order=1),
        interaction=replace(s.interaction, loads="point"),
    )


def test_each_draw_is_the_plan_executed_in_that_world_directly():
    s = _coarse()
    model = TissueModel.from_scenario(s)
    plan = plan_static(s)
    base = np.diff(model.base_for_tip_arc(plan.insertion_depths_mm), prepend=0.0)
    u = Uncertainty(
        {
            "modulus": Distribution("uniform", 20.0, 40.0),
            "curvature": Distribution("normal", 1.0, 0.2, relative=True),
        }
    )
    est = success_probability(plan, s, model, u, 2, np.random.default_rng(4), base)
    rng = np.random.default_rng(4)
    draws = [u.draw(s, rng) for _ in range(2)]
    for o, drawn in zip(est.outcomes, draws, strict=True):
        assert o.drawn == drawn
        world = replace(
            s,
            tissue=replace(s.tissue, youngs_modulus_kpa=drawn["modulus"]),
            needle=replace(
                s.needle, curvature_per_mm=s.needle.curvature_per_mm * drawn["curvature"]
            ),
        )
        run = simulate_in_tissue(world, plan.rotations_rad, base, TissueModel.from_scenario(world))
        out = executed_outcome(run)
        # the draw's model is the planner's scaled (needlesteer.tissue.scaled): the same
        # to a rounding, which the friction's stick and slip carry to some 1e-5 mm
        assert o.target_error_mm == pytest.approx(out["target_error_mm"], abs=1e-4)
        need = {m.name: m.radius_mm + s.needle.radius_mm for m in s.obstacles}
        least = min(c - need[k] for k, c in out["clearance_mm"].items())
        assert o.clearance_mm == pytest.approx(least, abs=1e-4)
        assert o.success == (o.target_error_mm <= s.tolerance_mm and o.clearance_mm > 0.0)
    again = execute_draw(plan, s, model, u, draws[0], base)
    assert again == est.outcomes[0]
    assert est.successes == sum(o.success for o in est.outcomes)


@pytest.fixture
def coarse_file(tmp_path: Path) -> Path:
    path = tmp_path / "coarse.toml"
    s = _coarse()  # a file is checked as a whole: the contact points as far apart as the nodes
    save_scenario(replace(s, interaction=replace(s.interaction, constraint_spacing_mm=4.0)), path)
    return path


def test_plan_with_uncertainty_writes_the_probability_and_the_same_seed_the_same_file(
    coarse_file: Path, tmp_path: Path
):
    argv = ["plan", str(coarse_file), "--planner", "static", "--no-figure", "--uncertainty", "4"]
    for out in ("a", "b"):
        assert main([*argv, "--uncertainty-fraction", "0.2", "--out", str(tmp_path / out)]) == 0
    a = (tmp_path / "a" / "success.json").read_bytes()
    assert a == (tmp_path / "b" / "success.json").read_bytes()
    done = json.loads(a)
    assert done["n"] == 4 and len(done["draws"]) == 4
    assert done["successes"] == sum(d["success"] for d in done["draws"])
    lo, hi = done["interval"]["low"], done["interval"]["high"]
    assert 0.0 <= lo <= done["probability"] <= hi <= 1.0
    assert {r["parameter"] for r in done["sensitivity"]} == {
        "curvature", "modulus", "friction", "axial-loss"
    }  # fmt: skip
    assert all(0.8 <= v <= 1.2 for d in done["draws"] for v in d["drawn"].values())
    assert "NaN" not in a.decode() and "Infinity" not in a.decode()


def test_plan_with_a_calibrations_uncertainty(coarse_file: Path, tmp_path: Path):
    cal = tmp_path / "calibration.json"
    cal.write_text(
        json.dumps(
            {
                "parameters": [
                    {"name": "curvature", "value": 4.7e-4, "std_error": 2e-5},
                    {"name": "friction", "value": 0.02, "std_error": 0.002},
                ],
                "correlation": [[1.0, -0.4], [-0.4, 1.0]],
            }
        )
    )
    argv = ["plan", str(coarse_file), "--planner", "static", "--no-figure", "--uncertainty", "2"]
    assert main([*argv, "--uncertainty-from", str(cal), "--out", str(tmp_path / "o")]) == 0
    done = json.loads((tmp_path / "o" / "success.json").read_text())
    assert done["uncertainty"]["curvature"] == {
        "kind": "normal", "a": 4.7e-4, "b": 2e-5, "relative": False
    }  # fmt: skip


@pytest.mark.parametrize(
    ("extra", "says"),
    [
        (["--uncertainty-fraction", "0.2"], "add --uncertainty N"),
        (["--uncertainty", "0"], "--uncertainty"),
        (["--uncertainty", "3", "--uncertainty-fraction", "1.5"], "--uncertainty-fraction"),
        (["--uncertainty", "3", "--uncertainty-from", "nowhere.json"], "cannot read the file"),
        (["--uncertainty", "3", "--uncertainty-from", "{bad}"], "not a calibration"),
        (["--uncertainty", "3", "--uncertainty-from", "{negative}"], "sd -0.1 is negative"),
    ],
)
def test_a_bad_uncertainty_flag_is_one_line_and_exit_2(
    coarse_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], extra, says
):
    (tmp_path / "bad.json").write_text('{"hello": 1}')
    (tmp_path / "negative.json").write_text(
        json.dumps(
            {
                "parameters": [{"name": "modulus", "value": 30.0, "std_error": -0.1}],
                "correlation": [[1.0]],
            }
        )
    )
    extra = [
        str(tmp_path / "bad.json")
        if e == "{bad}"
        else str(tmp_path / "negative.json")
        if e == "{negative}"
        else e
        for e in extra
    ]
    out = tmp_path / "x"
    assert main(["plan", str(coarse_file), "--no-figure", "--out", str(out), *extra]) == 2
    err = capsys.readouterr().err
    assert says in err and "Traceback" not in err
    assert not out.exists()
