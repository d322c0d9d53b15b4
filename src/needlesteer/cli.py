"""The ``needlesteer`` command line. ``main(argv=None) -> int``; one subcommand, one library call.

Exit codes: 0 a plan that reaches the target, 1 a result that does not (infeasible target,
collision: the plan file still says why), 2 bad input (one line per problem, no traceback).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import re
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from needlesteer import __version__
from needlesteer.kinematics import wrap_angle
from needlesteer.plan_file import plan_to_dict, write_plan
from needlesteer.planning import PlanningProblem, StaticPredictor, evaluate_plan, plan_static
from needlesteer.planning.fan import plan_clearance
from needlesteer.progress import Progress
from needlesteer.reachability import dead_zone_offset_mm, insertion_points, reachability
from needlesteer.scenario import (
    AIMS,
    MAX_SEGMENTS,
    ScenarioError,
    builtin_scenarios,
    load_scenario,
)
from needlesteer.simulate import timeline

EXIT_OK, EXIT_RESULT, EXIT_INPUT = 0, 1, 2
EXIT_INTERRUPTED = 130  # the shell's convention for SIGINT
EXIT_BROKEN_PIPE = 141  # and for SIGPIPE: the reader of stdout went away
MAX_SIMULATION_STEPS = 100_000  # about two minutes of model steps on the paper phantom
DEFAULT_SCENARIO = "paper-phantom"
DEFAULT_FIT = ("curvature", "friction", "cutting", "axial-loss", "relaxation")


class _InputError(Exception):
    """A user's mistake: printed as one line per problem, exit 2."""

    def __init__(self, *lines: str):
        self.lines = lines


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_INPUT, f"needlesteer: error: {message} (see '{self.prog} --help')\n")


def _int_in(lo: int, hi: int, what: str) -> Any:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer ({what})") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"{value} is not allowed: {what} must be {lo}..{hi}")
        return value

    return parse


def _number_list(text: str) -> list[float]:
    items = text.replace(" ", "").split(",")
    if text.strip() and "" in items:
        at = items.index("") + 1
        raise argparse.ArgumentTypeError(
            f"{text!r} has an empty item (item {at}): give one number between every two commas"
        )
    try:
        values = [float(v) for v in items if v]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a comma-separated list of numbers, e.g. 0.2,178.86,-0.24"
        ) from None
    if not values or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"{text!r} must hold finite numbers")
    return values


def _add_scenario_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "scenario",
        nargs="?",
        default=DEFAULT_SCENARIO,
        help=f"built-in name or TOML path (default {DEFAULT_SCENARIO})",
    )


def _add_aim_argument(parser: argparse.ArgumentParser, default: str) -> None:
    parser.add_argument(
        "--aim",
        choices=list(AIMS),
        help="; ".join(f"{k}: {v}" for k, v in AIMS.items()) + f" (default: {default})",
    )


def _folder(flag: str) -> Any:
    def parse(text: str) -> Path:
        if not text.strip():
            raise argparse.ArgumentTypeError(f"an empty {flag} is not allowed: name a folder")
        return Path(text)

    return parse


def _add_out_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out",
        type=_folder("--out"),
        default=Path("needlesteer-out"),
        help="output folder (default needlesteer-out); files this command writes that are "
        "already there are refused, other files are left alone",
    )
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="replace this command's files in --out if they exist",
    )


def _add_cache_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_mutually_exclusive_group()
    group.add_argument(
        "--cache",
        type=_folder("--cache"),
        metavar="DIR",
        help="folder of the tissue model's saved compliance, reused by later runs of the "
        "same tissue (default: $NEEDLESTEER_CACHE_DIR or the user cache folder)",
    )
    group.add_argument(
        "--no-cache", action="store_true", help="neither read nor write the tissue cache"
    )


def _add_world_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_mutually_exclusive_group()
    group.add_argument(
        "--world",
        type=Path,
        help="execute in a world that differs from the scenario: a TOML overlay of some of "
        "its fields, e.g. [needle] curvature_per_mm = 5e-4",
    )
    group.add_argument(
        "--perturb",
        type=float,
        metavar="F",
        help="execute in a world whose curvature, modulus, friction and axial loss are each "
        "drawn within +-F (0.3: +-30 %%) of the scenario's",
    )
    parser.add_argument(
        "--seed",
        type=_int_in(0, 2**63 - 1, "a seed"),
        help="seed of the --perturb draw (and of the closed loop's tracker noise; default 0)",
    )


def _add_plan_parser(sub: Any) -> None:
    """Arguments of the plan command: plan an insertion."""
    plan = sub.add_parser(
        "plan",
        help="plan an insertion and write plan.json and plan.png",
        description="Plan an insertion; writes DIR/plan.json and DIR/plan.png.",
    )
    _add_scenario_argument(plan)
    plan.add_argument(
        "--planner",
        choices=["dynamic", "static"],
        default="dynamic",
        help="dynamic: aim where the tissue model moves the target and obstacles (default); "
        "static: the tissue held still (the paper's 'traditional' planner)",
    )
    plan.add_argument(
        "--segments",
        type=_int_in(1, MAX_SEGMENTS, "the segment count"),
        help="start from N equal segments instead of the scenario's",
    )
    plan.add_argument(
        "--candidates",
        type=_int_in(2, 3600, "M, the candidate fan size"),
        help="M initial angles over the full turn (default: the scenario's, 21)",
    )
    _add_aim_argument(plan, "the scenario's planner.aim, exact")
    _add_out_argument(plan)
    plan.add_argument(
        "--format",
        choices=["table", "json"],
        default="table",
        help="what to print (the files are always written)",
    )
    plan.add_argument("--no-figure", action="store_true", help="do not draw plan.png")
    plan.add_argument(
        "--execute",
        action="store_true",
        help="then insert the plan into the tissue model (or a --world / --perturb world) and "
        "write simulation.json, markers.csv and the figures next to plan.json",
    )
    _add_world_arguments(plan)
    _add_cache_arguments(plan)


def _add_evaluate_parser(sub: Any) -> None:
    """Arguments of the evaluate command: score a given plan."""
    ev = sub.add_parser(
        "evaluate",
        help="score a given plan (turns or bevel angles, depths)",
        description="Score a given plan against the scenario's markers "
        "(held still): tip, target error, clearances, cost.",
    )
    _add_scenario_argument(ev)
    angles = ev.add_mutually_exclusive_group(required=True)
    angles.add_argument(
        "--rotations-deg",
        type=_number_list,
        help="relative base turns before each segment, e.g. 0,180,-180",
    )
    angles.add_argument(
        "--bevel-deg",
        type=_number_list,
        help="absolute bevel angle of each segment, e.g. 0.20,178.86,-0.24",
    )
    ev.add_argument(
        "--lengths-mm",
        type=_number_list,
        required=True,
        help="segment lengths (arc length of the tip), e.g. 34,33,33",
    )
    ev.add_argument("--format", choices=["table", "json"], default="table")


def _add_reach_parser(sub: Any) -> None:
    """Arguments of the reach command: reachability and entry points."""
    reach = sub.add_parser(
        "reach",
        help="is the target reachable, and from which entry points (eq. 14)",
        description="Reachability of the target (or --point) from the scenario's entry with its "
        "nominal segments, and the entry points along the entry face, in the insertion plane, "
        "from which it is reachable (the paper's eq. 14).",
    )
    _add_scenario_argument(reach)
    reach.add_argument("--point", type=_number_list, help="x,y,z in mm instead of the target")
    reach.add_argument(
        "--spacing-mm",
        type=float,
        default=0.5,
        help="spacing of the entry points scanned (default 0.5 mm)",
    )
    reach.add_argument("--format", choices=["table", "json"], default="table")


