"""Closed loop vs open loop on seeded scenario-and-world draws; writes RESULTS.md.

Run: ``python benchmarks/closed_loop.py [--draws 200] [--noise-mm 0.2] [--rate-hz 12]
[--planner dynamic|rrt] [--workers 2 | --serial]``.

The draws run on the study engine (:mod:`needlesteer.study`, kind ``closed-loop``: one task
per draw, on a LocalCluster of ``--workers`` processes, or in this process with
``--serial``); each task's planner model and world model are private copies of the shared
ones (a draw's outcome is its own, whatever ran before it).

Each draw is a random scenario in the paper phantom (:func:`needlesteer.draws.random_scenario`)
and a world whose curvature, modulus, friction and axial loss are each within +-30 % of the
planner's (a pool of ``--pool`` worlds drawn once, their tissue models shared by the draws;
``--needle-errors`` adds a torsion lag in [0, 0.1] and a bevel error in [-3, 3] deg). The
dynamic planner plans it (with ``--planner rrt``, RRT on OMPL, duty-cycled, searched again
where the planner's model moves the markers: its spun segments are spun in the world and
steered at their curvatures); the plan is executed open loop in the world, and the closed loop
steers the same insertion from the camera's noisy frames. Errors are the world's truth when
the tip stops. Success: target error <= 1 mm and no collision.

Timing: every frame the controller handles is timed (the needle fit, the marker filter, the
tissue model's precomputation for the next decision, and its share of a pending fan); the
re-plan row sums each decision's computing time over the frames it is spread over.
"""

from __future__ import annotations

import argparse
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
from needlesteer.study import run_study, study_from_dict, summary_tables


def _arguments() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--draws", type=int, default=200)
    parser.add_argument("--noise-mm", type=float, default=0.2)
    parser.add_argument("--rate-hz", type=float, default=12.0)
    parser.add_argument("--pool", type=int, default=12)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--needle-errors", action="store_true")
    parser.add_argument("--planner", choices=["dynamic", "rrt"], default="dynamic")
    parser.add_argument("--workers", type=int, default=2, help="LocalCluster processes")
    parser.add_argument("--serial", action="store_true", help="the tasks in this process")
    return parser.parse_args()


def study(args: argparse.Namespace) -> dict:
    """The benchmark's study table (needlesteer.study.spec)."""
    return {
        "kind": "closed-loop",
        "name": "closed vs open loop",
        "seed": args.seed,
        "scenario": "paper-phantom",
        "count": args.draws,
        "tolerance_mm": 1.0,
        "worlds": {"pool": args.pool, "fraction": 0.3},
        "closed_loop": {
            "planner": args.planner,
            "noise_mm": args.noise_mm,
            "rate_hz": args.rate_hz,
            "needle_errors": args.needle_errors,
        },
    }


def main() -> None:
    args = _arguments()
    spec = study_from_dict(study(args))
    t_all = time.perf_counter()
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        run = run_study(
            spec,
            Path(tmp) / "closed-loop",
            scheduler="serial" if args.serial else None,
            workers=args.workers,
            progress=lambda d, n: print(f"{d}/{n} draws ({time.perf_counter() - t_all:.0f} s)",
                                        file=sys.stderr),
        )  # fmt: skip
    engine = "serially" if args.serial else f"on a LocalCluster of {args.workers} workers"
    lines = [
        "## Closed loop vs open loop",
        "",
        f"Command: `python benchmarks/closed_loop.py --draws {args.draws} --noise-mm "
        f"{args.noise_mm:g} --rate-hz {args.rate_hz:g} --pool {args.pool} --seed {args.seed}"
        + (" --needle-errors" if args.needle_errors else "")
        + (f" --planner {args.planner}" if args.planner != "dynamic" else "")
        + (" --serial" if args.serial else f" --workers {args.workers}")
        + "`  ",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores, {platform.system()} "
        f"{platform.release()}; Python {platform.python_version()}, numpy {np.__version__}, "
        f"scipy {scipy.__version__}; needlesteer {__version__}  ",
        f"Date: {time.strftime('%Y-%m-%d')}; the draws {engine} in "
        f"{time.perf_counter() - t_all:.0f} s; {load_note(load)}",
        "",
        f"{args.draws} draws: a random scenario in the paper phantom and a world within "
        f"+-30 % of the planner's parameters (pool of {args.pool})"
        + (", with a torsion lag and a bevel error" if args.needle_errors else "")
        + f"; camera at {args.rate_hz:g} Hz with {args.noise_mm:g} mm noise. Errors are the "
        "world's truth when the tip stops; success: <= 1 mm and no collision (Wilson's "
        "interval). The re-plan times are each decision's computing time, summed over the "
        "frames it is spread over.",
        "",
        summary_tables("closed-loop", run.rows).rstrip(),
    ]
    text = "\n".join(lines) + "\n"
    name = "closed-loop" + ("-needle-errors" if args.needle_errors else "")
    update_section(name + ("" if args.planner == "dynamic" else f"-{args.planner}"), text)
    print(text)


if __name__ == "__main__":
    main()
