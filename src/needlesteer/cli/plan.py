"""``needlesteer plan``: plan an insertion, write plan.json (and plan.png), and with
``--execute`` insert it into the tissue model or a ``--world`` / ``--perturb`` world.
It also writes the plan for 3D Slicer (``plan.mrk.json``, ``needle.vtp``:
:mod:`needlesteer.io.slicer_files`).

Phases: the world is chosen first (a bad world fails before the planning); the plan is
made by :func:`needlesteer.planning.rolling.plan_dynamic` (in the tissue model, checked
by its full insertion) or :func:`needlesteer.planning.plan_static`;
its timeline (:func:`needlesteer.simulate.timeline`) is sampled at the camera rate and
written with it by :mod:`needlesteer.io.plan_file`. Cost: the planner's (a model
factorisation or cache read, and the fan's simulations, for the dynamic planner), then one
timeline; ``--execute`` adds one tissue simulation.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from needlesteer.cli.common import (
    EXIT_OK,
    EXIT_RESULT,
    SIMULATION_FIGURES,
    SIMULATION_FILES,
    InputError,
    build_model,
    figures,
    keep_cache,
    load,
    prepare_out,
)
from needlesteer.cli.report import print_json, print_plan
from needlesteer.cli.robust_args import ROBUST_FILE, check_robust_arguments
from needlesteer.cli.sampling_args import check_sampling_arguments, sampling_settings
from needlesteer.cli.simulate import execute_and_write
from needlesteer.cli.success_args import (
    SUCCESS_FILE,
    estimate_and_write,
    uncertainty_from_arguments,
)
from needlesteer.cli.worlds import choose_world
from needlesteer.execute import segment_base_travel
from needlesteer.io.plan_file import (
    entry_search_table,
    plan_to_dict,
    target_search_table,
    write_plan,
)
from needlesteer.io.structure_models import model_file_names
from needlesteer.planning import PlanningProblem, PlanResult, StaticPredictor, plan_static
from needlesteer.progress import Progress
from needlesteer.scenario import Scenario
from needlesteer.se3 import FloatArray
from needlesteer.simulate import Timeline, timeline
from needlesteer.uncertainty import Uncertainty

__all__ = ["SLICER_FILES", "cmd_plan"]

SLICER_FILES = ("plan.mrk.json", "needle.vtp")
"""What ``plan`` writes for 3D Slicer and ParaView besides plan.json."""


@dataclass(frozen=True)
class _Planned:
    """A planner's result with what its timeline and execution need.

    ``base_depths_mm``: the dynamic plan's cumulative base travel (None for a static plan);
    ``model``: the tissue model it was planned in (None for a static plan).
    """

    result: PlanResult
    predictor: Any
    base_depths_mm: FloatArray | None
    model: Any


def _plan_robust(
    scenario: Scenario, args: argparse.Namespace, bar: Progress, uncertainty: Uncertainty
) -> tuple[_Planned, dict[str, Any]]:
    """``--robust``: the robust planner's choice, its timeline's predictor, robust.json."""
    from needlesteer.cli.robust_args import plan_robustly, robust_content
    from needlesteer.planning.tissue_predictor import TissuePredictor
    from needlesteer.tissue.travel import base_for_tip_arc

    bar.phase("building the tissue model")
    model = build_model(scenario, args)
    bar.phase("planning five candidates and predicting their risks in drawn worlds")
    robust = plan_robustly(
        scenario, model, uncertainty, args, lambda i, n, name: bar.update(i, name, total=n)
    )
    result = robust.plan
    predictor = TissuePredictor(scenario, model, duty_cycle=result.duty_cycle)
    base = base_for_tip_arc(model, result.insertion_depths_mm)
    return _Planned(result, predictor, base, model), robust_content(robust, args)


def _plan(
    scenario: Scenario, problem: PlanningProblem, args: argparse.Namespace, bar: Progress
) -> _Planned:
    """Plan with the --planner, --segments and --candidates asked for."""
    if args.planner == "dynamic":
        from needlesteer.planning.rolling import plan_dynamic
        from needlesteer.planning.tissue_predictor import TissuePredictor
        from needlesteer.planning.verify import verified_by_insertion
        from needlesteer.tissue.travel import base_for_tip_arc

        bar.phase("building the tissue model")
        model = build_model(scenario, args)
        bar.phase("planning in the tissue model")
        result = plan_dynamic(
            scenario,
            model=model,
            n_segments=args.segments,
            candidates=args.candidates,
            full_insertion_clearance=False,
            duty_cycling=args.duty_cycling == "on",
        )
        # the timeline: the chosen plan inserted in full in the tissue model, finely; the
        # same insertion is what the plan reports (re-aimed where it moves the target)
        predictor = TissuePredictor(scenario, model, duty_cycle=result.duty_cycle)
        result = verified_by_insertion(result, problem, predictor)
        base_depths = base_for_tip_arc(model, result.insertion_depths_mm)
        return _Planned(result, predictor, base_depths, model)
    static = StaticPredictor(problem.target_mm, scenario.obstacle_positions_mm)
    if args.planner in ("rrt", "ao-rrt"):
        return _plan_sampling(scenario, problem, args, bar, static)
    bar.phase("planning")
    result = plan_static(
        scenario,
        n_segments=args.segments,
        candidates=args.candidates,
        duty_cycling=args.duty_cycling == "on",
    )
    return _Planned(result, static, None, None)


def _plan_sampling(
    scenario: Scenario,
    problem: PlanningProblem,
    args: argparse.Namespace,
    bar: Progress,
    static: StaticPredictor,
) -> _Planned:
    """RRT or AO-RRT on OMPL with the tissue held still, then (``--tissue model``) in the
    tissue as it moves (:func:`~needlesteer.planning.sampling_tissue.plan_in_tissue`)."""
    from needlesteer.planning.sampling import plan_sampling

    settings = sampling_settings(args)
    if args.tissue == "still":
        bar.phase(f"planning ({args.planner}, the tissue held still)")
        result = plan_sampling(problem, scenario.obstacle_positions_mm, settings)
        return _Planned(result, static, None, None)
    from needlesteer.planning.sampling_tissue import plan_in_tissue
    from needlesteer.tissue.travel import base_for_tip_arc

    bar.phase("building the tissue model")
    model = build_model(scenario, args)
    bar.phase(f"planning ({args.planner}) and inserting in the tissue model")
    result, predictor = plan_in_tissue(scenario, model, problem, settings)
    return _Planned(result, predictor, base_for_tip_arc(model, result.insertion_depths_mm), model)


def _timeline(scenario: Scenario, problem: PlanningProblem, planned: _Planned) -> Timeline:
    """The plan inserted at the scenario's speed, sampled at its camera rate."""
    result = planned.result
    return timeline(
        problem.T_world_start,
        result.rotations_rad,
        result.lengths_mm,
        result.curvatures(problem.kappa),
        planned.predictor,
        scenario.cost,
        problem.needle_radius_mm,
        problem.obstacle_radii_mm,
        speed_mm_s=scenario.insertion.speed_mm_s,
        pause_s=scenario.insertion.pause_after_rotation_s,
        rate_hz=scenario.insertion.camera_rate_hz,
        obstacle_margins_mm=problem.margins_mm,
        structures=problem.structures,
        tracking_mm=problem.tracking_mm,
    )


