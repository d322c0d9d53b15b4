"""A study's tasks: every draw made first, in one fixed order, then independent tasks.

:func:`expand` turns a :class:`~needlesteer.study.spec.StudySpec` into its tasks, drawing
everything random from ``numpy.random.default_rng(spec.seed)`` in the order the serial
benchmarks draw it, so that a task's outcome is a pure function of the task (and the
study): it is the same on any worker, in any order, in the first run or in a resumed one.

- ``planners``: the pool of worlds (``pool`` draws of the study's uncertainty in the base
  scenario), then per scenario ``i``: a random scenario (:func:`needlesteer.draws.random_scenario`)
  and the ``per_scenario`` worlds of the pool it meets (``rng.choice``, without replacement).
  One task per scenario and planner: plan, then execute in the planner's own model and in
  each of the scenario's worlds.
- ``closed-loop``: the pool, then per draw ``i``: a random scenario, its world of the pool
  (``rng.integers``), and with ``needle_errors`` a torsion lag in [0, 0.1] and a bevel
  error in [-3, 3] degrees. One task per draw: the plan, then the open and the closed loop
  in the world (the camera seeded ``seed * 100000 + i``).
- ``success``: ``count`` draws of the uncertainty in the scenario itself (as
  :func:`needlesteer.success.success_probability` draws them); one task per draw, executing
  the study's one plan (made once, by the caller: :func:`needlesteer.study.runner.study_plan`).

Cost: the draws only (O(count) random numbers and scenario copies); nothing is planned.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from needlesteer.draws import random_scenario
from needlesteer.scenario import Scenario
from needlesteer.study.spec import StudySpec

__all__ = ["Task", "expand", "world_pool"]


@dataclass(frozen=True)
class Task:
    """One independent piece of a study.

    Attributes
    ----------
    index : int
        Its place in the study (the key of its runs in the results).
    scenario_index : int
        The random scenario (``planners``, ``closed-loop``) or the draw (``success``).
    scenario : Scenario
        What is planned.
    planner : str
        Which planner plans it.
    worlds : tuple of int
        Pool indices of the worlds it is executed in (``success``: none).
    drawn : tuple of dict
        Each world's draw (``success``: the one draw).
    needle_errors : tuple of float
        ``closed-loop``: the world needle's torsion lag and bevel error (degrees).
    """

    index: int
    scenario_index: int
    scenario: Scenario
    planner: str
    worlds: tuple[int, ...] = ()
    drawn: tuple[dict[str, float], ...] = ()
    needle_errors: tuple[float, float] = (0.0, 0.0)


def world_pool(spec: StudySpec, rng: np.random.Generator) -> list[dict[str, float]]:
    """The study's pool of worlds: ``pool`` draws of its uncertainty in the base scenario."""
    return [spec.uncertainty.draw(spec.scenario, rng) for _ in range(spec.pool)]


def expand(spec: StudySpec) -> list[Task]:
    """Every task of the study, in order (module docstring).

    Examples
    --------
    >>> from needlesteer.study.spec import study_from_dict
    >>> spec = study_from_dict({"kind": "planners", "count": 2,
    ...                         "planners": {"names": ["static", "dynamic"]}})
    >>> [(t.index, t.scenario_index, t.planner, len(t.worlds)) for t in expand(spec)]
    [(0, 0, 'static', 3), (1, 0, 'dynamic', 3), (2, 1, 'static', 3), (3, 1, 'dynamic', 3)]
    """
    rng = np.random.default_rng(spec.seed)
    if spec.kind == "success":
        draws = [spec.uncertainty.draw(spec.scenario, rng) for _ in range(spec.count)]
        planner = str(spec.options["planner"])
        return [Task(i, i, spec.scenario, planner, drawn=(d,)) for i, d in enumerate(draws)]
    pool = world_pool(spec, rng)
    tasks: list[Task] = []
    for i in range(spec.count):
        s = random_scenario(spec.scenario, rng, name=f"draw-{i}")
        if spec.kind == "planners":
            chosen = rng.choice(spec.pool, size=spec.per_scenario, replace=False)
            worlds = tuple(int(w) for w in chosen)
            for name in spec.options["names"]:
                tasks.append(Task(len(tasks), i, s, name, worlds, tuple(pool[w] for w in worlds)))
            continue
        w = int(rng.integers(spec.pool))
        errors = (0.0, 0.0)
        if spec.options["needle_errors"]:
            errors = (float(rng.uniform(0.0, 0.1)), float(rng.uniform(-3.0, 3.0)))
        tasks.append(
            Task(i, i, s, str(spec.options["planner"]), (w,), (pool[w],), needle_errors=errors)
        )
    return tasks
