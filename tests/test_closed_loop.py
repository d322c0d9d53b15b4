"""The closed loop: estimators, re-planning from estimates, the tracker feed, the CLI."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from shared_models import coarse_short_scenario, shared_model

from needlesteer.closed_loop import (
    Camera,
    ClosedLoop,
    ClosedLoopRun,
    Command,
    Frame,
    MarkerFilter,
    NeedleErrors,
    NeedleEstimate,
    NeedleFit,
    ObservationSettings,
    World,
    run_closed_loop,
    run_open_loop,
)
from needlesteer.closed_loop.runners import _drive
from needlesteer.kinematics import positions_at_depths
from needlesteer.planning import PlanResult
from needlesteer.planning.rolling import plan_dynamic
from needlesteer.scenario import Scenario, load_scenario
from needlesteer.tissue.clock import REST_SAMPLE_S, Frames, motion_frames, rest_frames
from needlesteer.tissue.model import TissueModel, tip_arc_for_base
from needlesteer.tissue.travel import base_for_tip_arc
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


@pytest.fixture(scope="module")
def coarse() -> Setup:
    """A short insertion (two segments to a target 40 mm deep) in a coarse mesh."""
    s = coarse_short_scenario()
    model = shared_model(s)
    return s, model, plan_dynamic(s, model=model)


def test_a_needle_estimate_is_the_optimisers_vector_by_name() -> None:
    e = NeedleEstimate(5e-4, 0.07, 0.1, 0.02, 1.3)
    x = e.to_vector()
    assert x.tolist() == [5e-4, 0.07, 0.1, 0.02, 1.3]
    assert NeedleEstimate.from_vector(x) == e
    assert NeedleEstimate.names() == NeedleFit.NAMES
    assert NeedleFit.NAMES == (
        "curvature_per_mm",
        "bevel_offset_rad",
        "torsion_lag",
        "axial_loss",
        "puncture_mm",
    )
    assert not NeedleEstimate(np.nan, 0.0, 0.0, 0.0, 0.0).is_finite()


def test_the_estimated_losses_are_the_tissue_models_formulas(coarse: Setup) -> None:
    """With the model's puncture and axial loss, the fitted loss model is the model's."""
    s, model, _ = coarse
    fit = NeedleFit.for_scenario(s, model, 0.2)
    assert fit.estimate.puncture_mm == model.puncture_base_mm
    assert fit.estimate.axial_loss == model.interaction.axial_loss
    for base in (0.0, 0.5 * model.puncture_base_mm, 12.3, 61.0):
        assert fit.tip_arc(base) == tip_arc_for_base(model, base)
    for arc in (0.0, 7.5, 40.0):
        assert fit.base_for_arc(arc) == float(base_for_tip_arc(model, np.array(arc)))
        assert fit.tip_arc(fit.base_for_arc(arc)) == pytest.approx(arc, abs=1e-12)


def test_drive_runs_the_insertion_protocol(coarse: Setup) -> None:
    """The pause, the insertion at speed and a stop ahead, frame by frame, by hand."""
    s, model, _ = coarse
    world = World(s, model)
    rate, speed, pause = 12.0, s.insertion.speed_mm_s, s.insertion.pause_after_rotation_s

    def decide(t: float, moving: bool) -> Command | None:
        if moving and world.base_mm >= 5.0 - 1e-9:
            return Command("stop", t, at_base_mm=8.0)
        return None

    first = Command("segment", 0.0, 0.3, 20.0)
    rec, done = _drive(world, first, decide, rate, s.needle.length_mm)
    assert done[0] is first and done[1].kind == "stop" and len(done) == 2
    n_pause = round(pause * rate)
    n_insert = round(5.0 / speed * rate)
    assert len(rec.ts) == n_pause + n_insert + 1
    np.testing.assert_allclose(np.diff(rec.ts[:-1]), 1.0 / rate, rtol=1e-9)
    assert rec.bs[:n_pause] == [0.0] * n_pause  # the base rests while the pause lasts
    np.testing.assert_allclose(
        np.diff(rec.bs[n_pause - 1 : -1]), speed / rate, rtol=1e-9
    )  # then inserts at speed
    assert rec.bs[-1] == 8.0 == world.base_mm  # and goes on to the stop
    assert rec.ts[-1] == pytest.approx(rec.ts[-2] + (8.0 - rec.bs[-2]) / speed, rel=1e-12)
    assert [i for i, _, _ in rec.snapshots] == list(range(0, len(rec.ts), round(rate)))


class _LoggedWorld(World):
    """A world that logs the tissue steps it takes: (base travel, dt) each."""

    def __init__(self, *args: Any, **kw: Any) -> None:
        super().__init__(*args, **kw)
        self.steps: list[tuple[float, float]] = []

    def advance(self, base_mm: float, dt_s: float = 0.0) -> None:
        self.steps.append((base_mm, dt_s))
        super().advance(base_mm, dt_s)


def test_the_plants_frames_are_the_protocols_pieces(coarse: Setup) -> None:
    """Frame times, base travels and tissue steps of the plant under two segment commands
    (the second arriving during the wait at the first's end) are the clock's pieces on the
    accumulated clock, bit for bit."""
    s, model, _ = coarse
    world = _LoggedWorld(s, model)
    rate, speed, pause = 12.0, s.insertion.speed_mm_s, s.insertion.pause_after_rotation_s
    ahead = 4  # the second command comes at the wait's fourth frame
    second = Command("segment", 0.0, -0.2, 3.0)
    pieces = [rest_frames(0.0, 0.0, pause, REST_SAMPLE_S, "accumulated", rate)]
    pieces.append(motion_frames(pieces[-1].end_s, 0.0, 12.0, speed, rate, "accumulated", 150.0))
    wait = rest_frames(pieces[-1].end_s, pieces[-1].end_mm, 5.0, 1.0 / rate, "accumulated", rate)
    n_first = len(pieces[0]) + len(pieces[1])
    pieces.append(_first(wait, ahead))
    t, b, rested = pieces[-1].end_s, pieces[-1].end_mm, float(wait.rest_s[ahead - 1])
    pieces.append(rest_frames(t, b, pause, REST_SAMPLE_S, "accumulated", rate, rested))
    pieces.append(motion_frames(pieces[-1].end_s, b, 3.0, speed, rate, "accumulated", 150.0))
    frames: list[tuple[float, bool]] = []

    def decide(t: float, moving: bool) -> Command | None:
        frames.append((t, moving))
        if len(frames) == n_first + ahead:
            return second
        if moving and world.base_mm >= b + 3.0 - 1e-9:
            return Command("stop", t, at_base_mm=world.base_mm)
        return None

    expected = Frames.join(pieces)

    rec, done = _drive(world, Command("segment", 0.0, 0.3, 12.0), decide, rate, 150.0)
    assert [c.kind for c in done] == ["segment", "segment", "stop"] and done[1] is second
    assert np.array_equal(rec.ts, expected.t_s)
    assert np.array_equal(rec.bs, expected.base_mm)
    assert [m for _, m in frames] == expected.moving.tolist()
    steps = np.array(world.steps)
    assert np.array_equal(steps[:, 0], expected.base_mm[expected.steps])
    assert np.array_equal(steps[:, 1], expected.dt_s[expected.steps])
    assert 0 < expected.steps[: len(pieces[0])].sum() < len(pieces[0])  # a pause: sparse steps


def _first(frames: Frames, n: int) -> Frames:
    """The first ``n`` frames of a piece."""
    return Frames(
        frames.t_s[:n],
        frames.base_mm[:n],
        frames.dt_s[:n],
        frames.rest_s[:n],
        frames.moving[:n],
        float(frames.t_s[n - 1]),
        float(frames.base_mm[n - 1]),
    )


def test_the_controller_goes_through_its_phases(coarse: Setup) -> None:
    s, model, plan = coarse
    assert plan.n_segments == 2
    world = World(s, model)
    camera = Camera(ObservationSettings(noise_mm=0.0), np.random.default_rng(0))
    # one piece of the decision a frame: it spreads over several frames
    loop = ClosedLoop(s, model, plan, noise_mm=0.0, decision_steps=1)
    assert loop.phase == "ready"
    with pytest.raises(RuntimeError, match="start"):
        loop.observe(Frame(0.0, 0.0, np.zeros(3), world.markers_mm()))
    phases = []

    def decide(t: float, moving: bool) -> Command | None:
        frame = camera.look(world, t, moving)
        assert frame is not None
        cmd = loop.observe(frame)
        phases.append(loop.phase)
        return cmd

    first = loop.start()
    assert loop.phase == "inserting"
    _drive(world, first, decide, 12.0, s.needle.length_mm)
    changes = [p for i, p in enumerate(phases) if i == 0 or p != phases[i - 1]]
    assert changes == ["inserting", "deciding", "last_segment", "stopped"]
    assert [c.kind for c in loop.commands] == ["segment", "segment", "stop"]
    assert len(loop.replans) == 1
    assert len(loop.estimates) == len(phases) - 1  # the frame at the stop is not taken
    assert loop.observe(Frame(99.0, 50.0, world.tip_mm(), world.markers_mm())) is None


def test_the_needle_fit_recovers_a_curvature_lag_and_bevel_error_from_noisy_tips() -> None:
    s = load_scenario("paper-phantom")
    model = shared_model(s)
    fit = NeedleFit.for_scenario(s, model, 0.1)
    truth = NeedleFit.for_scenario(s, model, 0.1)
    truth.estimate = replace(
        truth.estimate,
        curvature_per_mm=1.25 * truth.estimate.curvature_per_mm,
        bevel_offset_rad=float(np.radians(4.0)),
        torsion_lag=0.15,
    )
    turns, bases = np.radians([-60.0, 150.0, 40.0]), np.array([0.0, 35.0, 70.0])
    for t, b in zip(turns, bases, strict=True):
        fit.turned(float(t), float(b))
        truth.turned(float(t), float(b))
    rng = np.random.default_rng(0)
    samples = np.arange(0.0, 105.0, 0.42)
    tips = np.array([truth.pose(float(b))[:3, 3] for b in samples])
    for b, tip in zip(samples, tips + rng.normal(0.0, 0.1, tips.shape), strict=True):
        fit.add(float(b), tip)
    e = fit.fit()
    assert e.curvature_per_mm == pytest.approx(truth.estimate.curvature_per_mm, rel=0.05)
    assert e.torsion_lag == pytest.approx(truth.estimate.torsion_lag, abs=0.05)
    assert np.degrees(e.bevel_offset_rad) == pytest.approx(4.0, abs=1.5)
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
        rng=np.random.default_rng(0),
    )
    open_loop = run_open_loop(plan, model, s, world_model=model)
    turns = [c.rotate_rad for c in run.commands if c.kind == "segment"]
    assert len(turns) == plan.n_segments and len(run.replans) == plan.n_segments - 1
    # within 5 deg: the last turn bends 33 mm of needle (kappa l^2 / 2 = 0.26 mm), so 5 deg
    # moves the tip 0.02 mm; the tips are compared below
    np.testing.assert_allclose(np.degrees(turns), np.degrees(plan.rotations_rad), atol=5.0)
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
    run = run_closed_loop(
        s, world, model=model, world_model=wmodel, plan=plan, rng=np.random.default_rng(2)
    )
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
    assert run.estimates[-1].needle.curvature_per_mm == pytest.approx(1.3 * k, rel=0.1)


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
        rng=np.random.default_rng(4),
    )
    assert len(run.replans) == plan.n_segments - 1  # no re-plan storm
    assert np.isfinite(run.target_error_mm)
    for e in run.estimates:
        assert np.all(np.isfinite(e.tip_mm)) and e.needle.is_finite()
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
            rng=np.random.default_rng(5),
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