def _write_for_slicer(
    out: Path, scenario: Scenario, problem: PlanningProblem, result: PlanResult, tl: Timeline
) -> list[str]:
    """``plan.mrk.json`` and ``needle.vtp`` (:mod:`needlesteer.io.slicer_files`): the
    planned axis, and the markers before the insertion and where its timeline ends."""
    from needlesteer.io.slicer_files import (
        needle_axis,
        plan_markups,
        write_needle_vtp,
        write_plan_markups,
    )

    arc, axis = needle_axis(
        problem.T_world_start,
        result.rotations_rad,
        result.lengths_mm,
        result.curvatures(problem.kappa),
    )
    names = [scenario.target.name, *(o.name for o in scenario.obstacles)]
    before = [scenario.target.position_mm, *scenario.obstacle_positions_mm]
    after = [tl.target_mm[-1], *tl.obstacles_mm[-1]]
    markers = {
        "markers before": dict(zip(names, before, strict=True)),
        "markers after": dict(zip(names, after, strict=True)),
    }
    content = plan_markups(arc, axis, result.lengths_mm, markers, scenario.frame)
    write_plan_markups(out / "plan.mrk.json", content)
    write_needle_vtp(out / "needle.vtp", arc, axis, scenario.frame)
    return [str(out / name) for name in SLICER_FILES]


def _write_structures(
    out: Path, problem: PlanningProblem, planned: _Planned, frame: str
) -> list[str]:
    """Each structure as a model where the plan's insertion leaves it
    (:mod:`needlesteer.io.structure_models`)."""
    from needlesteer.io.structure_models import write_structure_models

    result = planned.result
    end = np.array([float(result.lengths_mm.sum())])
    track = planned.predictor.predict(result.rotations_rad, result.lengths_mm, end).obstacles_mm
    moving = track.ndim == 3 and track.shape[1] > problem.marker_count
    now = [
        track[-1, problem.tracking_columns(j)] if moving else problem.tracking_mm[j]
        for j in range(len(problem.structures))
    ]
    return write_structure_models(out, problem.structures, now, problem.tracking_mm, frame)


