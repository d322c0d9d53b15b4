"""``needlesteer closed-loop``: steer from noisy observations, re-planning at each rotation.

The open-loop plan is :func:`needlesteer.planning.rolling.plan_dynamic`; the closed loop
:func:`needlesteer.closed_loop.run_closed_loop` in a simulated world (the scenario, a
``--world`` overlay or a ``--perturb`` draw, with the needle's torsion lag and bevel
error), with the same plan run open-loop in the same world as the baseline
(:func:`needlesteer.closed_loop.run_open_loop`). With ``--observations`` a recording is
replayed through the controller instead (:func:`needlesteer.recording.replay_frames`).
Files: :mod:`needlesteer.io.closed_loop_file`. Cost: one dynamic plan, then one world
simulation per frame and one re-plan per rotation point (twice: closed and open loop).
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import sys
from typing import Any

import numpy as np

from needlesteer.cli.common import (
    EXIT_OK,
    EXIT_RESULT,
    InputError,
    build_model,
    figures,
    input_error,
    keep_cache,
    load,
    prepare_out,
)
from needlesteer.cli.report import fmt, print_closed_loop, print_command
from needlesteer.cli.sampling_args import check_sampling_arguments, sampling_settings
from needlesteer.cli.worlds import choose_world
from needlesteer.planning.sampling import SamplingSettings
from needlesteer.progress import Progress
from needlesteer.scenario import Scenario

__all__ = ["cmd_closed_loop"]


def _closed_loop_settings(args: argparse.Namespace, scenario: Scenario) -> dict[str, Any]:
    """The closed-loop flags, checked: every refused value named with what is allowed."""
    problems = []
    checks = (
        ("--noise-mm", args.noise_mm, 0.0, 50.0, "a tracker sigma 0..50 mm"),
        ("--rate-hz", args.rate_hz, 0.5, 60.0, "a tracker frame rate 0.5..60 Hz"),
        ("--drop", args.drop, 0.0, 0.9, "a fraction 0..0.9 of frames dropped"),
        ("--torsion-lag", args.torsion_lag, 0.0, 0.9, "a fraction 0..0.9"),
        ("--bevel-error-deg", args.bevel_error_deg, -180.0, 180.0, "an angle -180..180 deg"),
    )
    for flag, value, lo, hi, what in checks:
        if not (math.isfinite(value) and lo <= value <= hi):
            problems.append(f"{flag} {value:g} is not allowed: {what}")
    if problems:
        raise InputError(*problems)
    if args.planner == "dynamic":
        _check_first_segment(args, scenario, scenario.insertion.segment_lengths_mm[0])
    return {
        "noise_mm": args.noise_mm,
        "rate_hz": args.rate_hz,
        "drop_fraction": args.drop,
        "latency_frames": args.latency_frames,
        "torsion_lag": args.torsion_lag,
        "bevel_error_deg": args.bevel_error_deg,
        "seed": args.seed,
    }


def _check_first_segment(args: argparse.Namespace, scenario: Scenario, first_mm: float) -> None:
    """The controller must see the needle before the first rotation point."""
    first_s = first_mm / scenario.insertion.speed_mm_s
    latency_s = args.latency_frames / args.rate_hz
    if latency_s >= first_s:
        raise InputError(
            f"--latency-frames {args.latency_frames} at --rate-hz {args.rate_hz:g} is a "
            f"{latency_s:.3g} s delay, not less than the {first_s:.3g} s of the plan's first "
            "segment: the controller would see no frame before it must turn; lower the "
            "latency or raise the rate"
        )


def _open_loop_plan(
    args: argparse.Namespace, scenario: Scenario, model: Any, sampling: SamplingSettings | None
) -> Any:
    """The plan the controller starts from: the dynamic fan's, or the sampling planner's."""
    from needlesteer.planning.problem import PlanningProblem
    from needlesteer.planning.rolling import plan_dynamic
    from needlesteer.planning.sampling_tissue import plan_in_tissue

    if sampling is None:
        return plan_dynamic(scenario, model=model)
    problem = PlanningProblem.from_scenario(scenario)
    plan = plan_in_tissue(scenario, model, problem, sampling)[0]
    _check_first_segment(args, scenario, float(plan.lengths_mm[0]))
    return plan


def _sampling(args: argparse.Namespace) -> SamplingSettings | None:
    """The sampling planner's settings for ``--planner rrt``/``ao-rrt`` (None: the fan)."""
    check_sampling_arguments(args)
    if args.planner == "dynamic" and args.duty_cycling == "on":
        raise InputError(
            "--duty-cycling on: the closed loop starts from the dynamic fan's plan, every "
            "segment at the needle's own curvature; spun plans come from --planner rrt"
        )
    return None if args.planner == "dynamic" else sampling_settings(args)


def _recording(name: str, scenario: Scenario) -> list[Any]:
    """The frames of the recording --observations names, or its problems as an input error."""
    from needlesteer.observations import ObservationError, load_observations
    from needlesteer.recording import RecordingError, replay_frames

    try:
        rec = load_observations(name)
    except ObservationError as exc:
        raise InputError(*exc.problems) from None
    try:
        return replay_frames(rec, scenario)
    except RecordingError as exc:
        raise input_error(exc, f"--observations {name!r}: ") from None


def _replay(
    args: argparse.Namespace, scenario: Scenario, model: Any, plan: Any, recording: list[Any]
) -> int:
    """Replay a recording through the controller: the commands it would give."""
    from needlesteer.closed_loop import ClosedLoop
    from needlesteer.io.closed_loop_file import replay_summary, write_summary

    loop = ClosedLoop(scenario, model, plan, noise_mm=args.noise_mm, rate_hz=args.rate_hz)
    for cmd in loop.run(recording):
        print_command(cmd)
    replay = replay_summary(loop, args.observations)
    write_summary(args.out / "closed_loop.json", replay)
    print(f"wrote         {args.out / 'closed_loop.json'}")
    keep_cache(args, model)
    return EXIT_OK


