"""Running one task of a study, wherever it runs: the tissue models a worker keeps.

:func:`run_task` is what a worker (or the serial loop) calls: one task of
:mod:`needlesteer.study.tasks` in, its runs (a list of flat rows, one per execution) out.
It is a pure function of the study and the task, with one BLAS thread (a worker is one
core's process; the serial loop keeps to one thread too, so that both compute the same
bits).

The models. Building a tissue model costs an assembly and its factorisation more. A
process keeps, per study, the planner's model of the base scenario and one model per world
of the pool (:data:`_KEPT`), built on its first task and lent to every later task's
scenario model (``TissueModel.from_scenario(share=..., private=True)``): the factorisation
is shared, the compliance block is copied, so that what a task computes stays its own and
a task's outcome does not depend on which tasks its worker ran before (which of a pair's
two column solves gives a block entry depends on the order the dofs were added, and the
planner's fan can turn those last bits into another plan). For the same reason a kept
model reads a persistent compliance cache only when the caller gives one (``cache_dir``):
a block cached by other runs makes the outcomes depend on that history. :func:`keep_models`
writes the kept models' blocks back at the end.

Cost per task: one plan (``planners``: the named planner; ``closed-loop``: the planner's
plan and both loops), then one tissue-model insertion per execution.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from threadpoolctl import threadpool_limits

from needlesteer.analysis import executed_outcome
from needlesteer.planning import PlanningProblem, plan_static
from needlesteer.planning.rolling import plan_dynamic
from needlesteer.planning.sampling import SamplingSettings
from needlesteer.planning.sampling_tissue import plan_in_tissue
from needlesteer.simulate import simulate_in_tissue
from needlesteer.study.spec import StudySpec
from needlesteer.study.tasks import Task
from needlesteer.success import execute_draw
from needlesteer.tissue.cache import ComplianceCache
from needlesteer.tissue.model import TissueModel
from needlesteer.tissue.travel import base_for_tip_arc

if TYPE_CHECKING:
    from needlesteer.planning import PlanResult
    from needlesteer.scenario import Scenario

__all__ = ["keep_models", "plan_with", "run_task", "study_plan"]

_KEPT: dict[tuple[str, str], TissueModel] = {}
"""This process's models, by (study identity, "planner" or "world-<k>")."""


def _kept(spec: StudySpec, key: str, scenario: Scenario, cache_dir: Path | None) -> TissueModel:
    if any(ident != spec.identity for ident, _ in _KEPT):
        _KEPT.clear()  # another study's: let them go
    if (spec.identity, key) not in _KEPT:
        cache = ComplianceCache(cache_dir) if cache_dir is not None else None
        _KEPT[spec.identity, key] = TissueModel.from_scenario(scenario, cache=cache)
    return _KEPT[spec.identity, key]


def keep_models(cache_dir: Path | None) -> int:
    """Write this process's models' compliance to the persistent cache (where they added
    columns); returns how many models it holds."""
    if cache_dir is not None:
        cache = ComplianceCache(cache_dir)
        for model in _KEPT.values():
            cache.store(model.fingerprint, model.compliance)
    return len(_KEPT)


def _world_model(
    spec: StudySpec, task: Task, k: int, cache_dir: Path | None
) -> tuple[Scenario, TissueModel]:
    """The task's k-th world, and its model (sharing the pool world's)."""
    w, drawn = task.worlds[k], task.drawn[k]
    base = _kept(spec, f"world-{w}", spec.uncertainty.apply(spec.scenario, drawn), cache_dir)
    world = spec.uncertainty.apply(task.scenario, drawn)
    return world, TissueModel.from_scenario(world, share=base, private=True)


def plan_with(name: str, s: Scenario, model: TissueModel, spec: StudySpec) -> PlanResult:
    """The scenario planned by the study's planner ``name`` (one of
    :data:`~needlesteer.study.spec.PLANNER_NAMES`)."""
    if name == "static":
        return plan_static(s)
    if name == "dynamic":
        return plan_dynamic(s, model=model)
    if name == "dynamic, aim cost":  # allowed to end off the target where eq. 17 is lower
        return plan_dynamic(replace(s, planner=replace(s.planner, aim="cost")), model=model)
    if name in ("rrt", "ao-rrt"):
        seed = int(spec.options.get("sampling_seed", 1))
        settings = SamplingSettings(planner=name, seed=seed)  # type: ignore[arg-type]
        return plan_in_tissue(s, model, PlanningProblem.from_scenario(s), settings)[0]
    if name == "robust":  # of the candidates, the likeliest to succeed in the study's worlds
        from needlesteer.robust import plan_robust

        chosen = plan_robust(s, model, spec.uncertainty, tolerance_mm=spec.tolerance_mm)
        return chosen.plan
    raise ValueError(f"planner {name!r} is not a study's planner")


def study_plan(spec: StudySpec, cache_dir: Path | None = None) -> PlanResult:
    """The plan a ``success`` study draws worlds for: its scenario, by its planner."""
    with threadpool_limits(1):
        kept = _kept(spec, "planner", spec.scenario, cache_dir)
        model = TissueModel.from_scenario(spec.scenario, share=kept, private=True)
        return plan_with(str(spec.options["planner"]), spec.scenario, model, spec)


