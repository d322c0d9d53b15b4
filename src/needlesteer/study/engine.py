"""Running a study: its tasks on Dask (a LocalCluster, or any cluster), or in one loop.

:func:`run_study` expands the study into its tasks (:func:`~needlesteer.study.tasks.expand`),
opens its output folder (:class:`~needlesteer.study.store.StudyStore`: a resumed study
finds there the tasks already done) and runs the others:

- ``scheduler="serial"``: one after the other in this process, the brute force every
  engine run is checked against;
- ``scheduler=None`` (the default): a :class:`distributed.LocalCluster` of ``workers``
  processes (default: one per core), one thread each;
- ``scheduler="tcp://host:8786"`` (or any address a :class:`distributed.Client` takes):
  an existing cluster (dask-jobqueue's on an HPC queue, dask-kubernetes', a
  ``dask scheduler`` started by hand); a scheduler that does not answer within
  ``timeout_s`` is a :class:`~needlesteer.study.spec.StudyError`.

On Dask the study and the plan are scattered to every worker once, each task is submitted
under a key naming the study and the task, and the driver writes each task's runs the
moment its result arrives (``distributed.as_completed``): the driver is the only writer.
A worker that dies takes its running task with it; the scheduler runs that task again on
another worker (up to ``distributed.scheduler.allowed-failures`` times), and since only an
arrived result is written, a task's runs are written once. Each worker keeps its tissue
models between tasks (:mod:`needlesteer.study.runner`); at the end every worker writes
what its models added to the persistent compliance cache.

Cost: the tasks' own (one plan and a few tissue-model insertions each), spread over the
workers; Dask adds a few milliseconds a task, and every worker builds its models once.
"""

from __future__ import annotations

import hashlib
import logging
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from needlesteer.study.runner import keep_models, run_task, study_plan
from needlesteer.study.spec import StudyError, StudySpec
from needlesteer.study.store import StudyStore
from needlesteer.study.tasks import Task, expand

if TYPE_CHECKING:
    from needlesteer.planning import PlanResult

__all__ = ["StudyRun", "StudyTaskError", "plan_digest", "run_study"]

Progress = Callable[[int, int], None]


class StudyTaskError(RuntimeError):
    """A task that failed (an error in it, or its worker died too often); the runs of the
    tasks that finished are on disk, and running the study again retries it."""

    def __init__(self, index: int, exc: BaseException):
        self.index = index
        text = str(exc).splitlines()[0] if str(exc) else ""
        super().__init__(f"task {index} failed: {type(exc).__name__}: {text}")


@dataclass(frozen=True)
class StudyRun:
    """What :func:`run_study` did: the folder, the tasks in all, those run now and those
    found done, and every run on disk (in task order)."""

    folder: Path
    tasks: int
    ran: int
    resumed: int
    rows: list[dict[str, Any]]


def plan_digest(plan: PlanResult) -> str:
    """A hash of a plan's commands (a resumed success study checks its plan is the same)."""
    parts = [plan.rotations_rad, plan.insertion_depths_mm]
    if plan.duty_cycle is not None:
        parts.append(plan.duty_cycle)
    data = b"".join(np.ascontiguousarray(p, dtype=np.float64).tobytes() for p in parts)
    return hashlib.sha256(data).hexdigest()[:16]