def _add_simulate_parser(sub: Any) -> None:
    """Arguments of the simulate command: insert a plan into the tissue model."""
    sim = sub.add_parser(
        "simulate",
        help="insert a plan into the tissue model: markers.csv, simulation.json, figures, VTU",
        description="Insert a plan into the scenario's tissue model at its speed, with a pause "
        "after each rotation and a hold at the end. Writes DIR/markers.csv, "
        "DIR/simulation.json, DIR/markers.png, DIR/field.png and DIR/field.vtu.",
    )
    sim.add_argument(
        "scenario",
        nargs="?",
        default=None,
        help=f"built-in name or TOML path (default: the plan's scenario, or {DEFAULT_SCENARIO})",
    )
    src = sim.add_mutually_exclusive_group(required=True)
    src.add_argument(
        "--plan",
        type=Path,
        help="a plan.json written by 'needlesteer plan': executed in the scenario it was "
        "planned in (the file carries it)",
    )
    src.add_argument(
        "--rotations-deg",
        type=_number_list,
        help="relative base turns before each segment, e.g. 0.2,178.66,-179.1",
    )
    src.add_argument(
        "--bevel-deg",
        type=_number_list,
        help="absolute bevel angle of each segment, e.g. 0.20,178.86,-0.24",
    )
    travel = sim.add_mutually_exclusive_group()
    travel.add_argument(
        "--depths-mm",
        type=_number_list,
        help="cumulative base travel at the end of each segment, e.g. 34,67,100",
    )
    travel.add_argument(
        "--lengths-mm", type=_number_list, help="base travel of each segment, e.g. 34,33,33"
    )
    _add_out_argument(sim)
    sim.add_argument("--format", choices=["table", "json"], default="table")
    sim.add_argument("--no-figure", action="store_true", help="do not draw the PNG figures")
    sim.add_argument(
        "--retract",
        action="store_true",
        help="after the hold, draw the needle back out at the same speed",
    )
    _add_world_arguments(sim)
    sim.add_argument(
        "--another-world",
        action="store_true",
        help="with --plan and a scenario that differs from the plan's: execute it there "
        "anyway (the output says the world is not the plan's)",
    )
    sim.add_argument(
        "--allow-unreached",
        action="store_true",
        help="with --plan: execute a plan whose status is not 'reached' (a failed plan)",
    )
    _add_cache_arguments(sim)


def _add_calibrate_parser(sub: Any) -> None:
    """Arguments of the calibrate command: fit parameters to recordings."""
    cal = sub.add_parser(
        "calibrate",
        help="fit needle curvature and tissue-interaction parameters to a recorded insertion",
        description="Fit scenario parameters to a recording by bounded least squares. "
        "Writes DIR/calibrated.toml (the scenario with the fitted values, for plan and "
        "simulate), DIR/calibration.json (values, standard errors, identifiability, "
        "residuals before and after) and DIR/calibration.png.",
    )
    cal.add_argument(
        "scenario",
        nargs="?",
        default=None,
        help="built-in name or TOML path, before --observations (default: the first "
        f"recording's scenario, or {DEFAULT_SCENARIO}); its values are the starting point",
    )
    cal.add_argument(
        "--observations",
        required=True,
        nargs="+",
        metavar="FILE",
        help="one or more recordings, fitted together: a TOML header, a tracks CSV with "
        "its header beside it, or a built-in name (paper-3rotation, paper-4rotation)",
    )
    cal.add_argument(
        "--fit",
        default=",".join(DEFAULT_FIT),
        help=f"parameters to fit, comma-separated (default {','.join(DEFAULT_FIT)}; "
        "also puncture, relaxation-time, modulus)",
    )
    cal.add_argument(
        "--max-evaluations",
        type=_int_in(10, 100_000, "--max-evaluations"),
        default=300,
        help="budget of simulations for the fit (default 300)",
    )
    _add_out_argument(cal)
    cal.add_argument("--format", choices=["table", "json"], default="table")
    cal.add_argument("--no-figure", action="store_true", help="do not draw calibration.png")
    _add_cache_arguments(cal)


def _add_reproduce_parser(sub: Any) -> None:
    """Arguments of the reproduce command: the paper's experiment."""
    rp = sub.add_parser(
        "reproduce",
        help="reproduce the paper's experiment: plans, executions, Table 3, figures",
        description="Run the paper's 3- and 4-segment experiments (section 4) on the "
        "calibrated phantom: our dynamic plans next to the paper's, executed in our model "
        "and in perturbed worlds. Writes DIR/reproduction.md, DIR/reproduction.json, the "
        "figures and the marker tracks of the paper's plans in our model.",
    )
    rp.add_argument("what", choices=["paper"], help="what to reproduce")
    _add_out_argument(rp)
    rp.add_argument(
        "--draws",
        type=_int_in(0, 1000, "--draws"),
        default=50,
        help="perturbed worlds per experiment (default 50)",
    )
    rp.add_argument(
        "--seed",
        type=_int_in(0, 2**63 - 1, "a seed"),
        default=0,
        help="seed of the worlds (default 0)",
    )
    _add_aim_argument(rp, "exact, as the paper")
    rp.add_argument("--no-figure", action="store_true", help="do not draw the PNG figures")
    _add_cache_arguments(rp)


def _add_closed_loop_parser(sub: Any) -> None:
    """Arguments of the closed-loop command: steer from observations."""
    cl = sub.add_parser(
        "closed-loop",
        help="steer from noisy observations, re-planning at every rotation point",
        description="Insert the needle in a simulated world under closed-loop control: the "
        "camera reports the tip and markers with noise, the controller estimates the needle "
        "(curvature, bevel offset, torsion lag, losses) and the markers, re-plans each turn "
        "from its estimates and stops the tip at the estimated target. Prints each command "
        "as it is decided; writes DIR/trajectory.csv, DIR/estimates.csv, "
        "DIR/closed_loop.json and DIR/closed_loop.png (and DIR/closed_loop.gif with "
        "--animate). The same run open-loop, in the same world, is the baseline.",
    )
    _add_scenario_argument(cl)
    _add_world_arguments(cl)
    cl.add_argument(
        "--noise-mm", type=float, default=0.2, help="tracker noise, sigma per coordinate (0.2)"
    )
    cl.add_argument("--rate-hz", type=float, default=12.0, help="frame rate (default 12)")
    cl.add_argument(
        "--drop", type=float, default=0.0, help="fraction of frames dropped (default 0)"
    )
    cl.add_argument(
        "--latency-frames",
        type=_int_in(0, 100, "--latency-frames"),
        default=0,
        help="frames between capture and delivery (default 0)",
    )
    cl.add_argument(
        "--torsion-lag",
        type=float,
        default=0.0,
        help="the world's tip turns (1 - lag) times each base turn (default 0)",
    )
    cl.add_argument(
        "--bevel-error-deg",
        type=float,
        default=0.0,
        help="the world's bevel is off the base's by this angle (default 0)",
    )
    cl.add_argument(
        "--observations",
        metavar="FILE",
        help="replay a recording (calibration format with tracks) through the controller "
        "instead of simulating a world: the commands it would give",
    )
    _add_out_argument(cl)
    cl.add_argument("--animate", action="store_true", help="also write closed_loop.gif")
    cl.add_argument("--no-figure", action="store_true", help="do not draw closed_loop.png")
    _add_cache_arguments(cl)


