"""``plan --robust``: of the robust planner's candidates, the plan likeliest to succeed.

The flags (:func:`add_robust_arguments`: ``--robust``, ``--max-collision P``), the plan
(:func:`plan_robustly`: :func:`needlesteer.robust.plan_robust` in the scenario's tissue
model, over worlds drawn from the distribution the ``--uncertainty-*`` flags or the
scenario's ``[uncertainty]`` table say, seeded by ``--uncertainty-seed``) and
``robust.json`` (:func:`robust_content`: every candidate's predicted probability of
success and of a collision, its mean and nominal target error, which was chosen and by
which objective). Cost: the robust planner's (module docstring of :mod:`needlesteer.robust`).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from needlesteer.cli.common import InputError

if TYPE_CHECKING:
    from needlesteer.robust import RobustPlan
    from needlesteer.scenario import Scenario
    from needlesteer.tissue.model import TissueModel
    from needlesteer.uncertainty import Uncertainty

__all__ = ["ROBUST_FILE", "add_robust_arguments", "check_robust_arguments", "plan_robustly",
           "robust_content"]  # fmt: skip

ROBUST_FILE = "robust.json"
ROBUST_DRAWS = 1000
"""Worlds each candidate's risk is predicted in (common to all candidates)."""


def add_robust_arguments(plan: argparse.ArgumentParser) -> None:
    """The robust planner's flags of ``plan``."""
    from needlesteer.cli.parser import float_in  # the parser imports this module

    group = plan.add_argument_group("robust planning (--robust)")
    group.add_argument(
        "--robust",
        action="store_true",
        help="plan with the dynamic planner's variants and RRT, and keep the plan of the "
        "highest predicted probability of success in worlds drawn from the uncertainty "
        f"(the --uncertainty-* flags); writes {ROBUST_FILE}",
    )
    group.add_argument(
        "--max-collision",
        type=float_in(0.0, 1.0, "--max-collision"),
        metavar="P",
        help="with --robust: of the plans whose probability of a collision is at most P, "
        "the most accurate (a chance constraint) instead of the likeliest to succeed",
    )


def check_robust_arguments(args: argparse.Namespace) -> None:
    """Refuse ``--max-collision`` without ``--robust``, and ``--robust`` with another
    planner than the dynamic one (it makes its own candidates)."""
    if args.max_collision is not None and not args.robust:
        raise InputError("--max-collision is the robust planner's chance constraint: add --robust")
    if args.robust and args.planner != "dynamic":
        raise InputError(
            f"--robust with --planner {args.planner}: the robust planner makes its own "
            "candidates (the dynamic planner's variants and rrt); drop --planner"
        )


def plan_robustly(
    scenario: Scenario,
    model: TissueModel,
    uncertainty: Uncertainty,
    args: argparse.Namespace,
    progress: Callable[[int, int, str], None] | None = None,
) -> RobustPlan:
    """The robust plan the flags ask for (``progress`` as :func:`plan_robust` calls it)."""
    from needlesteer.robust import plan_robust

    seed = 0 if args.uncertainty_seed is None else args.uncertainty_seed
    chance = args.max_collision is not None
    return plan_robust(
        scenario,
        model,
        uncertainty,
        draws=ROBUST_DRAWS,
        seed=seed,
        objective="chance" if chance else "success",
        max_collision=args.max_collision if chance else 0.01,
        progress=progress,
    )


def robust_content(robust: RobustPlan, args: argparse.Namespace) -> dict[str, Any]:
    """robust.json: the objective, the chosen candidate, every candidate's risk."""
    from needlesteer.json_values import finite_or_none

    return {
        "objective": robust.objective,
        "max_collision": args.max_collision,
        "draws": ROBUST_DRAWS,
        "seed": 0 if args.uncertainty_seed is None else args.uncertainty_seed,
        "chosen": robust.chosen,
        "candidates": [
            {
                "name": c.name,
                "success": c.success,
                "collision": c.collision,
                "mean_error_mm": finite_or_none(c.mean_error_mm),
                "nominal_error_mm": finite_or_none(c.nominal_error_mm),
                "status": c.plan.status,
                "rotations_deg": [round(float(v), 6) for v in np.degrees(c.plan.rotations_rad)],
                "lengths_mm": [round(float(v), 6) for v in c.plan.lengths_mm],
                "duty_cycle": [round(float(v), 6) for v in c.plan.duty_cycles],
            }
            for c in robust.candidates
        ],
    }
