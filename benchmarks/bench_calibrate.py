"""Time the calibration of the paper phantom on its recordings; write RESULTS.md.

Run: ``python benchmarks/bench_calibrate.py [--repeats N] [--fit ...] [--observations ...]``.
Each run is a whole ``calibrate`` call (the tissue model built once, then one simulation
per recording and residual evaluation), the median of N runs, with the number of
evaluations and the time of one.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from dataclasses import replace

import numpy as np
import scipy
from results_file import update_section

from needlesteer import __version__
from needlesteer.calibration import calibrate
from needlesteer.observations import load_observations
from needlesteer.scenario import InteractionParameters, load_scenario

DEFAULT_FIT = "curvature,friction,cutting,axial-loss,relaxation"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--fit", default=DEFAULT_FIT)
    parser.add_argument("--scenario", default="paper-phantom")
    parser.add_argument("--observations", default="paper-3rotation,paper-4rotation")
    args = parser.parse_args()
    scenario = load_scenario(args.scenario)
    # start where the built-in phantom stood before its calibration (SPEC.md's curvature,
    # the interaction defaults), not at the shipped solution
    scenario = replace(
        scenario,
        needle=replace(scenario.needle, curvature_per_mm=4.1e-4),
        interaction=InteractionParameters(thickness_mm=scenario.interaction.thickness_mm),
    )
    obs = [load_observations(name) for name in args.observations.split(",")]
    fit = args.fit.split(",")
    times, sims, chi2, values = [], [], [], []
    for _ in range(args.repeats):
        t = time.perf_counter()
        cal = calibrate(scenario, obs, fit)
        times.append(time.perf_counter() - t)
        sims.append(cal.evaluations * len(obs))
        chi2.append(cal.chi2)
        values.append(cal.values)
    med = statistics.median(times)
    lines = [
        "## Calibration (the paper phantom on its recordings)",
        "",
        f"Command: `python benchmarks/bench_calibrate.py --repeats {args.repeats} --fit "
        f"{args.fit} --scenario {args.scenario} --observations {args.observations}`  ",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores, {platform.system()} "
        f"{platform.release()}; Python {platform.python_version()}, numpy {np.__version__}, "
        f"scipy {scipy.__version__}; needlesteer {__version__}  ",
        f"Date: {time.strftime('%Y-%m-%d')}",
        "",
        "| what | value |",
        "|---|---|",
        f"| whole calibration, median of {args.repeats} | {med:.1f} s "
        f"({min(times):.1f} to {max(times):.1f} s) |",
        "| start | curvature 4.1e-4 /mm and the interaction defaults (before calibration) |",
        f"| simulations per calibration (one per recording and evaluation) | "
        f"{statistics.median(sims):.0f} |",
        f"| one simulation (median time / simulations) | "
        f"{1e3 * med / statistics.median(sims):.0f} ms |",
        f"| chi2 at the solution (no stated uncertainty: mm^2) | {statistics.median(chi2):.4g} |",
        "| fitted (" + ", ".join(fit) + ") | " + ", ".join(f"{v:.4g}" for v in values[0]) + " |",
    ]
    text = "\n".join(lines) + "\n"
    update_section("calibration", text)
    print(text)


if __name__ == "__main__":
    main()
