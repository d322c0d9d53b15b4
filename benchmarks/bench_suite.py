"""Time the test suite: the README's test command in full, and the quick loop without the
``slow`` tests; write RESULTS.md.

Run: ``python benchmarks/bench_suite.py [--repeats N]``. Each run is a fresh ``pytest``
process (on every core, as the README's command runs it); medians of N runs.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

from results_file import update_section

from needlesteer import __version__

ROOT = Path(__file__).resolve().parents[1]


def wall_s(args: list[str]) -> tuple[float, str]:
    """Wall time of one pytest run, s, and its closing line."""
    t = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=False,
    )
    elapsed = time.perf_counter() - t
    if done.returncode != 0:
        raise SystemExit(f"pytest {' '.join(args)} failed:\n{done.stdout[-3000:]}")
    return elapsed, done.stdout.strip().splitlines()[-1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=1)
    args = parser.parse_args()
    rows = []
    for what, extra in (
        ("`pytest` (the README's test command)", []),
        ("`pytest -m 'not slow'`", ["-m", "not slow"]),
    ):
        runs = [wall_s(extra) for _ in range(args.repeats)]
        times = [r[0] for r in runs]
        rows.append((what, statistics.median(times), min(times), max(times), runs[-1][1]))
    lines = [
        "## Test suite",
        "",
        f"Command: `python benchmarks/bench_suite.py --repeats {args.repeats}`  ",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores, {platform.system()} "
        f"{platform.release()}; Python {platform.python_version()}; needlesteer {__version__}  ",
        f"Date: {time.strftime('%Y-%m-%d')}",
        "",
        "Wall time of a fresh pytest process on every core (pytest-xdist), median of the runs.",
        "",
        "| what | median | range | pytest's last line |",
        "|---|---|---|---|",
    ]
    for what, med, lo, hi, last in rows:
        lines.append(f"| {what} | {med:.0f} s | {lo:.0f} to {hi:.0f} s | {last.strip('= ')} |")
    text = "\n".join(lines) + "\n"
    update_section("suite", text)
    print(text)


if __name__ == "__main__":
    main()
