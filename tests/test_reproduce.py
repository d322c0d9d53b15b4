"""`needlesteer reproduce paper`: the paper's section 4 on the calibrated phantom."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from needlesteer.cli import main


@pytest.fixture(scope="module")
def exact(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    """The reproduction with the paper's aim (the default) and two perturbed worlds: its
    folder and what it printed. Both tests read it: it runs once."""
    import contextlib
    import io

    out = tmp_path_factory.mktemp("rep")
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        rc = main(["reproduce", "paper", "--draws", "2", "--seed", "1", "--out", str(out)])
    assert rc == 0
    return out, printed.getvalue()


@pytest.mark.slow
def test_reproduce_paper_writes_the_comparison(exact: tuple[Path, str]) -> None:
    out, printed = exact
    rep = json.loads((out / "reproduction.json").read_text())
    for name, n in (("paper-phantom", 3), ("paper-phantom-4seg", 4)):
        s = rep[name]
        assert s["plan"]["status"] == "reached" and len(s["plan"]["bevel_deg"]) == n
        assert s["executed_own_model"]["target_error_mm"] <= 0.5
        pert = s["executed_perturbed"]
        assert pert["target_error_mm"]["min"] <= pert["target_error_mm"]["max"]
        assert set(pert["clearance_mm"]) == {"O2", "O5"}
        # the dynamic plan beats the static one, executed in the same model
        static = s["static_plan_executed_own_model"]["target_error_mm"]
        assert s["executed_own_model"]["target_error_mm"] < static
        # the paper's plan, both readings, in our model
        assert set(s["paper_plan_in_our_model"]) == {"absolute bevel angles", "relative turns"}
        for fig in ("fan", "markers", "paths"):
            assert (out / f"{fig}-{n}.png").stat().st_size > 10_000
        assert (out / f"markers-{n}rotation.csv").stat().st_size > 1_000
    markers = rep["markers_3rotation"]
    assert markers["O2"]["measured_final_mm"] == [55.34, 40.91]
    assert abs(markers["O2"]["model_final_mm"][1] - 40.91) < 0.2
    text = (out / "reproduction.md").read_text()
    assert "| target error, executed in our model (mm) |" in text and "1.13" in text
    assert "paper-phantom-4seg" in printed


@pytest.mark.slow
def test_reproduce_paper_with_the_cost_aim(exact: tuple[Path, str], tmp_path: Path) -> None:
    """--aim cost reaches both experiments within the tolerance and passes O5 wider than
    the paper's aim, in the planner's own model (the same in any number of worlds)."""
    runs = {}
    argv = ["reproduce", "paper", "--draws", "0", "--no-figure", "--aim", "cost"]
    assert main([*argv, "--out", str(tmp_path / "cost")]) == 0
    for aim, out in (("exact", exact[0]), ("cost", tmp_path / "cost")):
        runs[aim] = json.loads((out / "reproduction.json").read_text())
        assert runs[aim]["aim"] == aim
        assert f"Planner aim: {aim}" in (out / "reproduction.md").read_text()
    for name in ("paper-phantom", "paper-phantom-4seg"):
        exact, cost = (runs[a][name]["executed_own_model"] for a in ("exact", "cost"))
        assert runs["cost"][name]["plan"]["status"] == "reached"
        assert exact["target_error_mm"] < cost["target_error_mm"] <= 0.5
        assert cost["clearance_mm"]["O5"] > exact["clearance_mm"]["O5"]


@pytest.mark.slow
def test_reproduce_paper_with_a_sampling_planner(tmp_path: Path) -> None:
    """--planner rrt: its plans (duty-cycled) executed at their own curvatures in our model,
    reaching the target there, and the report says whose plans they are."""
    argv = ["reproduce", "paper", "--draws", "1", "--no-figure", "--planner", "rrt"]
    assert main([*argv, "--out", str(tmp_path / "rrt")]) == 0
    rep = json.loads((tmp_path / "rrt" / "reproduction.json").read_text())
    assert rep["planner"] == "rrt" and rep["planner_seed"] == 1
    for name in ("paper-phantom", "paper-phantom-4seg"):
        plan = rep[name]["plan"]
        assert plan["planner"] == "rrt" and plan["status"] == "reached"
        assert len(plan["duty_cycle"]) == len(plan["bevel_deg"])
        assert rep[name]["executed_own_model"]["target_error_mm"] <= 0.5
    text = (tmp_path / "rrt" / "reproduction.md").read_text()
    assert "our rrt plans (OMPL, seed 1" in text and "| duty cycle (spinning share) |" in text


@pytest.mark.parametrize(
    ("extra", "says"),
    [
        (["--planner", "rrt", "--aim", "cost"], "--aim cost is the fan's aim"),
        (["--iterations", "50"], "add --planner rrt"),
    ],
)
def test_reproduce_refuses_flags_that_would_do_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str], says: str
) -> None:
    out = tmp_path / "x"
    assert main(["reproduce", "paper", "--draws", "0", "--out", str(out), *extra]) == 2
    assert says in capsys.readouterr().err
    assert not out.exists()
