"""Dynamic vs static planner on random scenarios, executed in their own model and in other worlds.

Run: ``python benchmarks/planners.py [--scenarios 100] [--worlds 3] [--seed 0]``.

Each scenario is drawn by :func:`needlesteer.draws.random_scenario` in the paper phantom
(a target at 60-130 mm depth inside the entry's reachable set, 2-6 obstacles near the
straight line and the target's approach). Both planners plan it (the dynamic one twice:
with the exact aim and with ``planner.aim = "cost"``), and so does ``rrt`` (the sampling
planner on OMPL, duty-cycled, searched in the tissue held still and then again where the
planner's model moves the markers, as ``plan --planner rrt`` does,
:mod:`needlesteer.planning.sampling_tissue`; its spun segments are executed at their own
curvatures); each plan is executed by
the tissue model at the scenario's speed, with its pauses and the hold (the executed
target error is taken when the tip stops, the clearances against the moved obstacles):

- once in the planner's own model: consistency only (the dynamic planner predicts with
  this very model);
- and in ``--worlds`` perturbed worlds per scenario (curvature, modulus, friction and
  axial loss each within +-30 %, :func:`needlesteer.world.perturbed_world`): the honest
  comparison. Both plans of a scenario meet the same worlds. The worlds are taken from a
  pool of ``--pool`` drawn once, so that each world's tissue model (and its compliance
  cache) is built once and shared by every scenario (``TissueModel(share=...)``).

The planner's model is shared the same way, which is how the tool is used on one phantom:
its compliance cache fills over the first plans. The planning times are those of a warm
cache; the cold time (a model built for the one scenario) is timed on the first scenarios
separately.

Both planners' arc lengths are commanded as base travel through the planner's model of the
puncture and the axial loss (:func:`needlesteer.planning.tissue_predictor.base_for_tip_arc`),
so that the two differ only in where they expect the markers: that is the comparison.

Success: executed target error <= 1 mm and no collision (clearance above the needle's
radius). Writes the table to RESULTS.md (section ``planners``) and every run to
``benchmarks/planners-runs.csv``.
"""

from __future__ import annotations

import argparse
import csv
import os
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import scipy
from results_file import update_section

from needlesteer import __version__
from needlesteer.analysis import executed_outcome
from needlesteer.draws import random_scenario
from needlesteer.planning import PlanningProblem, PlanResult, plan_static
from needlesteer.planning.rolling import plan_dynamic
from needlesteer.planning.sampling import SamplingSettings
from needlesteer.planning.sampling_tissue import plan_in_tissue
from needlesteer.scenario import AIMS, Scenario, load_scenario
from needlesteer.simulate import simulate_in_tissue
from needlesteer.tissue.model import TissueModel
from needlesteer.tissue.travel import base_for_tip_arc
from needlesteer.world import PERTURBED, scaled_world

HERE = Path(__file__).resolve().parent
PLANNERS = ("static", "dynamic", "dynamic, aim cost", "rrt")


def _execute(world: Scenario, model: TissueModel, plan: PlanResult, base: np.ndarray) -> dict:
    run = simulate_in_tissue(world, plan.rotations_rad, base, model, duty_cycle=plan.duty_cycle)
    out = executed_outcome(run)
    clear = [c for c in out["clearance_mm"].values() if c is not None]
    return {
        "error_mm": out["target_error_mm"],
        "clearance_mm": min(clear) if clear else float("inf"),
    }


