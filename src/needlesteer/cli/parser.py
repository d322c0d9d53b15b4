"""The ``needlesteer`` argument tree: one ``_add_<command>_parser`` function a command.

:func:`build_parser` makes the whole tree; the value types (:func:`int_in`,
:func:`number_list`, :func:`folder`) refuse a bad flag with one line naming it and what is
allowed, and a usage error exits with the input-error code. :func:`join_negative_lists`
lets a list that starts with a minus sign follow its flag. Cost: a few hundred argparse calls.
"""

from __future__ import annotations

import argparse
import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn, get_args

from needlesteer import __version__
from needlesteer.cli.common import DEFAULT_FIT, DEFAULT_SCENARIO, EXIT_INPUT, OutputFormat, Planner
from needlesteer.cli.sampling_args import add_planner_arguments, add_sampling_arguments
from needlesteer.cli.success_args import add_success_arguments
from needlesteer.scenario import AIMS, MAX_SEGMENTS

__all__ = ["build_parser", "float_in", "folder", "int_in", "join_negative_lists", "number_list"]


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_INPUT, f"needlesteer: error: {message} (see '{self.prog} --help')\n")


def _number_in(kind: type, noun: str, lo: float, hi: float, what: str) -> Any:
    """An argparse type: a ``kind`` within lo..hi (finite), or one line naming what is allowed."""

    def parse(text: str) -> Any:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {noun} ({what})") from None
        if not (math.isfinite(value) and lo <= value <= hi):
            shown = [f"{v:g}" if kind is float else str(v) for v in (value, lo, hi)]
            raise argparse.ArgumentTypeError(
                f"{shown[0]} is not allowed: {what} must be {shown[1]}..{shown[2]}"
            )
        return value

    return parse


def int_in(lo: int, hi: int, what: str) -> Any:
    """An argparse type: an integer within lo..hi."""
    return _number_in(int, "an integer", lo, hi, what)


def float_in(lo: float, hi: float, what: str) -> Any:
    """An argparse type: a finite number within lo..hi."""
    return _number_in(float, "a number", lo, hi, what)


def number_list(text: str) -> list[float]:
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


def folder(flag: str) -> Any:
    def parse(text: str) -> Path:
        if not text.strip():
            raise argparse.ArgumentTypeError(f"an empty {flag} is not allowed: name a folder")
        return Path(text)

    return parse


def _add_out_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out",
        type=folder("--out"),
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
        type=folder("--cache"),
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
        type=int_in(0, 2**63 - 1, "a seed"),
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
        choices=list(get_args(Planner)),
        default="dynamic",
        help="dynamic: the candidate fan aiming where the tissue model moves the target and "
        "obstacles (default); static: the fan, the tissue held still (the paper's "
        "'traditional' planner); rrt, ao-rrt: sampling planners on OMPL (shortest: ao-rrt)",
    )
    plan.add_argument(
        "--segments",
        type=int_in(1, MAX_SEGMENTS, "the segment count"),
        help="start from N equal segments instead of the scenario's",
    )
    plan.add_argument(
        "--candidates",
        type=int_in(2, 3600, "M, the candidate fan size"),
        help="M initial angles over the full turn (default: the scenario's, 21)",
    )
    _add_aim_argument(plan, "the scenario's planner.aim, exact")
    _add_out_argument(plan)
    plan.add_argument(
        "--format",
        choices=list(get_args(OutputFormat)),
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
    add_sampling_arguments(plan)
    add_success_arguments(plan)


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
        type=number_list,
        help="relative base turns before each segment, e.g. 0,180,-180",
    )
    angles.add_argument(
        "--bevel-deg",
        type=number_list,
        help="absolute bevel angle of each segment, e.g. 0.20,178.86,-0.24",
    )
    ev.add_argument(
        "--lengths-mm",
        type=number_list,
        required=True,
        help="segment lengths (arc length of the tip), e.g. 34,33,33",
    )
    ev.add_argument("--format", choices=list(get_args(OutputFormat)), default="table")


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
    reach.add_argument("--point", type=number_list, help="x,y,z in mm instead of the target")
    reach.add_argument(
        "--spacing-mm",
        type=float,
        default=0.5,
        help="spacing of the entry points scanned (default 0.5 mm)",
    )
    reach.add_argument("--format", choices=list(get_args(OutputFormat)), default="table")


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
        type=number_list,
        help="relative base turns before each segment, e.g. 0.2,178.66,-179.1",
    )
    src.add_argument(
        "--bevel-deg",
        type=number_list,
        help="absolute bevel angle of each segment, e.g. 0.20,178.86,-0.24",
    )
    travel = sim.add_mutually_exclusive_group()
    travel.add_argument(
        "--depths-mm",
        type=number_list,
        help="cumulative base travel at the end of each segment, e.g. 34,67,100",
    )
    travel.add_argument(
        "--lengths-mm", type=number_list, help="base travel of each segment, e.g. 34,33,33"
    )
    _add_out_argument(sim)
    sim.add_argument("--format", choices=list(get_args(OutputFormat)), default="table")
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
        type=int_in(10, 100_000, "--max-evaluations"),
        default=300,
        help="budget of simulations for the fit (default 300)",
    )
    _add_out_argument(cal)
    cal.add_argument("--format", choices=list(get_args(OutputFormat)), default="table")
    cal.add_argument("--no-figure", action="store_true", help="do not draw calibration.png")
    _add_cache_arguments(cal)


