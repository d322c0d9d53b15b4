"""Robust planning's cost against the nominal dynamic plan, in one process.

For each of ``--scenarios`` scenarios drawn as ``benchmarks/planners.py`` draws them (the
study's tasks, seed 0), the dynamic plan and the robust plan (``needlesteer.robust``, all
five candidates, the perturbed worlds' distribution), each on a private copy of one shared
model's compliance as a study's task has (the factorisation shared, every compliance
column its own): wall time and the chosen candidate. Both are timed in the
same run, so their ratio is this machine's, whatever its load. Then the outcome model's
error: the chosen plan's quadratic (``needlesteer.robust.outcome_model``) against its
direct insertion, at the same 2 mm steps, in ``--checks`` worlds drawn from the
distribution.

Run: ``python benchmarks/robust.py --scenarios 10 --checks 4`` (about 5 minutes on a quiet
2-core machine).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from results_file import load_note, machine_line, update_section
from threadpoolctl import threadpool_limits

from needlesteer.planning.rolling import plan_dynamic
from needlesteer.robust import _outcome, outcome_model, plan_robust, quick_protocol
from needlesteer.study import expand, study_from_dict
from needlesteer.tissue.model import TissueModel


def _spec(n: int):
    return study_from_dict(
        {
            "kind": "planners",
            "seed": 0,
            "scenario": "paper-phantom",
            "count": n,
            "tolerance_mm": 1.0,
            "worlds": {"pool": 12, "per_scenario": 3, "fraction": 0.3},
            "planners": {"names": ["robust"]},
        }
    )


def _model_errors(s, model, u, plan, draws) -> list[tuple[float, float]]:
    """The outcome model's error (tip-to-target vector, worst clearance) in drawn worlds."""
    quick = quick_protocol(s)
    base = np.diff(model.base_for_tip_arc(plan.insertion_depths_mm), prepend=0.0)
    m = outcome_model(plan, s, model, u, base, quick)
    out = []
    for d in draws:
        world = u.apply(s, d)
        wmodel = TissueModel.from_scenario(world, share=model, scaled_share=True, private=True)
        y, _, needs = _outcome(world, wmodel, plan, base, quick)
        got = m(np.array([[d[n] for n in m.names]]))[0]
        clear = np.abs(got[3:] - (y[3:] - needs)).max() if len(y) > 3 else 0.0
        out.append((float(np.linalg.norm(got[:3] - y[:3])), float(clear)))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", type=int, default=10)
    parser.add_argument("--checks", type=int, default=4, help="drawn worlds per scenario")
    args = parser.parse_args()
    rng = np.random.default_rng(1)
    load_before = os.getloadavg()[0]
    errors: list[tuple[float, float]] = []
    spec = _spec(args.scenarios)
    tasks = list(expand(spec))
    shared = TissueModel.from_scenario(tasks[0].scenario)
    rows = []
    with threadpool_limits(1):
        for task in tasks:
            s = task.scenario
            nominal = TissueModel.from_scenario(s, share=shared, private=True)
            t = time.perf_counter()
            plan_dynamic(s, model=nominal)
            t_dyn = time.perf_counter() - t
            model = TissueModel.from_scenario(s, share=shared, private=True)
            t = time.perf_counter()
            chosen = plan_robust(s, model, spec.uncertainty, tolerance_mm=1.0)
            t_rob = time.perf_counter() - t
            rows.append((task.scenario_index, t_dyn, t_rob, chosen.chosen))
            draws = [spec.uncertainty.draw(s, rng) for _ in range(args.checks)]
            errors += _model_errors(s, model, spec.uncertainty, chosen.plan, draws)
            print(f"scenario {task.scenario_index}: dynamic {t_dyn:.1f} s, robust {t_rob:.1f} s "
                  f"({chosen.chosen})", flush=True)  # fmt: skip
    dyn = np.array([r[1] for r in rows])
    rob = np.array([r[2] for r in rows])
    tip, clr = np.array([e[0] for e in errors]), np.array([e[1] for e in errors])
    chosen_counts: dict[str, int] = {}
    for r in rows:
        chosen_counts[r[3]] = chosen_counts.get(r[3], 0) + 1
    lines = [
        "## Robust planning's cost",
        "",
        f"Command: `python benchmarks/robust.py --scenarios {args.scenarios} "
        f"--checks {args.checks}`  ",
        f"{machine_line()}; {load_note(load_before)}",
        "",
        f"{args.scenarios} scenarios of the planner comparison (`benchmarks/planners.py`'s "
        "draws, seed 0), each planned by the dynamic planner and by `plan_robust` (five "
        "candidates, 1000 draws of the +-30 % worlds, a 15-insertion outcome model a "
        "distinct candidate), one after the other in one process, each on a private copy "
        "of a shared model's compliance (as a study's task: every column its own).",
        "",
        "| | median | p90 | max |",
        "|---|---|---|---|",
        f"| dynamic plan | {np.median(dyn):.1f} s | {np.percentile(dyn, 90):.1f} s "
        f"| {dyn.max():.1f} s |",
        f"| robust plan | {np.median(rob):.1f} s | {np.percentile(rob, 90):.1f} s "
        f"| {rob.max():.1f} s |",
        f"| robust / dynamic, per scenario | {np.median(rob / dyn):.1f}x "
        f"| {np.percentile(rob / dyn, 90):.1f}x | {(rob / dyn).max():.1f}x |",
        "",
        "Chosen: " + ", ".join(f"{k} {v}" for k, v in sorted(chosen_counts.items())) + ".",
        "",
        f"The outcome model against direct insertions of the chosen plan in {len(errors)} "
        f"drawn worlds ({args.checks} a scenario): the tip-to-target vector off by "
        f"{np.median(tip):.3f} mm median, {np.percentile(tip, 90):.3f} mm p90, "
        f"{tip.max():.3f} mm at most; the worst obstacle clearance off by "
        f"{np.median(clr):.3f} mm median, {clr.max():.3f} mm at most (the tolerance is "
        "1 mm).",
    ]
    text = "\n".join(lines) + "\n"
    update_section("robust", text)
    print(text)


if __name__ == "__main__":
    main()
