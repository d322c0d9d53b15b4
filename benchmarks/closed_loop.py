"""Closed loop vs open loop on seeded scenario-and-world draws; writes RESULTS.md.

Run: ``python benchmarks/closed_loop.py [--draws 200] [--noise-mm 0.2] [--rate-hz 12]
[--planner dynamic|rrt]``.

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
import time
from dataclasses import dataclass, field

import numpy as np
import scipy
from results_file import update_section

from needlesteer import __version__
from needlesteer.closed_loop import (
    ClosedLoopRun,
    NeedleErrors,
    ObservationSettings,
    run_closed_loop,
    run_open_loop,
)
from needlesteer.draws import random_scenario
from needlesteer.planning.rolling import plan_dynamic
from needlesteer.planning.sampling import SamplingSettings
from needlesteer.planning.sampling_tissue import plan_rrt
from needlesteer.scenario import load_scenario
from needlesteer.tissue.model import TissueModel
from needlesteer.world import PERTURBED, scaled_world


def _stats(errors: np.ndarray, ok: np.ndarray, hits: int) -> str:
    return (
        f"{np.median(errors):.2f} mm | {np.percentile(errors, 90):.2f} mm | {ok.mean():.0%} "
        f"| {hits}"
    )


def _arguments() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--draws", type=int, default=200)
    parser.add_argument("--noise-mm", type=float, default=0.2)
    parser.add_argument("--rate-hz", type=float, default=12.0)
    parser.add_argument("--pool", type=int, default=12)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--needle-errors", action="store_true")
    parser.add_argument("--planner", choices=["dynamic", "rrt"], default="dynamic")
    return parser.parse_args()


@dataclass
class _Tally:
    """The outcomes of the draws: errors, successes, collisions, controller times."""

    radius_mm: float
    closed_err: list[float] = field(default_factory=list)
    open_err: list[float] = field(default_factory=list)
    closed_ok: list[bool] = field(default_factory=list)
    open_ok: list[bool] = field(default_factory=list)
    closed_hit: int = 0
    open_hit: int = 0
    frame_s: list[float] = field(default_factory=list)
    replan_s: list[float] = field(default_factory=list)

    def add(self, cl: ClosedLoopRun, ol: ClosedLoopRun) -> None:
        for run, err, ok in (
            (cl, self.closed_err, self.closed_ok),
            (ol, self.open_err, self.open_ok),
        ):
            hit = min(run.clearance_mm.values(), default=np.inf) <= self.radius_mm
            err.append(run.target_error_mm)
            ok.append(run.target_error_mm <= 1.0 and not hit)
            if run is cl:
                self.closed_hit += int(hit)
            else:
                self.open_hit += int(hit)
        self.frame_s += list(cl.frame_seconds)
        self.replan_s += [r.seconds for r in cl.replans]


def _run_draws(args: argparse.Namespace, tally: _Tally, t_all: float) -> None:
    """Every draw: a scenario, a world of the pool, the plan, both loops in the world."""
    base = load_scenario("paper-phantom")
    rng = np.random.default_rng(args.seed)
    pool = [{k: float(rng.uniform(0.7, 1.3)) for k in PERTURBED} for _ in range(args.pool)]
    planner_model = TissueModel.from_scenario(base)
    pool_models = [TissueModel.from_scenario(scaled_world(base, w)) for w in pool]
    obs = ObservationSettings(rate_hz=args.rate_hz, noise_mm=args.noise_mm)
    for i in range(args.draws):
        s = random_scenario(base, rng, name=f"draw-{i}")
        w = int(rng.integers(args.pool))
        errors = (
            NeedleErrors(float(rng.uniform(0.0, 0.1)), float(rng.uniform(-3.0, 3.0)))
            if args.needle_errors
            else NeedleErrors()
        )
        model = TissueModel.from_scenario(s, share=planner_model)
        world = scaled_world(s, pool[w])
        wmodel = TissueModel.from_scenario(world, share=pool_models[w])
        plan = (
            plan_dynamic(s, model=model)
            if args.planner == "dynamic"
            else plan_rrt(s, SamplingSettings(seed=1), model=model)
        )
        cl = run_closed_loop(
            s,
            world,
            model=model,
            world_model=wmodel,
            plan=plan,
            errors=errors,
            observation=obs,
            rng=np.random.default_rng(args.seed * 100_000 + i),
        )
        ol = run_open_loop(
            plan, model, world, world_model=wmodel, errors=errors, rate_hz=args.rate_hz
        )
        tally.add(cl, ol)
        print(
            f"{i + 1}/{args.draws} ({time.perf_counter() - t_all:.0f} s): closed "
            f"{cl.target_error_mm:.2f} mm, open {ol.target_error_mm:.2f} mm",
            file=sys.stderr,
        )


def _report(args: argparse.Namespace, tally: _Tally, t_all: float) -> str:
    """The RESULTS.md section."""
    ce, oe = np.array(tally.closed_err), np.array(tally.open_err)
    fs, rs = np.array(tally.frame_s) * 1e3, np.array(tally.replan_s) * 1e3
    lines = [
        "## Closed loop vs open loop",
        "",
        f"Command: `python benchmarks/closed_loop.py --draws {args.draws} --noise-mm "
        f"{args.noise_mm:g} --rate-hz {args.rate_hz:g} --pool {args.pool} --seed {args.seed}"
        + (" --needle-errors" if args.needle_errors else "")
        + (f" --planner {args.planner}" if args.planner != "dynamic" else "")
        + "`  ",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores, {platform.system()} "
        f"{platform.release()}; Python {platform.python_version()}, numpy {np.__version__}, "
        f"scipy {scipy.__version__}; needlesteer {__version__}  ",
        f"Date: {time.strftime('%Y-%m-%d')}; whole run {time.perf_counter() - t_all:.0f} s",
        "",
        f"{args.draws} draws: a random scenario in the paper phantom and a world within "
        f"+-30 % of the planner's parameters (pool of {args.pool})"
        + (", with a torsion lag and a bevel error" if args.needle_errors else "")
        + f"; camera at {args.rate_hz:g} Hz with {args.noise_mm:g} mm noise. Errors are the "
        "world's truth when the tip stops; success: <= 1 mm and no collision.",
        "",
        "| loop | target error median | p90 | success | collisions |",
        "|---|---|---|---|---|",
        f"| open (the {args.planner} plan, no feedback) | "
        f"{_stats(oe, np.array(tally.open_ok), tally.open_hit)} |",
        f"| closed | {_stats(ce, np.array(tally.closed_ok), tally.closed_hit)} |",
        "",
        f"Median ratio open / closed: {np.median(oe) / np.median(ce):.1f}x.",
        "",
        "| controller time | median | p99 | worst |",
        "|---|---|---|---|",
        f"| per frame ({len(fs)} frames) | {np.median(fs):.2f} ms | "
        f"{np.percentile(fs, 99):.1f} ms | {fs.max():.1f} ms |",
        f"| per re-plan ({len(rs)} decisions: computing time, summed over the frames it "
        f"is spread over) | {np.median(rs):.1f} ms | "
        f"{np.percentile(rs, 99):.1f} ms | {rs.max():.1f} ms |",
    ]
    return "\n".join(lines) + "\n"


def main() -> None:
    args = _arguments()
    tally = _Tally(load_scenario("paper-phantom").needle.radius_mm)
    t_all = time.perf_counter()
    _run_draws(args, tally, t_all)
    text = _report(args, tally, t_all)
    name = "closed-loop" + ("-needle-errors" if args.needle_errors else "")
    update_section(name + ("" if args.planner == "dynamic" else f"-{args.planner}"), text)
    print(text)


if __name__ == "__main__":
    main()
