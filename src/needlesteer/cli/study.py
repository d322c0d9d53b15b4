"""``needlesteer study STUDY.toml``: scenarios x worlds x planners as tasks on Dask.

The study file is read and checked first (:func:`needlesteer.study.read_study`: every
problem together, exit 2), then its output folder: a new folder is made; one that holds
this study's runs is resumed (only the tasks without runs are run); one that holds another
study's, or files that are not a study's, is refused (exit 2). The tasks run on a new
LocalCluster (``--workers``, default one per core), on an existing cluster
(``--scheduler ADDRESS``: one that does not answer in ``--scheduler-timeout`` seconds is
exit 2), or in this process (``--serial``). The workers keep their tissue models (the
factorisations) for the study's life but read no persistent compliance cache: a cached
block holds the columns of whatever ran before in its own order, and a task's outcome
would depend on it (:mod:`needlesteer.study.runner`). Each finished task's runs are in
``OUT/runs/`` at once; when all are done, ``OUT/summary.md`` and ``OUT/study.png`` (the
study's summary, rewritten by every run of the study) are written and the tables printed.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from needlesteer.cli.common import EXIT_OK, EXIT_RESULT, InputError, input_error, warn
from needlesteer.cli.parser import folder, int_in
from needlesteer.progress import Progress

__all__ = ["add_study_parser", "cmd_study"]


def add_study_parser(sub: Any) -> None:
    """Arguments of the study command."""
    st = sub.add_parser(
        "study",
        help="run a study (scenarios x worlds x planners, the closed loop, a probability of "
        "success) as tasks on Dask",
        description="Run the tasks of STUDY.toml on a Dask LocalCluster (or --scheduler, "
        "or --serial), appending each task's runs to OUT/runs/ (Parquet) as it finishes. "
        "Run it again to resume a study that was stopped. When every task is done, writes "
        "OUT/summary.md and OUT/study.png.",
    )
    st.add_argument("study", type=Path, metavar="STUDY.toml", help="the study file")
    st.add_argument(
        "--out",
        type=folder("--out"),
        help="the study's folder (default: STUDY-out beside the working folder); a folder "
        "of this study is resumed",
    )
    where = st.add_mutually_exclusive_group()
    where.add_argument(
        "--scheduler", metavar="ADDRESS", help="an existing Dask scheduler (tcp://host:8786)"
    )
    where.add_argument(
        "--workers",
        type=int_in(1, 4096, "--workers"),
        help="worker processes of the LocalCluster (default: one per core)",
    )
    where.add_argument("--serial", action="store_true", help="run the tasks in this process")
    st.add_argument(
        "--scheduler-timeout",
        type=float,
        default=10.0,
        metavar="S",
        help="seconds to wait for --scheduler to answer (default 10)",
    )
    st.add_argument("--no-figure", action="store_true", help="do not draw study.png")


def _spec(path: Path) -> Any:
    from needlesteer.study import StudyError, read_study

    try:
        return read_study(path)
    except StudyError as exc:
        raise input_error(exc) from None


def cmd_study(args: argparse.Namespace) -> int:
    """Run ``needlesteer study``; the exit code."""
    from needlesteer.output import write_text_atomic
    from needlesteer.study import StudyError, StudyTaskError, run_study, summary_tables

    if not args.scheduler_timeout > 0:
        raise InputError(f"--scheduler-timeout {args.scheduler_timeout:g}: must be > 0 seconds")
    spec = _spec(args.study)
    out = args.out or Path(f"{args.study.stem}-out")
    with Progress("study", unit="task") as bar:
        try:
            run = run_study(
                spec,
                out,
                scheduler="serial" if args.serial else args.scheduler,
                workers=args.workers,
                timeout_s=args.scheduler_timeout,
                progress=lambda done, total: bar.update(done, total=total),
            )
        except StudyError as exc:
            raise input_error(exc) from None
        except StudyTaskError as exc:
            bar.close()
            print(
                f"needlesteer: error: {exc}; the finished tasks' runs are in {out}/runs: "
                "run the study again to resume",
                file=sys.stderr,
            )
            return EXIT_RESULT
    if run.resumed:
        warn(f"{out}: resumed: {run.resumed} of {run.tasks} tasks were done before")
    level = float(spec.options.get("level", 0.95))
    tables = summary_tables(spec.kind, run.rows, level, spec.tolerance_mm)
    head = (
        f"# Study {spec.name!r} ({spec.kind}, identity {spec.identity})\n\n"
        f"{run.tasks} tasks ({run.ran} run now, {run.resumed} before), {len(run.rows)} runs "
        f"in `runs/`; seed {spec.seed}.\n\n"
    )
    write_text_atomic(out / "summary.md", head + tables)
    written = [str(out / "runs"), str(out / "summary.md")]
    if not args.no_figure:
        from needlesteer.plot import study_figure

        study_figure(spec.kind, run.rows, spec.tolerance_mm, out / "study.png")
        written.append(str(out / "study.png"))
    print(head + tables)
    print("Files: " + ", ".join(written))
    return EXIT_OK if len(run.rows) else EXIT_RESULT
