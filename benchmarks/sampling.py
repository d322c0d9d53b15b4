"""``--planner rrt`` against a published Python kinodynamic RRT, side by side, in one run.

Run: ``python benchmarks/sampling.py [--runs 20] [--peer PATH]``.

The scenario is the paper's phantom with the tissue held still (the built-in
``paper-phantom``: entry, target G and the five point markers O1-O5), at needle curvature
radii of 300 and 700 mm. Each planner runs ``--runs`` seeds (1, 2, ...) at two clearance
margins, 2 mm (the peer's default) and 0.5 mm:

- ``rrt``: :func:`needlesteer.planning.sampling.plan_sampling` (OMPL's control RRT, the
  tip connected to the target by one duty-cycled arc); and ``rrt, no spinning``, the same
  with every segment at the needle's curvature (the connection two arcs), the needle the
  peer plans for. Both get 5000 iterations, the peer's default budget. The plan must keep
  ``margin`` beyond the needle's radius from each marker's centre.
- the peer, ``KinodynamicRRT`` of loganli6225/steerable-needle (``--peer``: the folder
  holding its ``needlesim`` package, ``src`` of a checkout; skipped without it; measured at
  its commit 8f80b1f of 2026-08-13). It is 2D
  (the XOY plane), on a 0.5 mm occupancy grid in which each marker is a disc of the
  needle's radius, with the margin on top, its goal tolerance 3 mm (its default), its
  other settings its defaults.

Every plan is then checked under exact geometry, by the same code for both: the needle's
path (the peer's re-rolled from its controls at its own step; ours the plan's arcs) against
the markers' centres, and its end against the target. Reported: how many runs succeed
within 3 mm and within 0.5 mm of the target, how many of those keep the margin and how
many only the needle's radius (collision-free), and the planning time (median, p90) of all
runs. Writes the table to RESULTS.md (section ``sampling``).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from results_file import machine_line, update_section

from needlesteer.kinematics import positions_at_depths
from needlesteer.planning import PlanningProblem
from needlesteer.planning.sampling import SamplingSettings, plan_sampling
from needlesteer.scenario import load_scenario

RADII_MM = (300.0, 700.0)
ITERATIONS = 5000  # the peer's default budget (its max_iterations), given to ours too
MARGINS_MM = (2.0, 0.5)


def _ours(problem, obstacles, radius, margin, seed, duty):
    """One run of our RRT: (time s, dense path (N, 3))."""
    p = replace(problem, kappa=1.0 / radius)
    settings = SamplingSettings(
        seed=seed, margin_mm=margin, duty_cycling=duty, iterations=ITERATIONS
    )
    t = time.perf_counter()
    r = plan_sampling(p, obstacles, settings)
    dt = time.perf_counter() - t
    depth = float(r.lengths_mm.sum())
    at = np.linspace(0.0, depth, max(2, int(depth / 0.05)))
    pts = positions_at_depths(
        p.T_world_start, r.rotations_rad, r.lengths_mm, r.curvatures(p.kappa), at
    )
    return dt, pts


def _peer(peer, problem, obstacles, radius, margin, seed):
    """One run of the peer's kinodynamic RRT in the XOY plane: (time s, dense path (N, 3))."""
    from needlesim.environments.grid_environment import GridEnvironment
    from needlesim.models.unicycle_needle import NeedleParams, State, rollout
    from needlesim.planning.rrt import KinodynamicRRT, RRTConfig

    env = GridEnvironment(width=80.0, height=150.0, resolution=0.5)
    for c in obstacles:
        env.add_circle(float(c[0]), float(c[1]), problem.needle_radius_mm)
    env.bake()
    params = NeedleParams(kappa=1.0 / radius)
    config = RRTConfig(margin=margin, seed=seed)
    entry, target = problem.T_world_start[:3, 3], problem.target_mm
    start = State(float(entry[0]), float(entry[1]), math.pi / 2)
    goal = State(float(target[0]), float(target[1]), math.pi / 2)
    t = time.perf_counter()
    result = KinodynamicRRT(env, params, config).plan(start, goal)
    dt = time.perf_counter() - t
    if not result.success:
        return dt, None
    pts = [np.array([start.x, start.y])]
    state = start
    for control in result.controls:
        trace = rollout(state, [control] * config.n_steps_per_extend, config.step_dt, params)
        pts += [np.array([s.x, s.y]) for s in trace[1:]]
        state = trace[-1]
    xy = np.array(pts)
    return dt, np.column_stack([xy, np.full(len(xy), entry[2])])


