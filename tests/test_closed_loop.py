"""The closed loop: estimators, re-planning from estimates, the tracker feed, the CLI."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from shared_models import shared_model

from needlesteer.closed_loop import (
    ClosedLoop,
    ClosedLoopRun,
    Frame,
    MarkerFilter,
    NeedleErrors,
    NeedleFit,
    ObservationSettings,
    World,
    run_closed_loop,
    run_open_loop,
)
from needlesteer.kinematics import positions_at_depths
from needlesteer.planning import PlanResult
from needlesteer.planning.rolling import plan_dynamic
from needlesteer.scenario import Scenario, load_scenario
from needlesteer.tissue.model import TissueModel
from needlesteer.world import scaled_world

Setup = tuple[Scenario, TissueModel, PlanResult]


def _factors(**kw: float) -> dict[str, float]:
    return {"curvature": 1.0, "modulus": 1.0, "friction": 1.0, "axial_loss": 1.0, **kw}


@pytest.fixture(scope="module")
def paper() -> Setup:
    s = load_scenario("paper-phantom")
    model = shared_model(s)
    return s, model, plan_dynamic(s, model=model)


@pytest.fixture(scope="module")
def offset() -> Setup:
    """A target 2.4 mm off the entry axis, no obstacles: the plan must bend the needle."""
    base = load_scenario("paper-phantom")
    s = replace(base, target=replace(base.target, position_mm=(50.6, 97.6, 5.0)), obstacles=())
    model = shared_model(s)
    return s, model, plan_dynamic(s, model=model)


def test_the_needle_fit_recovers_a_curvature_lag_and_bevel_error_from_noisy_tips() -> None:
    s = load_scenario("paper-phantom")
    model = shared_model(s)
    fit = NeedleFit.for_scenario(s, model, 0.1)
    truth = NeedleFit.for_scenario(s, model, 0.1)
    truth.x[:3] = [1.25 * truth.x[0], np.radians(4.0), 0.15]
    turns, bases = np.radians([-60.0, 150.0, 40.0]), np.array([0.0, 35.0, 70.0])
    for t, b in zip(turns, bases, strict=True):
        fit.turned(float(t), float(b))
        truth.turned(float(t), float(b))
    rng = np.random.default_rng(0)
    samples = np.arange(0.0, 105.0, 0.42)
    tips = np.array([truth.pose(float(b))[:3, 3] for b in samples])
    for b, tip in zip(samples, tips + rng.normal(0.0, 0.1, tips.shape), strict=True):
        fit.add(float(b), tip)
    x = fit.fit()
    assert x[0] == pytest.approx(truth.x[0], rel=0.05)
    assert x[2] == pytest.approx(truth.x[2], abs=0.05)
    assert np.degrees(x[1]) == pytest.approx(4.0, abs=1.5)
    # the pose at the end is known far better than one frame (0.1 mm a coordinate)
    assert np.linalg.norm(fit.pose(float(samples[-1]))[:3, 3] - tips[-1]) < 0.05


def test_the_marker_filter_scales_the_model_and_averages_the_noise() -> None:
    rng = np.random.default_rng(1)
    x0 = np.zeros((2, 3))
    f = MarkerFilter(x0, noise_mm=0.2)
    for i in range(200):
        model = np.array([[0.01 * i, 0.02 * i, 0.0], [0.0, 0.01 * i, 0.0]])
        truth = 1.3 * model
        f.add(truth + rng.normal(0.0, 0.2, truth.shape), model)
    assert f.alpha == pytest.approx(1.3, abs=0.05)
    np.testing.assert_allclose(f.estimate(model), truth, atol=0.12)
    f.add(np.full((2, 3), np.nan), model)  # an unseen frame changes nothing
    assert np.all(np.isfinite(f.estimate(model)))


@pytest.mark.slow
def test_in_a_perfect_world_the_closed_loop_reproduces_the_open_loop_plan(paper: Setup) -> None:
    s, model, plan = paper
    run = run_closed_loop(
        s,
        s,
        model=model,
        world_model=model,
        plan=plan,
        observation=ObservationSettings(noise_mm=0.0),
    )
    open_loop = run_open_loop(plan, model, s, world_model=model)
    turns = [c.rotate_rad for c in run.commands if c.kind == "segment"]
    assert len(turns) == plan.n_segments and len(run.replans) == plan.n_segments - 1
    np.testing.assert_allclose(np.degrees(turns), np.degrees(plan.rotations_rad), atol=3.0)
    assert run.target_error_mm < 0.15 and open_loop.target_error_mm < 0.15
    assert np.linalg.norm(run.tip_mm[-1] - open_loop.tip_mm[-1]) < 0.2
    for name in ("O2", "O5"):
        assert run.clearance_mm[name] == pytest.approx(open_loop.clearance_mm[name], abs=0.1)


@pytest.mark.slow
def test_with_a_curvature_mismatch_the_closed_loop_reaches_and_the_open_loop_misses(
    offset: Setup,
) -> None:
    s, model, plan = offset
    world = scaled_world(s, _factors(curvature=1.3))
    wmodel = TissueModel.from_scenario(world, share=model)
    run = run_closed_loop(s, world, model=model, world_model=wmodel, plan=plan, seed=2)
    open_loop = run_open_loop(plan, model, world, world_model=wmodel)
    # the miss the kinematics predicts: the plan's arcs bent 30 % more
    T0, arcs = s.entry.pose(), plan.lengths_mm
    at = np.array([arcs.sum()])
    k = s.needle.curvature_per_mm
    predicted = np.linalg.norm(
        positions_at_depths(T0, plan.rotations_rad, arcs, 1.3 * k, at)
        - positions_at_depths(T0, plan.rotations_rad, arcs, k, at)
    )
    assert predicted > 0.5
    assert open_loop.target_error_mm == pytest.approx(predicted, abs=0.3)
    assert run.target_error_mm < s.tolerance_mm
    assert run.target_error_mm < 0.5 * open_loop.target_error_mm
    assert run.estimates[-1]["params"][0] == pytest.approx(1.3 * k, rel=0.1)


@pytest.mark.slow
@pytest.mark.parametrize("noise", [0.0, 2.0])
def test_no_noise_and_large_noise_behave(paper: Setup, noise: float) -> None:
    s, model, plan = paper
    world = scaled_world(s, _factors(curvature=0.8, modulus=1.2))
    wmodel = TissueModel.from_scenario(world, share=model)
    run = run_closed_loop(
        s,
        world,
        model=model,
        world_model=wmodel,
        plan=plan,
        observation=ObservationSettings(noise_mm=noise),
        seed=4,
    )
    assert len(run.replans) == plan.n_segments - 1  # no re-plan storm
    assert np.isfinite(run.target_error_mm)
    for e in run.estimates:
        assert np.all(np.isfinite(e["tip_mm"])) and np.all(np.isfinite(e["params"]))
    assert run.commands[-1].kind == "stop"
    if noise == 0.0:
        assert run.target_error_mm < 0.3
    else:  # a 2 mm tracker: worse, but the priors keep it sane
        assert run.target_error_mm < 3.0


@pytest.mark.slow
def test_dropped_frames_latency_and_needle_errors_are_handled(paper: Setup) -> None:
    s, model, plan = paper
    world = scaled_world(s, _factors(curvature=1.2, friction=1.3))
    wmodel = TissueModel.from_scenario(world, share=model)
    obs = ObservationSettings(noise_mm=0.2, drop_fraction=0.3, latency_frames=2)
    errors = NeedleErrors(torsion_lag=0.1, bevel_error_deg=4.0)

    def once() -> ClosedLoopRun:
        return run_closed_loop(
            s,
            world,
            model=model,
            world_model=wmodel,
            plan=plan,
            errors=errors,
            observation=obs,
            seed=5,
        )

    run = once()
    n_frames = len(run.t_s)
    assert len(run.estimates) < 0.8 * n_frames  # frames were dropped
    assert run.target_error_mm < 1.0
    again = once()
    assert again.target_error_mm == run.target_error_mm  # deterministic for a seed
    assert [c.rotate_rad for c in again.commands] == [c.rotate_rad for c in run.commands]


@pytest.mark.slow
def test_the_controller_is_driven_by_a_user_supplied_frame_stream(paper: Setup) -> None:
    """A tracker's feed: frames from an iterator, commands as they are decided."""
    s, model, plan = paper
    world = World(s, model)
    loop = ClosedLoop(s, model, plan, noise_mm=0.0)
    commands = []

    def frames():  # a robot loop: execute each command, report what the tracker sees
        t, dt = 0.0, 1 / 12
        cmd = commands[-1]
        while cmd.kind == "segment":
            world.turn(cmd.rotate_rad)
            end = world.base_mm + cmd.insert_mm
            for _ in range(round(cmd.pause_s * 12)):  # what is left of the pause
                t += dt
                world.advance(world.base_mm, dt)
                yield Frame(t, world.base_mm, world.tip_mm(), world.markers_mm(), False)
            while world.base_mm < end - 1e-9 and commands[-1] is cmd:
                t += dt
                world.advance(min(end, world.base_mm + 5.0 * dt), dt)
                yield Frame(t, world.base_mm, world.tip_mm(), world.markers_mm(), True)
            while commands[-1] is cmd:  # at the segment's end: rest until the next command
                t += dt
                world.advance(world.base_mm, dt)
                yield Frame(t, world.base_mm, world.tip_mm(), world.markers_mm(), False)
            cmd = commands[-1]

    stream = loop.run(frames())
    commands.append(next(stream))
    for cmd in stream:
        commands.append(cmd)
    kinds = [c.kind for c in commands]
    assert kinds == ["segment"] * plan.n_segments + ["stop"]
    assert np.linalg.norm(world.tip_mm() - world.markers_mm()[0]) < 0.6


