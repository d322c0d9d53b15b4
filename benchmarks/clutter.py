"""The fan against the sampling planners in clutter: 5, 10, 20 and 40 spheres and vessels.

Run: ``python benchmarks/clutter.py [--scenarios 10] [--seed 0] [--iterations 5000]
[--tissue-scenarios 5]``.

Each scenario keeps the paper phantom's block, entry and tissue, with a needle of curvature
5e-3 /mm (radius 200 mm, a needle that can steer around spheres of a few mm; the paper's
bends 10 times less). Its target is drawn at 80-120 mm depth, up to 8 mm off the entry's
axis in the insertion plane and up to 3 mm through the thickness; its ``count`` spheres
(radius 1-2.5 mm) are drawn uniformly in the box between the entry (15 mm past it) and
the target (5 mm short of it), within 6 mm of the line in the insertion plane and 4 mm
through the thickness; none within its radius plus 1 mm of the entry's axis start, of the
target or of another sphere (redrawn). A quarter of the ``count`` obstacles (rounded down)
are vessels instead: straight tubes (``kind = "tube"``) of radius 0.5-1.2 mm and 10-20 mm
long, centred where a sphere would be, in a random direction, none within its radius plus
1 mm of the target or the entry. Nothing guarantees that a collision-free plan exists.

Planners, every one with the tissue held still: the fan (``plan_static``; and with its duty
cycling), RRT and AO-RRT on OMPL (with duty-cycled spinning; RRT also without), each with
``--iterations`` iterations and seed 1. Success is checked by independent geometry: the
plan's arcs sampled every 0.05 mm against every sphere (its clearance beyond the needle's
radius and the sphere's; each vessel's from its centre line less its radius), and its end
against the target (tolerance 0.5 mm). The table gives, per sphere count, the success rate,
the target error and the least clearance (medians over the successes), and the planning time
(median and p90 over all). The fan's "collision" verdicts where a sampling planner found a
collision-free plan are counted and listed.

In deforming tissue (the first ``--tissue-scenarios`` scenarios of each count, the paper
phantom's tissue model of each scenario's markers): the dynamic fan (``plan_dynamic``) and
``rrt`` as ``plan --planner rrt`` runs it
(:func:`needlesteer.planning.sampling_tissue.plan_in_tissue`), each plan executed by the
tissue model at the scenario's speed; success is judged on that execution: the tip within
0.5 mm of the moved target when it stops, and every sphere and vessel, where the tissue
moves it (a vessel by its centre line's points), clear of the tip's track
(:func:`needlesteer.analysis.executed_outcome`). Writes RESULTS.md (section ``clutter``).
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict

import numpy as np
from results_file import machine_line, update_section

from needlesteer.analysis import executed_outcome
from needlesteer.kinematics import positions_at_depths
from needlesteer.planning import PlanningProblem, plan_static
from needlesteer.planning.rolling import plan_dynamic
from needlesteer.planning.sampling import SamplingSettings, plan_sampling
from needlesteer.planning.sampling_tissue import plan_in_tissue
from needlesteer.scenario import Scenario, load_scenario, scenario_from_dict, scenario_to_dict
from needlesteer.simulate import simulate_in_tissue
from needlesteer.tissue.model import TissueModel
from needlesteer.tissue.travel import base_for_tip_arc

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
    tubes: list[tuple[np.ndarray, float]] = []
    n_tubes = count // 4
    tries = 0
    while len(spheres) + len(tubes) < count and tries < 100000:
        tries += 1
        y = rng.uniform(entry[1] + 15.0, target[1] - 5.0)
        along = (y - entry[1]) / depth
        x = entry[0] + (target[0] - entry[0]) * along + rng.uniform(-6.0, 6.0)
        z = entry[2] + (target[2] - entry[2]) * along + rng.uniform(-4.0, 4.0)
        c = np.array([x, y, min(max(z, 0.5), 19.5)])
        if len(tubes) < n_tubes:
            r = float(rng.uniform(0.5, 1.2))
            axis = rng.normal(size=3)
            ends = c + np.outer([-0.5, 0.5], axis / np.linalg.norm(axis) * rng.uniform(10, 20))
            line = np.clip(ends, [0.5, 0.5, 0.5], [79.5, 119.5, 19.5])
            if all(_to_segment(p, line) > r + 1.0 for p in (target, entry)):
                tubes.append((line, r))
            continue
        r = float(rng.uniform(1.0, 2.5))
        near = [(target, 1.0), (entry, 1.0), *((o, ro + 0.5) for o, ro in spheres)]
        if all(np.linalg.norm(c - p) > r + pad for p, pad in near) and 0 < x < 80:
            spheres.append((c, r))
    d["obstacles"] = [
        {"name": f"S{i + 1}", "position_mm": c.round(3).tolist(), "radius_mm": round(r, 3)}
        for i, (c, r) in enumerate(spheres)
    ]
    d["structures"] = [
        {"name": f"V{i + 1}", "kind": "tube", "points_mm": line.round(3).tolist(),
         "radius_mm": round(r, 3)}
        for i, (line, r) in enumerate(tubes)
    ]  # fmt: skip
    return scenario_from_dict(d)


def _to_segment(p: np.ndarray, line: np.ndarray) -> float:
    """Distance from the points ``p`` (..., 3) to the segment ``line`` (2, 3)."""
    a, b = line
    t = np.clip(((p - a) @ (b - a)) / float((b - a) @ (b - a)), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[..., None] * (b - a)), axis=-1)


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
    need = s.obstacle_radii_mm + problem.needle_radius_mm
    d = (np.linalg.norm(pts[:, None] - centres[None], axis=2) - need).min()
    for tube in s.structures:  # each vessel from its centre line, less its radius
        line, r = np.asarray(tube.points_mm), float(tube.radii_mm[0])
        d = min(d, float(_to_segment(pts, line).min()) - r - problem.needle_radius_mm)
    return float(np.linalg.norm(pts[-1] - problem.target_mm)), float(d)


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


def _in_tissue(cases, iterations: int):
    """The dynamic fan and rrt in deforming tissue, judged by their executions in the model:
    rows per (key, planner) as :func:`_run`'s."""
    shared = TissueModel.from_scenario(load_scenario("paper-phantom"))
    rows: dict[tuple[str, str], list[tuple[bool, float, float, float]]] = defaultdict(list)
    settings = SamplingSettings(seed=1, iterations=iterations, margin_mm=0.0)
    planners = {
        "fan (dynamic)": lambda s, m: plan_dynamic(s, model=m),
        "rrt, tissue model": lambda s, m: plan_in_tissue(
            s, m, PlanningProblem.from_scenario(s), settings
        )[0],
    }
    for key, i, s in cases:
        model = TissueModel.from_scenario(s, share=shared)
        verdicts = {}
        for name, plan in planners.items():
            t = time.perf_counter()
            result = plan(s, model)
            dt = time.perf_counter() - t
            base = np.diff(base_for_tip_arc(model, result.insertion_depths_mm), prepend=0.0)
            run = simulate_in_tissue(
                s, result.rotations_rad, base, model, duty_cycle=result.duty_cycle
            )
            out = executed_outcome(run, s.anatomy)
            need = {o.name: o.radius_mm + s.needle.radius_mm for o in s.obstacles}
            clear = min(
                (c - need.get(n, s.needle.radius_mm) for n, c in out["clearance_mm"].items()),
                default=np.inf,
            )
            error = out["target_error_mm"]
            ok = error <= s.tolerance_mm and clear > 0.0
            rows[(key, name)].append((ok, error, clear, dt))
            verdicts[name] = ok
        print("tissue", key, i, verdicts, flush=True)
    return rows, list(planners)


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
    ap.add_argument("--tissue-scenarios", type=int, default=5, help="per count, in the model")
    args = ap.parse_args(argv)
    planners = _planners(args.iterations)
    cases = [("paper phantom", 0, load_scenario("paper-phantom"))]
    for count in COUNTS:
        rng = np.random.default_rng([args.seed, count])
        cases += [
            (f"{count} spheres", i, clutter_scenario(count, rng)) for i in range(args.scenarios)
        ]
    rows, missed = _run(planners, cases)
    tissue_cases = [c for c in cases if c[1] < args.tissue_scenarios]
    tissue_rows, tissue_planners = _in_tissue(tissue_cases, args.iterations)
    lines = [
        "## The fan and the sampling planners in clutter",
        "",
        f"Command: `python benchmarks/clutter.py --scenarios {args.scenarios} --seed {args.seed} "
        f"--iterations {args.iterations} --tissue-scenarios {args.tissue_scenarios}`. "
        f"{machine_line()}.",
        "",
        f"{args.scenarios} seeded scenarios per sphere count (`benchmarks/clutter.py`: the paper "
        f"phantom's block, a needle of {KAPPA:g} /mm, spheres of radius 1-2.5 mm between the "
        "entry and a target at 80-120 mm, a quarter of the obstacles vessels of radius "
        "0.5-1.2 mm), and the paper's phantom itself (its needle, its five point markers), "
        "tissue held still; the sampling planners keep no margin beyond the "
        "radii. Success: within 0.5 mm of the target and clear of every sphere, checked on the "
        "arcs every 0.05 mm. Error and clearance: medians over the successes; time over all "
        "runs.",
        "",
        "| case | planner | success | error mm | least clearance mm | median s | p90 s |",
        "|---|---|---|---|---|---|---|",
    ]
    lines += _table(rows, [k for k, _, _ in cases], list(planners))
    lines += [
        "",
        f'The fan\'s "collision" where a sampling planner found a clear plan: {len(missed)}.',
    ]
    lines += [f"- {m}" for m in missed]
    lines += [
        "",
        f"In deforming tissue: the first {args.tissue_scenarios} scenarios of each count and "
        "the paper's phantom, in the paper phantom's tissue model; each plan executed by the "
        "model at the scenario's speed, judged on that execution (the tip within 0.5 mm of "
        "the moved target when it stops; every sphere and vessel, where the tissue moves it, "
        "clear of the tip's track). Time: planning, the model's insertions included.",
        "",
        "| case | planner | success | error mm | least clearance mm | median s | p90 s |",
        "|---|---|---|---|---|---|---|",
    ]
    lines += _table(tissue_rows, [k for k, _, _ in tissue_cases], tissue_planners)
    update_section("clutter", "\n".join(lines))


def _table(rows, keys, planners) -> list[str]:
    """The table's rows: per case and planner, success, medians and times."""
    lines = []
    for key in dict.fromkeys(keys):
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
    return lines


if __name__ == "__main__":
    main()
