"""``needlesteer simulate``: insert a plan into the tissue model and write what happened.

The plan comes from a ``--plan`` file (read as a contract by
:func:`needlesteer.io.plan_file.read_plan`, executed in the scenario it carries unless
another is named) or from the flags (turns or bevel angles, depths or lengths). It is
checked (:mod:`needlesteer.execute`), inserted by
:func:`needlesteer.simulate.simulate_in_tissue`, and written as markers.csv,
simulation.json, field.vtu and the figures (:func:`execute_and_write`, which ``plan
--execute`` uses too). Cost: one tissue simulation (one model step a sample) and one
sparse solve for the field.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

import numpy as np

from needlesteer.cli.common import (
    DEFAULT_SCENARIO,
    EXIT_OK,
    SIMULATION_FIGURES,
    SIMULATION_FILES,
    InputError,
    build_model,
    figures,
    input_error,
    keep_cache,
    load,
    prepare_out,
    warn,
)
from needlesteer.cli.report import print_json, print_simulation
from needlesteer.cli.worlds import choose_world
from needlesteer.execute import ExecutionError, check_path_in_tissue, check_step_budget
from needlesteer.progress import Progress
from needlesteer.scenario import MAX_SEGMENTS, Scenario

__all__ = ["cmd_simulate", "execute_and_write"]


def _plan_and_world(args: argparse.Namespace) -> tuple[Any, list[float], list[float], Any]:
    """A --plan file read as a contract, and the scenario it executes in.

    That is the scenario the plan carries, unless the user names another: one that differs
    where it matters is refused unless --another-world says so.
    """
    from needlesteer.io.plan_file import PlanFileError, read_plan
    from needlesteer.scenario import scenario_differences, scenario_digest

    try:
        pf = read_plan(args.plan)
    except PlanFileError as exc:
        raise input_error(exc, "--plan ") from None
    if pf.status != "reached" and not args.allow_unreached:
        why = f" ({pf.reason})" if pf.reason else ""
        raise InputError(
            f"--plan {args.plan}: status = {pf.status!r}{why}: the plan does not reach its "
            "target; pass --allow-unreached to execute it anyway"
        )
    info: dict[str, Any] = {"planned_in": pf.scenario.name, "plan_sha256": pf.scenario_sha256}
    if pf.duty_cycle is not None:
        info["duty_cycle"] = list(pf.duty_cycle)
    scenario = pf.scenario
    if args.scenario is not None:
        named = load(args.scenario)
        differs = scenario_differences(pf.scenario, named)
        if differs and not args.another_world:
            more = f"; and {len(differs) - 3} more" if len(differs) > 3 else ""
            raise InputError(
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
        raise InputError(
            "--another-world needs the other world: a scenario to execute the plan in, or a "
            "--world overlay"
        )
    info["executed_sha256"] = scenario_digest(scenario)
    return scenario, list(pf.rotations_deg), list(pf.base_lengths_mm), info


def _plan_from_flags(args: argparse.Namespace) -> tuple[Scenario, list[float], list[float], str]:
    """The scenario, turns (deg) and base travel (mm) a plan given by the flags names, and
    the flag that gave the angles."""
    if args.another_world:
        raise InputError("--another-world is about a --plan file: add --plan or leave it out")
    if args.allow_unreached:
        raise InputError("--allow-unreached is about a --plan file: add --plan")
    scenario = load(args.scenario or DEFAULT_SCENARIO)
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
        raise InputError(
            f"{given} needs the insertion: add --depths-mm (cumulative) or "
            "--lengths-mm (per segment)"
        )
    return scenario, rotations_deg, lengths, given


def _check_insertion(
    scenario: Scenario,
    rotations_deg: list[float],
    lengths: list[float],
    given: str,
    duty_cycle: list[float] | None = None,
) -> None:
    """One angle a segment, at most MAX_SEGMENTS, every segment advancing, the needle long
    enough and the path in the tissue."""
    if len(rotations_deg) != len(lengths):
        raise InputError(
            f"{given} has {len(rotations_deg)} angles but the insertion has "
            f"{len(lengths)} segments: give one angle per segment"
        )
    if len(lengths) > MAX_SEGMENTS:
        raise InputError(
            f"{given} has {len(lengths)} segments: at most {MAX_SEGMENTS} are allowed "
            "(the planner's limit; each adds a rotation pause to the simulation)"
        )
    if any(v <= 0 for v in lengths):
        raise InputError(
            f"the segment base travel {[round(v, 6) for v in lengths]} mm is not "
            "allowed: every segment must advance (> 0 mm; depths must increase)"
        )
    total = float(sum(lengths))
    if total > scenario.needle.length_mm:
        raise InputError(
            f"the plan inserts {total:g} mm, more than needle.length_mm = "
            f"{scenario.needle.length_mm:g} mm"
        )
    if total > max(scenario.tissue.size_mm) * 2:
        raise InputError(
            f"the plan inserts {total:g} mm, far beyond the tissue "
            f"({list(scenario.tissue.size_mm)} mm)"
        )
    try:
        check_path_in_tissue(scenario, np.radians(rotations_deg), np.asarray(lengths), duty_cycle)
    except ExecutionError as exc:
        raise input_error(exc) from None


def cmd_simulate(args: argparse.Namespace) -> int:
    """Run ``needlesteer simulate``; the exit code."""
    plan_info: dict[str, Any] | None = None
    if args.plan is not None:
        if args.depths_mm is not None or args.lengths_mm is not None:
            raise InputError(
                "--plan gives the insertion depths: do not add --depths-mm or --lengths-mm"
            )
        scenario, rotations_deg, lengths, plan_info = _plan_and_world(args)
        given = "--plan"
    else:
        scenario, rotations_deg, lengths, given = _plan_from_flags(args)
    duty = None if plan_info is None else plan_info.get("duty_cycle")
    _check_insertion(scenario, rotations_deg, lengths, given, duty)
    world, world_info = choose_world(scenario, args)
    if plan_info is not None:  # the world's kind: the plan's own, another scenario, a draw
        from needlesteer.scenario import scenario_digest

        world_info = {"kind": "planned", **plan_info, **(world_info or {})}
        world_info["executed_sha256"] = scenario_digest(world)
    prepare_out(args, [*SIMULATION_FILES, *figures(args, *SIMULATION_FIGURES)])
    execute_and_write(world, rotations_deg, lengths, args, world_info=world_info, duty_cycle=duty)
    return EXIT_OK


def execute_and_write(
    scenario: Scenario,
    rotations_deg: list[float],
    lengths: list[float],
    args: argparse.Namespace,
    model: Any = None,
    world_info: dict[str, Any] | None = None,
    duty_cycle: list[float] | None = None,
) -> dict[str, Any]:
    """Insert a plan (turns, base travel per segment, each segment's spinning share) into a
    scenario's tissue; write files."""
    from needlesteer.execute import section_field, vertex_field
    from needlesteer.io.simulation_file import (
        simulation_to_dict,
        write_markers_csv,
        write_simulation,
        write_vtu,
    )
    from needlesteer.simulate import simulate_in_tissue

    retract = getattr(args, "retract", False)
    try:
        check_step_budget(scenario, np.asarray(lengths), retract)
    except ExecutionError as exc:
        raise input_error(exc) from None
    with Progress("simulate") as bar:
        if model is None:
            bar.phase("building the tissue model")
            model = build_model(scenario, args)
        run = simulate_in_tissue(
            scenario,
            np.radians(rotations_deg),
            np.asarray(lengths),
            model,
            progress=lambda done, total: bar.update(done, total=total),
            retract=retract,
            duty_cycle=None if duty_cycle is None else np.asarray(duty_cycle),
        )
    keep_cache(args, model)
    content = simulation_to_dict(scenario, run, rotations_deg, model.elastic.n_dofs, world_info)
    if duty_cycle is not None:
        content["duty_cycle"] = [round(float(d), 6) for d in duty_cycle]
    for warning in content["warnings"]:
        warn(warning)
    out = args.out
    write_markers_csv(out / "markers.csv", run)
    write_simulation(out / "simulation.json", content)
    vertex_u = vertex_field(model, run)
    write_vtu(out / "field.vtu", model.mesh.p.T, model.mesh.t.T, vertex_u)
    written = [str(out / n) for n in ("markers.csv", "simulation.json", "field.vtu")]
    if not args.no_figure:
        from needlesteer.plot import field_figure, markers_figure

        markers_figure(run, out / "markers.png")
        points, cells, shown, title = model.mesh.p.T, model.mesh.t.T, vertex_u, None
        if model.dim == 3:  # the section through the needle's plane
            z = float(scenario.entry.start_mm[2])
            points, cells, shown = section_field(
                model, run, z, scenario.mesh.corridor_element_size_mm
            )
            title = f"final displacement in the section z = {z:g} mm (in-plane part, deformed)"
        field_figure(
            points,
            cells,
            shown,
            run.markers_mm[-1],
            run.marker_names,
            run.tip_mm,
            out / "field.png",
            title=title,
        )
        written += [str(out / "markers.png"), str(out / "field.png")]
    if args.format == "json":
        print_json({**content, "files": written})
        return content
    print_simulation(scenario, run, content, model.elastic.n_dofs, world_info, written)
    return content