def _parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="needlesteer",
        description="Plan and simulate bevel-tip needle insertion into soft tissue.",
    )
    p.add_argument("--version", action="version", version=f"needlesteer {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True)

    _add_plan_parser(sub)
    _add_evaluate_parser(sub)
    _add_reach_parser(sub)
    _add_simulate_parser(sub)
    _add_calibrate_parser(sub)
    _add_reproduce_parser(sub)
    _add_closed_loop_parser(sub)
    sub.add_parser("scenarios", help="list the built-in scenarios")
    return p


def _load(name: str) -> Any:
    try:
        return load_scenario(name)
    except ScenarioError as exc:
        raise _InputError(*exc.problems) from None


def _make_folder(folder: Path, flag: str) -> None:
    if folder.exists() and not folder.is_dir():
        raise _InputError(f"{flag} {str(folder)!r} is a file, not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise _InputError(
            f"{flag} {str(folder)!r}: cannot create the folder ({exc.strerror})"
        ) from None


def _prepare_out(args: argparse.Namespace, names: Sequence[str]) -> None:
    """The output folder, made; refused before any work if it holds one of ``names`` and
    --overwrite was not given."""
    from needlesteer.output import OutputExistsError, check_replaceable

    out = args.out
    try:
        check_replaceable(out, names, args.overwrite)
    except OutputExistsError as exc:
        raise _InputError(f"--out {exc}") from None
    _make_folder(out, "--out")


def _figures(args: argparse.Namespace, *names: str) -> list[str]:
    return [] if args.no_figure else list(names)


_SIMULATION_FILES = ("markers.csv", "simulation.json", "field.vtu")
_SIMULATION_FIGURES = ("markers.png", "field.png")


def _cache(args: argparse.Namespace) -> Any:
    """The persistent tissue cache the command reads and writes, or None (--no-cache)."""
    from needlesteer.tissue.cache import ComplianceCache, default_cache_dir

    if getattr(args, "no_cache", False):
        return None
    if getattr(args, "_cache", None) is None:
        folder = getattr(args, "cache", None)
        if folder is not None:
            _make_folder(folder, "--cache")
        folder = folder or default_cache_dir()
        if folder.exists() and not folder.is_dir():
            print(
                f"needlesteer: warning: the tissue cache {folder} is a file, not a folder: "
                "no cache this run",
                file=sys.stderr,
            )
            args.no_cache = True
            return None
        args._cache = ComplianceCache(folder)
    return args._cache


def _build_model(scenario: Any, args: argparse.Namespace, share: Any = None) -> Any:
    """The scenario's tissue model, its compliance read from the cache when there is one."""
    from needlesteer.tissue import MeshError
    from needlesteer.tissue.model import TissueModel

    cache = _cache(args)
    try:
        model = TissueModel.from_scenario(scenario, share=share, cache=cache)
    except MeshError as exc:
        raise _InputError(str(exc)) from None
    _warn_cache(cache)
    return model


def _keep_cache(args: argparse.Namespace, *models: Any) -> None:
    """Write the models' compliance back to the cache (when they added columns)."""
    cache = _cache(args)
    if cache is None:
        return
    for model in models:
        if model is not None:
            cache.store(model.fingerprint, model.compliance)
    _warn_cache(cache)


def _warn_cache(cache: Any) -> None:
    if cache is not None:
        for line in cache.warnings:
            print(f"needlesteer: warning: {line}", file=sys.stderr)
        cache.warnings.clear()


def _fmt(values: Any, digits: int = 2) -> str:
    return ", ".join(f"{v:.{digits}f}" for v in np.asarray(values, dtype=float))


def _cmd_plan(args: argparse.Namespace) -> int:
    scenario = _load(args.scenario)
    if args.aim is not None:
        scenario = replace(scenario, planner=replace(scenario.planner, aim=args.aim))
    if (args.world is not None or args.perturb is not None) and not args.execute:
        raise _InputError("--world and --perturb say where to execute the plan: add --execute")
    world, world_info = _world(scenario, args)  # a bad world fails before the planning
    names = ["plan.json", *_figures(args, "plan.png")]
    if args.execute:
        names += [*_SIMULATION_FILES, *_figures(args, *_SIMULATION_FIGURES)]
    _prepare_out(args, names)
    bar = Progress("plan")
    problem = PlanningProblem.from_scenario(scenario)
    predictor: Any
    base_depths = None
    model: Any = None
    if args.planner == "dynamic":
        from needlesteer.planning.rolling import bound_by_insertion, plan_dynamic
        from needlesteer.planning.tissue_predictor import TissuePredictor, base_for_tip_arc

        bar.phase("building the tissue model")
        model = _build_model(scenario, args)
        bar.phase("planning in the tissue model")
        result = plan_dynamic(
            scenario,
            model=model,
            n_segments=args.segments,
            candidates=args.candidates,
            full_insertion_clearance=False,
        )
        # the timeline: the chosen plan inserted in full in the tissue model, finely; the
        # same insertion bounds the clearances the plan reports
        predictor = TissuePredictor(scenario, model)
        result = bound_by_insertion(result, problem, predictor)
        base_depths = base_for_tip_arc(model, result.insertion_depths_mm)
    else:
        bar.phase("planning")
        result = plan_static(scenario, n_segments=args.segments, candidates=args.candidates)
        predictor = StaticPredictor(problem.target_mm, scenario.obstacle_positions_mm)
    bar.phase("the plan's timeline")
    tl = timeline(
        problem.T_world_start,
        result.rotations_rad,
        result.lengths_mm,
        problem.kappa,
        predictor,
        scenario.cost,
        problem.needle_radius_mm,
        problem.obstacle_radii_mm,
        speed_mm_s=scenario.insertion.speed_mm_s,
        pause_s=scenario.insertion.pause_after_rotation_s,
        rate_hz=scenario.insertion.camera_rate_hz,
    )
    content = plan_to_dict(scenario, result, tl, base_depths)
    plan_path = args.out / "plan.json"
    write_plan(plan_path, content)
    written = [str(plan_path)]
    if not args.no_figure:
        from needlesteer.plot import plan_figure

        bar.phase("drawing plan.png")
        plan_figure(scenario, result, args.out / "plan.png", timeline=tl)
        written.append(str(args.out / "plan.png"))
    bar.close()
    if args.format == "json":
        summary = {k: v for k, v in content.items() if k != "timeline"}
        summary["files"] = written
        print(json.dumps(summary, indent=1, allow_nan=False))
    else:
        print(f"scenario      {scenario.name}")
        print(f"planner       {result.planner}")
        print(f"status        {result.status}" + (f": {result.reason}" if result.reason else ""))
        print(
            f"segments      {result.n_segments} (tried "
            f"{', '.join(map(str, result.segment_counts_tried))})"
        )
        print(f"rotations     [{_fmt(np.degrees(result.rotations_rad))}] deg (relative turns)")
        print(f"bevel         [{_fmt(np.degrees(result.bevel_rad))}] deg (absolute)")
        if base_depths is None:
            print(f"depths        [{_fmt(result.insertion_depths_mm)}] mm (cumulative)")
        else:
            print(
                f"depths        [{_fmt(base_depths)}] mm of base travel (cumulative; tip arc "
                f"[{_fmt(result.insertion_depths_mm)}] mm)"
            )
        print(f"tip           [{_fmt(result.tip_final_mm, 3)}] mm")
        print(
            f"target error  {result.target_error_mm:.3f} mm "
            f"(tolerance {scenario.tolerance_mm:g} mm)"
        )
        clear = "  ".join(f"{k} {v:.2f}" for k, v in result.clearance_mm.items())
        print(f"clearance     {clear} mm (needle axis to marker centre)")
        print(f"wrote         {', '.join(written)}")
    if args.execute:
        base = result.insertion_depths_mm if base_depths is None else base_depths
        lengths = np.diff(np.asarray(base), prepend=0.0).tolist()
        same = world_info is None and args.planner == "dynamic"
        _execute(
            world,
            np.degrees(result.rotations_rad).tolist(),
            lengths,
            args,
            model=model if same else None,
            world_info=world_info,
        )
    _keep_cache(args, model)
    return EXIT_OK if result.status == "reached" else EXIT_RESULT


def _cmd_evaluate(args: argparse.Namespace) -> int:
    scenario = _load(args.scenario)
    lengths = np.asarray(args.lengths_mm, dtype=np.float64)
    if args.rotations_deg is not None:
        rotations = np.radians(args.rotations_deg)
        given = "--rotations-deg"
    else:
        bevel = np.radians(args.bevel_deg)
        rotations = np.diff(bevel, prepend=0.0)
        given = "--bevel-deg"
    if len(rotations) != len(lengths):
        raise _InputError(
            f"{given} has {len(rotations)} values but --lengths-mm has "
            f"{len(lengths)}: give one angle per segment"
        )
    if np.any(lengths <= 0):
        raise _InputError(
            f"--lengths-mm {args.lengths_mm} is not allowed: every length must be > 0 mm"
        )
    if len(lengths) > MAX_SEGMENTS:
        raise _InputError(
            f"--lengths-mm has {len(lengths)} segments: at most {MAX_SEGMENTS} are allowed"
        )
    if lengths.sum() > scenario.needle.length_mm:
        raise _InputError(
            f"--lengths-mm adds up to {lengths.sum():g} mm, more than the needle's "
            f"{scenario.needle.length_mm:g} mm"
        )
    problem = PlanningProblem.from_scenario(scenario)
    predictor = StaticPredictor(problem.target_mm, scenario.obstacle_positions_mm)
    ev = evaluate_plan(problem, predictor, rotations, lengths)
    clearance, method = plan_clearance(problem, predictor, rotations, lengths)  # a lower bound
    out = {
        "scenario": scenario.name,
        "rotations_deg": [round(float(v), 6) for v in np.degrees(rotations)],
        "bevel_deg": [round(float(v), 6) for v in np.degrees(wrap_angle(np.cumsum(rotations)))],
        "segment_lengths_mm": [round(float(v), 6) for v in lengths],
        "tip_final_mm": [round(float(v), 6) for v in ev.tip_mm],
        "target_error_mm": round(ev.residual_mm, 6),
        "clearance_mm": {
            n: round(float(c), 6) for n, c in zip(problem.obstacle_names, clearance, strict=True)
        },
        "clearance_method": method,
        "cost": round(ev.cost, 6) if math.isfinite(ev.cost) else None,
        "cost_status": "ok" if math.isfinite(ev.cost) else "collision",
    }
    if args.format == "json":
        print(json.dumps(out, indent=1, allow_nan=False))
    else:
        print(f"tip           [{_fmt(ev.tip_mm, 3)}] mm")
        print(f"target error  {ev.residual_mm:.3f} mm")
        print(
            "clearance     "
            + "  ".join(f"{k} {v:.2f}" for k, v in out["clearance_mm"].items())
            + " mm"
        )
        print(f"cost          {out['cost'] if out['cost'] is not None else 'collision'}")
    reached = ev.residual_mm <= scenario.tolerance_mm and math.isfinite(ev.cost)
    return EXIT_OK if reached else EXIT_RESULT


def _intervals(values: np.ndarray, ok: np.ndarray) -> list[tuple[float, float]]:
    """Runs of consecutive True in ``ok`` as (first, last) values."""
    runs: list[tuple[float, float]] = []
    start = None
    for i, flag in enumerate(ok):
        if flag and start is None:
            start = i
        if start is not None and (not flag or i == len(ok) - 1):
            end = i if flag else i - 1
            runs.append((float(values[start]), float(values[end])))
            start = None
    return runs


def _dead_zone(kappa: float, lengths: Any, axial_mm: float) -> float | None:
    """The dead zone's first-order offset at a depth, or None where first order is wrong
    (the path turns by more than 0.5 rad)."""
    if kappa <= 0 or axial_mm <= 0:
        return 0.0
    if kappa * axial_mm > 0.5:
        return None
    return round(dead_zone_offset_mm(kappa, lengths, axial_mm), 6)


def _cmd_reach(args: argparse.Namespace) -> int:
    scenario = _load(args.scenario)
    if args.point is not None and len(args.point) != 3:
        raise _InputError(f"--point {args.point} is not allowed: give x,y,z in mm")
    if not (math.isfinite(args.spacing_mm) and 0.01 <= args.spacing_mm <= 10.0):
        raise _InputError(f"--spacing-mm {args.spacing_mm} is not allowed: must be 0.01..10 mm")
    point = np.asarray(args.point if args.point is not None else scenario.target.position_mm)
    if not scenario.tissue.contains(point):
        raise _InputError(
            f"--point {point.tolist()} is outside the tissue "
            f"(0..{list(scenario.tissue.size_mm)} mm)"
        )
    kappa = scenario.needle.curvature_per_mm
    lengths = scenario.insertion.segment_lengths_mm
    r = reachability(
        scenario.entry.pose(),
        point,
        kappa,
        lengths,
        scenario.needle.length_mm,
        scenario.tolerance_mm,
    )
    # entry points along the face, in the insertion plane (direction, bevel-0 direction)
    start = np.asarray(scenario.entry.start_mm)
    across = np.asarray(scenario.entry.bevel_zero_direction)
    size = np.asarray(scenario.tissue.size_mm)
    axis = int(np.argmax(np.abs(across)))
    coords = np.arange(0.0, size[axis] + 1e-9, args.spacing_mm)
    candidates = np.repeat(start[None, :], len(coords), axis=0)
    candidates[:, axis] = coords
    ok, _ = insertion_points(
        point,
        candidates,
        scenario.entry.direction,
        across,
        kappa,
        lengths,
        scenario.needle.length_mm,
        scenario.tolerance_mm,
    )
    coord = candidates[:, axis]
    runs = _intervals(coord, ok)
    out = {
        "scenario": scenario.name,
        "point_mm": [round(float(v), 6) for v in point],
        "reachable": r.reachable,
        "residual_mm": round(r.residual_mm, 6),
        "reason": r.reason,
        "axial_mm": round(r.axial_mm, 6),
        "radial_mm": round(r.radial_mm, 6),
        "dead_zone_offset_mm": _dead_zone(kappa, lengths, r.axial_mm),
        "entry_axis": "xyz"[axis],
        "reachable_entry_intervals_mm": [[round(a, 6), round(b, 6)] for a, b in runs],
    }
    if args.format == "json":
        print(json.dumps(out, indent=1, allow_nan=False))
    else:
        verdict = "reachable" if r.reachable else f"not reachable: {r.reason}"
        print(f"point         [{_fmt(point, 2)}] mm, {verdict}")
        print(
            f"from entry    {r.axial_mm:.2f} mm deep, {r.radial_mm:.3f} mm off the axis; "
            + (
                f"dead zone below {out['dead_zone_offset_mm']:.3f} mm"
                if out["dead_zone_offset_mm"] is not None
                else "dead zone not estimated (its first-order estimate needs a path that "
                "turns less than 0.5 rad)"
            )
        )
        spans = ", ".join(f"{a:.2f}..{b:.2f}" for a, b in runs) or "none"
        print(f"entry points  {out['entry_axis']} in {spans} mm (spacing {args.spacing_mm:g} mm)")
    return EXIT_OK if r.reachable else EXIT_RESULT


def _plan_and_world(args: argparse.Namespace) -> tuple[Any, list[float], list[float], Any]:
    """A --plan file read as a contract, and the scenario it executes in.

    That is the scenario the plan carries, unless the user names another: one that differs
    where it matters is refused unless --another-world says so.
    """
    from needlesteer.plan_file import PlanFileError, read_plan
    from needlesteer.scenario import scenario_differences, scenario_digest

    try:
        pf = read_plan(args.plan)
    except PlanFileError as exc:
        raise _InputError(*(f"--plan {line}" for line in exc.problems)) from None
    if pf.status != "reached" and not args.allow_unreached:
        why = f" ({pf.reason})" if pf.reason else ""
        raise _InputError(
            f"--plan {args.plan}: status = {pf.status!r}{why}: the plan does not reach its "
            "target; pass --allow-unreached to execute it anyway"
        )
    info: dict[str, Any] = {"planned_in": pf.scenario.name, "plan_sha256": pf.scenario_sha256}
    scenario = pf.scenario
    if args.scenario is not None:
        named = _load(args.scenario)
        differs = scenario_differences(pf.scenario, named)
        if differs and not args.another_world:
            more = f"; and {len(differs) - 3} more" if len(differs) > 3 else ""
            raise _InputError(
                f"{args.scenario} is not the world --plan {args.plan} was planned in "
                f"({'; '.join(differs[:3])}{more}): leave the scenario out to execute the "
                "plan where it was planned, or pass --another-world"
            )
        if differs:
            info |= {"kind": "another scenario", "file": args.scenario, "differs": differs}
            print(
                f"needlesteer: warning: executing the plan in {args.scenario}, not in the "
                f"world it was planned in ({len(differs)} field(s) differ)",
                file=sys.stderr,
            )
        scenario = named
    elif args.another_world and args.world is None:
        raise _InputError(
            "--another-world needs the other world: a scenario to execute the plan in, or a "
            "--world overlay"
        )
    info["executed_sha256"] = scenario_digest(scenario)
    return scenario, list(pf.rotations_deg), list(pf.base_lengths_mm), info


def _check_path_in_tissue(scenario: Any, rotations: np.ndarray, lengths: np.ndarray) -> None:
    """The plan's path (at most its base travel of arc) must stay in the tissue block."""
    from needlesteer.kinematics import positions_at_depths

    total = float(lengths.sum())
    depths = np.append(np.arange(0.0, total, 0.5), total)
    pts = positions_at_depths(
        scenario.entry.pose(), rotations, lengths, scenario.needle.curvature_per_mm, depths
    )
    size = np.asarray(scenario.tissue.size_mm)
    out = np.flatnonzero(np.any((pts < -1e-9) | (pts > size + 1e-9), axis=1))
    if len(out):
        i = int(out[0])
        raise _InputError(
            f"the plan leaves the tissue: after {depths[i]:.4g} mm the tip would "
            f"be at [{_fmt(pts[i], 2)}] mm, outside 0..{size.tolist()} mm"
        )


def _cmd_simulate(args: argparse.Namespace) -> int:
    plan_info: dict[str, Any] | None = None
    if args.plan is not None:
        if args.depths_mm is not None or args.lengths_mm is not None:
            raise _InputError(
                "--plan gives the insertion depths: do not add --depths-mm or --lengths-mm"
            )
        scenario, rotations_deg, lengths, plan_info = _plan_and_world(args)
        given = "--plan"
    else:
        if args.another_world:
            raise _InputError("--another-world is about a --plan file: add --plan or leave it out")
        if args.allow_unreached:
            raise _InputError("--allow-unreached is about a --plan file: add --plan")
        scenario = _load(args.scenario or DEFAULT_SCENARIO)
        if args.rotations_deg is not None:
            rotations_deg, given = list(args.rotations_deg), "--rotations-deg"
        else:
            bevel = np.asarray(args.bevel_deg, dtype=float)
            rotations_deg, given = np.diff(bevel, prepend=0.0).tolist(), "--bevel-deg"
        if args.depths_mm is not None:
            lengths = np.diff(np.asarray(args.depths_mm, dtype=float), prepend=0.0).tolist()
        elif args.lengths_mm is not None:
            lengths = list(args.lengths_mm)
        else:
            raise _InputError(
                f"{given} needs the insertion: add --depths-mm (cumulative) or "
                "--lengths-mm (per segment)"
            )
    if len(rotations_deg) != len(lengths):
        raise _InputError(
            f"{given} has {len(rotations_deg)} angles but the insertion has "
            f"{len(lengths)} segments: give one angle per segment"
        )
    if len(lengths) > MAX_SEGMENTS:
        raise _InputError(
            f"{given} has {len(lengths)} segments: at most {MAX_SEGMENTS} are allowed "
            "(the planner's limit; each adds a rotation pause to the simulation)"
        )
    if any(v <= 0 for v in lengths):
        raise _InputError(
            f"the segment base travel {[round(v, 6) for v in lengths]} mm is not "
            "allowed: every segment must advance (> 0 mm; depths must increase)"
        )
    total = float(sum(lengths))
    if total > scenario.needle.length_mm:
        raise _InputError(
            f"the plan inserts {total:g} mm, more than needle.length_mm = "
            f"{scenario.needle.length_mm:g} mm"
        )
    if total > max(scenario.tissue.size_mm) * 2:
        raise _InputError(
            f"the plan inserts {total:g} mm, far beyond the tissue "
            f"({list(scenario.tissue.size_mm)} mm)"
        )
    _check_path_in_tissue(scenario, np.radians(rotations_deg), np.asarray(lengths))
    world, world_info = _world(scenario, args)
    if plan_info is not None:  # the world's kind: the plan's own, another scenario, a draw
        from needlesteer.scenario import scenario_digest

        world_info = {"kind": "planned", **plan_info, **(world_info or {})}
        world_info["executed_sha256"] = scenario_digest(world)
    _prepare_out(args, [*_SIMULATION_FILES, *_figures(args, *_SIMULATION_FIGURES)])
    _execute(world, rotations_deg, lengths, args, world_info=world_info)
    return EXIT_OK


# what a --world overlay may not change without --another-world: where things are
_WHERE_THINGS_ARE = ("entry.", "target.", "obstacles", "tissue.size_mm", "regions", "mesh.")


def _world(scenario: Any, args: argparse.Namespace) -> tuple[Any, dict[str, Any] | None]:
    """The world a plan is executed in: the scenario, a --world overlay or a --perturb draw."""
    if getattr(args, "world", None) is not None:
        from needlesteer.scenario import scenario_differences
        from needlesteer.world import world_from_file

        try:
            world = world_from_file(scenario, args.world)
        except ScenarioError as exc:
            raise _InputError(*exc.problems) from None
        differs = scenario_differences(scenario, world)
        moved = [d for d in differs if d.startswith(_WHERE_THINGS_ARE)]
        a_plan = args.command == "plan" or getattr(args, "plan", None) is not None
        if moved and a_plan and not getattr(args, "another_world", False):
            more = f"; and {len(moved) - 3} more" if len(moved) > 3 else ""
            raise _InputError(
                f"--world {args.world} moves what the plan was planned around "
                f"({'; '.join(moved[:3])}{more}): a world differs in its physics (needle, "
                "tissue, interaction); pass --another-world to execute it there anyway"
            )
        return world, {"kind": "file", "file": str(args.world), "differs": differs}
    if args.command in ("plan", "simulate") and args.perturb is None and args.seed is not None:
        raise _InputError(
            f"--seed {args.seed} seeds the --perturb draw: add --perturb F, or leave --seed out"
        )
    if getattr(args, "perturb", None) is not None:
        from needlesteer.world import perturbed_world

        if not 0.0 <= args.perturb < 1.0:
            raise _InputError(
                f"--perturb {args.perturb:g} is not allowed: a fraction 0 <= f < 1 (0.3: "
                "each parameter within +-30 %)"
            )
        seed = 0 if args.seed is None else args.seed
        rng = np.random.default_rng(seed)
        world, factors = perturbed_world(scenario, args.perturb, rng)
        return world, {
            "kind": "perturbed",
            "fraction": args.perturb,
            "seed": seed,
            "factors": {k: round(v, 6) for k, v in factors.items()},
        }
    return scenario, None


def _execute(
    scenario: Any,
    rotations_deg: list[float],
    lengths: list[float],
    args: argparse.Namespace,
    model: Any = None,
    world_info: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Insert a plan (turns, base travel per segment) into a scenario's tissue; write files."""
    from needlesteer.simulate import insertion_samples, simulate_in_tissue
    from needlesteer.simulation_file import (
        simulation_to_dict,
        write_markers_csv,
        write_simulation,
        write_vtu,
    )

    retract = getattr(args, "retract", False)
    steps = len(insertion_samples(scenario, np.asarray(lengths), retract)[0])
    if steps > MAX_SIMULATION_STEPS:
        ins = scenario.insertion
        raise _InputError(
            f"the insertion would take {steps} model steps (insertion.speed_mm_s = "
            f"{ins.speed_mm_s:g}, camera_rate_hz = {ins.camera_rate_hz:g}, "
            f"pause_after_rotation_s = {ins.pause_after_rotation_s:g}), more than "
            f"{MAX_SIMULATION_STEPS}: insert faster, sample slower or pause shorter"
        )
    with Progress("simulate") as bar:
        if model is None:
            bar.phase("building the tissue model")
            model = _build_model(scenario, args)
        run = simulate_in_tissue(
            scenario,
            np.radians(rotations_deg),
            np.asarray(lengths),
            model,
            progress=lambda done, total: bar.update(done, total=total),
            retract=retract,
        )
    _keep_cache(args, model)
    content = simulation_to_dict(scenario, run, rotations_deg, model.elastic.n_dofs, world_info)
    for warning in content["warnings"]:
        print(f"needlesteer: warning: {warning}", file=sys.stderr)
    out = args.out
    write_markers_csv(out / "markers.csv", run)
    write_simulation(out / "simulation.json", content)
    u = model.field(run.load_dofs, run.load)
    vertex_u = model.vertex_displacements(u)
    write_vtu(out / "field.vtu", model.mesh.p.T, model.mesh.t.T, vertex_u)
    written = [str(out / n) for n in ("markers.csv", "simulation.json", "field.vtu")]
    if not args.no_figure:
        from needlesteer.plot import field_figure, markers_figure

        markers_figure(run, out / "markers.png")
        field_figure(
            model.mesh.p.T,
            model.mesh.t.T,
            vertex_u,
            run.markers_mm[-1],
            run.marker_names,
            run.tip_mm,
            out / "field.png",
        )
        written += [str(out / "markers.png"), str(out / "field.png")]
    if args.format == "json":
        print(json.dumps({**content, "files": written}, indent=1, allow_nan=False))
        return content
    kind = None if world_info is None else world_info["kind"]
    where = {
        None: "its own model",
        "planned": "the world the plan was planned in",
        "another scenario": "ANOTHER world than the plan was planned in",
        "file": "a --world overlay",
        "perturbed": "a perturbed world",
    }[kind]
    print(f"executed in   {scenario.name}, {where} (tissue model, {model.elastic.n_dofs} dofs)")
    if world_info is not None and "factors" in world_info:
        factors = ", ".join(f"{k} x{v:.3f}" for k, v in world_info["factors"].items())
        print(f"world         {factors} (seed {world_info['seed']})")
    print(
        f"base travel   {content['base_travel_mm']:.2f} mm; tip arc {content['tip_arc_mm']:.2f} mm"
    )
    print(f"tip           [{_fmt(run.tip_mm[-1], 3)}] mm")
    for name, m in content["markers"].items():
        md = m["max_displacement_mm"]
        print(
            f"{name:13s} final [{_fmt(m['final_mm'][:2])}] mm, max |dx| {md['x']:.2f} "
            f"|dy| {md['y']:.2f} mm"
        )
    ex = content["executed"]
    clear = "  ".join(f"{k} {v:.2f}" for k, v in ex["clearance_mm"].items())
    print(f"when the tip stops: target error {ex['target_error_mm']:.3f} mm; clearance {clear} mm")
    print(f"wrote         {', '.join(written)}")
    return content


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from needlesteer.calibrate import (
        PARAMETERS,
        calibrate,
        missing_uncertainty,
        uncertainty_stated,
    )
    from needlesteer.calibration_file import calibration_to_dict, write_calibration
    from needlesteer.observations import ObservationError, load_observations
    from needlesteer.scenario import save_scenario
    from needlesteer.tissue import MeshError

    recordings = []
    problems: list[str] = []
    for name in args.observations:
        try:
            recordings.append(load_observations(name))
        except ObservationError as exc:
            problems += exc.problems
    if problems:
        raise _InputError(*problems)
    scenario = _load(args.scenario or recordings[0].scenario or DEFAULT_SCENARIO)
    fit = [v.strip() for v in args.fit.split(",") if v.strip()]
    unknown = [v for v in fit if v not in PARAMETERS]
    if unknown or not fit:
        raise _InputError(
            f"--fit {args.fit!r}: unknown parameter {', '.join(unknown) or '(none)'} "
            f"(allowed: {', '.join(PARAMETERS)})"
        )
    markers = (scenario.target.name, *(o.name for o in scenario.obstacles))
    for obs in recordings:
        problems += obs.check_against(markers, scenario.needle.length_mm, scenario.tissue.size_mm)
        problem = missing_uncertainty(obs)
        problems += [problem] if problem else []
    if len({uncertainty_stated(obs) for obs in recordings}) > 1:
        problems.append(
            "some recordings state their uncertainty ([uncertainty] sigma_mm) and others "
            "do not: state it in all of them"
        )
    n_values = sum(obs.n_values for obs in recordings)
    if n_values <= len(fit):
        problems.append(
            f"{' + '.join(o.name for o in recordings)} has {n_values} measured coordinates: "
            f"fitting {len(fit)} parameters needs more"
        )
    for name in fit:
        p = PARAMETERS[name]
        v = p.get(scenario)
        if not p.lower <= v <= p.upper:
            problems.append(
                f"{p.field} = {v:g} is outside the range the fit allows "
                f"({p.lower:g}..{p.upper:g}): start from a value inside it"
            )
    if problems:
        raise _InputError(*problems)
    for obs in recordings:
        _check_path_in_tissue(scenario, obs.rotations_rad, obs.base_lengths_mm)
    _prepare_out(args, ["calibrated.toml", "calibration.json", *_figures(args, "calibration.png")])
    with Progress("calibrate", unit="simulation") as bar:
        try:
            cal = calibrate(
                scenario,
                recordings,
                fit,
                progress=lambda done, chi2: bar.update(done, f"misfit {chi2:.4g}"),
                max_evaluations=args.max_evaluations,
                cache=_cache(args),
            )
        except MeshError as exc:
            raise _InputError(str(exc)) from None
    content = calibration_to_dict(cal, scenario.name)
    for warning in content["warnings"]:
        print(f"needlesteer: warning: {warning}", file=sys.stderr)
    out = args.out
    save_scenario(cal.calibrated, out / "calibrated.toml")
    write_calibration(out / "calibration.json", content)
    written = [str(out / "calibrated.toml"), str(out / "calibration.json")]
    if not args.no_figure:
        from needlesteer.plot import calibration_figure

        calibration_figure(cal, out / "calibration.png")
        written.append(str(out / "calibration.png"))
    if args.format == "json":
        print(json.dumps({**content, "files": written}, indent=1, allow_nan=False))
        return EXIT_OK
    names = " + ".join(o.name for o in recordings)
    print(f"scenario      {scenario.name}; observations {names} ({n_values} values)")
    for name, par in content["parameters"].items():
        err = "undetermined" if par["std_error"] is None else f"+- {par['std_error']:.3g}"
        print(f"{name:13s} {par['start']:.6g} -> {par['value']:.6g} {err} {par['unit']}")
    print(
        f"misfit        chi2 {cal.chi2:.4g} on {cal.dof} degrees of freedom "
        f"({'stated' if cal.sigma_known else 'no stated'} uncertainty); "
        f"{cal.evaluations * len(recordings)} simulations"
    )
    for obs, b, a in zip(recordings, cal.before, cal.after, strict=True):
        before, after = b.rms_by_marker(), a.rms_by_marker()
        for name in before:
            label = f"{obs.name}: {name}" if len(recordings) > 1 else name
            print(f"{label:13s} rms residual {before[name]:.3f} -> {after[name]:.3f} mm")
    print(f"identifiable  {'yes' if cal.identifiable else 'no (see the warnings)'}")
    print(f"wrote         {', '.join(written)}")
    return EXIT_OK


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from needlesteer.output import write_json_atomic, write_text_atomic
    from needlesteer.plan_file import finite_or_none
    from needlesteer.reproduce import PAPER, reproduce_paper, reproduction_markdown
    from needlesteer.simulation_file import write_markers_csv

    names = ["reproduction.md", "reproduction.json", "markers-3rotation.csv"]
    names += ["markers-4rotation.csv"]
    for n in (3, 4):
        names += _figures(args, *(f"{k}-{n}.png" for k in ("fan", "markers", "paths")))
    _prepare_out(args, names)

    with Progress("reproduce") as bar:
        rep = reproduce_paper(
            draws=args.draws,
            seed=args.seed,
            aim=args.aim or "exact",
            progress=bar.phase,
            cache=_cache(args),
        )
    _warn_cache(_cache(args))
    out = args.out

    def clean(v: Any) -> Any:
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, list | tuple):
            return [clean(x) for x in v]
        if isinstance(v, float):
            return finite_or_none(v)
        return v

    write_json_atomic(out / "reproduction.json", clean(rep.summary))
    write_text_atomic(out / "reproduction.md", reproduction_markdown(rep))
    written = [str(out / "reproduction.md"), str(out / "reproduction.json")]
    for name, n in (("paper-phantom", 3), ("paper-phantom-4seg", 4)):
        path = out / f"markers-{n}rotation.csv"  # the paper's plan in our model
        write_markers_csv(path, rep.paper_plans[name]["absolute bevel angles"].run)
        written.append(str(path))
    if not args.no_figure:
        from needlesteer.plot import markers_figure, paths_figure, plan_figure

        for name, n in (("paper-phantom", 3), ("paper-phantom-4seg", 4)):
            s = rep.scenarios[name]
            plan_figure(s, rep.plans[name], out / f"fan-{n}.png")
            markers_figure(
                rep.paper_plans[name]["absolute bevel angles"].run, out / f"markers-{n}.png"
            )
            paths_figure(
                s,
                rep.plans[name],
                rep.own[name].run,
                [e.run for e in rep.perturbed[name]],
                out / f"paths-{n}.png",
            )
            written += [str(out / f"{k}-{n}.png") for k in ("fan", "markers", "paths")]
    for name in PAPER:
        s = rep.summary[name]
        own = s["executed_own_model"]
        pert = s["executed_perturbed"]["target_error_mm"]
        line = (
            f"{name:20s} ours: bevel [{_fmt(s['plan']['bevel_deg'])}] deg, target error "
            f"{own['target_error_mm']:.3f} mm in our model"
        )
        if pert is not None:
            line += f", median {pert['median']:.3f} mm in {args.draws} perturbed worlds"
        print(line + f"; paper {s['paper']['target_error_mm']:.2f} mm")
    print(f"wrote         {', '.join(written)}")
    return EXIT_OK


def _closed_loop_settings(args: argparse.Namespace, scenario: Any) -> dict[str, Any]:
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
        raise _InputError(*problems)
    # the controller must see the needle before the first rotation point
    ins = scenario.insertion
    first_s = ins.segment_lengths_mm[0] / ins.speed_mm_s
    latency_s = args.latency_frames / args.rate_hz
    if latency_s >= first_s:
        raise _InputError(
            f"--latency-frames {args.latency_frames} at --rate-hz {args.rate_hz:g} is a "
            f"{latency_s:.3g} s delay, not less than the {first_s:.3g} s of the first segment: "
            "the controller would see no frame before it must turn; lower the latency or "
            "raise the rate"
        )
    return {
        "noise_mm": args.noise_mm,
        "rate_hz": args.rate_hz,
        "drop_fraction": args.drop,
        "latency_frames": args.latency_frames,
        "torsion_lag": args.torsion_lag,
        "bevel_error_deg": args.bevel_error_deg,
        "seed": args.seed,
    }


def _print_command(cmd: Any) -> None:
    if cmd.kind == "stop":
        print(f"t={cmd.t_s:7.2f} s  stop at base travel {cmd.at_base_mm:.2f} mm", flush=True)
    else:
        print(
            f"t={cmd.t_s:7.2f} s  rotate {math.degrees(cmd.rotate_rad):+8.2f} deg, "
            f"insert {cmd.insert_mm:.2f} mm"
            + (f"  (decided in {1e3 * cmd.replan_s:.0f} ms)" if cmd.replan_s else ""),
            flush=True,
        )


def _cmd_closed_loop(args: argparse.Namespace) -> int:
    from needlesteer.closed_loop import (
        ClosedLoop,
        NeedleErrors,
        ObservationSettings,
        run_closed_loop,
        run_open_loop,
    )
    from needlesteer.closed_loop_file import (
        closed_loop_summary,
        write_estimates_csv,
        write_summary,
        write_trajectory_csv,
    )
    from needlesteer.planning.rolling import plan_dynamic

    scenario = _load(args.scenario)
    if args.seed is None:  # the closed loop's seed also draws the tracker noise
        args.seed = 0
    settings = _closed_loop_settings(args, scenario)
    if args.observations is not None and (args.world is not None or args.perturb is not None):
        raise _InputError("--observations replays a recording: it takes no --world/--perturb")
    world, world_info = _world(scenario, args)
    recording = _recording(args.observations, scenario) if args.observations else None
    if recording is not None:
        names = ["closed_loop.json"]
    else:
        names = ["trajectory.csv", "estimates.csv", "closed_loop.json"]
        names += _figures(args, "closed_loop.png") + (["closed_loop.gif"] if args.animate else [])
    _prepare_out(args, names)
    bar = Progress("closed-loop")
    bar.phase("building the tissue model")
    model = _build_model(scenario, args)
    bar.phase("the open-loop plan")
    plan = plan_dynamic(scenario, model=model)
    bar.close()
    print(f"open-loop plan: {plan.status}, turns [{_fmt(np.degrees(plan.rotations_rad))}] deg")
    if recording is not None:
        loop = ClosedLoop(scenario, model, plan, noise_mm=args.noise_mm, rate_hz=args.rate_hz)
        for cmd in loop.run(recording):
            _print_command(cmd)
        replay: dict[str, Any] = {
            "note": f"replay of {args.observations}: the commands the controller would give",
            "commands": [
                {
                    "kind": c.kind,
                    "t_s": c.t_s,
                    "rotate_deg": math.degrees(c.rotate_rad),
                    "insert_mm": c.insert_mm,
                    "at_base_mm": c.at_base_mm,
                }
                for c in loop.commands
            ],
            "frames": len(loop.estimates),
            "final_estimates": {
                "tip_mm": loop.estimates[-1].tip_mm.round(4).tolist() if loop.estimates else None,
                "params": loop.estimates[-1].needle.to_vector().tolist()
                if loop.estimates
                else None,
            },
        }
        write_summary(args.out / "closed_loop.json", replay)
        print(f"wrote         {args.out / 'closed_loop.json'}")
        _keep_cache(args, model)
        return EXIT_OK
    errors = NeedleErrors(args.torsion_lag, args.bevel_error_deg)
    observation = ObservationSettings(args.rate_hz, args.noise_mm, args.drop, args.latency_frames)
    world_model = _build_model(world, args, share=model)
    run = run_closed_loop(
        scenario,
        world,
        model=model,
        world_model=world_model,
        plan=plan,
        errors=errors,
        observation=observation,
        rng=np.random.default_rng(args.seed),
        on_command=_print_command,
    )
    open_loop = run_open_loop(
        plan, model, world, world_model=world_model, errors=errors, rate_hz=args.rate_hz
    )
    out = args.out
    write_trajectory_csv(out / "trajectory.csv", run)
    write_estimates_csv(out / "estimates.csv", run)
    content = closed_loop_summary(run, open_loop, settings, world_info, scenario)
    write_summary(out / "closed_loop.json", content)
    written = [str(out / n) for n in ("trajectory.csv", "estimates.csv", "closed_loop.json")]
    _keep_cache(args, model)
    if content["status"] == "no frames":
        print(f"needlesteer: {content['reason']}; no figure drawn", file=sys.stderr)
        print(f"wrote         {', '.join(written)}")
        return EXIT_RESULT
    if not args.no_figure:
        from needlesteer.plot import closed_loop_figure

        closed_loop_figure(scenario, run, open_loop, out / "closed_loop.png")
        written.append(str(out / "closed_loop.png"))
    if args.animate:
        from needlesteer.plot import closed_loop_animation

        closed_loop_animation(scenario, run, world_model, out / "closed_loop.gif", open_loop)
        written.append(str(out / "closed_loop.gif"))
    print(
        f"target error  {run.target_error_mm:.3f} mm closed loop, "
        f"{open_loop.target_error_mm:.3f} mm open loop (same world); "
        f"{len(run.replans)} re-plans, worst frame {content['frame_time_ms']['worst']:.1f} ms"
    )
    reason = f": {content['reason']}" if content["reason"] else ""
    print(f"status        {content['status']}{reason}")
    print(f"wrote         {', '.join(written)}")
    return EXIT_OK if content["status"] == "reached" else EXIT_RESULT


def _recording(name: str, scenario: Any) -> list[Any]:
    """Frames of a recorded insertion (tracks with the tip), base travel from its plan."""
    from needlesteer.closed_loop import Frame
    from needlesteer.observations import ObservationError, load_observations
    from needlesteer.simulate import timeline_samples

    try:
        rec = load_observations(name)
    except ObservationError as exc:
        raise _InputError(*exc.problems) from None
    marker = np.asarray(rec.track_marker)
    if not np.any(marker == "tip"):
        raise _InputError(
            f"--observations {name!r}: a replay needs tracks with the tip (t_s, marker, x, y, "
            "z rows with marker 'tip'); this recording has none"
        )
    names = (scenario.target.name, *(o.name for o in scenario.obstacles))
    ins = scenario.insertion
    t_plan, base_plan, moving_plan = timeline_samples(
        np.asarray(rec.base_lengths_mm),
        rec.speed_mm_s or ins.speed_mm_s,
        ins.pause_after_rotation_s
        if rec.pause_after_rotation_s is None
        else rec.pause_after_rotation_s,
        ins.camera_rate_hz,
        pause_sample_s=0.5,
    )
    frames = []
    # the recording keeps the tissue plane (x, y): z is unknown (NaN) to the estimators
    for t in np.unique(rec.track_t_s[marker == "tip"]):
        rows = np.flatnonzero(np.abs(rec.track_t_s - t) < 1e-9)
        xyz = {marker[r]: np.append(rec.track_xy_mm[r], np.nan) for r in rows}
        markers = np.array([xyz.get(n, np.full(3, np.nan)) for n in names])
        base = float(np.interp(t, t_plan, base_plan))
        j = min(int(np.searchsorted(t_plan, t)), len(t_plan) - 1)
        frames.append(Frame(float(t), base, xyz["tip"], markers, bool(moving_plan[j])))
    return frames


def _cmd_scenarios(args: argparse.Namespace) -> int:
    for name in builtin_scenarios():
        print(f"{name:22s} {load_scenario(name).description}")
    return EXIT_OK


_NEGATIVE_LIST = re.compile(r"^-(\d|\.\d)[\d.eE+-]*(,[^,]*)+$")


def _joined_negative_lists(argv: Sequence[str]) -> list[str]:
    """``--bevel-deg -13.25,146.48`` as ``--bevel-deg=-13.25,146.48``: argparse takes a
    value that starts with '-' and is not one plain number for an option.

    >>> _joined_negative_lists(["simulate", "--bevel-deg", "-13.25,146.48", "--no-figure"])
    ['simulate', '--bevel-deg=-13.25,146.48', '--no-figure']
    """
    out: list[str] = []
    for token in argv:
        prev = out[-1] if out else ""
        if _NEGATIVE_LIST.match(token) and prev.startswith("--") and "=" not in prev:
            out[-1] = f"{prev}={token}"
        else:
            out.append(token)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI with ``argv`` (default ``sys.argv[1:]``) and return the exit code."""
    parser = _parser()
    argv = _joined_negative_lists(sys.argv[1:] if argv is None else argv)
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, or a usage error already printed
        return int(exc.code) if isinstance(exc.code, int) else EXIT_INPUT
    commands = {
        "plan": _cmd_plan,
        "evaluate": _cmd_evaluate,
        "reach": _cmd_reach,
        "simulate": _cmd_simulate,
        "calibrate": _cmd_calibrate,
        "reproduce": _cmd_reproduce,
        "closed-loop": _cmd_closed_loop,
        "scenarios": _cmd_scenarios,
    }
    try:
        return commands[args.command](args)
    except _InputError as exc:
        for line in exc.lines:
            print(f"needlesteer: error: {line}", file=sys.stderr)
        return EXIT_INPUT
    except BrokenPipeError:  # stdout closed early (| head): the files are written; be quiet
        with contextlib.suppress(OSError, AttributeError, ValueError):  # no real stdout
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_BROKEN_PIPE
    except OSError as exc:  # a file that cannot be written: a full disk, no permission
        where = f" {exc.filename}" if exc.filename else ""
        print(f"needlesteer: error: cannot write{where}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:  # every file is written whole or not at all: nothing to undo
        print("\nneedlesteer: error: interrupted; no file was left half-written", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
