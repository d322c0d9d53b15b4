"""Where a plan is executed, from the flags: the scenario, a ``--world`` overlay or a
``--perturb`` draw, with the record of it that simulation.json and closed_loop.json keep.

The overlay is read by :func:`needlesteer.world.world_from_file`, the draw made by
:func:`needlesteer.world.perturbed_world`; an overlay that moves what a plan was planned
around (:func:`needlesteer.execute.relocations`) needs ``--another-world``. Cost: one
scenario read and comparison, or one draw.
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from needlesteer.cli.common import InputError
from needlesteer.scenario import Scenario, ScenarioError

__all__ = ["choose_world"]


def choose_world(
    scenario: Scenario, args: argparse.Namespace
) -> tuple[Scenario, dict[str, Any] | None]:
    """The world a plan is executed in: the scenario, a --world overlay or a --perturb draw."""
    if getattr(args, "world", None) is not None:
        return _overlay_world(scenario, args)
    if args.command in ("plan", "simulate") and args.perturb is None and args.seed is not None:
        raise InputError(
            f"--seed {args.seed} seeds the --perturb draw: add --perturb F, or leave --seed out"
        )
    if getattr(args, "perturb", None) is not None:
        return _perturbed_world(scenario, args)
    return scenario, None


def _overlay_world(scenario: Scenario, args: argparse.Namespace) -> tuple[Scenario, dict[str, Any]]:
    """The --world overlay of the scenario, refused if it moves what a plan was planned
    around and --another-world was not given."""
    from needlesteer.execute import relocations
    from needlesteer.scenario import scenario_differences
    from needlesteer.world import world_from_file

    try:
        world = world_from_file(scenario, args.world)
    except ScenarioError as exc:
        raise InputError(*exc.problems) from None
    differs = scenario_differences(scenario, world)
    moved = relocations(differs)
    a_plan = args.command == "plan" or getattr(args, "plan", None) is not None
    if moved and a_plan and not getattr(args, "another_world", False):
        more = f"; and {len(moved) - 3} more" if len(moved) > 3 else ""
        raise InputError(
            f"--world {args.world} moves what the plan was planned around "
            f"({'; '.join(moved[:3])}{more}): a world differs in its physics (needle, "
            "tissue, interaction); pass --another-world to execute it there anyway"
        )
    return world, {"kind": "file", "file": str(args.world), "differs": differs}


def _perturbed_world(
    scenario: Scenario, args: argparse.Namespace
) -> tuple[Scenario, dict[str, Any]]:
    """The --perturb draw (seeded by --seed, default 0) and its factors."""
    from needlesteer.world import perturbed_world

    if not 0.0 <= args.perturb < 1.0:
        raise InputError(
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
