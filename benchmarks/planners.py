"""Dynamic vs static planner on random scenarios, executed in their own model and in other worlds.

Run: ``python benchmarks/planners.py [--scenarios 100] [--worlds 3] [--seed 0] [--workers 2 |
--serial]``.

The study runs on the study engine (:mod:`needlesteer.study`, kind ``planners``): one task
per scenario and planner, on a LocalCluster of ``--workers`` processes (or in this process
with ``--serial``); the runs are in ``--out`` (Parquet) and a stopped benchmark resumes.

Each scenario is drawn by :func:`needlesteer.draws.random_scenario` in the paper phantom
(a target at 60-130 mm depth inside the entry's reachable set, 2-6 obstacles near the
straight line and the target's approach). Both planners plan it (the dynamic one twice:
with the exact aim and with ``planner.aim = "cost"``), and so does ``rrt`` (the sampling
planner on OMPL, duty-cycled, searched in the tissue held still and then again where the
planner's model moves the markers, as ``plan --planner rrt`` does,
:mod:`needlesteer.planning.sampling_tissue`; its spun segments are executed at their own
curvatures), and so does ``robust`` (:mod:`needlesteer.robust`: of five candidate plans,
the one of the highest predicted probability of success in worlds drawn from the very
distribution the perturbed worlds are drawn from); each plan is executed by
the tissue model at the scenario's speed, with its pauses and the hold (the executed
target error is taken when the tip stops, the clearances against the moved obstacles):

- once in the planner's own model: consistency only (the dynamic planner predicts with
  this very model);
- and in ``--worlds`` perturbed worlds per scenario (curvature, modulus, friction and
  axial loss each within +-30 %, :func:`needlesteer.world.perturbed_world`): the honest
  comparison. Both plans of a scenario meet the same worlds. The worlds are taken from a
  pool of ``--pool`` drawn once, so that each world's tissue model (and its compliance
  cache) is built once and shared by every scenario (``TissueModel(share=...)``).

The planner's factorisation is shared the same way, each task with a private copy of the
model's compliance (``TissueModel(private=True)``: a task's outcome is its own, whichever
tasks ran before it on its worker), so a plan computes its own compliance columns; the cold
time (a model built for the one scenario, its factorisation too) is timed on the first
scenarios separately.

Both planners' arc lengths are commanded as base travel through the planner's model of the
puncture and the axial loss (:func:`needlesteer.planning.tissue_predictor.base_for_tip_arc`),
so that the two differ only in where they expect the markers: that is the comparison.

Success: executed target error <= 1 mm and no collision (clearance above the needle's
radius). Writes the table to RESULTS.md (section ``planners``) and every run to
``benchmarks/SECTION-runs.csv`` (``--section``, default ``planners``).
"""

from __future__ import annotations

import argparse
import csv
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import scipy
from results_file import load_note, update_section

from needlesteer import __version__
from needlesteer.planning.rolling import plan_dynamic
from needlesteer.scenario import AIMS
from needlesteer.study import expand, run_study, study_from_dict, summary_tables
from needlesteer.tissue.model import TissueModel

HERE = Path(__file__).resolve().parent
PLANNERS = ("dynamic", "static", "dynamic, aim cost", "rrt", "robust")
"""The first is the one every other is paired with in the same worlds (the last table)."""
ABOUT = {
    "dynamic": "the paper's rolling planner on the tissue model",
    "static": "the paper's static planner (the tissue held still)",
    "dynamic, aim cost": 'the dynamic planner with `planner.aim = "cost"`: ' + AIMS["cost"],
    "rrt": "OMPL's RRT with duty-cycled spinning, searched in the tissue held still and then "
    "again where the model's insertion of its plan moves the markers, as `plan --planner rrt` "
    "does",
    "robust": "of five candidate plans the one of the highest predicted probability of "
    "success in worlds drawn from the perturbed worlds' distribution (`needlesteer.robust`)",
}
"""What each planner is, for the section's prose."""
FACTORS = ("curvature", "modulus", "friction", "axial-loss")


def study(args: argparse.Namespace) -> dict:
    """The benchmark's study table (needlesteer.study.spec)."""
    return {
        "kind": "planners",
        "name": "planner comparison",
        "seed": args.seed,
        "scenario": "paper-phantom",
        "count": args.scenarios,
        "tolerance_mm": 1.0,
        "worlds": {"pool": args.pool, "per_scenario": args.worlds, "fraction": args.fraction},
        "planners": {"names": list(args.planners), "sampling_seed": 1},
    }