def _check_igtl(args: argparse.Namespace) -> None:
    """``--igtl-port``'s conditions, checked before the model is built (fail fast)."""
    if args.igtl_port is None:
        return
    if args.observations is not None:
        raise InputError("--igtl-port streams a simulated run: it takes no --observations")
    if importlib.util.find_spec("pyigtl") is None:
        raise InputError("--igtl-port needs pyigtl: pip install 'needlesteer[igtl]'")


def _stream(port: int | None) -> Any:
    """The OpenIGTLink stream of ``--igtl-port`` (None without it)."""
    if port is None:
        return None
    try:
        from needlesteer.closed_loop.igtl import IgtlStream

        stream = IgtlStream(port)
    except ImportError:
        raise InputError("--igtl-port needs pyigtl: pip install 'needlesteer[igtl]'") from None
    except OSError as exc:
        raise InputError(f"--igtl-port {port}: cannot serve on it ({exc})") from None
    print(f"OpenIGTLink   serving on localhost:{port} (connect 3D Slicer's OpenIGTLinkIF)")
    return stream


def cmd_closed_loop(args: argparse.Namespace) -> int:
    """Run ``needlesteer closed-loop``; the exit code."""
    from needlesteer.closed_loop import (
        NeedleErrors,
        ObservationSettings,
        run_closed_loop,
        run_open_loop,
    )
    from needlesteer.io.closed_loop_file import (
        closed_loop_summary,
        write_estimates_csv,
        write_summary,
        write_trajectory_csv,
    )

    scenario = load(args.scenario)
    if args.seed is None:  # the closed loop's seed also draws the tracker noise
        args.seed = 0
    sampling = _sampling(args)
    settings = _closed_loop_settings(args, scenario)
    if sampling is not None:
        settings |= {"planner": sampling.planner, "planner_seed": sampling.seed,
                     "iterations": sampling.iterations}  # fmt: skip
    if args.observations is not None and (args.world is not None or args.perturb is not None):
        raise InputError("--observations replays a recording: it takes no --world/--perturb")
    _check_igtl(args)
    world, world_info = choose_world(scenario, args)
    recording = _recording(args.observations, scenario) if args.observations else None
    if recording is not None:
        names = ["closed_loop.json"]
    else:
        names = ["trajectory.csv", "estimates.csv", "closed_loop.json"]
        names += figures(args, "closed_loop.png") + (["closed_loop.gif"] if args.animate else [])
    prepare_out(args, names)
    bar = Progress("closed-loop")
    bar.phase("building the tissue model")
    model = build_model(scenario, args)
    bar.phase("the open-loop plan")
    plan = _open_loop_plan(args, scenario, model, sampling)
    bar.close()
    print(f"open-loop plan: {plan.status}, turns [{fmt(np.degrees(plan.rotations_rad))}] deg")
    if recording is not None:
        return _replay(args, scenario, model, plan, recording)
    errors = NeedleErrors(args.torsion_lag, args.bevel_error_deg)
    observation = ObservationSettings(args.rate_hz, args.noise_mm, args.drop, args.latency_frames)
    world_model = build_model(world, args, share=model)
    stream = _stream(args.igtl_port)
    try:
        run = run_closed_loop(
            scenario,
            world,
            model=model,
            world_model=world_model,
            plan=plan,
            errors=errors,
            observation=observation,
            rng=np.random.default_rng(args.seed),
            on_command=print_command,
            on_frame=None if stream is None else stream.frame,
        )
    finally:
        if stream is not None:
            stream.close()
    open_loop = run_open_loop(
        plan, model, world, world_model=world_model, errors=errors, rate_hz=args.rate_hz
    )
    out = args.out
    write_trajectory_csv(out / "trajectory.csv", run)
    write_estimates_csv(out / "estimates.csv", run)
    content = closed_loop_summary(run, open_loop, settings, world_info, scenario)
    write_summary(out / "closed_loop.json", content)
    written = [str(out / n) for n in ("trajectory.csv", "estimates.csv", "closed_loop.json")]
    keep_cache(args, model)
    if content["status"] == "no frames":
        print(f"needlesteer: {content['reason']}; no figure drawn", file=sys.stderr)
        print(f"wrote         {', '.join(written)}")
        return EXIT_RESULT
    written += _draw_figures(args, scenario, run, open_loop, world_model)
    print_closed_loop(run, open_loop, content, written)
    return EXIT_OK if content["status"] == "reached" else EXIT_RESULT


def _draw_figures(
    args: argparse.Namespace, scenario: Scenario, run: Any, open_loop: Any, world_model: Any
) -> list[str]:
    """closed_loop.png (unless --no-figure) and closed_loop.gif (with --animate)."""
    out = args.out
    written = []
    if not args.no_figure:
        from needlesteer.plot import closed_loop_figure

        closed_loop_figure(scenario, run, open_loop, out / "closed_loop.png")
        written.append(str(out / "closed_loop.png"))
    if args.animate:
        from needlesteer.plot import closed_loop_animation
        from needlesteer.tissue.snapshots import snapshot_fields

        fields = snapshot_fields(world_model, run.snapshots)
        closed_loop_animation(scenario, run, fields, out / "closed_loop.gif", open_loop)
        written.append(str(out / "closed_loop.gif"))
    return written
