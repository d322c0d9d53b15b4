"""Time the calibration of the paper phantom on its 3-rotation recording; write RESULTS.md.

Run: ``python benchmarks/bench_calibrate.py [--repeats N] [--fit ...]``. Each run is a whole
``calibrate`` call (the tissue model built once, then one simulation per residual
evaluation), the median of N runs, with the number of simulations and the time of one.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import numpy as np
import scipy
from results_file import update_section

from needlesteer import __version__
from needlesteer.calibrate import calibrate
from needlesteer.observations import load_observations
from needlesteer.scenario import load_scenario

DEFAULT_FIT = "curvature,friction,cutting,axial-loss,relaxation"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--fit", default=DEFAULT_FIT)
    parser.add_argument("--scenario", default="paper-phantom")
    args = parser.parse_args()
    scenario = load_scenario(args.scenario)
    obs = load_observations("paper-3rotation")
    fit = args.fit.split(",")
    times, sims, chi2 = [], [], []
    for _ in range(args.repeats):
        t = time.perf_counter()
        cal = calibrate(scenario, obs, fit)
        times.append(time.perf_counter() - t)
        sims.append(cal.evaluations)
        chi2.append(cal.chi2)
    med = statistics.median(times)
    lines = [
        "## Calibration (the paper phantom on its 3-rotation recording)",
        "",
        f"Command: `python benchmarks/bench_calibrate.py --repeats {args.repeats} --fit "
        f"{args.fit} --scenario {args.scenario}`  ",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores, {platform.system()} "
        f"{platform.release()}; Python {platform.python_version()}, numpy {np.__version__}, "
        f"scipy {scipy.__version__}; needlesteer {__version__}  ",
        f"Date: {time.strftime('%Y-%m-%d')}",
        "",
        "| what | value |",
        "|---|---|",
        f"| whole calibration, median of {args.repeats} | {med:.1f} s "
        f"({min(times):.1f} to {max(times):.1f} s) |",
        f"| simulations per calibration | {statistics.median(sims):.0f} |",
        f"| one simulation (median time / simulations) | "
        f"{1e3 * med / statistics.median(sims):.0f} ms |",
        f"| chi2 at the solution (no stated uncertainty: mm^2) | {statistics.median(chi2):.4g} |",
    ]
    text = "\n".join(lines) + "\n"
    update_section("calibration", text)
    print(text)


if __name__ == "__main__":
    main()