def _checked(path, problem, obstacles, margin):
    """(target error, clearance) of a dense path: its end to the target, and the least
    distance from the path to a marker's centre, less the needle's radius."""
    if path is None:
        return math.inf, -math.inf
    end = float(np.linalg.norm(path[-1] - problem.target_mm))
    d = np.linalg.norm(path[:, None, :] - np.asarray(obstacles)[None], axis=2).min()
    return end, float(d) - problem.needle_radius_mm


def _row(name, runs, margin):
    times = np.array([r[0] for r in runs])
    errors = np.array([r[1] for r in runs])
    clear = np.array([r[2] for r in runs])
    within3, within05 = errors <= 3.0, errors <= 0.5
    safe, free = clear >= margin - 1e-9, clear > 0.0
    return (
        f"| {name} | {within3.sum()} | {(within3 & safe).sum()} | {(within3 & free).sum()} | "
        f"{within05.sum()} | {(within05 & safe).sum()} | "
        f"{np.median(times) * 1000:.0f} | {np.percentile(times, 90) * 1000:.0f} |"
    )


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--peer", type=Path, help="the folder holding the peer's needlesim package")
    args = ap.parse_args(argv)
    if args.peer is not None:
        sys.path.insert(0, str(args.peer))
    s = load_scenario("paper-phantom")
    problem, obstacles = PlanningProblem.from_scenario(s), s.obstacle_positions_mm
    lines = [
        "## Sampling planners against a published Python kinodynamic RRT",
        "",
        f"Command: `python benchmarks/sampling.py --runs {args.runs}"
        + (" --peer PEER/src`" if args.peer else "`")
        + f". {machine_line()}.",
        "",
        "The paper's phantom, tissue held still; seeds 1.."
        f"{args.runs}. Counts of {args.runs} runs: within 3 mm of the target (the peer's "
        "tolerance), of those keeping the margin from every marker and collision-free "
        "(beyond the needle's radius), within 0.5 mm, of those keeping the margin; the "
        "planning time of all runs. Every check is exact geometry on the dense path, the "
        "same code for both planners.",
    ]
    for margin in MARGINS_MM:
        for radius in RADII_MM:
            lines += [
                "",
                f"Curvature radius {radius:g} mm, margin {margin:g} mm:",
                "",
                "| planner | <= 3 mm | and margin | and collision-free | <= 0.5 mm | and margin "
                "| median ms | p90 ms |",
                "|---|---|---|---|---|---|---|---|",
            ]
            for name, duty in (("rrt", True), ("rrt, no spinning", False)):
                runs = []
                for seed in range(1, args.runs + 1):
                    dt, path = _ours(problem, obstacles, radius, margin, seed, duty)
                    runs.append((dt, *_checked(path, problem, obstacles, margin)))
                lines.append(_row(name, runs, margin))
            if args.peer is not None:
                runs = []
                for seed in range(1, args.runs + 1):
                    dt, path = _peer(args.peer, problem, obstacles, radius, margin, seed)
                    runs.append((dt, *_checked(path, problem, obstacles, margin)))
                lines.append(_row("peer KinodynamicRRT", runs, margin))
            print("\n".join(lines[-5:]), flush=True)
    update_section("sampling", "\n".join(lines))


if __name__ == "__main__":
    main()