def run_study(
    spec: StudySpec,
    folder: Path,
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    cache_dir: Path | str | None = None,
    timeout_s: float = 10.0,
    progress: Progress | None = None,
) -> StudyRun:
    """Run the study's tasks that its folder does not hold yet (module docstring).

    ``cache_dir``: the persistent compliance cache the workers read and write (a folder,
    ``"default"`` for each worker's own default, None for none). ``progress(done, total)``
    after each task written (done counts the resumed ones too).
    """
    client = None
    if scheduler not in (None, "serial"):  # a cluster that does not answer: before any work
        client = _client(scheduler, workers, timeout_s)
    tasks = expand(spec)
    plan = study_plan(spec, _local(cache_dir)) if spec.kind == "success" else None
    extra = {"plan": plan_digest(plan)} if plan is not None else {}
    store = StudyStore(folder, spec, len(tasks), extra)
    done = store.done()
    todo = [t for t in tasks if t.index not in done]
    count = [len(done)]

    def finished(index: int, rows: list[dict[str, Any]]) -> None:
        store.write(index, rows)
        count[0] += 1
        if progress is not None:
            progress(count[0], len(tasks))

    if progress is not None:
        progress(count[0], len(tasks))
    if todo and scheduler == "serial":
        for task in todo:
            try:
                rows = run_task(spec, task, plan, _local(cache_dir))
            except Exception as exc:
                raise StudyTaskError(task.index, exc) from exc
            finished(task.index, rows)
        keep_models(_local(cache_dir))
    elif todo:
        client = client or _client(scheduler, workers, timeout_s)
        _run_on_dask(client, spec, todo, plan, finished, scheduler is None, cache_dir)
    if client is not None and not todo:
        client.close()
    return StudyRun(Path(folder), len(tasks), len(todo), len(done), store.rows())


def _local(cache_dir: Path | str | None) -> Path | None:
    """The cache folder in this process (``"default"``: the user's cache folder)."""
    if cache_dir == "default":
        from needlesteer.tissue.cache import default_cache_dir

        return default_cache_dir()
    return Path(cache_dir) if cache_dir is not None else None


def _remote_keep(cache_dir: Path | str | None) -> int:
    return keep_models(_local(cache_dir))


def _run_task_remote(
    spec: StudySpec, task: Task, plan: PlanResult | None, cache_dir: Path | str | None
) -> list[dict[str, Any]]:
    return run_task(spec, task, plan, _local(cache_dir))


def _client(scheduler: str | None, workers: int | None, timeout_s: float) -> Any:
    """A client of the named scheduler, or of a new LocalCluster (closed with the client)."""
    from distributed import Client, LocalCluster

    if scheduler is None:
        n = workers or os.cpu_count() or 1
        cluster = LocalCluster(  # type: ignore[no-untyped-call]
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            # its HTTP server (metrics) on a free port: another cluster may hold 8787
            scheduler_kwargs={"dashboard_address": ":0"},
            silence_logs=logging.ERROR,
        )
        return Client(cluster, set_as_default=False)  # type: ignore[no-untyped-call]
    try:
        return Client(  # type: ignore[no-untyped-call]
            scheduler, timeout=timeout_s, set_as_default=False
        )
    except (OSError, ValueError, TypeError) as exc:
        text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise StudyError(
            [f"--scheduler {scheduler!r}: no Dask scheduler answered within {timeout_s:g} s "
             f"({text})"]
        ) from None  # fmt: skip


def _run_on_dask(
    client: Any,
    spec: StudySpec,
    todo: list[Task],
    plan: PlanResult | None,
    finished: Callable[[int, list[dict[str, Any]]], None],
    own_cluster: bool,
    cache_dir: Path | str | None,
) -> None:
    """The tasks on the client's cluster; the client closed at the end (and the cluster,
    when it is the study's own LocalCluster)."""
    from distributed import as_completed

    cluster = client.cluster if own_cluster else None
    try:
        spec_f = client.scatter(spec, broadcast=True)
        plan_f = client.scatter(plan, broadcast=True) if plan is not None else None
        futures = {
            client.submit(
                _run_task_remote,
                spec_f,
                task,
                plan_f,
                cache_dir,
                key=f"needlesteer-study-{spec.identity}-{task.index}",
                pure=False,
            ): task.index
            for task in todo
        }
        for future in as_completed(futures, loop=client.loop):  # type: ignore[no-untyped-call]
            try:
                rows = future.result()
            except Exception as exc:
                raise StudyTaskError(futures[future], exc) from exc
            finished(futures[future], rows)
        client.run(_remote_keep, cache_dir)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