def _arguments() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", type=int, default=100)
    parser.add_argument("--worlds", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--fraction", type=float, default=0.3)
    parser.add_argument("--pool", type=int, default=12, help="distinct perturbed worlds")
    parser.add_argument("--cold", type=int, default=5, help="scenarios timed with a cold model")
    parser.add_argument("--workers", type=int, default=2, help="LocalCluster processes")
    parser.add_argument("--serial", action="store_true", help="the tasks in this process")
    parser.add_argument("--out", type=Path, help="the study's folder (default: a temporary one)")
    parser.add_argument(
        "--planners",
        type=lambda text: [p.strip() for p in text.split(";")],
        default=list(PLANNERS),
        help="semicolon-separated (default: all five)",
    )
    parser.add_argument("--section", default="planners", help="RESULTS.md section to write")
    return parser.parse_args()


def _write_csv(rows: list[dict], section: str) -> None:
    fields = ["scenario", "planner", "status", "segments", "where", "error_mm",
              "clearance_mm", "collision", "success",
              *(f"factor_{k.replace('-', '_')}" for k in FACTORS)]  # fmt: skip
    with (HERE / f"{section}-runs.csv").open("w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        for r in rows:
            out = {k: r[k] for k in fields[:9]}
            for k in FACTORS:
                if r[f"drawn_{k}"] is not None:
                    out[f"factor_{k.replace('-', '_')}"] = r[f"drawn_{k}"]
            w.writerow({k: (f"{v:.4f}" if isinstance(v, float) else v) for k, v in out.items()})


def _cold(spec, n: int) -> list[float]:
    """The dynamic plan of the first scenarios with a model built for each (cold)."""
    times = []
    seen = []
    for task in expand(spec):
        if len(times) >= n:
            break
        if task.scenario_index in seen:
            continue
        seen.append(task.scenario_index)
        t = time.perf_counter()
        plan_dynamic(task.scenario, model=TissueModel.from_scenario(task.scenario))
        times.append(time.perf_counter() - t)
    return times


def main() -> None:
    args = _arguments()
    spec = study_from_dict(study(args))
    t_all = time.perf_counter()
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.out or Path(tmp) / "planners"
        run = run_study(
            spec,
            folder,
            scheduler="serial" if args.serial else None,
            workers=args.workers,
            progress=lambda d, n: print(f"{d}/{n} tasks ({time.perf_counter() - t_all:.0f} s)",
                                        file=sys.stderr),
        )  # fmt: skip
    whole = time.perf_counter() - t_all
    _write_csv(run.rows, args.section)
    cold = _cold(spec, args.cold)
    engine = "serially" if args.serial else f"on a LocalCluster of {args.workers} workers"
    lines = [
        f"## Planners on random scenarios: {', '.join(args.planners)}",
        "",
        f"Command: `python benchmarks/planners.py --scenarios {args.scenarios} "
        f"--worlds {args.worlds} --pool {args.pool} --seed {args.seed}"
        + (" --serial" if args.serial else f" --workers {args.workers}")
        + (
            f" --planners '{';'.join(args.planners)}'"
            if list(args.planners) != list(PLANNERS)
            else ""
        )
        + (f" --section {args.section}" if args.section != "planners" else "")
        + "`  ",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores, {platform.system()} "
        f"{platform.release()}; Python {platform.python_version()}, numpy {np.__version__}, "
        f"scipy {scipy.__version__}; needlesteer {__version__}  ",
        f"Date: {time.strftime('%Y-%m-%d')}; the study {engine} in {whole:.0f} s; "
        f"{load_note(load)}"
        + (f" ({run.resumed} of {run.tasks} tasks resumed)" if run.resumed else ""),
        "",
        f"{args.scenarios} scenarios drawn in the paper phantom (`needlesteer.draws`), each "
        "planned by "
        + "; ".join(f"`{name}`, {ABOUT[name]}" for name in args.planners)
        + f"; and executed in the planner's own model (consistency only: "
        f"the dynamic planner predicts with that model) and in {args.worlds} perturbed worlds "
        f"per scenario, from a pool of {args.pool} (curvature, modulus, friction, axial loss "
        f"each within +-{args.fraction:.0%}; every plan of a scenario meets the same worlds). "
        "Every planner's arc lengths are commanded as base travel through the model's "
        "puncture and axial loss. Success: executed target "
        "error <= 1 mm and no collision; the interval is Wilson's. The last table pairs "
        f"each planner with `{args.planners[0]}` in the same worlds: the runs only one of "
        "the two gets right, and the exact McNemar test of those. Run on the study engine "
        "(`needlesteer.study`, one task per scenario and planner, each with a private copy of "
        "the shared model's compliance). "
        f"Every run: `benchmarks/{args.section}-runs.csv`.",
        "",
        summary_tables("planners", run.rows).rstrip(),
        "",
        f"Planning times are each task's, on its worker, computing its own compliance columns "
        f"(the factorisation shared). With a model built for the one scenario (cold: "
        f"assembly, factorisation and every compliance column anew) the dynamic plan takes "
        f"{np.median(cold):.1f} s (median of the first {len(cold)} scenarios, model build "
        "included, in this process after the study).",
    ]
    text = "\n".join(lines) + "\n"
    update_section(args.section, text)
    print(text)


if __name__ == "__main__":
    main()