def _summary(rows: list[dict], planner: str, where: str) -> dict:
    sel = [r for r in rows if r["planner"] == planner and r["where"] == where]
    err = np.array([r["error_mm"] for r in sel])
    clear = np.array([r["clearance_mm"] for r in sel])
    ok = np.array([r["success"] for r in sel])
    return {
        "n": len(sel),
        "success": float(ok.mean()),
        "median": float(np.median(err)),
        "p90": float(np.percentile(err, 90)),
        "clear": float(np.median(clear)),
        "collisions": int(sum(r["collision"] for r in sel)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", type=int, default=100)
    parser.add_argument("--worlds", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--fraction", type=float, default=0.3)
    parser.add_argument("--pool", type=int, default=12, help="distinct perturbed worlds")
    parser.add_argument("--cold", type=int, default=5, help="scenarios timed with a cold model")
    args = parser.parse_args()
    base = load_scenario("paper-phantom")
    rng = np.random.default_rng(args.seed)
    f = args.fraction
    pool = [{k: float(rng.uniform(1.0 - f, 1.0 + f)) for k in PERTURBED} for _ in range(args.pool)]
    planner_model = TissueModel.from_scenario(base)
    pool_models = [TissueModel.from_scenario(scaled_world(base, w)) for w in pool]
    rows: list[dict] = []
    timing: dict[str, list[float]] = {p: [] for p in (*PLANNERS, "model", "cold")}
    status: dict[str, dict[str, int]] = {p: {} for p in PLANNERS}
    collide = base.needle.radius_mm
    t_all = time.perf_counter()
    for i in range(args.scenarios):
        s = random_scenario(base, rng, name=f"draw-{i}")
        if i < args.cold:  # a model for this scenario alone: every compliance column anew
            t = time.perf_counter()
            plan_dynamic(s, model=TissueModel.from_scenario(s))
            timing["cold"].append(time.perf_counter() - t)
        t = time.perf_counter()
        model = TissueModel.from_scenario(s, share=planner_model)
        timing["model"].append(time.perf_counter() - t)
        plans: dict[str, PlanResult] = {}
        t = time.perf_counter()
        plans["static"] = plan_static(s)
        timing["static"].append(time.perf_counter() - t)
        t = time.perf_counter()
        plans["dynamic"] = plan_dynamic(s, model=model)
        timing["dynamic"].append(time.perf_counter() - t)
        # the same planner allowed to end off the target where eq. 17 is lower (planner.aim)
        t = time.perf_counter()
        s_cost = replace(s, planner=replace(s.planner, aim="cost"))
        plans["dynamic, aim cost"] = plan_dynamic(s_cost, model=model)
        timing["dynamic, aim cost"].append(time.perf_counter() - t)
        # RRT on OMPL (duty-cycled, seed 1) in the tissue as the model moves it, as
        # `plan --planner rrt` does
        t = time.perf_counter()
        problem = PlanningProblem.from_scenario(s)
        plans["rrt"] = plan_in_tissue(s, model, problem, SamplingSettings(seed=1))[0]
        timing["rrt"].append(time.perf_counter() - t)
        worlds = [("own model", s, model, {})]
        for w in rng.choice(args.pool, size=args.worlds, replace=False):
            world = scaled_world(s, pool[w])
            wmodel = TissueModel.from_scenario(world, share=pool_models[w])
            worlds.append(("perturbed", world, wmodel, pool[w]))
        for planner, plan in plans.items():
            status[planner][plan.status] = status[planner].get(plan.status, 0) + 1
            commanded = np.diff(base_for_tip_arc(model, plan.insertion_depths_mm), prepend=0.0)
            for where, world, wmodel, factors in worlds:
                r = _execute(world, wmodel, plan, commanded)
                collision = r["clearance_mm"] <= collide
                rows.append(
                    {
                        "scenario": i,
                        "planner": planner,
                        "status": plan.status,
                        "segments": plan.n_segments,
                        "where": where,
                        "error_mm": r["error_mm"],
                        "clearance_mm": r["clearance_mm"],
                        "collision": bool(collision),
                        "success": bool(r["error_mm"] <= 1.0 and not collision),
                        **{f"factor_{k}": v for k, v in factors.items()},
                    }
                )
        own = [r for r in rows if r["where"] == "own model" and r["scenario"] == i]
        print(
            f"{i + 1}/{args.scenarios} ({time.perf_counter() - t_all:.0f} s): "
            + ", ".join(f"{r['planner']} {r['error_mm']:.2f} mm" for r in own),
            file=sys.stderr,
        )
    fields = [
        "scenario",
        "planner",
        "status",
        "segments",
        "where",
        "error_mm",
        "clearance_mm",
        "collision",
        "success",
        *(f"factor_{k}" for k in ("curvature", "modulus", "friction", "axial_loss")),
    ]
    with (HERE / "planners-runs.csv").open("w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.4f}" if isinstance(v, float) else v) for k, v in r.items()})

    lines = [
        "## Dynamic vs static planner on random scenarios",
        "",
        f"Command: `python benchmarks/planners.py --scenarios {args.scenarios} "
        f"--worlds {args.worlds} --pool {args.pool} --seed {args.seed}`  ",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores, {platform.system()} "
        f"{platform.release()}; Python {platform.python_version()}, numpy {np.__version__}, "
        f"scipy {scipy.__version__}; needlesteer {__version__}  ",
        f"Date: {time.strftime('%Y-%m-%d')}; whole run {time.perf_counter() - t_all:.0f} s",
        "",
        f"{args.scenarios} scenarios drawn in the paper phantom (`needlesteer.draws`), each "
        f'planned by both planners (the dynamic one also with `planner.aim = "cost"`: '
        f"{AIMS['cost']}; and by `rrt`, OMPL's RRT with duty-cycled spinning, searched in "
        "the tissue held still and then again where the model's insertion of its plan moves "
        "the markers, as `plan --planner rrt` does) "
        f"and executed in the planner's own model (consistency only: "
        f"the dynamic planner predicts with that model) and in {args.worlds} perturbed worlds "
        f"per scenario, from a pool of {args.pool} (curvature, modulus, friction, axial loss "
        f"each within +-{args.fraction:.0%}; both plans meet the same worlds). Both planners' "
        "arc lengths are commanded as base travel through the model's puncture and axial "
        "loss, so they differ only in the marker prediction. Success: executed target "
        "error <= 1 mm and no collision. Every run: `benchmarks/planners-runs.csv`.",
        "",
        "| planner | executed in | runs | success | target error median | p90 "
        "| min clearance median | collisions |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for where in ("own model", "perturbed"):
        for planner in PLANNERS:
            m = _summary(rows, planner, where)
            lines.append(
                f"| {planner} | {where} | {m['n']} | {m['success']:.0%} | {m['median']:.2f} mm "
                f"| {m['p90']:.2f} mm | {m['clear']:.2f} mm | {m['collisions']} |"
            )
    lines += [
        "",
        "| planner | plan status | planning time median (p90) |",
        "|---|---|---|",
    ]
    for planner in PLANNERS:
        st = ", ".join(f"{k} {v}" for k, v in sorted(status[planner].items()))
        ts = np.array(timing[planner])
        lines.append(
            f"| {planner} | {st} | {np.median(ts) * 1e3:.0f} ms ({np.percentile(ts, 90) * 1e3:.0f})"
            " |"
        )
    lines.append(
        f"\nPlanning times with the phantom's model shared by the scenarios (its compliance "
        f"cache warm; a scenario's model then costs {np.median(timing['model']) * 1e3:.0f} ms, "
        f"the markers' location). With a model built for the one scenario (cold: assembly, "
        f"factorisation and every compliance column anew) the dynamic plan takes "
        f"{np.median(timing['cold']):.1f} s (median of the first {len(timing['cold'])} "
        "scenarios, model build included)."
    )
    text = "\n".join(lines) + "\n"
    update_section("planners", text)
    print(text)


if __name__ == "__main__":
    main()
