"""The planner comparison on the study engine: serially and on a LocalCluster, one invocation.

Run: ``python benchmarks/study_scale.py [--scenarios 100] [--workers 2]``.

The study is :mod:`planners`'s (``benchmarks/planners.py``: random scenarios in the paper
phantom, its four planners without ``robust``, each plan executed in its own model and in
three perturbed worlds of a pool of 12). It is run twice in this invocation, each into a
fresh folder and with no persistent compliance cache: first with every task in this process
(``scheduler="serial"``), then on a LocalCluster of ``--workers`` processes of one thread
each. The two must give the same runs (every column but the timings); the section reports
both wall times and their ratio.
Writes RESULTS.md (section ``study-scale``).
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
from planners import study
from results_file import update_section

from needlesteer import __version__
from needlesteer.study import run_study, study_from_dict

_SPIN = (
    "import time\nt = time.perf_counter()\nx = 0\nfor i in range(30_000_000):\n"
    "    x += i * i\nprint(time.perf_counter() - t)"
)


def _ceiling(workers: int) -> float:
    """The machine's own speed-up on independent work: one pure-Python loop alone, then
    ``workers`` copies at once (the work per copy the same), the ratio of the throughputs."""
    import subprocess

    alone = float(subprocess.check_output([sys.executable, "-c", _SPIN], text=True))
    procs = [
        subprocess.Popen([sys.executable, "-c", _SPIN], stdout=subprocess.PIPE, text=True)
        for _ in range(workers)
    ]
    together = max(float(p.communicate()[0]) for p in procs)
    return workers * alone / together


def _outcomes(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if not k.endswith("_seconds")} for r in rows]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", type=int, default=100)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    four = ["static", "dynamic", "dynamic, aim cost", "rrt"]  # without the robust one
    table = study(argparse.Namespace(scenarios=args.scenarios, worlds=3, pool=12,
                                     fraction=0.3, seed=args.seed, planners=four))  # fmt: skip
    spec = study_from_dict(table)
    times, runs = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, scheduler in (("serial", "serial"), ("engine", None)):
            t = time.perf_counter()
            run = run_study(spec, Path(tmp) / name, scheduler=scheduler, workers=args.workers)
            times[name] = time.perf_counter() - t
            runs[name] = _outcomes(run.rows)
            print(f"{name}: {times[name]:.0f} s, {len(run.rows)} runs", file=sys.stderr)
    same = runs["serial"] == runs["engine"]
    ratio = times["serial"] / times["engine"]
    ceiling = _ceiling(args.workers)
    text = "\n".join(
        [
            "## The planner comparison on the study engine",
            "",
            f"Command: `python benchmarks/study_scale.py --scenarios {args.scenarios} "
            f"--workers {args.workers} --seed {args.seed}`  ",
            f"Machine: {platform.machine()}, {os.cpu_count()} cores, {platform.system()} "
            f"{platform.release()}; Python {platform.python_version()}, numpy {np.__version__}; "
            f"needlesteer {__version__}  ",
            f"Date: {time.strftime('%Y-%m-%d')}",
            "",
            f"`benchmarks/planners.py`'s study ({args.scenarios} scenarios x 4 planners = "
            f"{spec.count * 4} tasks, {len(runs['serial'])} executions), run twice in one "
            "invocation, each into a fresh folder with no persistent cache.",
            "",
            "| run | wall time | runs |",
            "|---|---|---|",
            f"| serial (one process, one BLAS thread) | {times['serial']:.0f} s "
            f"| {len(runs['serial'])} |",
            f"| LocalCluster, {args.workers} workers x 1 thread | {times['engine']:.0f} s "
            f"| {len(runs['engine'])} |",
            "",
            f"Speed-up {ratio:.2f}x; the runs are "
            + ("identical (every column but the timings)." if same else "NOT identical.")
            + f" The machine's own speed-up on {args.workers} independent pure-Python loops "
            f"(each the same work, run alone and then together): {ceiling:.2f}x.",
        ]
    )
    update_section("study-scale", text + "\n")
    print(text)


if __name__ == "__main__":
    main()
