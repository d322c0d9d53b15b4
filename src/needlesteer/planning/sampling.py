"""Sampling-based planners on OMPL: RRT and AO-RRT for the bevel-tip needle, tissue held still.

The fan (:mod:`~needlesteer.planning.fan`) looks at 21 starts of one family of plans; in
clutter it can miss a plan that exists. These planners search the needle's whole control
space instead, through OMPL's control layer (the pieces: :mod:`~needlesteer.planning.ompl_needle`):

- ``rrt``: OMPL's kinodynamic RRT (LaValle and Kuffner 2001) growing a tree of arcs from
  the entry; the entry and each new state are tried for a clear one-arc connection to the
  target, which makes the tip end on the target, not merely near it (Patil and Alterovitz
  2010 connect their tree the same way, with duty-cycled spinning). Half of the tree's
  motions bend at the needle's full curvature, the others at a uniform spinning share
  (:func:`~needlesteer.planning.ompl_needle.spin_share`). It stops at the first plan.
- ``ao-rrt``: asymptotically optimal in the insertion length (to within the 0.1 % each
  round must gain), after Hauser and Zhou's AO-RRT (2016) on the same RRT: the length is a
  state coordinate of the tree's metric, and rounds of RRT, each a fresh tree (restarted as
  in Ferguson and Stentz's anytime RRT, 2006), accept only plans shorter than the best so
  far (states whose length plus their straight distance to the target exceeds it are
  invalid), until the budget is spent or no shorter plan can exist. Each round finds a
  shorter plan, where there is one, with a probability that goes to 1 with its
  iterations (RRT's probabilistic completeness in the bounded space). (OMPL's own SST has
  no Python constructor in its wheels.)

Without duty-cycled spinning the controls are the bevel angle alone and the connection is
two full-curvature arcs (:func:`~needlesteer.planning.ompl_needle.two_arcs`). The found plan
is verified independently, as every plan: its clearances are bounded between the samples
(:func:`~needlesteer.planning.objective.plan_clearance`) and its cost is eq. 17's.

Reproducible: OMPL's random numbers are seeded before each plan and the budget is a count of
iterations (``time_limit_s`` is a guard: a plan it cuts short is not reproducible, and
says so). Cost: per iteration, one nearest-neighbour query (OMPL's, in C++), the propagation
steps of one motion and one connection attempt (:mod:`~needlesteer.planning.ompl_needle`);
AO-RRT keeps iterating to the end of its budget. Measured (``benchmarks/sampling.py``): the
paper's phantom at a 300 mm curvature radius and a 0.5 mm margin, 20 of 20 seeds end on the
target clear of the margin, 8 ms median, where a published Python kinodynamic RRT takes 643 ms
and ends within 3 mm; in clutter (``benchmarks/clutter.py``) RRT finds plans where the fan
says "collision".
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from needlesteer.duty_cycle import Arc, arc_to_point
from needlesteer.errors import NeedlesteerInputError
from needlesteer.planning.objective import evaluate_plan, plan_clearance
from needlesteer.planning.ompl_needle import (
    ControlSettings,
    NeedleSpace,
    ObstacleTrack,
    Sweep,
    control_curvature,
    control_setup,
    transport_step,
    two_arcs,
)
from needlesteer.planning.predictor import MarkerPredictor, RecordedPredictor, StaticPredictor
from needlesteer.planning.problem import PlanningProblem
from needlesteer.planning.result import PlanResult, Status
from needlesteer.reachability import reachability
from needlesteer.se3 import FloatArray

__all__ = ["SamplingPlanner", "SamplingSettings", "plan_sampling"]

SamplingPlanner = Literal["rrt", "ao-rrt"]


@dataclass(frozen=True)
class SamplingSettings:
    """How a sampling planner searches.

    Attributes
    ----------
    planner : {"rrt", "ao-rrt"}
    seed : int
        OMPL's random seed (> 0).
    iterations : int
        The budget: RRT iterations in all (AO-RRT spends all of it).
    time_limit_s : float
        A guard on the wall-clock time; a plan it stops is reported as not reproducible.
    duty_cycling : bool
        Controls include the spinning share (any curvature up to the needle's).
    margin_mm : float
        Clearance kept beyond the needle's and the obstacle's radii.
    step_mm : float
        Propagation step: motions are whole multiples of it.
    max_steps : int
        The longest motion, in steps.
    spacing_mm : float
        Largest spacing of the clearance samples along an arc.
    turn_weight_mm : float
        The tree's metric: mm per radian of orientation difference.
    goal_bias : float
        Share of samples drawn at the target.
    """

    planner: SamplingPlanner = "rrt"
    seed: int = 1
    iterations: int = 20000
    time_limit_s: float = 60.0
    duty_cycling: bool = True
    margin_mm: float = 0.5
    step_mm: float = 2.0
    max_steps: int = 10
    spacing_mm: float = 0.25
    turn_weight_mm: float = 10.0
    goal_bias: float = 0.05


def _ompl() -> tuple[Any, Any, Any]:
    try:
        from ompl import base as ob
        from ompl import control as oc
        from ompl import util as ou
    except ImportError as e:  # pragma: no cover - ompl is a declared dependency
        raise NeedlesteerInputError(
            "planner = 'rrt' needs OMPL (pip install ompl), which could not be imported"
        ) from e
    ou.setLogLevel(ou.LOG_NONE)
    return ob, oc, ou


@dataclass
class _Found:
    """A plan from the tree: each motion's bevel angle, curvature and length."""

    arcs: list[Arc]
    exact: bool


def plan_sampling(
    problem: PlanningProblem,
    obstacles_mm: FloatArray,
    settings: SamplingSettings | None = None,
    moving: RecordedPredictor | None = None,
) -> PlanResult:
    """Plan with RRT or AO-RRT in the tissue held still, or with the point obstacles where
    a recorded insertion moves them; see the module docstring.

    Parameters
    ----------
    problem : PlanningProblem
    obstacles_mm : ndarray, shape (K_markers, 3)
        The point obstacles' positions.
    settings : SamplingSettings, optional
    moving : RecordedPredictor, optional
        The point obstacles move with the insertion as this recorded one moved them: the
        search checks each sample against them at its own depth, and the plan's cost and
        clearance are this world's. The target is ``problem.target_mm``.

    Returns
    -------
    PlanResult
        ``reached``, or ``infeasible`` with the closest plan the tree found.
    """
    s = settings or SamplingSettings()
    ob, oc, ou = _ompl()
    ou.RNG.setSeed(int(s.seed))
    start = time.monotonic()
    budget = [s.iterations]
    sweep = _sweep(problem, obstacles_mm, s, moving)
    best, bound, rounds = _root(problem, sweep, s), math.inf, 0
    if best is not None:  # the tree's root connects: RRT's first plan, AO-RRT's first bound
        bound = sum(a.length_mm for a in best.arcs) * (1.0 - 1e-3)
        rounds = 1
    straight = float(np.linalg.norm(problem.target_mm - problem.T_world_start[:3, 3]))
    searching = best is None or s.planner == "ao-rrt"
    while (
        searching
        and budget[0] > 0
        and time.monotonic() - start < s.time_limit_s
        and bound > straight
    ):
        found = _search(ob, oc, problem, sweep, s, bound, budget, start)
        rounds += 1
        if found is None:
            break
        if not found.exact:  # the closest plan, kept only while there is no exact one
            best = best or found
            break
        best = found
        bound = sum(a.length_mm for a in found.arcs) * (1.0 - 1e-3)
        if s.planner == "rrt":
            break
    cut = budget[0] > 0 and time.monotonic() - start >= s.time_limit_s
    note = ""
    if s.planner == "ao-rrt" and best is not None and best.exact:
        note = f"ao-rrt: the shortest plan of {rounds} round(s) of search" + (
            f"; within 0.1 % of the straight distance ({straight:.4g} mm): no plan is shorter"
            if bound <= straight
            else f"; {s.iterations} iterations spent"
        )
    world = moving if moving is not None else StaticPredictor(problem.target_mm, obstacles_mm)
    return _result(problem, world, s, best, note, cut)


def _root(problem: PlanningProblem, sweep: Sweep, s: SamplingSettings) -> _Found | None:
    """The entry's own clear connection to the target, if it has one."""
    target = np.asarray(problem.target_mm, dtype=np.float64)
    arcs = _connect(
        problem.T_world_start, 0.0, problem.needle_length_mm, target, problem.kappa, sweep, s
    )
    return None if arcs is None else _Found(list(arcs), True)


def _sweep(
    problem: PlanningProblem,
    obstacles_mm: FloatArray,
    s: SamplingSettings,
    moving: RecordedPredictor | None = None,
) -> Sweep:
    k = problem.marker_count
    lower, upper = _box(problem, obstacles_mm)
    track = None
    if moving is not None and k:
        track = ObstacleTrack(moving.depth_mm, moving.markers_mm[:, 1 : 1 + k])
    return Sweep(
        centres_mm=np.asarray(obstacles_mm, dtype=np.float64).reshape(-1, 3)[:k],
        needs_mm=problem.obstacle_radii_mm[:k] + problem.needle_radius_mm + s.margin_mm,
        structures=problem.structures,
        structure_need_mm=problem.needle_radius_mm + s.margin_mm,
        lower_mm=lower,
        upper_mm=upper,
        spacing_mm=s.spacing_mm,
        track=track,
    )


def _box(problem: PlanningProblem, obstacles_mm: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The tissue block, or (without one) a box of the needle's length around the entry."""
    if problem.tissue_size_mm is not None:
        return np.zeros(3), np.asarray(problem.tissue_size_mm, dtype=np.float64)
    entry = problem.T_world_start[:3, 3]
    return entry - problem.needle_length_mm, entry + problem.needle_length_mm


def _search(
    ob: Any,
    oc: Any,
    problem: PlanningProblem,
    sweep: Sweep,
    s: SamplingSettings,
    bound: float,
    budget: list[int],
    started: float,
) -> _Found | None:
    """One RRT round: a plan shorter than ``bound`` (exact: through the target; else the
    closest the tree came), or None; spends ``budget``."""
    cap = min(problem.needle_length_mm, bound)
    kappa, target = problem.kappa, np.asarray(problem.target_mm, dtype=np.float64)

    def connect(state: Any) -> Arc | tuple[Arc, ...] | None:
        return _connect(NeedleSpace.frame(state), state[2][0], cap, target, kappa, sweep, s)

    setup, goal = control_setup(
        ob,
        oc,
        problem,
        sweep,
        cap,
        connect,
        ControlSettings(s.duty_cycling, s.step_mm, s.max_steps, s.turn_weight_mm, s.goal_bias),
        length_cost=s.planner == "ao-rrt",
    )

    def stop() -> bool:
        budget[0] -= 1
        return budget[0] < 0 or time.monotonic() - started >= s.time_limit_s

    setup.solve(ob.PlannerTerminationCondition(stop))
    found = _extract(setup, goal, s, kappa) if setup.haveSolutionPath() else None
    setup.clear()
    return found


def _connect(
    T: FloatArray,
    depth_mm: float,
    cap_mm: float,
    target: FloatArray,
    kappa: float,
    sweep: Sweep,
    s: SamplingSettings,
) -> tuple[Arc, ...] | None:
    """A clear connection from the frame ``T``, ``depth_mm`` into the insertion, to the
    target within ``cap_mm`` of insertion in all: with spinning one arc, without it two
    arcs at full curvature. (Trying the two arcs too where the one arc is blocked was
    measured: it found no plan more in the clutter benchmark's hard cases and made the
    paper's plan five times slower.)"""
    arcs: tuple[Arc, ...] | None
    remaining_mm = cap_mm - depth_mm
    if s.duty_cycling:
        arc = arc_to_point(T, target, kappa)
        arcs = None if arc is None else (arc,)
    else:
        arcs = two_arcs(T, target, kappa, remaining_mm)
    return arcs if arcs is not None and _clear(T, arcs, depth_mm, remaining_mm, sweep) else None


def _clear(
    T: FloatArray, arcs: tuple[Arc, ...], depth_mm: float, remaining_mm: float, sweep: Sweep
) -> bool:
    """The arcs from ``T`` (``depth_mm`` into the insertion) fit in ``remaining_mm`` and
    keep the sweep's slack."""
    if sum(a.length_mm for a in arcs) > remaining_mm:
        return False
    frame, depth = T, depth_mm
    for a in arcs:
        if a.length_mm > 0.0:
            # the last sample is the target itself: its slack is the block's and the obstacles'
            if sweep.arc_slack(frame, a.phi_rad, a.curvature_per_mm, a.length_mm, depth) < 0.0:
                return False
            frame = transport_step(frame, a.phi_rad, a.curvature_per_mm, a.length_mm)
            depth += a.length_mm
    return True


def _extract(setup: Any, goal: Any, s: SamplingSettings, kappa: float) -> _Found:
    """The solution path's motions, with the remembered connection of its last state."""
    path = setup.getSolutionPath()
    arcs: list[Arc] = []
    for i in range(path.getControlCount()):
        c = path.getControl(i)
        bend = control_curvature(c, kappa, s.duty_cycling)
        arcs.append(Arc(c[0], bend, path.getControlDuration(i)))
    last = path.getState(path.getStateCount() - 1)
    tail = goal.connections.get(NeedleSpace.key(last))
    if tail is not None:
        arcs.extend(tail)
    return _Found(arcs, setup.haveExactSolutionPath())


def _no_plan(problem: PlanningProblem, s: SamplingSettings, residual_mm: float) -> str:
    """Why no plan reached: out of the needle's reach whatever the plan (a bound of its
    geometry, :func:`~needlesteer.reachability.reachability`: it holds for any curvature up
    to the needle's, spun or not), or the search's budget spent."""
    found = (
        f"{s.planner} found no plan to within {problem.tolerance_mm:g} mm of the target in "
        f"{s.iterations} iterations (seed {s.seed}; the closest ends {residual_mm:.3g} mm away)"
    )
    reach = reachability(
        problem.T_world_start,
        problem.target_mm,
        problem.kappa,
        problem.nominal_lengths_mm,
        problem.needle_length_mm,
        problem.tolerance_mm,
    )
    if not reach.more_segments_may_help:
        return f"{found}; {reach.reason}: a bound of the needle's geometry, a proof"
    return f"{found}: not a proof that none exists"


def _result(
    problem: PlanningProblem,
    predictor: MarkerPredictor,
    s: SamplingSettings,
    best: _Found | None,
    note: str,
    cut: bool,
) -> PlanResult:
    """The plan of the best path found, verified: cost, clearance bound and status."""
    arcs = best.arcs if best is not None and best.arcs else [Arc(0.0, problem.kappa, 1e-9)]
    arcs = [a for a in arcs if a.length_mm > 0.0] or arcs[:1]
    angles = np.array([a.phi_rad for a in arcs])
    rotations = np.diff(np.concatenate([[0.0], angles]))
    rotations = (rotations + np.pi) % (2.0 * np.pi) - np.pi
    lengths = np.array([a.length_mm for a in arcs])
    bends = np.array([a.curvature_per_mm for a in arcs])
    duty = np.array([a.duty(problem.kappa) for a in arcs]) if s.duty_cycling else None
    ev = evaluate_plan(problem, predictor, rotations, lengths, bends)
    clearance, method = plan_clearance(problem, predictor, rotations, lengths, bends)
    needs = problem.obstacle_radii_mm + problem.needle_radius_mm
    status: Status = "reached"
    reasons = []
    if ev.residual_mm > problem.tolerance_mm:
        status = "infeasible"
        reasons.append(_no_plan(problem, s, ev.residual_mm))
    elif np.any(clearance <= needs):
        status = "collision"
        i = int(np.argmin(clearance - needs))
        reasons.append(
            f"the plan passes {clearance[i]:.3g} mm from {problem.obstacle_names[i]!r}, "
            f"within the {needs[i]:.3g} mm it needs"
        )
    if cut:
        reasons.append(
            f"stopped by the time limit of {s.time_limit_s:g} s before its "
            f"{s.iterations} iterations: another run may differ"
        )
    if note and status == "reached":
        reasons.append(note)
    return PlanResult(
        planner=s.planner,
        status=status,
        reason="; ".join(reasons),
        rotations_rad=rotations,
        lengths_mm=lengths,
        cost=ev.cost,
        tip_final_mm=ev.tip_mm,
        target_final_mm=ev.target_mm,
        clearance_mm={
            name: float(c) for name, c in zip(problem.obstacle_names, clearance, strict=True)
        },
        segment_counts_tried=(len(arcs),),
        replans=0,
        clearance_method=method,
        duty_cycle=duty,
    )