@pytest.mark.slow
def test_the_cli_runs_writes_its_files_and_replays_a_recording(tmp_path: Path) -> None:
    from needlesteer.cli import main

    out = tmp_path / "out"
    argv = ["closed-loop", "--perturb", "0.3", "--seed", "3", "--out", str(out)]
    assert main(argv) == 0
    content = json.loads((out / "closed_loop.json").read_text())
    assert content["target_error_mm"] < 1.0 and content["n_replans"] == 2
    assert content["open_loop"]["target_error_mm"] > 0.0
    assert content["worst_replan_ms"] > 0.0
    for name in ("trajectory.csv", "estimates.csv", "closed_loop.png"):
        assert (out / name).stat().st_size > 0
    first = (out / "closed_loop.json").read_text()
    assert main([*argv, "--no-figure", "--overwrite"]) == 0
    again = json.loads((out / "closed_loop.json").read_text())
    for key in ("target_error_mm", "commands", "clearance_mm"):
        assert again[key] == json.loads(first)[key]  # same input and seed, same result
    # replay: the world's trajectory as a recording (the tip and markers, x and y)
    rows = (out / "trajectory.csv").read_text().splitlines()
    rec = tmp_path / "rec.csv"
    rec.write_text(
        "t_s,marker,x_mm,y_mm,z_mm\n"
        + "\n".join(",".join(r.split(",")[:1] + r.split(",")[2:]) for r in rows[1:])
        + "\n"
    )
    turns = [c["rotate_deg"] for c in content["commands"] if c["kind"] == "segment"]
    travel = [c["insert_mm"] for c in content["commands"] if c["kind"] == "segment"]
    travel[-1] = content["commands"][-1]["at_base_mm"] - sum(travel[:-1])
    (tmp_path / "rec.toml").write_text(
        'format = "needlesteer-observations"\n[plan]\n'
        f"rotations_deg = {turns}\nbase_travel_mm = {travel}\n"
    )
    replay = tmp_path / "replay"
    assert main(["closed-loop", "--observations", str(rec), "--out", str(replay)]) == 0
    summary = json.loads((replay / "closed_loop.json").read_text())
    assert summary["commands"][0]["kind"] == "segment" and summary["frames"] > 100