def _outcome(
    world: Scenario, model: TissueModel, plan: PlanResult, base: np.ndarray, tolerance: float
) -> dict[str, Any]:
    """One execution: target error, least clearance (from an obstacle's centre to the
    needle's axis) and which, whether one came within its own and the needle's radius."""
    run = simulate_in_tissue(world, plan.rotations_rad, base, model, duty_cycle=plan.duty_cycle)
    out = executed_outcome(run, world.anatomy)
    clear = {n: c for n, c in out["clearance_mm"].items() if c is not None}
    need = {o.name: o.radius_mm + world.needle.radius_mm for o in world.obstacles}
    collision = any(c <= need.get(n, world.needle.radius_mm) for n, c in clear.items())
    closest = min(clear, key=lambda n: clear[n]) if clear else ""
    error = out["target_error_mm"]
    error = math.inf if error is None else float(error)
    return {
        "error_mm": error,
        "clearance_mm": clear[closest] if clear else math.inf,
        "closest": closest,
        "collision": collision,
        "success": bool(error <= tolerance and not collision),
    }


def _drawn(spec: StudySpec, drawn: dict[str, float] | None) -> dict[str, float]:
    return {f"drawn_{n}": (drawn or {}).get(n, math.nan) for n in spec.uncertainty.names}


def _planners_task(spec: StudySpec, task: Task, cache_dir: Path | None) -> list[dict[str, Any]]:
    planner_model = _kept(spec, "planner", spec.scenario, cache_dir)
    model = TissueModel.from_scenario(task.scenario, share=planner_model, private=True)
    t = time.perf_counter()
    plan = plan_with(task.planner, task.scenario, model, spec)
    seconds = time.perf_counter() - t
    base = np.diff(base_for_tip_arc(model, plan.insertion_depths_mm), prepend=0.0)
    tolerance = spec.tolerance_mm
    where: list[tuple[str, int, Scenario, TissueModel, dict[str, float] | None]] = [
        ("own model", -1, task.scenario, model, None)
    ]
    for k in range(len(task.worlds)):
        world, wmodel = _world_model(spec, task, k, cache_dir)
        where.append(("perturbed", task.worlds[k], world, wmodel, task.drawn[k]))
    rows = []
    for name, w, world, wmodel, drawn in where:
        rows.append(
            {
                "task": task.index,
                "scenario": task.scenario_index,
                "planner": task.planner,
                "status": plan.status,
                "segments": plan.n_segments,
                "where": name,
                "world": w,
                **_outcome(world, wmodel, plan, base, tolerance),
                **_drawn(spec, drawn),
                "plan_seconds": seconds,
            }
        )
    return rows


def _loop_task(spec: StudySpec, task: Task, cache_dir: Path | None) -> list[dict[str, Any]]:
    from needlesteer.closed_loop import (
        NeedleErrors,
        ObservationSettings,
        run_closed_loop,
        run_open_loop,
    )

    planner_model = _kept(spec, "planner", spec.scenario, cache_dir)
    model = TissueModel.from_scenario(task.scenario, share=planner_model, private=True)
    world, wmodel = _world_model(spec, task, 0, cache_dir)
    plan = plan_with(task.planner, task.scenario, model, spec)
    # the drawn needle errors, else the world needle's own (drawn by the uncertainty, or 0)
    errors = NeedleErrors(*task.needle_errors) if spec.options["needle_errors"] else None
    rate = float(spec.options["rate_hz"])
    closed = run_closed_loop(
        task.scenario,
        world,
        model=model,
        world_model=wmodel,
        plan=plan,
        errors=errors,
        observation=ObservationSettings(rate_hz=rate, noise_mm=float(spec.options["noise_mm"])),
        rng=np.random.default_rng(spec.seed * 100_000 + task.scenario_index),
    )
    opened = run_open_loop(plan, model, world, world_model=wmodel, errors=errors, rate_hz=rate)
    rows = []
    for loop, run in (("closed", closed), ("open", opened)):
        clear = min(run.clearance_mm.values(), default=math.inf)
        collision = clear <= world.needle.radius_mm
        rows.append(
            {
                "task": task.index,
                "scenario": task.scenario_index,
                "planner": task.planner,
                "loop": loop,
                "world": task.worlds[0],
                "error_mm": float(run.target_error_mm),
                "clearance_mm": float(clear),
                "collision": bool(collision),
                "success": bool(run.target_error_mm <= spec.tolerance_mm and not collision),
                **_drawn(spec, task.drawn[0]),
                "torsion_lag": task.needle_errors[0],
                "bevel_error_deg": task.needle_errors[1],
                "frame_seconds": [float(s) for s in run.frame_seconds],
                "replan_seconds": [float(r.seconds) for r in run.replans],
            }
        )
    return rows


def _success_task(
    spec: StudySpec, task: Task, plan: PlanResult, cache_dir: Path | None
) -> list[dict[str, Any]]:
    model = _kept(spec, "planner", spec.scenario, cache_dir)
    base = np.diff(model.base_for_tip_arc(plan.insertion_depths_mm), prepend=0.0)
    t = time.perf_counter()
    out = execute_draw(plan, spec.scenario, model, spec.uncertainty, task.drawn[0], base)
    return [
        {
            "task": task.index,
            "draw": task.scenario_index,
            "planner": task.planner,
            "error_mm": out.target_error_mm,
            "clearance_mm": out.clearance_mm,
            "closest": out.closest or "",
            "success": out.success,
            **_drawn(spec, out.drawn),
            "execute_seconds": time.perf_counter() - t,
        }
    ]


def run_task(
    spec: StudySpec,
    task: Task,
    plan: PlanResult | None = None,
    cache_dir: Path | None = None,
) -> list[dict[str, Any]]:
    """The runs of one task (module docstring); ``plan``: a ``success`` study's plan."""
    with threadpool_limits(1):
        if spec.kind == "planners":
            return _planners_task(spec, task, cache_dir)
        if spec.kind == "closed-loop":
            return _loop_task(spec, task, cache_dir)
        if plan is None:
            raise ValueError("a success study's task needs the study's plan")
        return _success_task(spec, task, plan, cache_dir)
