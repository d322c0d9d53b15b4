"""Studies: many scenarios, worlds and planners as independent tasks, on Dask or in a loop.

A study file (:mod:`.spec`) says what to run; :func:`expand` (:mod:`.tasks`) draws
everything random first and cuts the study into tasks that are pure functions of
themselves; :func:`run_study` (:mod:`.engine`) runs them on a Dask cluster (a LocalCluster
by default, any cluster by its scheduler's address) or serially, each task's runs written
to the study's folder the moment they arrive (:mod:`.store`: Parquet, resumable);
:func:`summary_tables` (:mod:`.summary`) turns the runs into the tables. What a worker
computes for a task, and the tissue models it keeps between tasks, is :mod:`.runner`.
"""

from needlesteer.study.engine import StudyRun, StudyTaskError, plan_digest, run_study
from needlesteer.study.spec import KINDS, StudyError, StudySpec, read_study, study_from_dict
from needlesteer.study.store import StudyStore
from needlesteer.study.summary import summary_tables
from needlesteer.study.tasks import Task, expand

__all__ = [
    "KINDS",
    "StudyError",
    "StudyRun",
    "StudySpec",
    "StudyStore",
    "StudyTaskError",
    "Task",
    "expand",
    "plan_digest",
    "read_study",
    "run_study",
    "study_from_dict",
    "summary_tables",
]
