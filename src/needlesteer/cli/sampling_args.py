"""``plan``'s and ``reproduce``'s arguments for the sampling planners (``--planner rrt`` and
``ao-rrt``), and ``--duty-cycling`` for every planner.

The sampling flags are refused with the fan's planners (:func:`check_sampling_arguments`):
a flag that would do nothing is a mistake worth saying. Cost: a few argparse calls.
"""

from __future__ import annotations

import argparse
from typing import get_args

from needlesteer.cli.common import InputError, SamplingTissue
from needlesteer.planning.sampling import SamplingSettings

__all__ = [
    "add_planner_arguments",
    "add_sampling_arguments",
    "check_sampling_arguments",
    "sampling_settings",
]

_DEFAULTS = SamplingSettings()
_FLAGS = {
    "planner_seed": "--planner-seed",
    "iterations": "--iterations",
    "time_limit_s": "--time-limit-s",
    "margin_mm": "--margin-mm",
    "tissue": "--tissue",
}


def add_sampling_arguments(plan: argparse.ArgumentParser, tissue: bool = True) -> None:
    """The sampling planners' flags (defaults: :class:`SamplingSettings`); ``--tissue``
    where the command may plan with the tissue held still (``tissue``)."""
    from needlesteer.cli.parser import float_in, int_in  # the parser imports this module

    group = plan.add_argument_group("sampling planners (--planner rrt or ao-rrt)")
    group.add_argument(
        "--planner-seed",
        type=int_in(1, 2**31 - 1, "OMPL's seed"),
        default=None,
        help=f"OMPL's random seed: the same seed gives the same plan (default {_DEFAULTS.seed})",
    )
    group.add_argument(
        "--iterations",
        type=int_in(1, 10**7, "the iteration budget"),
        default=None,
        help=f"the search's budget in RRT iterations (default {_DEFAULTS.iterations}); "
        "ao-rrt spends all of it shortening the plan",
    )
    group.add_argument(
        "--time-limit-s",
        type=float_in(0.01, 86400.0, "the time limit"),
        default=None,
        help=f"a guard on the planning time (default {_DEFAULTS.time_limit_s:g} s); a plan it "
        "cuts short says so and is not reproducible",
    )
    plan.add_argument(
        "--duty-cycling",
        choices=["on", "off"],
        default=None,
        help="on: segments may be spun to any curvature up to the needle's (duty-cycled "
        "spinning; the sampling planners' default); off: every segment at the needle's own "
        "(the fan's default, the paper's)",
    )
    group.add_argument(
        "--margin-mm",
        type=float_in(0.0, 100.0, "the clearance margin"),
        default=None,
        help="clearance kept beyond the needle's and each obstacle's radius (default "
        f"{_DEFAULTS.margin_mm:g} mm)",
    )
    if not tissue:
        return
    group.add_argument(
        "--tissue",
        choices=list(get_args(SamplingTissue)),
        default=None,
        help="model: check and re-aim the plan by its insertion in the tissue model "
        "(default); still: the tissue held still",
    )


def add_planner_arguments(parser: argparse.ArgumentParser, what: str) -> None:
    """``--planner dynamic|rrt|ao-rrt`` of a command that plans in the tissue model, and the
    sampling planners' flags (no ``--tissue``); ``what`` the planner makes."""
    parser.add_argument(
        "--planner",
        choices=["dynamic", "rrt", "ao-rrt"],
        default="dynamic",
        help=f"{what}: dynamic, the paper's rolling fan (default); rrt, ao-rrt: a sampling "
        "planner on OMPL, searched again where the tissue model moves the markers",
    )
    add_sampling_arguments(parser, tissue=False)


def check_sampling_arguments(args: argparse.Namespace) -> None:
    """Refuse the sampling flags with a fan planner; fill in their defaults otherwise
    (``--duty-cycling`` too: on for a sampling planner, off for the fan)."""
    given = [flag for key, flag in _FLAGS.items() if getattr(args, key, None) is not None]
    sampling = args.planner in ("rrt", "ao-rrt")
    if args.duty_cycling is None:
        args.duty_cycling = "on" if sampling else "off"
    if not sampling:
        if given:
            raise InputError(
                f"{', '.join(given)} set(s) the sampling planners: add --planner rrt or "
                f"--planner ao-rrt (--planner {args.planner} is the candidate fan)"
            )
        return
    for key, value in (
        ("planner_seed", _DEFAULTS.seed),
        ("iterations", _DEFAULTS.iterations),
        ("time_limit_s", _DEFAULTS.time_limit_s),
        ("margin_mm", _DEFAULTS.margin_mm),
        ("tissue", "model"),
    ):
        if getattr(args, key, None) is None:
            setattr(args, key, value)


def sampling_settings(args: argparse.Namespace) -> SamplingSettings:
    """The sampling planner's settings from checked arguments
    (:func:`check_sampling_arguments`)."""
    return SamplingSettings(
        planner=args.planner,
        seed=args.planner_seed,
        iterations=args.iterations,
        time_limit_s=args.time_limit_s,
        duty_cycling=args.duty_cycling == "on",
        margin_mm=args.margin_mm,
    )