def cmd_plan(args: argparse.Namespace) -> int:
    """Run ``needlesteer plan``; the exit code."""
    check_sampling_arguments(args)
    check_robust_arguments(args)
    scenario = load(args.scenario)
    if args.aim is not None:
        scenario = replace(scenario, planner=replace(scenario.planner, aim=args.aim))
    if (args.world is not None or args.perturb is not None) and not args.execute:
        raise InputError("--world and --perturb say where to execute the plan: add --execute")
    world, world_info = choose_world(scenario, args)  # a bad world fails before the planning
    uncertainty = uncertainty_from_arguments(args, scenario)  # and a bad distribution
    shapes = ("anatomy.png",) if scenario.structures else ()
    models = model_file_names([t.name for t in scenario.structures])
    names = ["plan.json", *SLICER_FILES, *models, *figures(args, "plan.png", *shapes)]
    if args.execute:
        names += [*SIMULATION_FILES, *figures(args, *SIMULATION_FIGURES)]
    if args.uncertainty is not None:
        names.append(SUCCESS_FILE)
    if args.robust:
        names.append(ROBUST_FILE)
    prepare_out(args, names)
    bar = Progress("plan")
    entry_search, target_search = None, None
    if scenario.target_alternatives:
        from needlesteer.planning.target_search import search_target

        bar.phase("searching the target region")
        scenario, target_search = search_target(scenario)
    if scenario.entry.region_mm is not None:
        from needlesteer.planning.entry_search import search_entry

        bar.phase("searching the entry region")
        scenario, entry_search = search_entry(scenario)
    problem = PlanningProblem.from_scenario(scenario)
    robust = None
    if args.robust and uncertainty is not None:
        planned, robust = _plan_robust(scenario, args, bar, uncertainty)
    else:
        planned = _plan(scenario, problem, args, bar)
    result, base_depths, model = planned.result, planned.base_depths_mm, planned.model
    bar.phase("the plan's timeline")
    tl = _timeline(scenario, problem, planned)
    content = plan_to_dict(scenario, result, tl, base_depths)
    if entry_search is not None:
        content["entry_search"] = entry_search_table(entry_search)
    if target_search is not None:
        content["target_search"] = target_search_table(target_search)
    plan_path = args.out / "plan.json"
    write_plan(plan_path, content)
    written = [str(plan_path), *_write_for_slicer(args.out, scenario, problem, result, tl)]
    if robust is not None:
        from needlesteer.output import write_json_atomic

        write_json_atomic(args.out / ROBUST_FILE, robust)
        written.append(str(args.out / ROBUST_FILE))
    if scenario.structures:
        written += _write_structures(args.out, problem, planned, scenario.frame)
    if not args.no_figure:
        from needlesteer.plot import plan_figure

        bar.phase("drawing plan.png")
        plan_figure(scenario, result, args.out / "plan.png", timeline=tl)
        written.append(str(args.out / "plan.png"))
        if scenario.structures:
            from needlesteer.plot.anatomy import anatomy_figure

            bar.phase("drawing anatomy.png")
            anatomy_figure(scenario, result, args.out / "anatomy.png")
            written.append(str(args.out / "anatomy.png"))
    bar.close()
    if args.format == "json":
        summary = {k: v for k, v in content.items() if k != "timeline"}
        summary["files"] = written
        print_json(summary)
    else:
        print_plan(scenario, result, base_depths, written, entry_search)
    drawn = uncertainty if args.uncertainty is not None else None
    model = _execute(args, scenario, world, world_info, planned, drawn)
    keep_cache(args, model)
    return EXIT_OK if result.status == "reached" else EXIT_RESULT


def _execute(
    args: argparse.Namespace,
    scenario: Scenario,
    world: Scenario,
    world_info: dict[str, Any] | None,
    planned: _Planned,
    uncertainty: Uncertainty | None,
) -> Any:
    """``--execute`` (in the world) and ``--uncertainty N`` (in drawn worlds); the
    planner's tissue model, built for the drawn worlds where the planner had none."""
    result, base_depths, model = planned.result, planned.base_depths_mm, planned.model
    if args.execute:
        same = world_info is None and model is not None
        execute_and_write(
            world,
            np.degrees(result.rotations_rad).tolist(),
            segment_base_travel(result, base_depths),
            args,
            model=model if same else None,
            world_info=world_info,
            duty_cycle=None if result.duty_cycle is None else result.duty_cycles.tolist(),
        )
    if uncertainty is not None:
        model = model if model is not None else build_model(scenario, args)
        base = np.asarray(segment_base_travel(result, base_depths))
        with Progress("plan") as bar:
            estimate_and_write(args, scenario, result, model, uncertainty, base, bar)
    return model
