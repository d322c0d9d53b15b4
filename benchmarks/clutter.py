"""The fan against the sampling planners in clutter: 5, 10, 20 and 40 spheres.

Run: ``python benchmarks/clutter.py [--scenarios 10] [--seed 0] [--iterations 5000]``.

Each scenario keeps the paper phantom's block, entry and tissue, with a needle of curvature
5e-3 /mm (radius 200 mm, a needle that can steer around spheres of a few mm; the paper's
bends 10 times less). Its target is drawn at 80-120 mm depth, up to 8 mm off the entry's
axis in the insertion plane and up to 3 mm through the thickness; its ``count`` spheres
(radius 1-2.5 mm) are drawn uniformly in the box between the entry (15 mm past it) and
the target (5 mm short of it), within 6 mm of the line in the insertion plane and 4 mm
through the thickness; none within its radius plus 1 mm of the entry's axis start, of the
target or of another sphere (redrawn). Nothing guarantees that a collision-free plan exists.

Planners, every one with the tissue held still: the fan (``plan_static``; and with its
duty cycling), RRT and AO-RRT on OMPL (with duty-cycled spinning; RRT also without), each
with ``--iterations`` iterations and seed 1. Success is checked by independent geometry:
the plan's arcs sampled every 0.05 mm against every sphere (its clearance beyond the
needle's radius and the sphere's), and its end against the target (tolerance 0.5 mm). The
table gives, per sphere count, the success rate, the target error and the least clearance
(medians over the successes), and the planning time (median and p90 over all). The fan's
"collision" verdicts where a sampling planner found a collision-free plan are counted and
listed. Writes RESULTS.md (section ``clutter``).
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict

import numpy as np
from results_file import machine_line, update_section

from needlesteer.kinematics import positions_at_depths
from needlesteer.planning import PlanningProblem, plan_static
from needlesteer.planning.sampling import SamplingSettings, plan_sampling
from needlesteer.scenario import Scenario, load_scenario, scenario_from_dict, scenario_to_dict

COUNTS = (5, 10, 20, 40)
KAPPA = 5e-3


def clutter_scenario(count: int, rng: np.random.Generator) -> Scenario:
    """A scenario of ``count`` spheres between the entry and a drawn target (module docstring)."""
    d = scenario_to_dict(load_scenario("paper-phantom"))
    d["needle"]["curvature_per_mm"] = KAPPA
    d["insertion"]["segment_lengths_mm"] = [33.33, 33.33, 33.33]
    entry = np.asarray(d["entry"]["start_mm"], dtype=float)
    depth = rng.uniform(80.0, 120.0)
    target = entry + np.array([rng.uniform(-8.0, 8.0), depth, rng.uniform(-3.0, 3.0)])
    d["target"]["position_mm"] = target.round(3).tolist()
    spheres: list[tuple[np.ndarray, float]] = []
    tries = 0
    while len(spheres) < count and tries < 100000:
        tries += 1
        y = rng.uniform(entry[1] + 15.0, target[1] - 5.0)
        along = (y - entry[1]) / depth
        x = entry[0] + (target[0] - entry[0]) * along + rng.uniform(-6.0, 6.0)
        z = entry[2] + (target[2] - entry[2]) * along + rng.uniform(-4.0, 4.0)
        c = np.array([x, y, min(max(z, 0.5), 19.5)])
        r = float(rng.uniform(1.0, 2.5))
        near = [(target, 1.0), (entry, 1.0), *((o, ro + 0.5) for o, ro in spheres)]
        if all(np.linalg.norm(c - p) > r + pad for p, pad in near) and 0 < x < 80:
            spheres.append((c, r))
    d["obstacles"] = [
        {"name": f"S{i + 1}", "position_mm": c.round(3).tolist(), "radius_mm": round(r, 3)}
        for i, (c, r) in enumerate(spheres)
    ]
    return scenario_from_dict(d)


def checked(s: Scenario, result) -> tuple[float, float]:
    """(target error, least clearance beyond the needle's and the sphere's radius) of a plan,
    on its arcs sampled every 0.05 mm: the independent check."""
    problem = PlanningProblem.from_scenario(s)
    depth = float(result.lengths_mm.sum())
    at = np.linspace(0.0, depth, max(2, int(depth / 0.05)))
    bends = result.curvatures(problem.kappa)
    pts = positions_at_depths(
        problem.T_world_start, result.rotations_rad, result.lengths_mm, bends, at
    )
    centres = s.obstacle_positions_mm
    need = problem.obstacle_radii_mm + problem.needle_radius_mm
    d = np.linalg.norm(pts[:, None] - centres[None], axis=2) - need
    return float(np.linalg.norm(pts[-1] - problem.target_mm)), float(d.min())


def _planners(iterations: int):
    def sampling(planner, duty):
        def run(s):
            problem = PlanningProblem.from_scenario(s)
            settings = SamplingSettings(
                planner=planner, seed=1, iterations=iterations, duty_cycling=duty, margin_mm=0.0
            )
            return plan_sampling(problem, s.obstacle_positions_mm, settings)

        return run

    return {
        "fan (static)": lambda s: plan_static(s),
        "fan (static), duty cycling": lambda s: plan_static(s, duty_cycling=True),
        "rrt": sampling("rrt", True),
        "rrt, no spinning": sampling("rrt", False),
        "ao-rrt": sampling("ao-rrt", True),
    }


def _median(a: np.ndarray) -> str:
    return f"{np.median(a):.2g}" if len(a) else "-"


def _run(planners, cases):
    """Every planner on every (key, index, scenario) case: rows per (key, planner), and the
    fan's collision verdicts a sampling planner refuted."""
    rows: dict[tuple[str, str], list[tuple[bool, float, float, float]]] = defaultdict(list)
    missed: list[str] = []
    for key, i, s in cases:
        verdicts = {}
        for name, plan in planners.items():
            t = time.perf_counter()
            result = plan(s)
            dt = time.perf_counter() - t
            error, clearance = checked(s, result)
            ok = error <= s.tolerance_mm and clearance > 0.0
            rows[(key, name)].append((ok, error, clearance, dt))
            verdicts[name] = (result.status, ok)
        found = [n for n, (_, ok) in verdicts.items() if ok and not n.startswith("fan")]
        if verdicts["fan (static)"][0] == "collision" and found:
            missed.append(f"{key}, scenario {i}: the fan said collision, {found[0]} found a plan")
        print(key, i, {n: v[1] for n, v in verdicts.items()}, flush=True)
    return rows, missed


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", type=int, default=10, help="per sphere count")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--iterations", type=int, default=5000)
    args = ap.parse_args(argv)
    planners = _planners(args.iterations)
    cases = [("paper phantom", 0, load_scenario("paper-phantom"))]
    for count in COUNTS:
        rng = np.random.default_rng([args.seed, count])
        cases += [
            (f"{count} spheres", i, clutter_scenario(count, rng)) for i in range(args.scenarios)
        ]
    rows, missed = _run(planners, cases)
    lines = [
        "## The fan and the sampling planners in clutter",
        "",
        f"Command: `python benchmarks/clutter.py --scenarios {args.scenarios} --seed {args.seed} "
        f"--iterations {args.iterations}`. {machine_line()}.",
        "",
        f"{args.scenarios} seeded scenarios per sphere count (`benchmarks/clutter.py`: the paper "
        f"phantom's block, a needle of {KAPPA:g} /mm, spheres of radius 1-2.5 mm between the "
        "entry and a target at 80-120 mm), and the paper's phantom itself (its needle, its five "
        "point markers), tissue held still; the sampling planners keep no margin beyond the "
        "radii. Success: within 0.5 mm of the target and clear of every sphere, checked on the "
        "arcs every 0.05 mm. Error and clearance: medians over the successes; time over all "
        "runs.",
        "",
        "| case | planner | success | error mm | least clearance mm | median s | p90 s |",
        "|---|---|---|---|---|---|---|",
    ]
    for key in dict.fromkeys(k for k, _, _ in cases):
        for name in planners:
            r = rows[(key, name)]
            ok = np.array([x[0] for x in r])
            err = np.array([x[1] for x in r])[ok]
            clr = np.array([x[2] for x in r])[ok]
            t = np.array([x[3] for x in r])
            lines.append(
                f"| {key} | {name} | {ok.sum()}/{len(ok)} | {_median(err)} | {_median(clr)} | "
                f"{np.median(t):.3g} | {np.percentile(t, 90):.3g} |"
            )
    lines += [
        "",
        f'The fan\'s "collision" where a sampling planner found a clear plan: {len(missed)}.',
    ]
    lines += [f"- {m}" for m in missed]
    update_section("clutter", "\n".join(lines))


if __name__ == "__main__":
    main()
