"""Time the planners, their parts and the whole CLI; write RESULTS.md.

The static and dynamic plans, inverse kinematics alone and for the fan's 21 starts, the
tissue model's build, and one rolling step of the dynamic planner split into what the
closed loop does at different times: the model following the executed segment, the two
basis simulations of the next one, and the re-plan from that state (the fan).

Run: ``python benchmarks/bench_plan.py [--repeats N]``. Medians of N runs (machines are shared
and noisy: compare ratios measured in one run, not absolute numbers across runs).
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from functools import partial
from pathlib import Path

import numpy as np
import scipy
from results_file import machine_line, update_section
from threadpoolctl import threadpool_limits

from needlesteer import __version__
from needlesteer.kinematics import inverse_kinematics, inverse_kinematics_many
from needlesteer.planning import plan_static
from needlesteer.planning.sampling_tissue import plan_rrt
from needlesteer.scenario import load_scenario

HERE = Path(__file__).resolve().parent


def median_s(fn: Callable[[], object], repeats: int) -> tuple[float, float, float]:
    """Median, min and max wall time of ``fn`` over ``repeats`` runs, s."""
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), min(times), max(times)


def median_of(fn: Callable[[], float], repeats: int) -> tuple[float, float, float]:
    """Median, min and max of the durations ``fn`` reports itself (the timed part of a run
    that must first set up its state), s."""
    times = [fn() for _ in range(repeats)]
    return statistics.median(times), min(times), max(times)


PAPER_NAMES = ("paper-phantom", "paper-phantom-4seg")


def dynamic_plan_seconds(repeats: int, names: Sequence[str] = PAPER_NAMES) -> dict[str, float]:
    """Median wall time of ``plan_dynamic`` on the named scenarios (both paper scenarios by
    default), the model built and its compliance columns cached, on one BLAS thread: names
    only old and new code both have."""
    from needlesteer.planning.rolling import plan_dynamic
    from needlesteer.tissue.model import TissueModel

    out = {}
    for name in names:
        s = load_scenario(name)
        model = TissueModel.from_scenario(s)
        plan_dynamic(s, model=model)  # the compliance columns of the region, once
        with threadpool_limits(1, "blas"):
            plan = partial(plan_dynamic, s, model=model)
            out[f"plan_dynamic({name}) s"] = median_s(plan, repeats)[0]
    return out


def against(rev: str, repeats: int, names: Sequence[str] = PAPER_NAMES) -> None:
    """The dynamic plan, this tree against ``rev`` in turns; a RESULTS.md section (its own
    for scenarios other than the paper's two)."""
    import json

    from against import old_against_new, table

    keys = [f"plan_dynamic({n}) s" for n in names]
    named = [] if tuple(names) == PAPER_NAMES else ["--names", ",".join(names)]
    rows = old_against_new(__file__, ["--one-dynamic", "3", *named], rev, repeats, keys)
    text = "\n".join(
        [
            "## The dynamic plan, this code against an earlier revision"
            + ("" if not named else f" ({', '.join(names)})"),
            "",
            f"Command: `python benchmarks/bench_plan.py --against {rev} --repeats {repeats}"
            + ("" if not named else f" --names {','.join(names)}")
            + "`  ",
            machine_line(),
            "",
            f"Old: `git archive {rev}`; new: this tree. Each run is a fresh process timing "
            "`plan_dynamic` 3 times (the model built and warmed, one BLAS thread); the "
            f"versions take turns, {repeats} processes each; medians of the processes' "
            "medians, and the median of the ratios of the pairs run back to back.",
            "",
            *table(rows, "s"),
        ]
    )
    update_section("planner-against" + ("" if not named else "-" + "-".join(names)), text)
    print(text)
    print(json.dumps({k: r for k, _, _, r, _ in rows}))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--against", metavar="REV", help="time the dynamic plan against REV")
    parser.add_argument(
        "--names",
        default=",".join(PAPER_NAMES),
        help="with --against: the scenarios to plan (e.g. paper-phantom-3d)",
    )
    parser.add_argument("--one-dynamic", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    names = tuple(n.strip() for n in args.names.split(",") if n.strip())
    if args.one_dynamic:
        import json

        print(json.dumps(dynamic_plan_seconds(args.one_dynamic, names)))
        return
    if args.against:
        against(args.against, args.repeats, names)
        return
    s3 = load_scenario("paper-phantom")
    s4 = load_scenario("paper-phantom-4seg")
    T0 = s3.entry.pose()
    target = np.asarray(s3.target.position_mm)
    kappa = s3.needle.curvature_per_mm

    def one_ik() -> object:
        return inverse_kinematics(
            T0, target, [33.33] * 3, kappa, [0.3, 0.0, 0.0], last_length_bounds_mm=(1e-3, 33.33)
        )

    def cli(cache: str | None) -> object:
        """The whole ``needlesteer plan`` process, with its tissue cache in ``cache`` (a
        fresh empty folder when None: a cold run)."""
        with tempfile.TemporaryDirectory() as out, tempfile.TemporaryDirectory() as empty:
            env = {**os.environ, "NEEDLESTEER_CACHE_DIR": cache or empty}
            return subprocess.run(
                [sys.executable, "-m", "needlesteer.cli", "plan", "--out", out],
                check=True,
                capture_output=True,
                env=env,
            )

    warm_cache = tempfile.mkdtemp(prefix="needlesteer-bench-cache-")
    cli(warm_cache)  # the first run fills the cache the warm runs read

    from needlesteer.planning.rolling import plan_dynamic
    from needlesteer.tissue.model import TissueModel

    m3, m4 = TissueModel.from_scenario(s3), TissueModel.from_scenario(s4)
    plan_dynamic(s3, model=m3)  # the compliance columns of the region, once
    plan_dynamic(s4, model=m4)
    dyn_repeats = max(1, args.repeats // 2)
    # one rolling step of paper-phantom-4seg from a given state (after segment 1 of the
    # plan): the tissue work (the prefix and the two basis simulations), then the fan
    from needlesteer.kinematics import forward_kinematics
    from needlesteer.planning.candidate_fan import fan_step
    from needlesteer.planning.problem import PlanningProblem
    from needlesteer.planning.refine import refine
    from needlesteer.planning.rolling import RollingTissuePredictor

    plan4 = plan_dynamic(s4, model=m4)
    s4_cost = replace(s4, planner=replace(s4.planner, aim="cost"))
    problem4 = PlanningProblem.from_scenario(s4)
    rot1, len1 = plan4.rotations_rad[:1], plan4.lengths_mm[:1]
    rest = plan4.lengths_mm[1:]
    T1 = forward_kinematics(problem4.T_world_start, rot1, len1, problem4.kappa)[-1]

    def prefix_work() -> RollingTissuePredictor:
        pred = RollingTissuePredictor(s4, m4)
        pred.begin_step(np.zeros(0), np.zeros(0), float(len1[0]))
        pred.begin_step(rot1, len1, float(rest[0]))
        return pred

    def basis_work() -> float:  # seconds of the two basis simulations alone
        pred = prefix_work()
        t = time.perf_counter()
        for _ in pred.prepare_steps(float(rest[0])):
            pass
        return time.perf_counter() - t

    ready = prefix_work()
    for _ in ready.prepare_steps(float(rest[0])):
        pass

    def fan_only() -> object:
        return fan_step(
            problem4, ready, T1, rot1, len1, rest, float(rest[-1]), plan4.target_final_mm
        )

    problem4_cost = PlanningProblem.from_scenario(s4_cost)

    def fan_and_refine() -> object:  # aim cost: the fan, then the chosen plan refined
        scored = fan_step(
            problem4_cost, ready, T1, rot1, len1, rest, float(rest[-1]), plan4.target_final_mm
        )
        chosen = min((it for it in scored if it[0].feasible), key=lambda it: it[0].cost)
        return refine(problem4_cost, ready, T1, list(rot1), list(len1), float(rest[-1]), chosen)

    starts = np.zeros((21, 3))
    starts[:, 0] = np.linspace(-np.pi, np.pi, 21)

    def many_ik() -> object:
        return inverse_kinematics_many(
            T0, target, [33.33] * 3, kappa, starts, last_length_bounds_mm=(1e-3, 33.33)
        )

    with threadpool_limits(1, "blas"):  # as a real-time loop runs them
        rolling_rows = [
            (
                "one rolling step of paper-phantom-4seg (step 2), the model following the "
                "executed segment 1 and its rest (the closed loop runs it with the needle)",
                median_s(prefix_work, dyn_repeats),
            ),
            (
                "one rolling step of paper-phantom-4seg (step 2), the two basis simulations "
                "of the next segment (the closed loop runs them while the needle inserts "
                "the segment before)",
                median_of(basis_work, dyn_repeats),
            ),
            (
                "one rolling step of paper-phantom-4seg (step 2) from a given state (the "
                "model's state and basis): the fan of 21, scored",
                median_s(fan_only, args.repeats),
            ),
            (
                "the same step with aim cost: the fan, then the chosen plan refined (the "
                "ring of 8 aims and the descent)",
                median_s(fan_and_refine, args.repeats),
            ),
        ]
    rows = [
        ("one IK solve (3 segments, paper target)", median_s(one_ik, 50 * args.repeats)),
        (
            "21 IK solves together (the fan's starts, inverse_kinematics_many)",
            median_s(many_ik, 10 * args.repeats),
        ),
        ("plan_static(paper-phantom)", median_s(lambda: plan_static(s3), args.repeats)),
        ("plan_static(paper-phantom-4seg)", median_s(lambda: plan_static(s4), args.repeats)),
        (
            "TissueModel.from_scenario(paper-phantom) (assembly, factorisation)",
            median_s(lambda: TissueModel.from_scenario(s3), dyn_repeats),
        ),
        (
            "plan_dynamic(paper-phantom), model built",
            median_s(lambda: plan_dynamic(s3, model=m3), dyn_repeats),
        ),
        (
            "plan_dynamic(paper-phantom-4seg), model built",
            median_s(lambda: plan_dynamic(s4, model=m4), dyn_repeats),
        ),
        (
            "plan_dynamic(paper-phantom-4seg, aim cost), model built",
            median_s(lambda: plan_dynamic(s4_cost, model=m4), dyn_repeats),
        ),
        (
            "plan_rrt(paper-phantom), tissue held still",
            median_s(lambda: plan_rrt(s3), args.repeats),
        ),
        (
            "plan_rrt(paper-phantom), model built: searched again where the model moves "
            "the markers, checked by its insertion",
            median_s(lambda: plan_rrt(s3, model=m3), dyn_repeats),
        ),
        *rolling_rows,
        (
            "`needlesteer plan`, cold: empty tissue cache (process: import, model assembly "
            "and factorisation, dynamic plan, plan.json, plan.png, the cache written)",
            median_s(lambda: cli(None), args.repeats),
        ),
        (
            "`needlesteer plan`, warm: the cache of an earlier run (no assembly, no "
            "factorisation, no column solve)",
            median_s(lambda: cli(warm_cache), args.repeats),
        ),
    ]
    shutil.rmtree(warm_cache, ignore_errors=True)
    lines = [
        "## Planner and CLI",
        "",
        f"Command: `python benchmarks/bench_plan.py --repeats {args.repeats}`  ",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores, {platform.system()} "
        f"{platform.release()}; Python {platform.python_version()}, numpy {np.__version__}, "
        f"scipy {scipy.__version__}; needlesteer {__version__}  ",
        f"Date: {time.strftime('%Y-%m-%d')}",
        "",
        "Wall time, median of the runs (min to max in brackets); the IK rows over 50x and 10x "
        "the runs, the tissue-model rows over half of them; the rolling-step rows on one "
        "BLAS thread.",
        "",
        "| what | median | range |",
        "|---|---|---|",
    ]
    for name, (med, lo, hi) in rows:
        lines.append(f"| {name} | {med * 1e3:.1f} ms | {lo * 1e3:.1f} to {hi * 1e3:.1f} ms |")
    text = "\n".join(lines) + "\n"
    update_section("planner", text)
    print(text)


if __name__ == "__main__":
    main()