def _add_reproduce_parser(sub: Any) -> None:
    """Arguments of the reproduce command: the paper's experiment."""
    rp = sub.add_parser(
        "reproduce",
        help="reproduce the paper's experiment: plans, executions, Table 3, figures",
        description="Run the paper's 3- and 4-segment experiments (section 4) on the "
        "calibrated phantom: our dynamic (or --planner) plans next to the paper's, executed "
        "in our model "
        "and in perturbed worlds. Writes DIR/reproduction.md, DIR/reproduction.json, the "
        "figures and the marker tracks of the paper's plans in our model.",
    )
    rp.add_argument("what", choices=["paper"], help="what to reproduce")
    _add_out_argument(rp)
    rp.add_argument(
        "--draws",
        type=int_in(0, 1000, "--draws"),
        default=50,
        help="perturbed worlds per experiment (default 50)",
    )
    rp.add_argument(
        "--seed",
        type=int_in(0, 2**63 - 1, "a seed"),
        default=0,
        help="seed of the worlds (default 0)",
    )
    rp.add_argument(
        "--dimension",
        type=int,
        choices=(2, 3),
        default=2,
        help="the tissue model: 2, the plane model (the paper's), or 3, the solid phantom "
        "calibrated in 3D (paper-phantom-3d; each perturbed world builds a 3D model of its "
        "own, about a minute each: use a few --draws) (default 2)",
    )
    _add_aim_argument(rp, "exact, as the paper")
    add_planner_arguments(rp, "the plans")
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
        type=int_in(0, 100, "--latency-frames"),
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
    cl.add_argument(
        "--igtl-port",
        type=int_in(1024, 65535, "--igtl-port"),
        metavar="PORT",
        help="serve OpenIGTLink on localhost:PORT for 3D Slicer: the estimated tip "
        "(NeedleTip), the target (TargetEstimate) and the path still to go (NeedlePlan)",
    )
    add_planner_arguments(cl, "the open-loop plan the controller starts from")
    _add_out_argument(cl)
    cl.add_argument("--animate", action="store_true", help="also write closed_loop.gif")
    cl.add_argument("--no-figure", action="store_true", help="do not draw closed_loop.png")
    _add_cache_arguments(cl)


def build_parser() -> argparse.ArgumentParser:
    """The whole ``needlesteer`` argument tree."""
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
    from needlesteer.cli.cache import add_cache_parser
    from needlesteer.cli.study import add_study_parser

    add_study_parser(sub)
    add_cache_parser(sub)
    return p


_NEGATIVE_LIST = re.compile(r"^-(\d|\.\d)[\d.eE+-]*(,[^,]*)+$")


def join_negative_lists(argv: Sequence[str]) -> list[str]:
    """``--bevel-deg -13.25,146.48`` as ``--bevel-deg=-13.25,146.48``: argparse takes a
    value that starts with '-' and is not one plain number for an option.

    >>> join_negative_lists(["simulate", "--bevel-deg", "-13.25,146.48", "--no-figure"])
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
